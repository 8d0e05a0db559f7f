"""The simulator: one loop for every controller family.

At each update time ``t_k = k δ`` every controller reads its inbox (messages sent
at earlier updates), measures through the sensors, and plans; then all the new
messages go to the network, the first interval of each plan is applied, and the
plant is integrated to ``t_{k+1}`` in steps of ``plant_step``, logging as it goes.
An infeasible or failed local solve does not stop the run: the controller falls
back to its assumed control, and the event is logged and counted.

Who plans at an update is the *schedule* (``"synchronous"``: every controller;
``"sequential"``: controller ``k mod C`` at update ``k``, and at update 0 also every
controller whose ``plans_at_start`` attribute is true) minus the controllers
whose process is down (the network's outages). A vehicle whose controller does
not plan at an update (not its turn, its process is down, or, in the
multi-process runtime, its control missed the deadline) keeps executing its last
plan, shifted by the updates elapsed, with zero input beyond its horizon: exactly
the assumed input its neighbours use for it. How the planning is done is a
:class:`Fleet`: :class:`LocalFleet` calls the controllers in this process;
:mod:`flotilla.runtime` supplies one that talks to controller processes.

A batched group of vehicles (a :class:`~flotilla.control.blocks.BlockController`) is
driven with arrays by :class:`LocalFleet`, and the schedule, outages and restarts act
on each of its members as if it had its own controller, so a batched run equals the
per-vehicle run under every fault and schedule. The log (states, inputs, errors,
plans and per-update statistics) is preallocated as arrays.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from flotilla.control.base import Controller, MeasurementRequest, Plan
from flotilla.control.blocks import BlockController
from flotilla.limits import KEEP_PLANS_AUTO_BYTES
from flotilla.models.base import Array, VehicleModel
from flotilla.sim.network import LinkBlock, Network
from flotilla.sim.observer import Observer, Step
from flotilla.sim.plant import Plant
from flotilla.sim.result import Result
from flotilla.sim.sensors import Sensors

Ix = NDArray[np.intp]
Mask = NDArray[np.bool_]


class ErrorModel(Protocol):
    """What the simulator needs of a formation: the true error of each vehicle.

    :class:`~flotilla.formation.spec.Formation` is one; a controller family with
    another notion of formation (a target and a configuration, a leader frame)
    supplies its own.
    """

    def errors(self, t: float, x: Array, model: VehicleModel) -> Array:
        """Errors at time ``t`` for true states ``x`` (n_vehicles, n_x); same shape."""
        ...


class PlantLike(Protocol):
    """What the simulator needs of a plant: the true states and a step.

    :class:`~flotilla.sim.plant.Plant` is one (the kinematic model);
    :class:`~flotilla.sim.mujoco_plant.MujocoPlant` is another (robots in physics).
    A plant may also offer ``diagnostics() -> dict``, copied into ``meta["plant_stats"]``.
    """

    @property
    def x(self) -> Array:
        """True states, shape (n_vehicles, n_x)."""
        ...

    def advance(self, u: Array) -> Array:
        """Hold inputs ``u`` (n_vehicles, n_u) for one plant step; return the new states."""
        ...


#: ``factory(model, x0, plant_step) -> plant``: how a :class:`Simulator` builds its plant
PlantFactory = Callable[[VehicleModel, Array, float], PlantLike]


#: Statuses of a controller that did not plan at an update (not solver outcomes).
NOT_PLANNED = ("idle", "down", "missed")
SCHEDULES = ("synchronous", "sequential")
KEEP_PLANS = ("auto", "all", "none")


def controller_name(ctrl: Controller) -> str:
    """The name of a controller on the network: its first vehicle."""
    return ctrl.vehicles[0]


class Fleet(Protocol):
    """Who plans: the controllers of a :class:`Simulator`, in process or elsewhere."""

    def plan(self, k: int, t: float, x: Array, active: Sequence[int]) -> dict[int, Plan]:
        """Plans of the ``active`` controllers (indices) at update ``k``, time ``t``.

        ``x`` (n_vehicles, n_x) are the true states the sensors measure. A controller
        missing from the result did not deliver a plan (its vehicle holds its last one).
        """
        ...

    def down(self, c: int, t: float) -> None:
        """Controller ``c``'s process goes down at ``t``."""
        ...

    def restart(self, c: int, t: float) -> bool:
        """Controller ``c``'s process restarts at ``t``; False when it is not back yet."""
        ...

    def report(self) -> tuple[dict[str, int], list[dict[str, Any]]]:
        """The network counters and fault events of the run so far."""
        ...


