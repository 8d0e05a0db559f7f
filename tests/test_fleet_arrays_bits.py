"""The fleet's corridor arrays give the same bits as the straightforward arithmetic they replace.

- the fleet's corridor rows (component by component, in chunks of whole vehicles) are, byte for
  byte, the rows of :func:`~flotilla.control.keepout.corridors.live_corridor_rows` per pair,
  sorted per vehicle by least margin then distance, whatever the chunk size;
- :class:`~flotilla.control.keepout.batch.PositionRows` maps rows onto the inputs and takes their
  margins as ``einsum`` over the gathered prediction matrices does (signed zeros included), for
  all rows and any subset;
- the limit rows of :class:`~flotilla.control.keepout.batch.LimitedPositionRows` likewise.
"""

from __future__ import annotations

import numpy as np
import pytest

from flotilla.control.keepout import fleet_rows as fr
from flotilla.control.keepout.batch import LimitedPositionRows, PositionRows
from flotilla.control.keepout.corridors import bend_margin, live_corridor_rows
from flotilla.control.keepout.settings import AvoidanceSettings


def _scene(rng: np.random.Generator, V: int, d: int) -> dict[str, object]:
    N = 10
    start = rng.uniform(-4, 4, size=(V, d))
    vel = rng.normal(scale=0.5, size=(V, 1, d))
    plans = start[:, None] + vel * (0.2 * np.arange(N + 2))[None, :, None] + rng.normal(scale=0.02, size=(V, N + 2, d))
    plans[3] = plans[4]  # two plans that touch: a chord through the origin
    pairs = np.array([(i, j) for i in range(V) for j in range(V) if i != j and rng.random() < 0.6], dtype=np.intp)
    names = [f"v{i:02d}" for i in rng.permutation(V)]
    return {"plans": plans, "pairs": pairs, "names": names, "N": N}


