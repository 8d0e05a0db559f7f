"""Limits on states for the linear MPC families: a speed bound and a workspace box, as QP rows.

A vehicle's own absolute state over the horizon is a linear map of its condensed inputs
``U = (u_0, …, u_{N−1})`` and of the measured state ``x_0`` (the exact zero-order hold of a
linear model): ``x_k = Φ_k x_0 + Γ_k U`` (:func:`own_state_maps`). On it this module writes

- **speed**, ``‖v_k‖₂ ≤ v_max`` at every predicted step ``k = 1 … N``: as the polytope
  *inscribed* in the ball of radius ``v_max`` (:func:`speed_polytope`: its vertices on the
  sphere, so a velocity inside it is never faster than ``v_max``; its faces are at least
  ``(1 − tolerance) v_max`` from the origin, so it gives away at most ``tolerance`` = 1 % of
  the speed in any direction), one row ``a_fᵀ v_k ≤ c v_max`` per face; or, for a backend with
  second-order cones (Clarabel), exactly, one cone per step (:attr:`LimitRows.cones`). In 1-D
  the bound is the exact pair ``±v ≤ v_max``. A single integrator's velocity is its input,
  held over each interval: the rows are on ``u_0 … u_{N−1}``.
- **workspace**, ``lo ≤ p_k ≤ hi`` per axis at every predicted step, tightened by the bend of
  the path between two samples (below).

All rows read ``G U ≤ h − S x_0`` (:class:`LimitRows`): ``G``, ``h`` and ``S`` are built once,
and per update only the upper bound moves, by one matrix–vector product (one matrix product for
a batch, :meth:`LimitRows.upper_batch`).

Between samples (double integrator, the input ``u_k`` held over ``[t_k, t_k + δ]``)
------------------------------------------------------------------------------------
- The velocity ``v(t_k + τ) = v_k + τ u_k`` is affine in ``τ``, so on the interval it is the
  convex combination ``(1 − τ/δ) v_k + (τ/δ) v_{k+1}`` of the two sampled velocities. The
  polytope and the ball are convex: if both samples are in the polytope (the rows) — or, for
  the first interval, ``v_0`` is in the ball (the measured state) and ``v_1`` in the polytope —
  every velocity in between is in the ball, ``‖v(t)‖ ≤ v_max`` at every time, not only at the
  samples. The plant integrates the same held input, so on the plant's log step the speed is
  bounded wherever the plan was applied from a measured state within the bound.
- The position per axis is ``p(t_k + τ) = chord(τ) + ½ u τ (τ − δ)``: it leaves the chord
  between ``p_k`` and ``p_{k+1}`` by at most ``|u| δ² / 8`` (at ``τ = δ/2``). With
  ``|u| ≤ u_max`` per component, or ``|u| = |v_{k+1} − v_k| / δ ≤ 2 v_max / δ``, the bend is at
  most ``m = min(u_max δ²/8, v_max δ/4)``; the rows keep the samples in the box shrunk by
  ``m`` (``lo + m ≤ p_k ≤ hi − m``): the chord stays in that box (convex) and the path within
  ``m`` of the chord, so inside the workspace at every time. Without ``u_max`` and ``v_max``
  the box holds at the samples only (``m = 0``).

Hard or soft
------------
The rows are hard, except where the measured state itself is outside the bound (a
disturbance pushed the vehicle over ``v_max``, or out of the shrunk box): then no input can
satisfy the first rows, and the family solves with one slack ``σ_k ≥ 0`` per predicted step
on that step's limit rows, ``G U − σ_k ≤ h − S x_0``, with the exact penalty
``Σ_k ρ σ_k + ½ w σ_k²`` (the quadratic has zero slope at ``σ = 0``: for ``ρ`` above the
multipliers of the hard problem the soft problem's solution is the hard one whenever that is
feasible). The same happens when the hard problem fails although the measured state is inside
(the other constraints, e.g. the compatibility box, leave no input that keeps the bound). :meth:`LimitRows.outside` tells which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial import ConvexHull

from flotilla.models.base import Array, LinearModel
from flotilla.solvers.base import QP, SOC, Solution, make_solver

#: ``w`` of the slack's ``½ w σ²`` (positive definite Hessian for DAQP and the batches), per (m/s)²
SLACK_WEIGHT = 1.0
#: tolerance of the measured-state check (a state on the bound is inside)
INSIDE_TOL = 1e-9


@dataclass(frozen=True)
class StateLimits:
    """Bounds on a vehicle's own state over the horizon.

    Parameters
    ----------
    v_max : float, optional
        Bound on the 2-norm of the velocity, m/s (None: no speed bound).
    workspace : tuple of (float, float), optional
        ``((lo, hi), …)`` per axis, m (None: no box); kept as a tuple, so settings that hold
        limits compare by value.
    u_max : float, optional
        The input bound of the problem (tightens the box by the bend between samples).
    tolerance : float
        The speed polytope's faces are at least ``(1 − tolerance) v_max`` from the origin.
    penalty : float
        ρ of the exact penalty on the slack of soft rows, per m/s (or m) of violation.
    """

    v_max: float | None = None
    workspace: tuple[tuple[float, float], ...] | None = None
    u_max: float | None = None
    tolerance: float = 0.01
    penalty: float = 1e4

    def __post_init__(self) -> None:
        if self.v_max is not None and not self.v_max > 0:
            raise ValueError(f"v_max must be positive, got {self.v_max}")
        if self.workspace is not None:
            w = np.asarray(self.workspace, float)
            if w.ndim != 2 or w.shape[1] != 2 or not np.all(w[:, 0] < w[:, 1]):
                raise ValueError("workspace must be [[lo, hi], ...] with lo < hi on every axis")
            object.__setattr__(self, "workspace", tuple((float(a), float(b)) for a, b in w))
        if not 0 < self.tolerance < 1:
            raise ValueError(f"tolerance must be in (0, 1), got {self.tolerance}")

    @property
    def active(self) -> bool:
        """Whether there is any bound."""
        return self.v_max is not None or self.workspace is not None

    def box_margin(self, dt: float, double_integrator: bool) -> float:
        """``m``: how far a path can bend out of the chord between two samples (see the module), m."""
        if not double_integrator:
            return 0.0  # a single integrator moves along the chord: the box is exact between samples
        cands = []
        if self.u_max is not None:
            cands.append(self.u_max * dt * dt / 8.0)
        if self.v_max is not None:
            cands.append(self.v_max * dt / 4.0)
        return min(cands) if cands else 0.0


@lru_cache(maxsize=16)
def _polytope(dimension: int, tolerance: float) -> tuple[Array, float]:
    d = dimension
    if d == 1:
        return np.array([[1.0], [-1.0]]), 1.0
    if d == 2:
        # the regular M-gon with its vertices on the unit circle: faces at cos(π/M)
        M = max(3, math.ceil(math.pi / math.acos(1.0 - tolerance)))
        a = np.pi * (2 * np.arange(M) + 1) / M
        return np.column_stack([np.cos(a), np.sin(a)]), math.cos(math.pi / M)
    if d != 3:
        raise ValueError(f"dimension must be 1, 2 or 3, got {d}")
    # 3-D: the convex hull of Fibonacci points on the unit sphere (vertices on the sphere, so
    # the hull is inscribed), with more points until every face is far enough out
    n = 64
    while True:
        i = np.arange(n) + 0.5
        z = 1.0 - 2.0 * i / n
        r = np.sqrt(1.0 - z * z)
        phi = math.pi * (3.0 - math.sqrt(5.0)) * i
        pts = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
        eq = ConvexHull(pts).equations  # n·x + off ≤ 0 inside, ‖n‖ = 1
        normals, offsets = eq[:, :3], -eq[:, 3]
        c = float(offsets.min())
        if c >= 1.0 - tolerance:
            # every face's own offset, scaled to one bound c (a face farther out is dropped to c:
            # still inside the ball, one number for all rows)
            return np.ascontiguousarray(normals), c
        n = int(n * 1.25)


def speed_polytope(dimension: int, tolerance: float = 0.01) -> tuple[Array, float]:
    """Faces ``a_fᵀ v ≤ c`` of a polytope inscribed in the unit ball, with ``c ≥ 1 − tolerance``.

    Returns
    -------
    normals : ndarray, shape (F, d)
        Unit face normals: 2 in 1-D (exact), a regular polygon in 2-D (24 faces at 1 %), the
        convex hull of points on the sphere in 3-D.
    c : float
        The faces' distance from the origin (the polytope's inradius): every face is at
        least ``c``, and the polytope ``{v : a_fᵀ v ≤ c ∀f}`` lies in the unit ball.

    Scale by ``v_max``: ``a_fᵀ v ≤ c v_max``.
    """
    normals, c = _polytope(int(dimension), float(tolerance))
    return normals.copy(), c


def own_state_maps(base: LinearModel, dt: float, N: int) -> tuple[Array, Array]:
    """``x_k = Xx[k−1] x_0 + XU[k−1] U`` for ``k = 1 … N`` under the zero-order hold.

    Parameters
    ----------
    base : LinearModel
    dt : float
        δ, s.
    N : int
        Intervals.

    Returns
    -------
    XU : ndarray, shape (N, n_x, N n_u)
    Xx : ndarray, shape (N, n_x, n_x)
    """
    Ad, Bd = base.discretize(dt)
    n, m = base.n_x, base.n_u
    XU = np.zeros((N, n, N * m))
    Xx = np.zeros((N, n, n))
    Phi = np.eye(n)
    Gam = np.zeros((n, N * m))
    for k in range(N):
        Gam = Ad @ Gam
        Gam[:, k * m : (k + 1) * m] += Bd
        Phi = Ad @ Phi
        XU[k], Xx[k] = Gam, Phi
    return XU, Xx


@dataclass(frozen=True)
class LimitRows:
    """The rows ``G U ≤ h − S s`` of one problem's state limits (``s`` the measured state).

    Attributes
    ----------
    G : ndarray, shape (R, n_u)
    h : ndarray, shape (R,)
    S : ndarray, shape (R, n_s)
    speed_rows : int
        The first rows bound the speed (the rest: the workspace).
    cones : tuple of (ndarray (d, n_u), ndarray (d, n_s))
        The exact speed bound: ``‖F U + Fs s‖ ≤ v_max`` per predicted step.
    v_max : float or None
    speed_select : ndarray, shape (P, d, n_s), or None
        The velocity of each of the ``P`` vehicles in the measured state, ``v_0 = speed_select[i] s``
        (None: single integrators, whose speed is their input).
    box_select : ndarray, shape (P, d, n_s), or None
        The position of each vehicle in the measured state.
    box : ndarray, shape (d, 2), or None
        The box the samples must stay in (the workspace shrunk by the bend between samples).
    steps : ndarray of int, shape (R,)
        The slack of each row in the soft problem: one per vehicle and predicted step (the
        penalty is on the largest violation of each step).
    """

    G: Array
    h: Array
    S: Array
    speed_rows: int
    cones: tuple[tuple[Array, Array], ...]
    v_max: float | None
    speed_select: Array | None
    box_select: Array | None
    box: Array | None
    steps: np.ndarray

    @property
    def count(self) -> int:
        return int(self.G.shape[0])

    @property
    def slacks(self) -> int:
        """Slack variables of the soft problem."""
        return int(self.steps.max()) + 1 if self.count else 0

    def slack_matrix(self) -> Array:
        """``E`` (R, slacks) with ``E[r, steps[r]] = 1``: the soft rows read ``G U − E σ ≤ upper``."""
        E = np.zeros((self.count, self.slacks))
        E[np.arange(self.count), self.steps] = 1.0
        return E

    def upper(self, s: Array) -> Array:
        """``h − S s``, shape (R,)."""
        return self.h - self.S @ s

    def upper_batch(self, Ss: Array) -> Array:
        """``h − S s_b`` of many measured states ``Ss`` (B, n_s), shape (B, R)."""
        return self.h[None, :] - Ss @ self.S.T

    def reachable(self, lb: Array, ub: Array, upper: Array) -> np.ndarray:
        """Rows some ``U`` within ``lb ≤ U ≤ ub`` can meet: ``max G_r U ≥ upper_r`` over the box.

        The others hold for every ``U`` in the box, so dropping them changes no solution.
        ``lb``, ``ub`` (n_u,) or (B, n_u) and ``upper`` (R,) or (B, R); the mask has ``upper``'s shape.
        """
        mid = 0.5 * (lb + ub)
        half = 0.5 * (ub - lb)
        finite = np.isfinite(half)
        if not np.all(finite):  # an unbounded input reaches every row that reads it
            mid = np.where(finite, mid, 0.0)
            reach_inf = (~finite).astype(float) @ (np.abs(self.G) > 0).T.astype(float) > 0
            half = np.where(finite, half, 0.0)
        else:
            reach_inf = False
        absG = self.__dict__.get("_absGT")
        if absG is None:
            absG = np.ascontiguousarray(np.abs(self.G).T)
            object.__setattr__(self, "_absGT", absG)
        top = mid @ self.G.T + half @ absG
        out: np.ndarray = (top >= upper - INSIDE_TOL * (1.0 + np.abs(upper))) | reach_inf
        return out

    def outside(self, s: Array) -> bool:
        """Whether the measured state is outside the bound (then the rows go soft)."""
        return bool(self.outside_batch(np.asarray(s, float)[None, :])[0])

    def outside_batch(self, Ss: Array) -> np.ndarray:
        """:meth:`outside` of many measured states (B, n_s), shape (B,) of bool."""
        B = Ss.shape[0]
        out = np.zeros(B, dtype=bool)
        if self.v_max is not None and self.speed_select is not None:
            v = np.einsum("pds,bs->bpd", self.speed_select, Ss)
            out |= np.any(np.sqrt((v * v).sum(axis=2)) > self.v_max * (1 + INSIDE_TOL) + INSIDE_TOL, axis=1)
        if self.box is not None and self.box_select is not None:
            p = np.einsum("pds,bs->bpd", self.box_select, Ss)
            out |= np.any(p < self.box[:, 0] - INSIDE_TOL, axis=(1, 2)) | np.any(p > self.box[:, 1] + INSIDE_TOL, axis=(1, 2))
        return out

    def violation(self, U: Array, s: Array) -> float:
        """Largest violation of the rows by ``U`` (0 when all hold)."""
        if not self.count:
            return 0.0
        return float(max(0.0, (self.G @ U - self.upper(s)).max()))

    def cone_soc(self, s: Array) -> tuple[tuple[Array, Array], ...]:
        """``(F, g)`` of every cone ``‖F U + g‖ ≤ v_max`` for the measured state ``s``."""
        return tuple((F, Fs @ s) for F, Fs in self.cones)


def limit_rows(
    limits: StateLimits,
    XU: Array,
    Xs: Array,
    velocity: tuple[int, ...],
    position: tuple[int, ...],
    dt: float,
    inputs: tuple[Array, Array] | None = None,
    state: Array | None = None,
) -> LimitRows:
    """The state-limit rows on a prediction ``x_k = XU[k] U + Xs[k] s`` (``k = 1 … N``).

    Parameters
    ----------
    limits : StateLimits
    XU : ndarray, shape (N, n_x, n_u)
        The predicted own states' map on the decision vector.
    Xs : ndarray, shape (N, n_x, n_s)
        Their map on the measured vector ``s``.
    velocity, position : tuple of int
        Which of the states are velocities and positions (``velocity = ()``: a single
        integrator; its speed is its input, ``inputs``).
    dt : float
        δ, s.
    inputs : (ndarray (N, d, n_u), ndarray (N, d, n_s)), optional
        Single integrator: the input of each interval, ``u_k = inputs[0][k] U + inputs[1][k] s``.
    state : ndarray, shape (n_x, n_s), optional
        The measured own state ``x_0 = state s`` (default: ``s`` is the state).
    """
    N, n, nu = XU.shape
    ns = Xs.shape[2]
    d = len(position)
    G: list[Array] = []
    h: list[Array] = []
    S: list[Array] = []
    K: list[np.ndarray] = []
    cones: list[tuple[Array, Array]] = []
    x0 = np.eye(n, ns) if state is None else np.asarray(state, float)
    speed_select = None
    if limits.v_max is not None:
        if velocity:
            VU, Vs = XU[:, list(velocity), :], Xs[:, list(velocity), :]
            speed_select = x0[None, list(velocity), :]
        else:
            if inputs is None:
                raise ValueError("a model without velocities needs the inputs' map for a speed bound")
            VU, Vs = inputs
        A, c = speed_polytope(d, limits.tolerance)
        G.append(np.einsum("fd,kdu->kfu", A, VU).reshape(-1, nu))
        S.append(np.einsum("fd,kds->kfs", A, Vs).reshape(-1, ns))
        h.append(np.full(VU.shape[0] * A.shape[0], c * limits.v_max))
        K.append(np.repeat(np.arange(VU.shape[0]), A.shape[0]))
        cones = [(np.ascontiguousarray(VU[k]), np.ascontiguousarray(Vs[k])) for k in range(VU.shape[0])]
    speed = int(sum(g.shape[0] for g in G))
    box = None
    box_select = None
    if limits.workspace is not None:
        w = np.asarray(limits.workspace, float)
        if w.shape[0] != d:
            raise ValueError(f"the workspace has {w.shape[0]} axes, the model {d}")
        m = limits.box_margin(dt, bool(velocity))
        box = np.column_stack([w[:, 0] + m, w[:, 1] - m])
        if np.any(box[:, 0] > box[:, 1]):
            raise ValueError("the workspace is narrower than the bend of a path between two samples")
        PU, Ps = XU[:, list(position), :], Xs[:, list(position), :]
        box_select = x0[None, list(position), :]
        # p ≤ hi and −p ≤ −lo, per step and axis
        G += [PU.reshape(-1, nu), -PU.reshape(-1, nu)]
        S += [Ps.reshape(-1, ns), -Ps.reshape(-1, ns)]
        h += [np.tile(box[:, 1], N), -np.tile(box[:, 0], N)]
        K += [np.repeat(np.arange(N), d)] * 2
    if not G:
        return LimitRows(np.zeros((0, nu)), np.zeros(0), np.zeros((0, ns)), 0, (), None, None, None, None,
                         np.zeros(0, dtype=np.intp))
    return LimitRows(
        np.ascontiguousarray(np.vstack(G)), np.concatenate(h), np.ascontiguousarray(np.vstack(S)),
        speed, tuple(cones), limits.v_max, speed_select, box_select, box,
        np.concatenate(K).astype(np.intp),
    )


def own_limit_rows(limits: StateLimits, base: LinearModel, dt: float, N: int) -> LimitRows:
    """The limit rows of one vehicle on its own inputs ``U`` (N n_u) and measured state ``x_0``."""
    XU, Xx = own_state_maps(base, dt, N)
    m, n, d = base.n_u, base.n_x, len(base.position_indices)
    inputs = None
    if not base.velocity_indices:
        IU = np.zeros((N, m, N * m))
        for k in range(N):
            IU[k, :, k * m : (k + 1) * m] = np.eye(m)
        inputs = (IU[:, :d, :], np.zeros((N, d, n)))
    return limit_rows(limits, XU, Xx, base.velocity_indices, base.position_indices, dt, inputs)


def fleet_limit_rows(
    limits: StateLimits, base: LinearModel, dt: float, XU: Array, Xs: Array, V: int,
    input_index: np.ndarray | None = None,
) -> LimitRows:
    """The limit rows of ``V`` vehicles whose stacked states are predicted jointly (the centralized MPC).

    Parameters
    ----------
    limits : StateLimits
    base : LinearModel
        Every vehicle's model; vehicle ``v``'s state is ``x[v n : (v + 1) n]`` of the joint state.
    dt : float
    XU, Xs : ndarray, shape (N, V n, n_u) and (N, V n, n_s)
        The joint states at steps 1..N on the decision and the measured vectors; the joint state
        at the update is the first ``V n`` entries of ``s``.
    V : int
    input_index : ndarray of int, shape (N, V, m), optional
        Where each vehicle's input of each interval sits in the decision vector (single integrators).
    """
    n, d = base.n_x, len(base.position_indices)
    N, _, nu = XU.shape
    ns = Xs.shape[2]
    parts = []
    for v in range(V):
        vel = tuple(v * n + i for i in base.velocity_indices)
        pos = tuple(v * n + i for i in base.position_indices)
        inputs = None
        if not vel:
            if input_index is None:
                raise ValueError("single integrators need the inputs' places for a speed bound")
            IU = np.zeros((N, d, nu))
            for k in range(N):
                IU[k, np.arange(d), input_index[k, v, :d]] = 1.0
            inputs = (IU, np.zeros((N, d, ns)))
        parts.append(limit_rows(limits, XU, Xs, vel, pos, dt, inputs))
    return concat_limit_rows(parts)


def concat_limit_rows(parts: list[LimitRows]) -> LimitRows:
    """The rows of several vehicles on one joint decision and measured vector (the centralized MPC).

    Every part must already be written on the joint vectors (:func:`limit_rows` of the joint
    prediction with one vehicle's state indices).
    """
    parts = [p for p in parts if p.count]
    if not parts:
        raise ValueError("no rows to join")
    first = parts[0]

    def sel(name: str) -> Array | None:
        got = [getattr(p, name) for p in parts if getattr(p, name) is not None]
        return np.concatenate(got, axis=0) if got else None

    # every part's slacks after the previous parts' (one per vehicle and step); the speed rows
    # of all parts first (the cones replace them), then the rest
    offs = np.cumsum([0] + [p.slacks for p in parts[:-1]])
    order = [(p, slice(0, p.speed_rows)) for p in parts] + [(p, slice(p.speed_rows, None)) for p in parts]
    off = dict(zip(map(id, parts), offs, strict=True))
    return LimitRows(
        np.vstack([p.G[sl] for p, sl in order]), np.concatenate([p.h[sl] for p, sl in order]),
        np.vstack([p.S[sl] for p, sl in order]), sum(p.speed_rows for p in parts),
        tuple(c for p in parts for c in p.cones), first.v_max,
        sel("speed_select"), sel("box_select"), first.box,
        np.concatenate([p.steps[sl] + off[id(p)] for p, sl in order]).astype(np.intp),
    )


class LimitedQP:
    """A condensed QP ``min ½ UᵀHU + fᵀU, lb ≤ U ≤ ub`` with state-limit rows, hard or soft.

    Two problems are set up once: the hard one (the rows ``G U ≤ h − S s``; with ``cones`` and a
    backend that has them, the speed as exact second-order cones instead of the polytope) and
    the soft one (``x = (U, σ)``, ``G U − σ ≤ h − S s``, ``σ ≥ 0``, cost ``+ ρ σ + ½ w σ²``,
    always the polytope). :meth:`solve` uses the soft one when the measured state is outside
    the bound, or when the hard one fails (a disturbance left no input that keeps the bound
    within the other constraints); :attr:`counts` counts each.

    Parameters
    ----------
    H : ndarray, shape (n_u, n_u)
    lb, ub : ndarray, shape (n_u,)
        The bounds the problem is set up with (updated per solve).
    rows : LimitRows
    solver : str
        Backend name (``"daqp"``, ``"osqp"``, ``"clarabel"``).
    penalty : float
        ρ of the soft problem.
    cones : bool
        Impose the speed as cones in the hard problem when the backend supports them.
    soc : tuple of SOC
        Other cones of the problem (a terminal set), kept in both problems.
    options : dict, optional
        Backend settings.
    """

    def __init__(
        self, H: Array, lb: Array, ub: Array, rows: LimitRows, solver: str, penalty: float = 1e4,
        cones: bool = True, soc: tuple[SOC, ...] = (), options: dict[str, object] | None = None,
    ) -> None:
        nu = H.shape[0]
        self.rows, self.nu, self.penalty = rows, nu, float(penalty)
        opts = dict(options or {})
        self.hard = make_solver(solver, **opts)
        self.use_cones = bool(cones and self.hard.supports_soc and rows.cones and rows.v_max is not None)
        keep = slice(rows.speed_rows, None) if self.use_cones else slice(None)
        self._hard_rows = keep
        G = rows.G[keep]
        vmax = float(rows.v_max) if rows.v_max is not None else np.inf
        cone = tuple(SOC(F, np.zeros(F.shape[0]), vmax) for F, _ in rows.cones) if self.use_cones else ()
        self._soc = tuple(soc)
        self.hard.setup(QP(H, np.zeros(nu), lb.copy(), ub.copy(), G if G.shape[0] else None,
                           np.full(G.shape[0], -np.inf) if G.shape[0] else None,
                           rows.h[keep].copy() if G.shape[0] else None, soc=self._soc + cone))
        ns = rows.slacks
        self.ns = ns
        Hs = np.zeros((nu + ns, nu + ns))
        Hs[:nu, :nu] = H
        Hs[nu:, nu:] = SLACK_WEIGHT * np.eye(ns)
        fs = np.zeros(nu + ns)
        fs[nu:] = self.penalty
        Gs = np.hstack([rows.G, -rows.slack_matrix()])
        soc_s = tuple(SOC(np.hstack([c.F, np.zeros((c.F.shape[0], ns))]), c.g, c.r) for c in soc)
        self.soft = make_solver(solver, **opts)
        self._zs, self._is = np.zeros(ns), np.full(ns, np.inf)
        self.soft.setup(QP(Hs, fs, np.append(lb, self._zs), np.append(ub, self._is), Gs,
                           np.full(rows.count, -np.inf), rows.h.copy(), soc=soc_s))
        self._fs = fs
        self.H = H
        #: solves by kind: hard, soft (measured state outside the bound), retried (hard failed)
        self.counts = {"hard": 0, "soft": 0, "retried": 0}
        self.last_soft = False
        self.last_slack = 0.0

    def solve(self, f: Array, lb: Array, ub: Array, s: Array, soc_g: tuple[Array, ...] | None = None) -> Solution:
        """Solve for the measured vector ``s``; ``soc_g`` the offsets of the other cones."""
        rows = self.rows
        upper = rows.upper(s)
        outside = rows.outside(s)
        if not outside:
            cones: tuple[Array, ...] = ()
            if self.use_cones:
                cones = tuple(g for _, g in rows.cone_soc(s))
            soc = None if soc_g is None and not cones else tuple(soc_g or ()) + cones
            hu = upper[self._hard_rows]
            self.hard.update(f=f, lb=lb, ub=ub, upper=hu if hu.shape[0] else None, soc_g=soc)
            sol = self.hard.solve()
            if sol.status.ok:
                self.counts["hard"] += 1
                self.last_soft, self.last_slack = False, 0.0
                return sol
            self.counts["retried"] += 1
        else:
            self.counts["soft"] += 1
        fs = self._fs
        fs[: self.nu] = f
        self.soft.update(f=fs, lb=np.append(lb, self._zs), ub=np.append(ub, self._is), upper=upper, soc_g=soc_g)
        sol = self.soft.solve()
        x = sol.x[: self.nu]
        self.last_soft = True
        self.last_slack = float(sol.x[self.nu :].sum()) if sol.status.ok else 0.0
        cost = float(0.5 * x @ (self.H @ x) + f @ x) if sol.status.ok else float("nan")
        return Solution(x, sol.status, cost, sol.time, sol.iterations)


__all__ = [
    "INSIDE_TOL",
    "SLACK_WEIGHT",
    "LimitRows",
    "LimitedQP",
    "StateLimits",
    "concat_limit_rows",
    "fleet_limit_rows",
    "limit_rows",
    "own_limit_rows",
    "own_state_maps",
    "speed_polytope",
]
