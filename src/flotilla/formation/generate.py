"""Generated formations for scaling studies: one leader and N followers.

Topologies: a ``chain`` (follower k follows k − 1) or a balanced ``tree`` (follower k
follows ⌊(k − 1)/b⌋ in breadth-first numbering). Shapes: a ``line`` along x (any
dimension), a 2-D ``grid`` (rows behind the leader) or a 2-D ``v``. Each follower's
desired offset to its leader is the difference of their places in the shape; initial
positions are the places plus seeded Gaussian jitter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flotilla.models.base import Array


@dataclass(frozen=True)
class GeneratedFleet:
    """Vehicles of a generated formation.

    Attributes
    ----------
    ids : list of str
        ``"0"`` (the leader), ``"1"`` … ``"N"``.
    leaders : list of str or None
        Each vehicle's leader (None for vehicle 0).
    places : ndarray, shape (N + 1, dimension)
        Places in the formation shape, m.
    positions : ndarray, shape (N + 1, dimension)
        Initial positions (places + jitter), m.
    """

    ids: list[str]
    leaders: list[str | None]
    places: Array
    positions: Array

    def offset(self, k: int) -> Array:
        """Desired ``q_k − q_leader(k)``, m."""
        j = self.leaders[k]
        assert j is not None
        return self.places[k] - self.places[int(j)]


def shape_places(count: int, shape: str, dimension: int, spacing: float) -> Array:
    """Places of the leader (row 0) and ``count`` followers in a shape."""
    n = count + 1
    p = np.zeros((n, dimension))
    k = np.arange(n)
    if shape == "line":
        p[:, 0] = -spacing * k
    elif shape == "grid":
        if dimension < 2:
            raise ValueError("a grid needs a planar model")
        cols = int(np.ceil(np.sqrt(n)))
        row, col = divmod(k, cols)
        p[:, 0] = -spacing * row
        p[:, 1] = spacing * (col - (cols - 1) / 2)
        p -= p[0]
    elif shape == "v":
        if dimension < 2:
            raise ValueError("a V needs a planar model")
        rank = (k + 1) // 2
        side = np.where(k % 2 == 1, 1.0, -1.0)
        p[:, 0] = -spacing * rank
        p[:, 1] = spacing * rank * side
        p[0] = 0.0
    else:
        raise ValueError(f"unknown shape {shape!r}")
    return p


def generate_fleet(
    count: int,
    topology: str = "chain",
    branching: int = 2,
    shape: str = "line",
    dimension: int = 1,
    spacing: float = 1.0,
    jitter: float = 0.0,
    origin: Any = None,
    seed: int = 0,
) -> GeneratedFleet:
    """Generate a leader and ``count`` followers.

    Parameters
    ----------
    count : int
        Followers.
    topology : {"chain", "tree"}
    branching : int
        Children per vehicle in a tree.
    shape : {"line", "grid", "v"}
    dimension : int
    spacing : float
        Distance between neighbouring places, m.
    jitter : float
        Standard deviation of the initial position perturbation, m.
    origin : ndarray, shape (dimension,), optional
        The leader's place (default the origin).
    seed : int
        Seeds the jitter (a stream of its own, independent of the sensors').

    Examples
    --------
    >>> f = generate_fleet(3, topology="tree", branching=2)
    >>> f.leaders
    [None, '0', '0', '1']
    """
    places = shape_places(count, shape, dimension, spacing)
    if origin is not None:
        places = places + np.asarray(origin, float)
    ids = [str(k) for k in range(count + 1)]
    if topology == "chain":
        leaders: list[str | None] = [None, *[str(k - 1) for k in range(1, count + 1)]]
    elif topology == "tree":
        leaders = [None, *[str((k - 1) // branching) for k in range(1, count + 1)]]
    else:
        raise ValueError(f"unknown topology {topology!r}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CA1E]))
    positions = places + jitter * rng.standard_normal(places.shape)
    return GeneratedFleet(ids, leaders, places, positions)


@dataclass(frozen=True)
class SwapFleet:
    """Vehicles on a circle (2-D) or a sphere (3-D), each going to its antipodal point.

    Attributes
    ----------
    ids : list of str
        ``"0"`` … ``"N−1"``.
    positions : ndarray, shape (N, dimension)
        Initial positions (places + jitter), m.
    goals : ndarray, shape (N, dimension)
        The antipodal points of the places, m.
    radius : float
        Of the circle or sphere, m.
    """

    ids: list[str]
    positions: Array
    goals: Array
    radius: float


def sphere_directions(count: int) -> Array:
    """``count`` nearly even unit vectors (a Fibonacci lattice), shape (count, 3)."""
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    phi = np.pi * (1.0 + np.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def generate_swap(
    count: int,
    shape: str = "circle",
    spacing: float = 1.0,
    jitter: float = 0.0,
    origin: Any = None,
    seed: int = 0,
) -> SwapFleet:
    """``count`` vehicles on a circle or sphere sized so that neighbours start ``spacing`` apart.

    Parameters
    ----------
    count : int
        N ≥ 2.
    shape : {"circle", "sphere"}
        2-D or 3-D.
    spacing : float
        Smallest distance between two places, m (the circle's chord ``2R sin(π/N)``).
    jitter : float
        Standard deviation of the initial position perturbation, m (goals stay antipodal places).
    origin : ndarray, optional
        The centre (default the origin).
    seed : int

    Examples
    --------
    >>> f = generate_swap(4, "circle", spacing=1.0)
    >>> round(f.radius, 4), f.goals[0].round(4).tolist()
    (0.7071, [-0.7071, 0.0])
    """
    if count < 2:
        raise ValueError("a swap needs at least 2 vehicles")
    if shape == "circle":
        a = 2 * np.pi * np.arange(count) / count
        unit = np.column_stack([np.cos(a), np.sin(a)])
        radius = spacing / (2 * np.sin(np.pi / count))
    elif shape == "sphere":
        unit = sphere_directions(count)
        from scipy.spatial import cKDTree

        dmin, _ = cKDTree(unit).query(unit, k=2)
        radius = spacing / float(dmin[:, 1].min())
    else:
        raise ValueError(f"unknown swap shape {shape!r}")
    places = radius * unit
    if origin is not None:
        places = places + np.asarray(origin, float)
        centre = np.asarray(origin, float)
    else:
        centre = np.zeros(places.shape[1])
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CA1E, 2]))
    positions = places + jitter * rng.standard_normal(places.shape)
    return SwapFleet([str(k) for k in range(count)], positions, 2 * centre - places, float(radius))


#: the rotary route's default shrink leaves neighbours this many keep-out distances apart
ROTARY_SAFETY = 1.25
#: the rotary route's waypoints (segments of the half turn, plus those of the speed ramps)
ROTARY_SEGMENTS = 64
#: the rotary route's waypoints in each speed ramp (start and end)
RAMP_SEGMENTS = 8


def rotary_shrink_default(spacing: float, keepout: float, safety: float = ROTARY_SAFETY) -> float:
    """The rotary route's default shrink ``c``: neighbours pass ``safety × keepout`` apart (≥ 0)."""
    return max(0.0, 1.0 - safety * keepout / spacing)


def _ramp_time(length: Array, total: float, speed: float, accel: float) -> Array:
    """Time at arc length ``length`` of a trapezoidal speed profile: from rest to rest over ``total``."""
    ramp = min(speed * speed / (2 * accel), total / 2)  # length of each ramp
    top = math.sqrt(2 * accel * ramp)  # the top speed (``speed`` unless the route is short)
    t_ramp = top / accel
    t_end = 2 * t_ramp + (total - 2 * ramp) / top
    l = np.clip(length, 0.0, total)
    return np.where(
        l <= ramp,
        np.sqrt(2 * l / accel),
        np.where(
            l >= total - ramp,
            t_end - np.sqrt(2 * np.maximum(total - l, 0.0) / accel),
            t_ramp + (l - ramp) / top,
        ),
    )


def rotary_route(
    starts: Array,
    goals: Array,
    centre: Array,
    radius: float,
    shrink: float,
    speed: float,
    accel: float = 0.5,
    segments: int = ROTARY_SEGMENTS,
) -> tuple[Array, Array]:
    """Timed waypoints of the rotary swap route: half a turn counter-clockwise about ``centre``.

    Vehicle k's place on the ring is ``centre − (goal_k − centre)`` (its goal is the antipode),
    at angle θ_k. Its reference at ``s ∈ [0, 1]`` is ``centre + z(s) (place_k − centre) +
    (1 − s)(start_k − place_k)`` with the complex factor ``z(s) = ρ(s)/R e^{iπs}`` and
    ``ρ(s) = R (1 − c sin πs)``: every vehicle applies the same rotation and scaling to the
    starting ring (the start's jitter fades out linearly), so the references of two vehicles
    whose places are ``d`` apart stay ``|z(s)| d ≥ (1 − c) d`` apart. Between two waypoints the
    references are linear in time, and a linear blend of two rotation-scalings of the plane is
    again one (complex numbers), whose modulus is at least ``min(|z_m|, |z_m+1|) cos(Δθ/2)``
    (Δθ ≤ π / segments the angle between them). The inner waypoints' radii are therefore divided
    by ``cos(π / 2 segments)``, so ``|z| ≥ 1 − c`` holds at every time, not only at the waypoints.
    The times follow the arc length of the nominal route ``R z(s)``, at ``speed`` with ramps of
    ``accel`` from rest and to rest (one schedule for all vehicles).

    Parameters
    ----------
    starts, goals : ndarray, shape (N, 2)
        Start positions and (antipodal) goals, m.
    centre : ndarray, shape (2,)
    radius : float
        The ring's radius R, m.
    shrink : float
        ``c`` in [0, 1): how far the ring shrinks at mid route (fraction of R).
    speed : float
        m/s along the nominal route.
    accel : float
        m/s², of the speed ramps at the start and the end.
    segments : int
        Waypoints of the half turn (``RAMP_SEGMENTS`` more in each ramp).

    Returns
    -------
    times : ndarray, shape (M + 1,)
        s, from 0.
    points : ndarray, shape (N, M + 1, 2)
        m; ``points[:, 0]`` are the starts, ``points[:, -1]`` the goals.

    Examples
    --------
    >>> f = generate_swap(8, "circle")
    >>> t, p = rotary_route(f.positions, f.goals, np.zeros(2), f.radius, 0.25, 1.0)
    >>> bool(np.allclose(p[:, -1], f.goals)), bool(np.allclose(p[:, 0], f.positions))
    (True, True)
    """
    if not 0.0 <= shrink < 1.0:
        raise ValueError(f"the rotary shrink must be in [0, 1), got {shrink}")
    starts = np.asarray(starts, float)
    goals = np.asarray(goals, float)
    centre = np.asarray(centre, float)

    def factor(s: Array) -> Array:
        return (1.0 - shrink * np.sin(np.pi * s)) * np.exp(1j * np.pi * s)

    # the nominal route's arc length (a fine polyline of the smooth curve R z(s))
    fine = np.linspace(0.0, 1.0, 64 * segments + 1)
    arc = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(radius * factor(fine))))])
    total = float(arc[-1])
    t_of = _ramp_time(arc, total, speed, accel)
    # waypoints: the half turn's, and more in the ramps (evenly in time)
    t_ramp = float(t_of[np.searchsorted(arc, min(speed * speed / (2 * accel), total / 2))])
    t_end = float(t_of[-1])
    ramp_t = np.linspace(0.0, t_ramp, RAMP_SEGMENTS + 1)[1:]
    s_ramp = np.interp(np.concatenate([ramp_t, t_end - ramp_t]), t_of, fine)
    s = np.unique(np.concatenate([np.linspace(0.0, 1.0, segments + 1), s_ramp]))
    times = np.interp(s, fine, t_of)
    z = factor(s)
    z[1:-1] /= np.cos(np.pi / (2 * segments))
    places = 2 * centre - goals  # (N, 2)
    q = (places[:, 0] - centre[0]) + 1j * (places[:, 1] - centre[1])  # (N,)
    w = z[None, :] * q[:, None]  # (N, M + 1)
    points = np.empty((len(q), len(s), 2))
    points[:, :, 0] = centre[0] + w.real
    points[:, :, 1] = centre[1] + w.imag
    points += (1.0 - s)[None, :, None] * (starts - places)[:, None, :]
    points[:, -1] = goals  # z(1) = −1 exactly, up to rounding
    return times, points