def _reference(sc: dict[str, object], s: AvoidanceSettings, dev: np.ndarray, d: int) -> tuple[np.ndarray, ...]:
    """The rows as the per-pair function builds them, ordered per vehicle (least margin, nearest)."""
    plans, pairs, names = sc["plans"], sc["pairs"], sc["names"]
    assert isinstance(plans, np.ndarray) and isinstance(pairs, np.ndarray) and isinstance(names, list)
    vi, sj = pairs[:, 0], pairs[:, 1]
    gap = plans[vi, 0] - plans[sj, 0]
    near = np.sqrt((gap * gap).sum(axis=1))
    ok = near <= s.sensing_radius
    vi, sj, near = vi[ok], sj[ok], near[ok]
    nm = np.asarray(names, dtype=object)
    order = np.where(nm[vi] > nm[sj], 1.0, -1.0)
    dist = np.full(vi.shape[0], 0.5 + s.margin)
    bend = bend_margin(s.u_max, 0.2, d, True)
    pm, n, b, k, rank = live_corridor_rows(plans[vi], plans[sj], dist, bend, dev[vi], order, s.priority_share)
    srt = np.lexsort((near, rank, vi))
    srt = srt[np.isfinite(rank[srt])]
    rows = [np.flatnonzero(pm == p) for p in srt]
    idx = np.concatenate(rows) if rows else np.zeros(0, np.intp)
    return n[idx], b[idx], k[idx], vi[pm[idx]], sj[srt]


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("share", [0.0, 0.3])
def test_the_fleets_corridor_rows_are_the_per_pair_rows_bit_for_bit(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch, d: int, share: float
) -> None:
    V = 24
    sc = _scene(rng, V, d)
    plans, pairs, names, N = sc["plans"], sc["pairs"], sc["names"], sc["N"]
    assert isinstance(plans, np.ndarray) and isinstance(pairs, np.ndarray) and isinstance(names, list)
    assert isinstance(N, int)
    s = AvoidanceSettings(mode="corridor", margin=0.1, sensing_radius=5.0, priority_share=share, u_max=1.0, double_integrator=True)
    kdt = 0.2 * np.arange(1, N + 2)
    dev = np.broadcast_to(np.sqrt(d) * 0.5 * kdt**2, (V, N + 1))
    want = _reference(sc, s, np.asarray(dev), d)
    for chunk in (1, 5, 64, 10**6):  # one vehicle's pairs per chunk at least, whatever the size
        monkeypatch.setattr(fr, "CHUNK", chunk)
        got = fr.fleet_rows(
            names, np.full(V, 0.25), plans[:, 0], plans[:, 1:], np.full(V, -1), dev, names, np.full(V, 0.25),
            plans, pairs, s, 0.2, plans[:, 0],
        )
        for a, b in zip((got.normals, got.b, got.steps, got.owner, got.neighbors), want, strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape
            assert a.tobytes() == b.tobytes()
        np.testing.assert_array_equal(got.row_cut, np.searchsorted(want[3], np.arange(V + 1)))


def test_position_rows_map_and_measure_as_the_gathered_einsum(rng: np.random.Generator) -> None:
    K, d, nu, B, R = 12, 2, 20, 30, 4000
    PU = rng.normal(size=(K, d, nu))
    C = rng.normal(size=(B, K, d))
    n = rng.normal(size=(R, d))
    n[rng.random(R) < 0.3, 0] = -0.0  # signed zeros: einsum sums from +0
    n[rng.random(R) < 0.3, 1] = 0.0
    steps = rng.integers(0, K, R)
    owner = np.sort(rng.integers(0, B, R))
    b = rng.normal(size=R)
    rows = PositionRows(n, b, steps, owner, np.zeros(R, np.intp), np.bincount(owner, minlength=B), PU, C)
    x = rng.normal(size=(B, nu))
    P = np.einsum("kdu,bu->bkd", PU, x) + C
    want_m = n[:, 0] * P[owner, steps, 0] + n[:, 1] * P[owner, steps, 1] - b
    assert rows.margins(x).tobytes() == want_m.tobytes()
    for sub in (np.arange(R), np.sort(rng.choice(R, 700, replace=False)), rng.permutation(R)[:50]):
        A, lower = rows.take(sub)
        assert A.tobytes() == np.einsum("rd,rdu->ru", n[sub], PU[steps[sub]]).tobytes()
        assert lower.tobytes() == (b[sub] - (n[sub, 0] * C[owner[sub], steps[sub], 0] + n[sub, 1] * C[owner[sub], steps[sub], 1])).tobytes()
        assert rows.margins_of(x, sub).tobytes() == want_m[sub].tobytes()
    G = rng.normal(size=(23, nu))
    upper = rng.normal(size=(B, 23))
    mv, mr = np.nonzero(rng.random((B, 23)) < 0.4)
    lim = LimitedPositionRows(rows, G, upper, mv.astype(np.intp), mr.astype(np.intp))
    full = np.concatenate([want_m, (upper - x @ G.T)[mv, mr]])
    assert lim.margins(x).tobytes() == full.tobytes()
    sub = np.sort(rng.choice(full.shape[0], 900, replace=False))
    assert lim.margins_of(x, sub).tobytes() == full[sub].tobytes()
    pick = rng.permutation(full.shape[0])[:900]
    A, lower = lim.take(pick)
    pos = pick < R
    Ap, lp = rows.take(pick[pos])
    assert A[pos].tobytes() == Ap.tobytes() and lower[pos].tobytes() == lp.tobytes()
    li = pick[~pos] - R
    assert A[~pos].tobytes() == (-G[mr[li]]).tobytes()
    assert lower[~pos].tobytes() == (-upper[mv[li], mr[li]]).tobytes()


def test_the_fleets_corridor_rows_are_the_same_with_a_tail_a_workspace_and_given_distances(
    rng: np.random.Generator,
) -> None:
    """``tail`` leaves room after the rows, ``work`` reuses arrays between calls and ``near`` is
    the pairs' distance the caller measured: the rows stay the same bytes."""
    V, d = 24, 2
    s = AvoidanceSettings(mode="corridor", margin=0.1, sensing_radius=5.0, u_max=1.0, double_integrator=True)
    work: dict[str, np.ndarray] = {}
    for trial in range(3):  # the second and third calls reuse (and the third grows) the workspace
        sc = _scene(rng, V if trial < 2 else 2 * V, d)
        plans, pairs, names, N = sc["plans"], sc["pairs"], sc["names"], sc["N"]
        assert isinstance(plans, np.ndarray) and isinstance(pairs, np.ndarray) and isinstance(names, list)
        assert isinstance(N, int)
        n = len(names)
        dev = np.broadcast_to(np.sqrt(d) * 0.5 * (0.2 * np.arange(1, N + 2)) ** 2, (n, N + 1))
        args = (names, np.full(n, 0.25), plans[:, 0], plans[:, 1:], np.arange(n), dev, names, np.full(n, 0.25),
                plans, pairs, s, 0.2, plans[:, 0])
        want = fr.fleet_rows(*args)
        gap = plans[pairs[:, 0], 0] - plans[pairs[:, 1], 0]
        near = np.sqrt(gap[:, 0] * gap[:, 0] + gap[:, 1] * gap[:, 1])
        got = fr.fleet_rows(*args, near=near, tail=7, work=work)
        R = want.b.shape[0]
        assert got.b.shape[0] == R + 7 and got.row_cut[-1] == R
        for f in ("normals", "b", "steps", "groups", "owner"):
            a, b = getattr(got, f), getattr(want, f)
            assert a[:R].tobytes() == b.tobytes()
            assert np.shares_memory(a, work[f])
        for f in ("row_cut", "neighbors", "neighbor_cut"):
            assert getattr(got, f).tobytes() == getattr(want, f).tobytes()
