"""Performance suites of ``flotilla bench``: scale, peers, centralized.

- ``scale``: controller wall time per update of relative-model DRHC on generated
  fleets of N followers (chain and balanced tree, 1-D and 2-D), batched and
  per-vehicle, and the peak memory of a 10,000-follower run.
- ``peers``: the same local problem (one follower of Wang et al.'s Sim. 1) solved
  by do-mpc, CasADi Opti + IPOPT, python-control's optimal module, flotilla's
  CasADi path and flotilla's default path, in one run.
- ``centralized``: centralized MPC (sparse, OSQP) against distributed DRHC:
  time per update and closed-loop cost.
"""

from __future__ import annotations

import subprocess
import sys
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from flotilla import metrics, scenario
from flotilla.bench.record import Record
from flotilla.build import build, simulate
from flotilla.control.base import Inbox, Observation
from flotilla.control.drhc.controller import DRHCController
from flotilla.control.drhc.structure import DRHCSettings
from flotilla.formation.reference import OffsetSchedule
from flotilla.models.discretize import zoh_cost
from flotilla.models.integrators import DoubleIntegrator
from flotilla.viz.figures import save_figure


def _scale_run(
    count: int, topology: str, dimension: int, batch: str, duration: float
) -> dict[str, Any]:
    overrides = [
        f"vehicles.count={count}",
        f'vehicles.topology="{topology}"',
        f"duration={duration}",
        f'controller.batch="{batch}"',
    ]
    if dimension == 2:
        overrides += [
            "model.dimension=2",
            'vehicles.shape="grid"',
            'formation.phases=[{start=0.0, leader_velocity={"0"=[1.0, 0.5]}}]',
        ]
    sc = scenario.load("scale", overrides)
    run = build(sc)
    r = run.simulator.run()
    per_update = r.solve_times.sum(axis=1)
    return {
        "median": float(np.median(per_update[1:])),
        "max": float(per_update.max()),
        "p95": float(np.percentile(per_update[1:], 95)),
    }