# -- random transitions ------------------------------------------------------------------------
#: volume of the unit ball in 2-D and 3-D (the default extent keeps this area per vehicle)
UNIT_BALL = {2: math.pi, 3: 4.0 * math.pi / 3.0}
#: rounds of the separated sampler before it gives up (each draws twice the missing points)
SAMPLER_ROUNDS = 400


@dataclass(frozen=True)
class Transitions:
    """Vehicles going from separated random starts to separated random goals.

    Attributes
    ----------
    ids : list of str
        ``"0"`` … ``"N−1"``.
    positions, goals : ndarray, shape (N, dimension)
        Starts and goals, m; any two starts (any two goals) at least ``spacing`` apart.
    extent : float
        The disc's (ball's) radius or the box's half-width, m.
    """

    ids: list[str]
    positions: Array
    goals: Array
    extent: float


def default_extent(count: int, shape: str, dimension: int, spacing: float) -> float:
    """The region of ``count`` vehicles with the area (volume) of a ``spacing``-ball each, m.

    The disc's (ball's) radius is ``spacing × count^(1/d)`` (so at a fixed ``spacing`` the
    density is the same for every N, the radius growing as √N in 2-D); the box has the same
    area as that disc: half-width ``(count × V_d)^(1/d) spacing / 2``, ``V_d`` the unit ball.
    """
    if shape == "disc":
        return spacing * count ** (1.0 / dimension)
    return 0.5 * spacing * (count * UNIT_BALL[dimension]) ** (1.0 / dimension)