class LocalFleet:
    """The simulator's own controllers, called in this process, talking through its network.

    A controller that is a :class:`~flotilla.control.blocks.BlockController` (a batched
    group) is driven with arrays: its members' links are a
    :class:`~flotilla.sim.network.LinkBlock`, its measurements one array, its messages
    one :class:`~flotilla.control.blocks.MessageBlock` per update; each member may
    plan, go down or restart on its own (:meth:`plan_members`).

    Parameters
    ----------
    sim : Simulator
    """

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self.names = [controller_name(c) for c in sim.controllers]
        self.requests: list[tuple[MeasurementRequest, ...]] = []
        #: controller index -> the arrays that drive that group (see :class:`_Group`)
        self.groups: dict[int, _Group] = {}
        self._pools: Any = None  # threadpoolctl's controller, made at the first group plan
        index = {v: k for k, v in enumerate(sim.vehicles)}
        for c, (name, ctrl) in enumerate(zip(self.names, sim.controllers)):
            if isinstance(ctrl, BlockController):
                self.groups[c] = _Group(ctrl, index, sim.network)
                self.requests.append(())
                continue
            self.requests.append(ctrl.measurements())
            sim.network.subscribe(name, ctrl.neighbors)

    def plan(self, k: int, t: float, x: Array, active: Sequence[int]) -> dict[int, Plan]:
        """Read inboxes, measure and plan for every active controller; then send."""
        return self.plan_members(k, t, x, active, {})

    def plan_members(
        self, k: int, t: float, x: Array, active: Sequence[int], members: dict[int, Ix]
    ) -> dict[int, Plan]:
        """:meth:`plan`, with only the members ``members[c]`` of group ``c`` planning (default all)."""
        sim = self.sim
        out: dict[int, Plan] = {}
        for c in active:
            ctrl = sim.controllers[c]
            group = self.groups.get(c)
            if group is not None:
                assert isinstance(ctrl, BlockController)
                rows = members.get(c)
                if rows is None:
                    rows = group.all_rows
                    lk = group.all_links
                else:
                    lk = group.links_of_rows(rows)
                N, m = group.assumed_shape
                assumed = group.links.assumed(t, lk, N, m)
                extra = [(kd, tg[rows]) for kd, tg in group.extra]
                measured = sim.sensors.observe_rows(
                    group.kind, group.owners[rows], group.others[rows], x, extra
                )
                with self._one_blas_thread():
                    out[c] = ctrl.plan_block(t, rows, measured, assumed)
                continue
            inbox = sim.network.inbox(ctrl.neighbors, t, self.names[c])
            obs = sim.sensors.observe(ctrl.vehicles[0], t, x, self.requests[c])
            out[c] = ctrl.plan(t, obs, inbox)
        for c in active:
            sim.network.send(out[c].messages, t)
            block = out[c].block
            if block is not None:
                sim.network.send_block(block, t)
        return out

    def _one_blas_thread(self) -> Any:
        """BLAS single-threaded while a group plans.

        Its matrix products are tall and thin (one row per member) and its batched QP
        already splits the group over threads: OpenBLAS's own threads on top of those
        made an update at 100,000 followers 5x slower on a loaded 2-core machine.
        """
        if self._pools is None:
            from threadpoolctl import ThreadpoolController

            self._pools = ThreadpoolController()
        return self._pools.limit(limits=1, user_api="blas")

    def down(self, c: int, t: float) -> None:
        """The controller stops; its mailbox is emptied and hears nothing."""
        ctrl = self.sim.controllers[c]
        for v in ctrl.vehicles if c in self.groups else (self.names[c],):
            self.sim.network.detach(v)

    def restart(self, c: int, t: float) -> bool:
        """The controller forgets its past (like a new process) and listens again."""
        ctrl = self.sim.controllers[c]
        ctrl.reset()
        for v in ctrl.vehicles if c in self.groups else (self.names[c],):
            self.sim.network.attach(v)
        return True

    def down_member(self, c: int, r: int, t: float) -> None:
        """Member ``r`` of group ``c`` stops (as its own controller would)."""
        self.sim.network.detach(self.sim.controllers[c].vehicles[r])

    def restart_member(self, c: int, r: int, t: float) -> bool:
        """Member ``r`` of group ``c`` forgets its past and listens again."""
        ctrl = self.sim.controllers[c]
        assert isinstance(ctrl, BlockController)
        ctrl.reset_rows(np.array([r], dtype=np.intp))
        self.sim.network.attach(ctrl.vehicles[r])
        return True

    def report(self) -> tuple[dict[str, int], list[dict[str, Any]]]:
        """The network's counters and events."""
        return self.sim.network.stats.as_dict(), list(self.sim.network.events)


