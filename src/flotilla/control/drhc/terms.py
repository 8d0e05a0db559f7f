"""Cost terms of a DRHC follower's local problem: information topology and string-stable options.

The paper's follower (Wang et al.) penalises one error, its state relative to its
leader against the desired offset, predicted with the leader's assumed input. The
options here add terms of the same form to the same local QP, each a relative
state ``z_l`` driven by the own input and a neighbour's assumed input::

    z_l' = A z_l + B u − B w_l,        e_l = z_l − c_l   (weight Q_l)

- ``predecessor``: ``z = x_i − x_j`` (measured), ``w = û_j``, ``c = (d_ij, 0)``; always present;
- ``successor0``, ``successor1``, … (``topology = "bidirectional"``): one per follower
  ``s`` of the vehicle, ``z = x_i − x_s`` (measured), ``w = û_s``, ``c = (−d_si, 0)``,
  weight ``Q_rel``;
- ``leader`` (``topology = "predecessor-leader"``): ``z = x_i − x_r`` with the root
  leader ``r`` of the follower's tree (measured), ``w = û_r`` (its broadcast plan),
  ``c = (D_i, 0)`` with ``D_i`` the place offset composed along the tree;
- ``move`` (``move_weight > 0``, Dunbar & Caveney 2012; Zheng et al. 2017): the
  deviation of the own prediction from the own assumed trajectory sent at the last
  update, ``z(0) = 0``, ``w = û_i``, ``c = 0``, weight ``move_weight · I``;
- constant time headway (``spacing = "headway"``): the predecessor error becomes
  ``e = z − c + h v_i``, for which the own absolute state ``x_i`` is predicted too;
- input reference (``input_reference``): the input cost is ``‖u − u_ref‖²_R`` with
  ``u_ref`` the predecessor's or the root leader's assumed input.

A :class:`TermLayout` says where each piece sits in the parameter vector
``q = (z0, r, w)`` of the local problem, so that the per-vehicle and the batched
controllers fill it the same way. These are cost-side terms only; inequality rows
(keep-out constraints) are added elsewhere.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import block_diag

from flotilla.control.mpc.prediction import PredictionModel
from flotilla.formation.reference import OffsetSchedule
from flotilla.models.base import Array, LinearModel

TOPOLOGIES = ("predecessor", "predecessor-leader", "bidirectional")
INPUT_REFERENCES = ("none", "predecessor", "leader")
SPACINGS = ("distance", "headway")


@dataclass(frozen=True)
class TermLayout:
    """The cost terms of a follower and where their data sit in ``q = (z0, r, w)``.

    Parameters
    ----------
    terms : tuple of {"predecessor", "successor0", "successor1", …, "leader", "move"}
        In the order of the blocks of ``z``, ``c`` and ``w``.
    headway : float
        ``h`` of the constant time headway, s (0: constant distance).
    input_reference : {"none", "predecessor", "leader"}
    n, m, d, N : int
        State, input and position dimensions, and horizon steps.
    """

    terms: tuple[str, ...]
    headway: float
    input_reference: str
    n: int
    m: int
    d: int
    N: int

    @property
    def paper(self) -> bool:
        """Only the paper's predecessor term (the layout of Wang et al.)."""
        return self.terms == ("predecessor",) and self.headway == 0.0 and self.input_reference == "none"

    @property
    def nz(self) -> int:
        return self.n * len(self.terms) + (self.n if self.headway else 0)

    @property
    def referenced(self) -> tuple[str, ...]:
        """Terms with a reference offset in ``r``."""
        return tuple(t for t in self.terms if t != "move")

    @property
    def nr(self) -> int:
        return self.d * len(self.referenced)

    @property
    def nq(self) -> int:
        return self.nz + self.nr + self.N * self.m * len(self.terms)

    def z0(self, term: str) -> slice:
        k = self.terms.index(term)
        return slice(k * self.n, (k + 1) * self.n)

    @property
    def own_state(self) -> slice:
        """The own absolute state (headway only)."""
        s = self.n * len(self.terms)
        return slice(s, s + self.n)

    def r(self, term: str) -> slice:
        k = self.referenced.index(term)
        s = self.nz + k * self.d
        return slice(s, s + self.d)

    def w(self, term: str) -> slice:
        k = self.terms.index(term)
        s = self.nz + self.nr + k * self.N * self.m
        return slice(s, s + self.N * self.m)


def successor_terms(layout: TermLayout) -> tuple[str, ...]:
    """The successor terms of a layout, in the order of the vehicle's followers."""
    return tuple(t for t in layout.terms if t.startswith("successor"))