def _uniform(rng: np.random.Generator, m: int, shape: str, dimension: int, extent: float) -> Array:
    """``m`` points uniform in the disc / ball of radius ``extent`` or the box of half-width ``extent``."""
    if shape == "box":
        return extent * rng.uniform(-1.0, 1.0, (m, dimension))
    g = rng.standard_normal((m, dimension))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return extent * g * rng.uniform(0.0, 1.0, (m, 1)) ** (1.0 / dimension)


def separated_points(
    count: int, shape: str, dimension: int, extent: float, spacing: float, rng: np.random.Generator
) -> Array:
    """``count`` points uniform in a region, no two closer than ``spacing`` (vectorized dart throwing).

    Each round draws twice the missing points uniformly, drops those within ``spacing`` of a
    kept point (one KD-tree query), then, of every close pair among the new ones, the later
    one (one ``query_pairs``), and keeps the first of the rest that are still missing. The
    points are in draw order: a random sequential deposition (the hard-core process of
    rejection sampling) done in batches. Raises ValueError when the region is too full to
    reach ``count`` within ``SAMPLER_ROUNDS`` rounds.
    """
    from scipy.spatial import cKDTree

    kept = np.empty((0, dimension))
    for _ in range(SAMPLER_ROUNDS):
        need = count - len(kept)
        if need <= 0:
            break
        cand = _uniform(rng, max(2 * need, 16), shape, dimension, extent)
        if len(kept):
            dist, _ = cKDTree(kept).query(cand, distance_upper_bound=spacing)
            cand = cand[~(dist < spacing)]
        pairs = cKDTree(cand).query_pairs(spacing, output_type="ndarray")
        drop = np.zeros(len(cand), bool)
        if len(pairs):
            drop[pairs.max(axis=1)] = True
        kept = np.concatenate([kept, cand[~drop][:need]])
    if len(kept) < count:
        raise ValueError(
            f"could not place {count} points {spacing:g} m apart in the {shape} of extent {extent:g} m "
            f"({len(kept)} placed): the region is too full (a larger extent or a smaller spacing)"
        )
    return kept


