"""The simulator: one loop for every controller family.

At each update time ``t_k = k δ`` every controller reads its inbox (messages sent
at earlier updates), measures through the sensors, and plans; then all the new
messages go to the network, the first interval of each plan is applied, and the
plant is integrated to ``t_{k+1}`` in steps of ``plant_step``, logging as it goes.
An infeasible or failed local solve does not stop the run: the controller falls
back to its assumed control, and the event is logged and counted.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from flotilla.control.base import Controller, Plan
from flotilla.models.base import Array, VehicleModel
from flotilla.sim.network import Network
from flotilla.sim.plant import Plant
from flotilla.sim.result import Result
from flotilla.sim.sensors import Sensors


class ErrorModel(Protocol):
    """What the simulator needs of a formation: the true error of each vehicle.

    :class:`~flotilla.formation.spec.Formation` is one; a controller family with
    another notion of formation (a target and a configuration, a leader frame)
    supplies its own.
    """

    def errors(self, t: float, x: Array, model: VehicleModel) -> Array:
        """Errors at time ``t`` for true states ``x`` (n_vehicles, n_x); same shape."""
        ...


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
        commanded = [v for c in self.controllers for v in c.vehicles]
        if sorted(commanded) != sorted(self.vehicles):
            raise ValueError("the controllers must command every vehicle exactly once")
        self.n_updates = int(round(duration / update_period))
        self.substeps = max(int(round(update_period / plant_step)), 1)
        self.plant_step = update_period / self.substeps

    def run(self, progress: Callable[[int, int], None] | None = None) -> Result:
        """Simulate and return the :class:`Result`.

        Parameters
        ----------
        progress : callable, optional
            ``progress(k, n_updates)`` after each update.
        """
        m, n = self.model.n_u, self.model.n_x
        V, K, S = len(self.vehicles), self.n_updates, self.substeps
        C = len(self.controllers)
        index = {v: k for k, v in enumerate(self.vehicles)}
        plant = Plant(self.model, self.x0, self.plant_step)
        requests = [c.measurements() for c in self.controllers]
        T = K * S + 1
        times = np.empty(T)
        states = np.empty((T, V, n))
        inputs = np.zeros((T, V, m))
        errors = np.empty((T, V, n))
        costs = np.full((K, C), np.nan)
        stage = np.full((K, C), np.nan)
        stimes = np.zeros((K, C))
        iters = np.zeros((K, C), dtype=int)
        fallbacks = np.zeros((K, C), dtype=bool)
        statuses = np.empty((K, C), dtype=object)
        enorm = np.zeros((K, C))
        compat = np.full((K, V), np.nan)
        plans_arr: Array | None = None
        events: list[dict[str, Any]] = []
        own_assumed: dict[str, Any] = {}
        row = 0
        u = np.zeros((V, m))
        for k in range(K):
            t = k * self.dt
            x = plant.x
            plans: list[Plan] = []
            for c, ctrl in enumerate(self.controllers):
                inbox = self.network.inbox(ctrl.neighbors, t)
                obs = self.sensors.observe(ctrl.vehicles[0], t, x, requests[c])
                plan = ctrl.plan(t, obs, inbox)
                plans.append(plan)
                costs[k, c], stage[k, c] = plan.cost, plan.stage_cost
                stimes[k, c], iters[k, c] = plan.solve_time, plan.iterations
                fallbacks[k, c], statuses[k, c] = plan.fallback, plan.status.value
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
                if plans_arr is None:
                    plans_arr = np.zeros((K, V, plan.controls.shape[0], m))
                for j, v in enumerate(plan.vehicles):
                    vi = index[v]
                    u[vi] = plan.controls[0, j]
                    plans_arr[k, vi] = plan.controls[:, j]
                    bound = ctrl.compatibility_bound
                    prev = own_assumed.get(v)
                    if prev is not None and np.isfinite(bound):
                        compat[k, vi] = float(np.max(np.abs(plan.controls[0, j] - prev))) - bound
            for plan in plans:
                self.network.send(plan.messages, t)
                for msg in plan.messages:
                    own_assumed[msg.sender] = msg.controls[0]
            for _ in range(S):
                times[row] = t + (row - k * S) * self.plant_step
                states[row] = plant.x
                inputs[row] = u
                errors[row] = self.formation.errors(times[row], plant.x, self.model)
                plant.advance(u)
                row += 1
            if progress is not None:
                progress(k + 1, K)
        times[row] = K * self.dt
        states[row] = plant.x
        inputs[row] = u
        errors[row] = self.formation.errors(times[row], plant.x, self.model)
        if plans_arr is None:
            plans_arr = np.zeros((0, V, 0, m))
        meta = dict(self.meta)
        meta.setdefault("update_period", self.dt)
        meta["network"] = {
            "sent": self.network.stats.sent,
            "delivered": self.network.stats.delivered,
            "dropped": self.network.stats.dropped,
        }
        return Result(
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
