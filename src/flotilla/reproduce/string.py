"""``flotilla reproduce string``: string stability of DRHC chains and trees at every size.

Seiler, Pant & Hedrick (IEEE TAC 2004): with relative measurements of the
predecessor only and constant spacing, a string of double integrators is string
unstable under any linear controller, so errors grow from link to link. This
reproduction runs the paper's DRHC scheme (Wang et al.) and the string-stable
options of :mod:`flotilla.control.drhc.terms` on generated chains and balanced
trees of 10 to 10,000 followers (leader speed steps, jittered initial positions,
60 s), and sets the measured per-link amplification beside the one predicted by
:mod:`flotilla.control.drhc.string_stability`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from flotilla import metrics, scenario
from flotilla.build import build
from flotilla.control.drhc.string_stability import (
    analyze,
    chain_model,
    chain_radius,
    chain_step_response,
    measured_amplification,
    unconstrained,
)
from flotilla.families.common import integrator_model
from flotilla.families.drhc import drhc_settings
from flotilla.formation_metrics import head_tail_peaks, place_errors, tree_order
from flotilla.reproduce.common import md_table, reproduction
from flotilla.runio import write_json

NAME = "string"
DESCRIPTION = "String stability of DRHC chains and trees, 10 to 10,000 followers"

#: scheme name -> scenario overrides (all on the built-in ``scale`` scenario)
SCHEMES: dict[str, list[str]] = {
    "paper": ['controller.topology="predecessor"', 'controller.input_reference="none"'],
    "headway": [
        'controller.topology="predecessor"', 'controller.input_reference="none"',
        'controller.spacing="headway"', "controller.headway=0.5",
    ],
    "default": [],  # generated fleets: predecessor-leader with the leader's input as reference
    "bidirectional": ['controller.topology="bidirectional"', 'controller.input_reference="predecessor"'],
}
#: the link analysis' name of each cascade scheme (flotilla.control.drhc.string_stability.SCHEMES)
ANALYSIS = {"paper": "paper", "headway": "predecessor+headway", "default": "predecessor-leader+input_reference"}
#: bidirectional schemes, measured against the finite-chain analysis (no link map: not a cascade)
CHAIN_SCHEMES: dict[str, list[str]] = {
    "bidirectional": ['controller.topology="bidirectional"', 'controller.input_reference="none"'],
    "bidirectional+input_reference": [
        'controller.topology="bidirectional"', 'controller.input_reference="predecessor"',
    ],
}
SIZES = (10, 100, 1000, 10000)
#: the leader's speed step of the chains and trees: ``scale``'s own, from rest to 1 m/s at t = 0
#: (so the default scheme's largest chain and tree are the done-when cases, run once)
PHASES_2D = (
    'formation.phases=[{start=0.0, leader_velocity={"0"=[1.0, 0.0]}},'
    ' {start=30.0, leader_velocity={"0"=[0.8, 0.6]}}]'
)


def _run(overrides: list[str], sc: Any = None) -> dict[str, Any]:

    sc = sc if sc is not None else scenario.load("scale", overrides)
    t0 = time.perf_counter()
    r = build(sc).simulator.run()
    wall = time.perf_counter() - t0
    m = metrics.compute(r)
    head, tail = head_tail_peaks(r)
    per_update = r.solve_times.sum(axis=1)
    radius = min(sc.radii)
    return {
        "followers": len(sc.vehicles) - 1,
        "head_peak": head,
        "tail_peak": tail,
        "tail_over_head": tail / head if head > 0 else None,
        "place_error_final": m.get("place_error_final"),
        "place_error_max": m.get("place_error_max"),
        "string_gain": m.get("string_gain"),
        "string_growth": m.get("string_growth"),
        "min_pair_distance": m.get("min_pair_distance"),
        "two_radii": 2 * radius,
        "collisions": m.get("collisions"),
        "fallbacks": m.get("fallbacks"),
        "update_median_s": float(np.median(per_update[1:])),
        "wall_s": wall,
    }


def _amplification(scheme: str, n: int = 50) -> dict[str, float | None]:
    """Measured per-link amplification on a jitter-free, unconstrained chain, and the prediction."""

    sets = [f"vehicles.count={n}", "duration=40", "vehicles.jitter=0.0", "sim.plant_step=0.2",
            "controller.compatibility=false", *SCHEMES[scheme]]
    sc = scenario.load("scale", sets)
    sc.controller.u_max = None
    r = build(sc).simulator.run()
    order, _, _ = tree_order(r)
    e = r.errors[:, order][:, :, list(r.position_indices)]
    l2 = np.sqrt((e**2).sum(axis=2).sum(axis=0))
    a = analyze(integrator_model(sc), unconstrained(drhc_settings(sc)), n_freq=300)
    return {"predicted": a["rho_peak"], "hinf": a["hinf"], "measured": measured_amplification(l2)}


def bidirectional_amplification(overrides: list[str], n: int = 50, duration: float = 60.0) -> dict[str, Any]:
    """A jitter-free, unconstrained bidirectional chain of ``n``: simulated against the chain analysis.

    Both sides: the ℓ2 norm (over the run, per follower) of the place error after the
    leader's speed step from rest, and ``amplification`` = last follower's over the
    first's. Predicted from the place-error transfer functions of the stacked closed
    loop (:func:`~flotilla.control.drhc.string_stability.chain_step_response`).
    """
    sets = [f"vehicles.count={n}", f"duration={duration}", "vehicles.jitter=0.0", "sim.plant_step=0.2",
            "controller.compatibility=false", 'vehicles.topology="chain"', *overrides]
    sc = scenario.load("scale", sets)
    sc.controller.u_max = None  # the analysis is of the unconstrained law
    r = build(sc).simulator.run()
    measured = np.sqrt((place_errors(r) ** 2).sum(axis=0))
    settings = unconstrained(drhc_settings(sc))
    cm = chain_model(integrator_model(sc), settings, n)
    radius = chain_radius(cm)
    phases = sc.formation.phases
    steps, v_prev = [], np.zeros(len(r.position_indices))
    for ph in phases:
        v = np.asarray(ph.leader_velocity.get("0", v_prev), float)
        steps.append((int(round(ph.start / settings.update_period)), v - v_prev))
        v_prev = v
    y = chain_step_response(cm, steps, len(r.times) - 1, radius)
    predicted = np.sqrt((y**2).sum(axis=(0, 2)))
    return {
        "radius": radius,
        "measured_l2": measured.tolist(),
        "predicted_l2": predicted.tolist(),
        "measured": float(measured[-1] / measured[0]),
        "predicted": float(predicted[-1] / predicted[0]),
        "max_rel_error": float(np.abs(predicted - measured).max() / measured.max()),
    }


@reproduction
def reproduce(
    out: str | Path, progress: bool = True, sizes: tuple[int, ...] = SIZES, seeds: int | None = None
) -> Path:
    """Run the chains, trees and the done-when cases; write ``report.md``, ``summary.json``, figures.

    Parameters
    ----------
    out : str or Path
    progress : bool
    sizes : tuple of int
        Follower counts of the chains and trees.
    seeds : int, optional
        Given (``flotilla reproduce string --seeds N``): a quick run of the report's whole
        shape, chains and trees of 10 and 30 followers for 30 s, the done-when cases at 100 and
        the bidirectional chain of 20 for 30 s (the runs are deterministic: one seed, the
        scenario's; tests/test_string.py checks the 50-vehicle analyses in full).

    Returns
    -------
    Path
        The report.
    """
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    quick = seeds is not None
    if quick:
        sizes = (10, 30)
    length_s, chain_n, chain_s = (30.0, 20, 30.0) if quick else (60.0, 50, 60.0)
    length = f"duration={length_s:g}"
    cases: list[tuple[str, str, int, list[str]]] = []
    for scheme, sets in SCHEMES.items():
        for topo in ("chain", "tree"):
            for n in sizes:
                extra = [f"vehicles.count={n}", f'vehicles.topology="{topo}"', length]
                cases.append((scheme, topo, n, [*extra, *sets]))
    big, mid = ("100", "100") if quick else ("10000", "1000")
    v_chain = [
        f"vehicles.count={mid}", 'vehicles.topology="chain"', "model.dimension=2", 'vehicles.shape="v"',
        "duration=60", PHASES_2D,
    ]
    done_when = {
        f"chain {int(big):,}": [f"vehicles.count={big}", "duration=60"],
        f"V chain {int(mid):,} (2-D, leader turn)": v_chain,
        f"tree {int(big):,}": [f"vehicles.count={big}", 'vehicles.topology="tree"', "duration=60"],
    }
    runs: list[dict[str, Any]] = []
    bar = tqdm(
        total=len(cases) + len(done_when) + len(ANALYSIS) + len(CHAIN_SCHEMES), desc="string", disable=not progress
    )
    done: list[tuple[Any, dict[str, Any]]] = []  # (resolved scenario, record): nothing runs twice
    for scheme, topo, _n, sets in cases:
        sc = scenario.load("scale", sets)
        rec = _run(sets, sc)
        done.append((sc, rec))
        runs.append({"scheme": scheme, "topology": topo, **rec})
        bar.update(1)
    dw = {}
    for name, sets in done_when.items():
        sc = scenario.load("scale", sets)
        same = [rec for other, rec in done if other == sc]
        dw[name] = dict(same[0], reused=True) if same else _run(sets, sc)
        bar.update(1)
    amp = {}
    for scheme in ANALYSIS:
        amp[scheme] = _amplification(scheme)
        bar.update(1)
    bidir = {}
    for scheme, sets in CHAIN_SCHEMES.items():
        bidir[scheme] = bidirectional_amplification(sets, n=chain_n, duration=chain_s)
        bar.update(1)
    bar.close()
    summary = {
        "runs": runs, "done_when": dw, "amplification": amp, "bidirectional": bidir, "sizes": list(sizes),
        "duration_s": length_s, "bidirectional_chain": {"followers": chain_n, "duration_s": chain_s},
        "wall_s": float(sum(r["wall_s"] for r in runs) + sum(r["wall_s"] for r in dw.values() if not r.get("reused"))),
    }
    write_json(out / "summary.json", summary)
    _figure(runs, out / "string.png")
    report = out / "report.md"
    report.write_text(_report(summary))
    return report


def _figure(runs: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = {"paper": "C3", "headway": "C1", "default": "C0", "bidirectional": "C2"}
    for scheme in SCHEMES:
        for topo, ls in (("chain", "-"), ("tree", "--")):
            rs = [r for r in runs if r["scheme"] == scheme and r["topology"] == topo]
            if rs:
                ax.loglog([r["followers"] for r in rs], [max(r["tail_peak"], 1e-6) for r in rs], ls, marker="o",
                          color=colors.get(scheme), label=f"{scheme}, {topo}")
    ax.set_xlabel("followers")
    ax.set_ylabel("peak place error of the last ten followers (m)")
    ax.set_title("DRHC strings: 60 s, leader speed step, 0.2 m jitter")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(x: Any, spec: str = ".3g") -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, int):
        return str(x)
    return format(float(x), spec)


def _report(s: dict[str, Any]) -> str:
    rows = [
        [r["scheme"], r["topology"], r["followers"], _fmt(r["head_peak"]), _fmt(r["tail_peak"]),
         _fmt(r["place_error_final"]), _fmt(r["string_gain"], ".4f"), _fmt(r["min_pair_distance"]),
         r["collisions"], _fmt(r["update_median_s"])]
        for r in s["runs"]
    ]
    table = md_table(
        ["scheme", "topology", "followers", "head peak (m)", "tail peak (m)", "place_error_final (m)",
         "string_gain", "min pair distance (m)", "collisions", "update median (s)"],
        rows,
    )
    amp = md_table(
        ["scheme", "predicted per-link gain (ρ peak)", "H∞ of the link map", "measured (50-vehicle chain)"],
        [[k, _fmt(v["predicted"], ".4f"), _fmt(v["hinf"], ".4f"), _fmt(v["measured"], ".4f")]
         for k, v in s["amplification"].items()],
    )
    bd = md_table(
        ["scheme", "chain radius (> 1: unstable)", "predicted tail/first ℓ2", "measured tail/first ℓ2",
         "largest per-follower difference / largest ℓ2"],
        [[k, _fmt(v["radius"], ".5f"), _fmt(v["predicted"], ".4f"), _fmt(v["measured"], ".4f"),
          _fmt(v["max_rel_error"], ".1e")] for k, v in s.get("bidirectional", {}).items()],
    )
    dw_rows = []
    for name, r in s["done_when"].items():
        ok = (
            r["tail_over_head"] is not None and r["tail_over_head"] <= 2.0
            and (r["min_pair_distance"] or 0.0) >= r["two_radii"]
            and (r["place_error_final"] or 0.0) <= 0.05
        )
        dw_rows.append([name, _fmt(r["head_peak"]), _fmt(r["tail_peak"]), _fmt(r["tail_over_head"]),
                        _fmt(r["min_pair_distance"]), _fmt(r["place_error_final"]), _fmt(r["update_median_s"]),
                        "yes" if ok else "NO"])
    dw = md_table(
        ["case (default scheme)", "first-ten peak (m)", "last-ten peak (m)", "last/first", "min pair distance (m)",
         "place_error_final (m)", "update median (s)", "holds"],
        dw_rows,
    )
    wall = s.get("wall_s", 0.0)
    same = [name for name, r in s["done_when"].items() if r.get("reused")]
    reused = f" {' and '.join(same)}: the same scenario as a row above, run once." if same else ""
    return f"""# String stability of DRHC chains and trees

Generated fleets (`scale`): 1-D double integrators 2 m apart with 0.2 m initial jitter
(radius 0.25 m), δ = 0.2 s, T = 2 s, Q = I, R = 1, κ = 50, |u| ≤ 3; the leader
steps from rest to 1 m/s at t = 0 (`scale`'s own phase); {s["duration_s"]:g} s. Schemes:

- `paper`: predecessor following with constant distance (Wang et al.);
- `headway`: predecessor following with a constant time headway h = 0.5 s (its places
  stretch by h·v per link by design, so its place errors do not vanish);
- `default`: what generated fleets use — every follower also receives its root leader's
  relative state and broadcast plan (`topology = "predecessor-leader"`) and tracks the
  leader's assumed input (`input_reference = "leader"`);
- `bidirectional`: every follower also weighs its own followers' relative states and
  assumed plans, with the predecessor's input as reference (`topology = "bidirectional"`,
  `input_reference = "predecessor"`).

"Head" and "tail" peak: the largest peak place error (against the place relative to the
root leader) among the first and among the last ten followers.

{table}

![tail place error against fleet size](string.png)

## Predicted against measured amplification

Unconstrained (no `u_max`, no compatibility bound), no jitter, 50-vehicle chain, 40 s:
the per-link factor of the link errors' ℓ2 norms fitted from the second link on,
against the peak over ω of the spectral radius of the link-to-link map
(`flotilla analyze string`).

{amp}

Bidirectional chains (every follower also weighs its own follower's relative state and
plan) are not a cascade: the analysis is of the stacked closed loop of the whole chain.
Unconstrained {s["bidirectional_chain"]["followers"]}-vehicle chain, {s["bidirectional_chain"]["duration_s"]:g} s, after the leader's step from rest to 1 m/s:
each follower's ℓ2 place error, predicted from the chain's transfer functions, against the
simulated one; "tail/first" is the last follower's over the first's.

{bd}

## The issue's done-when cases (default scheme)

{dw}

Median controller time per update, under whatever else ran on the machine.{reused}
Wall time of all the simulations: {wall:.0f} s.
"""