def _peak_rss_mb(count: int, duration: float) -> float:
    code = (
        "import resource, sys\n"
        "from flotilla import scenario\n"
        "from flotilla.build import simulate\n"
        f"simulate(scenario.load('scale', ['vehicles.count={count}', 'duration={duration}']))\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1]) / 1024.0


def scale(quick: bool) -> list[Record]:
    """Time per update against fleet size; see the module docstring."""
    sizes = (10, 100, 1000, 10000) if quick else (10, 100, 1000, 10000, 100000)
    duration = 1.0 if quick else 60.0  # the default (string-stable) scheme over a minute
    cases: list[tuple[str, int, int, str]] = []
    for n in sizes:
        cases.append(("chain", 1, n, "always"))
        if not quick or n == 10000:  # (and at 100,000: only the batched paths)
            cases.append(("tree", 1, n, "always"))
            cases.append(("tree2d", 2, n, "always"))
        if n <= (1000 if quick else 10000):
            cases.append(("chain", 1, n, "never"))
    out: list[Record] = []
    for topo, dim, n, batch in tqdm(cases, desc="scale", leave=False):
        res = _scale_run(
            n,
            "tree" if topo.startswith("tree") else "chain",
            dim,
            batch,
            # 60 s of the default scheme up to 10,000 followers; 4 s at 100,000 (memory, time)
            (duration if n <= 10000 else min(duration, 4.0))
            if batch == "always" else min(duration, 4.0 if n < 10000 else 1.0),
        )
        mid = "" if batch == "always" else "per_vehicle."
        out.append(Record(f"scale.{topo}.{mid}n{n}.update", "median", res["median"], "s"))
        out.append(Record(f"scale.{topo}.{mid}n{n}.update", "max", res["max"], "s"))
    out.append(Record("scale.n10000.peak_rss", "max", _peak_rss_mb(10000, min(duration, 4.0)), "MB"))
    return out


# -- every controller family -------------------------------------------------------------------
#: one built-in scenario per controller family (and model variant) for ``families``
FAMILY_SCENARIOS: dict[str, str | tuple[str, list[str]]] = {
    "drhc.relative": "wang2011-sim1-relative",
    "drhc.absolute": "wang2011-sim1-absolute",
    "centralized": ("wang2011-sim1-relative", ['controller.type="centralized"']),
    "consensus": "elkamel2009-obstacle",
    "fblin_mpc": "kamel2015-tracking",
    "nmpc": "kamel2015-tracking-nmpc",
}


def families(quick: bool) -> list[Record]:
    """Median time of one local update (one controller, one vehicle) of each family."""
    out: list[Record] = []
    for family, spec in FAMILY_SCENARIOS.items():
        name, extra = (spec, list[str]()) if isinstance(spec, str) else spec
        if name not in scenario.builtin_names():
            continue
        sc = scenario.load(name, extra)
        duration = min(sc.duration, 1.0 if quick else 5.0 if family == "nmpc" else sc.duration)
        sc = scenario.load(name, [*extra, f"duration={duration}"])
        simulate(scenario.load(name, [*extra, f"duration={sc.controller.update_period * 3}"]))  # warm-up
        r = simulate(sc)
        t = 1e6 * r.solve_times.ravel()
        out.append(Record(f"family.{family}.local_solve", "median", float(np.median(t)), "us"))
        out.append(Record(f"family.{family}.local_solve", "p95", float(np.percentile(t, 95)), "us"))
    return out


# -- peers ----------------------------------------------------------------------------------
def _peer_problem() -> dict[str, Any]:
    """One follower's local problem: 1-D double integrator, N = 10, δ = 0.2 s, box on u."""
    base = DoubleIntegrator(1)
    dt, N = 0.2, 10
    Ad, Bd, Qd, Md, Rd = zoh_cost(base.A, base.B, np.eye(2), np.eye(1), dt)
    rng = np.random.default_rng(0)
    e0 = np.column_stack([rng.uniform(-4, 4, 200), rng.uniform(-1, 1, 200)])
    return {
        "Ad": Ad,
        "Bd": Bd,
        "Qd": Qd,
        "Md": Md,
        "Rd": Rd,
        "P": np.eye(2),
        "N": N,
        "dt": dt,
        "umax": 2.0,
        "e0": e0,
        "base": base,
    }


def _flotilla_solver(pp: dict[str, Any], solver: str) -> Any:
    s = DRHCSettings(
        update_period=pp["dt"],
        horizon_steps=pp["N"],
        kappa=1.0,
        u_max=pp["umax"],
        compatibility=False,
        solver=solver,
    )
    c = DRHCController(
        "2", pp["base"], s, leader="1", offsets=OffsetSchedule((0.0,), ({"2": np.zeros(1)},))
    )
    inbox = Inbox()

    def solve(e0: np.ndarray) -> tuple[np.ndarray, float]:
        c.reset()
        plan = c.plan(0.0, Observation(0.0, {}, {("2", "1"): e0}), inbox)
        return plan.controls[:, 0, 0], plan.solve_time

    return solve


def _casadi_opti(pp: dict[str, Any]) -> Any:
    import casadi as ca

    N = pp["N"]
    opti = ca.Opti()
    U = opti.variable(1, N)
    x0 = opti.parameter(2)
    x = x0
    J: Any = 0
    Ad, Bd, Qd, Md, Rd = (ca.DM(pp[k]) for k in ("Ad", "Bd", "Qd", "Md", "Rd"))
    for k in range(N):
        u = U[:, k]
        J += ca.mtimes([x.T, Qd, x]) + 2 * ca.mtimes([x.T, Md, u]) + ca.mtimes([u.T, Rd, u])
        x = ca.mtimes(Ad, x) + ca.mtimes(Bd, u)
    J += ca.mtimes([x.T, ca.DM(pp["P"]), x])
    opti.minimize(J)
    opti.subject_to(opti.bounded(-pp["umax"], U, pp["umax"]))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})

    def solve(e0: np.ndarray) -> tuple[np.ndarray, float]:
        opti.set_value(x0, e0)
        t0 = time.perf_counter()
        sol = opti.solve()
        return np.asarray(sol.value(U)).ravel(), time.perf_counter() - t0

    return solve


def _do_mpc(pp: dict[str, Any]) -> Any:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import casadi as ca
        import do_mpc

    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", (2, 1))
    u = model.set_variable("_u", "u", (1, 1))
    model.set_rhs("x", ca.mtimes(ca.DM(pp["Ad"]), x) + ca.mtimes(ca.DM(pp["Bd"]), u))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = pp["N"]
    mpc.settings.t_step = pp["dt"]
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
    lterm = (
        ca.mtimes([x.T, ca.DM(pp["Qd"]), x])
        + 2 * ca.mtimes([x.T, ca.DM(pp["Md"]), u])
        + ca.mtimes([u.T, ca.DM(pp["Rd"]), u])
    )
    mpc.set_objective(lterm=lterm, mterm=ca.mtimes([x.T, ca.DM(pp["P"]), x]))
    mpc.set_rterm(u=0.0)
    mpc.bounds["lower", "_u", "u"] = -pp["umax"]
    mpc.bounds["upper", "_u", "u"] = pp["umax"]
    mpc.setup()

    def solve(e0: np.ndarray) -> tuple[np.ndarray, float]:
        mpc.x0 = e0.reshape(2, 1)
        mpc.set_initial_guess()
        t0 = time.perf_counter()
        mpc.make_step(e0.reshape(2, 1))
        dt = time.perf_counter() - t0
        useq = np.array([float(v[0]) for v in mpc.opt_x_num["_u", :, 0]])
        return useq, dt

    return solve