class _Group:
    """What :class:`LocalFleet` keeps to drive one :class:`~flotilla.control.blocks.BlockController`.

    Parameters
    ----------
    ctrl : BlockController
    index : dict of str to int
        State row of each vehicle.
    network : Network
        Where the group's links are declared.
    """

    def __init__(self, ctrl: BlockController, index: dict[str, int], network: Network) -> None:
        receivers, senders = ctrl.block_links()
        req = ctrl.block_request()
        if tuple(req.vehicles) != tuple(ctrl.vehicles):
            raise ValueError("a block controller measures for its members, in member order")
        member = {v: i for i, v in enumerate(ctrl.vehicles)}
        missing = [r for r in receivers if r not in member]
        if missing:
            raise ValueError(f"a block controller's link receiver {missing[0]!r} is not a member")
        self.links: LinkBlock = network.subscribe_block(receivers, senders)
        #: member row of each link
        self.link_member = np.array([member[r] for r in receivers], dtype=np.intp)
        self.owners = np.array([index[v] for v in req.vehicles], dtype=np.intp)
        self.others = np.array([index[v] for v in req.others], dtype=np.intp)
        self.extra = [
            (kind, np.array([-1 if v is None else index[v] for v in targets], dtype=np.intp))
            for kind, targets in req.extra
        ]
        self.kind = req.kind
        self.assumed_shape = req.assumed_shape
        self.all_rows = np.arange(len(ctrl.vehicles), dtype=np.intp)
        self.all_links = np.arange(len(receivers), dtype=np.intp)
        # each member's links, in link order: _by_member[_starts[r] : _starts[r + 1]]
        self._by_member = np.argsort(self.link_member, kind="stable")
        self._starts = np.searchsorted(self.link_member[self._by_member], np.arange(len(ctrl.vehicles) + 1))

    def links_of_rows(self, rows: Ix) -> Ix:
        """The links of the members ``rows``, in link order."""
        on = np.zeros(self.all_rows.size, dtype=bool)
        on[rows] = True
        return np.flatnonzero(on[self.link_member])

    def neighbors(self, r: int) -> tuple[str, ...]:
        """Whom member ``r`` listens to (its links' senders, in order)."""
        lb, s = self.links, self._starts
        return tuple(lb.senders[i] for i in self._by_member[s[r] : s[r + 1]].tolist())