def generate_transitions(
    count: int,
    shape: str = "disc",
    dimension: int = 2,
    spacing: float = 1.0,
    extent: float | None = None,
    origin: Any = None,
    seed: int = 0,
) -> Transitions:
    """Random transitions: separated starts and separated goals, uniform in a disc, ball or box.

    Parameters
    ----------
    count : int
        N ≥ 1 vehicles.
    shape : {"disc", "box"}
        A disc (a ball in 3-D) of radius ``extent`` or an axis-aligned box of half-width ``extent``.
    dimension : int
        2 or 3.
    spacing : float
        Smallest distance between two starts, and between two goals, m.
    extent : float, optional
        m; default :func:`default_extent` (the same density for every N).
    origin : ndarray, optional
        The region's centre (default the origin).
    seed : int
        Seeds the starts and goals (a stream of their own).

    Examples
    --------
    >>> f = generate_transitions(50, "disc", 2, spacing=1.0, seed=1)
    >>> from scipy.spatial.distance import pdist
    >>> bool(pdist(f.positions).min() >= 1.0), bool(pdist(f.goals).min() >= 1.0), round(f.extent, 3)
    (True, True, 7.071)
    """
    if shape not in ("disc", "box"):
        raise ValueError(f"unknown transition region {shape!r} (choose from 'disc', 'box')")
    if dimension not in UNIT_BALL:
        raise ValueError(f"random transitions need a planar or spatial model, got dimension {dimension}")
    ext = default_extent(count, shape, dimension, spacing) if extent is None else float(extent)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CA1E, 3]))
    starts = separated_points(count, shape, dimension, ext, spacing, rng)
    goals = separated_points(count, shape, dimension, ext, spacing, rng)
    if origin is not None:
        starts = starts + np.asarray(origin, float)
        goals = goals + np.asarray(origin, float)
    return Transitions([str(k) for k in range(count)], starts, goals, ext)