def _python_control(pp: dict[str, Any]) -> Any:
    import control as ct
    import control.optimal as opt

    N = pp["N"]
    sys_d = ct.ss(pp["Ad"], pp["Bd"], np.eye(2), np.zeros((2, 1)), pp["dt"])
    Qd, Md, Rd, P = pp["Qd"], pp["Md"], pp["Rd"], pp["P"]

    def cost(x: np.ndarray, u: np.ndarray) -> float:
        return float(x @ Qd @ x + 2 * x @ Md @ u + u @ Rd @ u)

    def terminal(x: np.ndarray, u: np.ndarray) -> float:
        return float(x @ P @ x)

    cons = [opt.input_range_constraint(sys_d, [-pp["umax"]], [pp["umax"]])]
    timepts = np.arange(N + 1) * pp["dt"]

    def solve(e0: np.ndarray) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        res = opt.solve_ocp(
            sys_d, timepts, e0, cost, cons, terminal_cost=terminal, print_summary=False
        )
        dt = time.perf_counter() - t0
        return np.asarray(res.inputs).ravel()[:N], dt

    return solve


def peers(quick: bool) -> list[Record]:
    """The same local problem in every peer, in one run; records medians and agreement."""
    import importlib.util

    pp = _peer_problem()
    counts = {
        "flotilla": 200,
        "flotilla-casadi": 40,
        "casadi-ipopt": 40,
        "do-mpc": 40,
        "python-control": 8,
    }
    if quick:
        counts = {k: max(3, v // 4) for k, v in counts.items()}
    makers = {
        "flotilla": lambda: _flotilla_solver(pp, "daqp"),
        "flotilla-casadi": lambda: _flotilla_solver(pp, "casadi"),
        "casadi-ipopt": lambda: _casadi_opti(pp),
        "do-mpc": lambda: _do_mpc(pp),
        "python-control": lambda: _python_control(pp),
    }
    needs = {
        "flotilla-casadi": "casadi",
        "casadi-ipopt": "casadi",
        "do-mpc": "do_mpc",
        "python-control": "control",
    }
    ref = makers["flotilla"]()
    refs = [ref(e)[0] for e in pp["e0"]]
    out: list[Record] = []
    base_median = None
    for name, make in makers.items():
        if name in needs and importlib.util.find_spec(needs[name]) is None:
            continue
        solve = make()
        solve(pp["e0"][0])  # warm-up (JIT, caches)
        times, err = [], 0.0
        for k in range(counts[name]):
            u, dt = solve(pp["e0"][k])
            times.append(dt)
            err = max(err, float(np.abs(u - refs[k]).max()))
        med = 1e6 * float(np.median(times))
        base_median = med if name == "flotilla" else base_median
        out.append(Record(f"peer.{name}.local_solve", "median", med, "us"))
        out.append(Record(f"peer.{name}.local_solve", "max_input_gap", err, "m/s2"))
        if base_median:
            out.append(
                Record(f"peer.{name}.local_solve", "ratio_to_flotilla", med / base_median, "x")
            )
    return out


# -- centralized vs distributed ---------------------------------------------------------------
def centralized(quick: bool) -> list[Record]:
    """Centralized sparse MPC (OSQP) vs distributed DRHC on the scale scenario."""
    sizes = (10, 100) if quick else (10, 100, 1000)
    out: list[Record] = []
    for n in sizes:
        for typ in ("centralized", "drhc"):
            sc = scenario.load(
                "scale",
                [
                    f"vehicles.count={n}",
                    f'controller.type="{typ}"',
                    f"duration={2.0 if quick else 4.0}",
                ],
            )
            r = build(sc).simulator.run()
            m = metrics.compute(r)
            name = "centralized" if typ == "centralized" else "distributed"
            out.append(
                Record(
                    f"{name}.n{n}.update",
                    "median",
                    float(np.median(r.solve_times.sum(axis=1))),
                    "s",
                )
            )
            out.append(
                Record(f"{name}.n{n}.closed_loop_cost", "total", m["closed_loop_cost"], "cost")
            )
    return out


def plot_scale(records: list[Record], path: str) -> None:
    """Log-log plot of controller time per update against N from scale records."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict[str, list[tuple[int, float]]] = {}
    for r in records:
        parts = r.name.split(".")
        if r.metric != "median" or parts[-1] != "update":
            continue
        if parts[0] == "scale":
            label = " ".join(parts[1:-2]).replace("per_vehicle", "per-vehicle") or parts[1]
            label = f"DRHC {label}" + ("" if "per_vehicle" in r.name else " batched")
        elif parts[0] in ("centralized", "distributed"):
            label = f"{parts[0]} (scale chain)"
        else:
            continue
        n = int(parts[-2][1:])
        series.setdefault(label, []).append((n, r.value))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, pts in sorted(series.items()):
        pts.sort()
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=label)
    ax.axhline(0.2, color="k", ls="--", lw=0.8, label="δ = 0.2 s (real time)")
    ax.set_xlabel("followers N")
    ax.set_ylabel("controller wall time per update (s)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)