def make_layout(base: LinearModel, settings: Any, successors: int = 0) -> TermLayout:
    """The follower layout of DRHC settings (:class:`~flotilla.control.drhc.structure.DRHCSettings`).

    ``successors``: the number of followers of the vehicle (``topology = "bidirectional"``).
    """
    terms = ["predecessor"]
    if settings.topology == "predecessor-leader":
        terms.append("leader")
    elif settings.topology == "bidirectional":
        terms += [f"successor{k}" for k in range(successors)]
    elif settings.topology != "predecessor":
        raise ValueError(f"unknown DRHC topology {settings.topology!r}")
    if settings.move_weight > 0:
        terms.append("move")
    if settings.input_reference == "leader" and "leader" not in terms:
        raise ValueError("input_reference = 'leader' needs topology = 'predecessor-leader'")
    h = float(settings.headway) if settings.spacing == "headway" else 0.0
    if h and not base.velocity_indices:
        raise ValueError("a time headway needs a model with velocities")
    return TermLayout(
        tuple(terms), h, settings.input_reference, base.n_x, base.n_u,
        len(base.position_indices), settings.horizon_steps,
    )


def composite_model(base: LinearModel, layout: TermLayout) -> PredictionModel:
    """The prediction model of a follower with the terms of ``layout`` (relative model)."""
    n, m, L = layout.n, layout.m, len(layout.terms)
    blocks = [base.A] * (L + (1 if layout.headway else 0))
    Az = block_diag(*blocks)
    Bu = np.vstack([base.B] * len(blocks))
    Bw = np.zeros((layout.nz, L * m))
    for k in range(L):
        Bw[k * n : (k + 1) * n, k * m : (k + 1) * m] = -base.B
    C = np.zeros((L * n, layout.nz))
    C[:, : L * n] = np.eye(L * n)
    if layout.headway:
        own = layout.own_state.start
        for i, j in zip(base.position_indices, base.velocity_indices):
            C[i, own + j] = layout.headway  # predecessor error + h v_i
    A_ref = block_diag(*([base.A] * L))

    def no_casadi(*_: Any) -> Any:
        raise NotImplementedError("the string-stable DRHC options need a QP solver")

    return PredictionModel(Az, Bu, Bw, C, A_ref, no_casadi, no_casadi)


def term_weights(layout: TermLayout, Q_pred: Array, Q_leader: Array, move_weight: float) -> Array:
    """Block-diagonal running weight of the error ``e = (e_pred, e_leader, e_move)``."""
    blocks = []
    for t in layout.terms:
        if t == "predecessor" or t.startswith("successor"):
            blocks.append(Q_pred)
        elif t == "leader":
            blocks.append(Q_leader)
        else:
            blocks.append(move_weight * np.eye(layout.n))
    return np.asarray(block_diag(*blocks), float)


def input_reference_map(layout: TermLayout) -> Array | None:
    """``S`` with ``u_ref = S w`` over one interval (None without an input reference)."""
    if layout.input_reference == "none":
        return None
    m, L = layout.m, len(layout.terms)
    S = np.zeros((m, L * m))
    k = layout.terms.index(layout.input_reference)
    S[:, k * m : (k + 1) * m] = np.eye(m)
    return S


def reduction_map(layout: TermLayout, base: LinearModel, n_p: int) -> Array:
    """``p = T q``: the full parameter vector of the condensed problem from ``q = (z0, r, w)``."""
    N, n, L = layout.N, layout.n, len(layout.terms)
    ne = L * n
    pos = list(base.position_indices)
    T = np.zeros((n_p, layout.nq))
    nz = layout.nz
    T[:nz, :nz] = np.eye(nz)
    for j in range(N + 1):
        row = nz + j * ne
        for t in layout.referenced:
            k = layout.terms.index(t)
            rs = layout.r(t)
            for a, i in enumerate(pos):
                T[row + k * n + i, rs.start + a] = 1.0
    nw = N * L * layout.m
    T[nz + (N + 1) * ne :, nz + layout.nr :] = _w_order(layout)
    assert T.shape[0] == nz + (N + 1) * ne + nw
    return T


def _w_order(layout: TermLayout) -> Array:
    """Map ``w`` in ``q`` (term-major: each term's N inputs) to the condensed order (step-major)."""
    N, m, L = layout.N, layout.m, len(layout.terms)
    P = np.zeros((N * L * m, N * L * m))
    for k in range(L):
        for s in range(N):
            for a in range(m):
                P[s * L * m + k * m + a, k * N * m + s * m + a] = 1.0
    return P


def place_offsets(offsets: OffsetSchedule, leader_of: Mapping[str, str]) -> OffsetSchedule:
    """Offsets of each follower to its root leader, composed along the tree, per phase."""
    phases = []
    for table in offsets.offsets:
        placed: dict[str, Array] = {}
        for v in leader_of:
            path = []
            j = v
            while j in leader_of and j not in placed:
                path.append(j)
                j = leader_of[j]
            acc = placed.get(j, None)
            for u in reversed(path):
                off = np.asarray(table[u], float)
                acc = off if acc is None else acc + off
                placed[u] = acc
        phases.append(placed)
    return OffsetSchedule(offsets.starts, tuple(phases))


def root_of(leader_of: Mapping[str, str], vehicle: str) -> str:
    """The root leader of ``vehicle``."""
    while vehicle in leader_of:
        vehicle = leader_of[vehicle]
    return vehicle
