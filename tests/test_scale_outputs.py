"""Large-fleet outputs: O(N log N) metrics against brute force, Parquet round trips, figures."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pytest

from flotilla import metrics, scenario
from flotilla.build import simulate
from flotilla.pairs import min_pair_distance, nearest_distances

if TYPE_CHECKING:
    from pathlib import Path

    from flotilla.sim.result import Result


def _brute_min(P: np.ndarray) -> float:
    V = P.shape[1]
    best = np.inf
    for i in range(V):
        for j in range(i + 1, V):
            best = min(best, float(np.sqrt(((P[:, i] - P[:, j]) ** 2).sum(axis=1)).min()))
    return best


@pytest.mark.parametrize("d", [1, 2, 3])
def test_min_pair_distance_equals_all_pairs(d: int, rng: np.random.Generator) -> None:
    P = rng.normal(size=(7, 60, d)) * 5
    P[3, 10] = P[3, 11] + 1e-3  # one close pair at one time
    assert min_pair_distance(P) == pytest.approx(_brute_min(P), rel=1e-12)
    near = nearest_distances(P[0])
    D = np.sqrt(((P[0][:, None] - P[0][None]) ** 2).sum(axis=2))
    np.fill_diagonal(D, np.inf)
    np.testing.assert_allclose(near, D.min(axis=1), rtol=1e-12)
    assert min_pair_distance(P[:, :1]) is None


def test_vectorized_closed_loop_cost_equals_per_vehicle_sum() -> None:
    r = simulate(scenario.load("scale", ["vehicles.count=12", "duration=1.0"]))
    Q, Qr, R = (np.asarray(r.meta[k]) for k in ("Q", "Q_rel", "R"))
    dt = np.diff(r.times)
    total = 0.0
    for v, vid in enumerate(r.vehicles):
        W = Q if vid in r.meta["leaders"] else Qr
        e, u = r.errors[:-1, v], r.inputs[:-1, v]
        total += float(
            np.sum(dt * (np.einsum("ti,ij,tj->t", e, W, e) + np.einsum("ti,ij,tj->t", u, R, u)))
        )
    assert metrics.closed_loop_cost(r) == pytest.approx(total, rel=1e-12)


def _same_result(a: Result, b: Result) -> None:
    for name in ("times", "states", "inputs", "errors", "plans", "costs", "compat_excess"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert list(a.statuses.ravel()) == list(b.statuses.ravel())
    assert a.vehicles == b.vehicles and a.meta == b.meta


@pytest.mark.parametrize("large", [False, True])
def test_run_folder_round_trip_csv_and_parquet(
    large: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import json

    from flotilla.sim import result as result_mod
    from flotilla.sim.result import Result, read_table

    if large:  # the layout of a big run, on a small one
        monkeypatch.setattr(result_mod, "CSV_MAX_ROWS", 10)
    r = simulate(scenario.load("scale", ["vehicles.count=7", "duration=1.0"]))
    r.meta = json.loads(json.dumps(r.meta))  # what a round trip through JSON gives
    r.save(tmp_path)
    assert (tmp_path / "trajectory.parquet").exists() and (tmp_path / "updates.parquet").exists()
    assert (tmp_path / "trajectory.csv").exists() == (not large)
    _same_result(Result.load(tmp_path), r)
    traj = read_table(tmp_path / "trajectory")
    T, V, _ = r.states.shape
    assert len(traj["t"]) == T * V
    np.testing.assert_array_equal(traj["x"].reshape(T, V), r.states[:, :, 0])
    np.testing.assert_array_equal(traj["e_vx"].reshape(T, V), r.errors[:, :, 1])
    assert list(traj["vehicle"][:V]) == list(r.vehicles)
    upd = read_table(tmp_path / "updates.parquet")
    np.testing.assert_array_equal(upd["cost"].reshape(r.costs.shape), r.costs)
    if not large:  # the CSV tables say the same, to their printed precision
        csv_traj = read_table(tmp_path / "trajectory.csv")
        np.testing.assert_allclose(csv_traj["x"], traj["x"], rtol=1e-9)
        assert list(csv_traj["vehicle"]) == list(traj["vehicle"])
        csv_upd = read_table(tmp_path / "updates.csv")
        assert list(csv_upd["status"]) == list(upd["status"])


def test_e2e_suite_reports_every_phase(monkeypatch: pytest.MonkeyPatch) -> None:
    from flotilla.bench import e2e as bench_e2e  # the module (the suite is e2e_suite)

    monkeypatch.setattr(bench_e2e, "QUICK_CASES", ((20, 0.6),))
    recs = {r.name: r for r in bench_e2e.e2e(True)}
    for phase in (*bench_e2e.PHASES, "wall", "controller", "peak_rss"):
        assert recs[f"e2e.n20.t0.6s.{phase}"].value > 0
    parts = sum(recs[f"e2e.n20.t0.6s.{p}"].value for p in bench_e2e.PHASES)
    assert parts < recs["e2e.n20.t0.6s.wall"].value  # the phases happen inside the process


def test_large_fleet_figures_have_a_fixed_size_and_few_legend_entries(tmp_path: Path) -> None:
    from PIL import Image

    from flotilla.viz import figures

    sizes = set()
    for count in (3, 40):
        r = simulate(scenario.load("scale", [f"vehicles.count={count}", "duration=0.6"]))
        for fig in (
            figures.positions(r),
            figures.formation_error(r),
            figures.inputs(r),
            figures.costs(r),
        ):
            legend = fig.axes[0].get_legend()
            assert legend is not None and len(legend.get_texts()) <= figures.MAX_SERIES
            figures.plt.close(fig)
        for p in figures.run_figures(r, tmp_path / str(count)):
            sizes.add(Image.open(p).size)
    assert sizes == {(840, 420)}


def test_keep_plans_none_drops_only_the_plans(tmp_path: Path) -> None:
    """``sim.keep_plans``: without the plans the run is the same; the observer still sees them."""
    from flotilla.build import build
    from flotilla.limits import estimate
    from flotilla.sim.observer import Observer
    from flotilla.sim.result import Result

    seen: dict[str, list[np.ndarray]] = {"all": [], "none": []}

    class Plans(Observer):
        def __init__(self, key: str) -> None:
            self.key = key

        def update(self, step) -> None:  # type: ignore[no-untyped-def]
            seen[self.key].append(np.array(step.plans))

    base = ["vehicles.count=6", "duration=1.0", 'sim.schedule="sequential"']
    runs = {}
    for keep in ("all", "none"):
        sim = build(scenario.load("scale", [*base, f'sim.keep_plans="{keep}"'])).simulator
        runs[keep] = sim.run(observer=Plans(keep))
    a, b = runs["all"], runs["none"]
    K, V = len(a.update_times), len(a.vehicles)
    assert a.plans.shape[:2] == (K, V) and b.plans.shape[0] == 0 and b.plans.shape[1:] == a.plans.shape[1:]
    assert (a.meta.pop("plans_kept"), b.meta.pop("plans_kept")) == ("all", "none")
    for name in ("states", "inputs", "costs"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # each update's plans (zeros for the vehicles that did not plan) reach the observer either way
    np.testing.assert_array_equal(np.stack(seen["none"]), a.plans)
    np.testing.assert_array_equal(np.stack(seen["all"]), a.plans)
    b.save(tmp_path / "r")
    assert Result.load(tmp_path / "r").plans.shape[0] == 0
    # the memory estimate counts them only when kept; "auto" drops 100,000 × 60 s (2.4 GB)
    big = {"vehicles": {"count": 100_000}, "duration": 60.0, "controller": {"update_period": 0.2, "horizon": 2.0}}
    auto = estimate(big).terms["plans"]
    kept = estimate({**big, "sim": {"keep_plans": "all"}}).terms["plans"]
    assert kept > 2.3e9 and auto < 0.3e9  # what is left: the per-update table of compatibility