class Simulator:
    """Closed-loop simulation of a fleet with synchronous updates.

    Parameters
    ----------
    model : VehicleModel
        Every vehicle's dynamics.
    formation : ErrorModel
        For logging the true errors (controllers hold their own copy of what they need).
    vehicles : tuple of str
        Vehicle ids in state order.
    x0 : ndarray, shape (n_vehicles, n_x)
        Initial states in ``formation.graph.vehicles`` order.
    controllers : sequence of Controller
        Together they must command every vehicle exactly once.
    sensors : Sensors
    network : Network
    duration : float
        s.
    update_period : float
        δ, s.
    plant_step : float
        Integration and logging step, s; must divide δ.
    meta : dict, optional
        Copied into the result.
    schedule : {"synchronous", "sequential"}
        Every controller at every update, or one controller per update in turn.
    plant_factory : callable, optional
        ``plant_factory(model, x0, plant_step)`` builds the plant of each run
        (default: the kinematic :class:`~flotilla.sim.plant.Plant`).
    keep_plans : {"auto", "all", "none"}
        Keep every controller's plan at every update in :attr:`Result.plans` (K × V × N × n_u
        numbers): always, never (``plans`` has no updates; an observer still sees each
        update's plans), or while they take at most :data:`flotilla.limits.KEEP_PLANS_AUTO_BYTES`.
    """

    def __init__(
        self,
        model: VehicleModel,
        formation: ErrorModel,
        vehicles: Sequence[str],
        x0: Array,
        controllers: Sequence[Controller],
        sensors: Sensors,
        network: Network,
        duration: float,
        update_period: float,
        plant_step: float,
        meta: dict[str, Any] | None = None,
        schedule: str = "synchronous",
        plant_factory: PlantFactory | None = None,
        keep_plans: str = "auto",
    ) -> None:
        self.model = model
        self.formation = formation
        self.vehicles = tuple(vehicles)
        self.x0 = np.asarray(x0, float)
        self.controllers = list(controllers)
        self.sensors = sensors
        self.network = network
        self.duration = duration
        self.dt = update_period
        self.meta = dict(meta or {})
        if schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
        self.schedule = schedule
        if keep_plans not in KEEP_PLANS:
            raise ValueError(f"keep_plans must be one of {KEEP_PLANS}, got {keep_plans!r}")
        self.keep_plans = keep_plans
        self.plant_factory = plant_factory
        commanded = [v for c in self.controllers for v in c.vehicles]
        if sorted(commanded) != sorted(self.vehicles):
            raise ValueError("the controllers must command every vehicle exactly once")
        self.n_updates = int(round(duration / update_period))
        self.substeps = max(int(round(update_period / plant_step)), 1)
        self.plant_step = update_period / self.substeps

    def run(
        self,
        progress: Callable[[int, int], None] | None = None,
        fleet: Fleet | None = None,
        stop: Callable[[], bool] | None = None,
        observer: Observer | None = None,
    ) -> Result:
        """Simulate and return the :class:`Result`.

        Parameters
        ----------
        progress : callable, optional
            ``progress(k, n_updates)`` after each update.
        fleet : Fleet, optional
            Who plans (default: :class:`LocalFleet`, the controllers in this process).
        stop : callable, optional
            Asked before each update; when it returns True the run ends there and
            the result covers ``[0, t_k]`` (``meta["stopped_at"] = t_k``).
        observer : Observer, optional
            Told of each update interval as it is simulated (:mod:`flotilla.sim.observer`).
        """
        m, n = self.model.n_u, self.model.n_x
        V, K, S = len(self.vehicles), self.n_updates, self.substeps
        C = len(self.controllers)
        index = {v: k for k, v in enumerate(self.vehicles)}
        plant: PlantLike = (
            Plant(self.model, self.x0, self.plant_step)
            if self.plant_factory is None
            else self.plant_factory(self.model, self.x0, self.plant_step)
        )
        fleet = fleet if fleet is not None else LocalFleet(self)
        units = self._units(fleet)
        # each vehicle's last plan (its update index, -1: none; controls (V, N, n_u)), held
        # when its controller does not plan
        last_k = np.full(V, -1, dtype=np.int64)
        last_plan: Array | None = None
        down = np.zeros(len(units[0]), dtype=bool)
        units_down = 0  # controller updates skipped because the process was down
        stopped_at: float | None = None
        T = K * S + 1
        times = np.empty(T)
        states = np.empty((T, V, n))
        inputs = np.zeros((T, V, m))
        errors = np.empty((T, V, n))
        costs = np.full((K, C), np.nan)
        stage = np.full((K, C), np.nan)
        stimes = np.zeros((K, C))
        iters = np.zeros((K, C), dtype=int)
        fallbacks = np.zeros((K, C), dtype=int)
        solves = np.zeros((K, C), dtype=int)
        statuses = np.empty((K, C), dtype=object)
        enorm = np.zeros((K, C))
        compat = np.full((K, V), np.nan)
        plans_arr: Array | None = None
        keep = True  # every update's plans (else one update's, for the observer)
        events: list[dict[str, Any]] = []
        # each vehicle's own last assumed inputs and their start time (to check compatibility)
        own_assumed: Array | None = None  # (V, N, m), allocated at the first message
        own_t0 = np.zeros(V)
        have_assumed = np.zeros(V, dtype=bool)
        rows_of = [np.array([index[v] for v in c.vehicles], dtype=int) for c in self.controllers]
        row = 0
        u = np.zeros((V, m))
        if observer is not None:
            observer.start(self)
        for k in range(K):
            t = k * self.dt
            x = plant.x
            if stop is not None and stop():
                stopped_at, K = t, k
                break
            active, members, was_down = self._active(k, t, fleet, units, down, events)
            if not keep and plans_arr is not None:
                plans_arr[0] = 0.0  # as a kept update: zeros for those that do not plan
            units_down += int(down.sum())
            if members:
                assert isinstance(fleet, LocalFleet)
                got = fleet.plan_members(k, t, x, active, members)
            else:
                got = fleet.plan(k, t, x, active)
            plans: list[tuple[int, Plan]] = []
            active_set = set(active)
            for c, ctrl in enumerate(self.controllers):
                plan = got.get(c)
                if plan is None:
                    self._hold(k, rows_of[c], u, last_k, last_plan)
                    if c in active_set:
                        statuses[k, c] = "missed"
                        events.append(
                            {"t": t, "kind": "deadline_miss", "vehicles": list(ctrl.vehicles)}
                        )
                    else:
                        statuses[k, c] = "down" if was_down[c] else "idle"
                    continue
                vi = rows_of[c]
                if c in members:  # a group of which only some members planned
                    planned = np.zeros(vi.size, dtype=bool)
                    planned[members[c]] = True
                    self._hold(k, vi[~planned], u, last_k, last_plan)
                    vi = vi[planned]
                plans.append((c, plan))
                costs[k, c], stage[k, c] = plan.cost, plan.stage_cost
                stimes[k, c], iters[k, c] = plan.solve_time, plan.iterations
                fallbacks[k, c], statuses[k, c] = plan.fallback_count, plan.status.value
                solves[k, c] = plan.n_solves
                enorm[k, c] = plan.error_norm
                if plan.fallback:
                    events.append(
                        {
                            "t": t,
                            "kind": "fallback",
                            "vehicles": list(plan.vehicles),
                            "status": plan.status.value,
                        }
                    )
                if plans_arr is None or last_plan is None:
                    Np = plan.controls.shape[0]
                    keep = self._keeps_plans(K * V * Np * m * 8)
                    plans_arr = np.zeros((K if keep else 1, V, Np, m))
                    last_plan = np.zeros((V, Np, m))
                u[vi] = plan.controls[0]
                controls = plan.controls.transpose(1, 0, 2)
                plans_arr[k if keep else 0, vi] = controls
                last_plan[vi] = controls
                last_k[vi] = k
                bound = ctrl.compatibility_bound
                if np.isfinite(bound) and own_assumed is not None:
                    had = vi[have_assumed[vi]]
                    if had.size:
                        # the assumed input for t: the message's row at t (zero beyond its horizon)
                        shift = np.rint((t - own_t0[had]) / self.dt).astype(int)
                        n_a = own_assumed.shape[1]
                        rows = own_assumed[had, np.clip(shift, 0, n_a - 1)]
                        rows[(shift < 0) | (shift >= n_a)] = 0.0
                        dev = np.abs(u[had] - rows).max(axis=1)
                        compat[k, had] = dev - bound
            for c, plan in plans:
                block = plan.block
                if block is not None and len(block):
                    if own_assumed is None:
                        own_assumed = np.zeros((V, *block.controls.shape[1:]))
                    if block.controls.shape[1:] == own_assumed.shape[1:]:
                        jb = rows_of[c][block.rows]
                        own_assumed[jb] = block.controls
                        own_t0[jb] = block.t0
                        have_assumed[jb] = True
                for msg in plan.messages:
                    j = index[msg.sender]
                    if own_assumed is None:
                        own_assumed = np.zeros((V, *msg.controls.shape))
                    if msg.controls.shape != own_assumed.shape[1:]:
                        continue  # a family whose messages are not input sequences of one shape
                    own_assumed[j] = msg.controls
                    own_t0[j] = msg.t0
                    have_assumed[j] = True
            for _ in range(S):
                times[row] = t + (row - k * S) * self.plant_step
                states[row] = plant.x
                inputs[row] = u
                errors[row] = self.formation.errors(times[row], plant.x, self.model)
                plant.advance(u)
                row += 1
            if observer is not None:
                r0, pk = k * S, None if plans_arr is None else plans_arr[k if keep else 0]
                span = (times[r0:row], states[r0:row], errors[r0:row])
                observer.update(Step(k, t, t + self.dt, *span, pk, stimes[k], statuses[k]))
            if progress is not None:
                progress(k + 1, K)
        if stopped_at is not None:
            T = K * S + 1
            times, states, inputs, errors = times[:T], states[:T], inputs[:T], errors[:T]
            costs, stage, stimes, iters = costs[:K], stage[:K], stimes[:K], iters[:K]
            fallbacks, solves, statuses = fallbacks[:K], solves[:K], statuses[:K]
            enorm, compat = enorm[:K], compat[:K]
            if plans_arr is not None and keep:
                plans_arr = plans_arr[:K]
        times[row] = K * self.dt
        states[row] = plant.x
        inputs[row] = u
        errors[row] = self.formation.errors(times[row], plant.x, self.model)
        if plans_arr is None:
            plans_arr = np.zeros((0, V, 0, m))
        elif not keep:
            plans_arr = np.zeros((0, *plans_arr.shape[1:]))
        meta_plans = "all" if keep and plans_arr.shape[0] else "none"
        meta = dict(self.meta)
        meta.setdefault("update_period", self.dt)
        meta["solves"] = int(solves.sum())
        net_stats, net_events = fleet.report()
        meta["network"] = net_stats
        meta["schedule"] = self.schedule
        meta["plans_kept"] = meta_plans
        meta["updates_down"] = units_down
        diagnostics = getattr(plant, "diagnostics", None)
        if diagnostics is not None:
            meta["plant_stats"] = diagnostics()
        if stopped_at is not None:
            meta["stopped_at"] = stopped_at
        if net_events:
            events = sorted([*events, *net_events], key=lambda e: float(e["t"]))
        result = Result(
            vehicles=self.vehicles,
            state_names=self.model.state_names,
            input_names=self.model.input_names,
            position_indices=self.model.position_indices,
            velocity_indices=self.model.velocity_indices,
            controllers=tuple(c.vehicles for c in self.controllers),
            times=times,
            states=states,
            inputs=inputs,
            errors=errors,
            update_times=np.arange(K, dtype=float) * self.dt,
            costs=costs,
            stage_costs=stage,
            solve_times=stimes,
            iterations=iters,
            fallbacks=fallbacks,
            statuses=statuses.astype(str),
            error_norms=enorm,
            plans=plans_arr,
            compat_excess=compat,
            events=events,
            meta=meta,
        )
        if observer is not None:
            observer.finish(result)
        return result

    def _keeps_plans(self, nbytes: int) -> bool:
        """Whether a run keeps every plan (``keep_plans``), its plans taking ``nbytes``."""
        return self.keep_plans == "all" or (self.keep_plans == "auto" and nbytes <= KEEP_PLANS_AUTO_BYTES)

    # -- schedule and faults -----------------------------------------------------------------
    def _units(self, fleet: Fleet) -> tuple[Ix, Ix]:
        """What the schedule and outages act on: ``(controller, member)`` per unit.

        A controller is one unit (member -1); a batched group driven with arrays by a
        :class:`LocalFleet` is one unit per member, so that the schedule, outages and
        restarts treat its vehicles exactly as if each had its own controller.
        """
        groups = fleet.groups if isinstance(fleet, LocalFleet) else {}
        uc: list[int] = []
        ur: list[int] = []
        for c, ctrl in enumerate(self.controllers):
            if c in groups:
                B = len(ctrl.vehicles)
                uc += [c] * B
                ur += range(B)
            else:
                uc.append(c)
                ur.append(-1)
        return np.asarray(uc, dtype=np.intp), np.asarray(ur, dtype=np.intp)

    def _active(
        self,
        k: int,
        t: float,
        fleet: Fleet,
        units: tuple[Ix, Ix],
        down: Mask,
        events: list[dict[str, Any]],
    ) -> tuple[list[int], dict[int, Ix], Mask]:
        """Who plans at update ``k``: the schedule's units, minus those down (updates ``down``).

        Returns
        -------
        active : list of int
            Controllers with at least one unit planning.
        members : dict of int to ndarray of int
            For groups of which only some members plan: those members.
        was_down : ndarray of bool, shape (n_controllers,)
            Controllers with a unit down.
        """
        C = len(self.controllers)
        uc, ur = units
        U = uc.size
        outages = getattr(self.network, "faults", None)
        if outages is None or outages.outages or down.any():
            for i in range(U):
                c, r = int(uc[i]), int(ur[i])
                ctrl = self.controllers[c]
                vs = ctrl.vehicles if r < 0 else (ctrl.vehicles[r],)
                now_down = any(self.network.down(v, t) for v in vs)
                if now_down and not down[i]:
                    if r < 0:
                        fleet.down(c, t)
                    else:
                        assert isinstance(fleet, LocalFleet)
                        fleet.down_member(c, r, t)
                    down[i] = True
                    events.append({"t": t, "kind": "vehicle_down", "vehicles": list(vs)})
                elif down[i] and not now_down:
                    back = (
                        fleet.restart(c, t)
                        if r < 0
                        else fleet.restart_member(c, r, t)  # type: ignore[attr-defined]
                    )
                    if back:
                        down[i] = False
                        events.append({"t": t, "kind": "vehicle_restart", "vehicles": list(vs)})
                    else:
                        events.append({"t": t, "kind": "restart_failed", "vehicles": list(vs)})
        if self.schedule == "synchronous":
            turn = np.ones(U, dtype=bool)
        elif k == 0:
            # the initial round: a controller that declares ``plans_at_start`` also plans at
            # update 0 (e.g. Fukushima et al.'s followers initialize and send a first prediction)
            starts = np.array([c.plans_at_start for c in self.controllers], dtype=bool)
            turn = starts[uc]
            turn[0] = True
        else:
            turn = np.zeros(U, dtype=bool)
            turn[k % U] = True
        on = turn & ~down
        was_down = np.zeros(C, dtype=bool)
        np.logical_or.at(was_down, uc, down)
        act = np.flatnonzero(on)
        active = sorted(set(uc[act].tolist()))
        members: dict[int, Ix] = {}
        for c in active:
            sel = act[uc[act] == c]
            if ur[sel[0]] >= 0 and sel.size < len(self.controllers[c].vehicles):
                members[c] = ur[sel]
        if down.any():
            # a neighbour that is down: the controller relies on its last message, shifted
            dv = np.flatnonzero(down)
            silent = {
                v
                for i in dv.tolist()
                for v in (
                    self.controllers[uc[i]].vehicles
                    if ur[i] < 0
                    else (self.controllers[uc[i]].vehicles[ur[i]],)
                )
            }
            for i in act.tolist():
                c, r = int(uc[i]), int(ur[i])
                ctrl = self.controllers[c]
                if r < 0:
                    name, nbrs = controller_name(ctrl), ctrl.neighbors
                else:
                    assert isinstance(fleet, LocalFleet)
                    name, nbrs = ctrl.vehicles[r], fleet.groups[c].neighbors(r)
                for j in nbrs:
                    if j in silent:
                        events.append(
                            {"t": t, "kind": "silent_neighbor", "receiver": name, "sender": j}
                        )
        return active, members, was_down

    @staticmethod
    def _hold(
        k: int, rows: Ix, u: Array, last_k: NDArray[np.int64], last_plan: Array | None
    ) -> None:
        """Vehicles ``rows`` did not plan at ``k``: they keep executing their last plan, shifted."""
        if rows.size == 0:
            return
        if last_plan is None:
            u[rows] = 0.0
            return
        k0 = last_k[rows]
        i = k - k0
        ok = (k0 >= 0) & (i < last_plan.shape[1])
        u[rows] = 0.0
        if ok.any():
            r = rows[ok]
            u[r] = last_plan[r, i[ok]]
