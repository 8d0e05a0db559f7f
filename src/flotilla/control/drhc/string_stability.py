"""String stability of DRHC chains: the link-to-link map of the unconstrained local law.

Without active constraints (no ``u_max``, no compatibility bound) the optimum of a
follower's local QP is linear in its parameter vector, ``U = L q`` with
``L = −H⁻¹ F`` (:class:`~flotilla.control.drhc.structure.DRHCStructure`). Write each
follower ``i`` of a homogeneous chain in coordinates relative to the root leader,

    η_i = (ε_i, Ũ_i),   ε_i = x_i − x_0 − D_i,   Ũ_i = û_i − û_0,

(place error and the deviation of the assumed plan it sent from the root's). The
local law, the plant over one update period δ (exact ZOH) and the next message
give, for a follower ``i`` of ``j``,

    η_i(k+1) = A_η η_i(k) + B_η η_j(k) + c(k),

where ``c(k)`` collects the root's signals (its state, plan and plan changes) and
is the same for every follower. The link differences ``δη_i = η_i − η_j`` then obey
``δη_i(k+1) = A_η δη_i(k) + B_η δη_j(k)`` exactly from the second follower on: the
link error ``e_i = C δη_i`` passes from leader to follower through

    G(z) = (z I − A_η)⁻¹ B_η,   z = e^{jωδ}.

Reported per scheme: ``rho_peak`` = max over ω of the spectral radius of ``G``, the
factor by which link errors grow (> 1) or shrink (< 1) per link far down a long
chain (the asymptotic amplification), and ``hinf`` = max over ω of its largest
singular value, the H∞ norm of the link map (``< 1`` suffices for ℓ2 string
stability of ``δη``). ``local_radius`` is the spectral radius of ``A_η`` (< 1: each
follower's loop is stable).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from flotilla.control.drhc.structure import DRHCSettings, DRHCStructure, build_structure
from flotilla.control.drhc.terms import TermLayout, successor_terms
from flotilla.models.base import Array, LinearModel

#: the schemes ``flotilla analyze string`` compares (name -> DRHCSettings fields)
SCHEMES: dict[str, dict[str, Any]] = {
    "paper": {"topology": "predecessor", "input_reference": "none", "move_weight": 0.0, "spacing": "distance"},
    "predecessor+input_reference": {
        "topology": "predecessor", "input_reference": "predecessor", "move_weight": 0.0, "spacing": "distance",
    },
    "predecessor+move": {"topology": "predecessor", "input_reference": "none", "move_weight": 1.0, "spacing": "distance"},
    "predecessor+headway": {
        "topology": "predecessor", "input_reference": "none", "move_weight": 0.0, "spacing": "headway", "headway": 0.5,
    },
    "predecessor-leader": {
        "topology": "predecessor-leader", "input_reference": "none", "move_weight": 0.0, "spacing": "distance",
    },
    "predecessor-leader+input_reference": {
        "topology": "predecessor-leader", "input_reference": "leader", "move_weight": 0.0, "spacing": "distance",
    },
    "predecessor-leader+input_reference+move": {
        "topology": "predecessor-leader", "input_reference": "leader", "move_weight": 1.0, "spacing": "distance",
    },
}


#: bidirectional schemes, analysed as finite chains (:func:`chain_analysis`)
CHAIN_SCHEMES: dict[str, dict[str, Any]] = {
    "bidirectional": {"topology": "bidirectional", "input_reference": "none", "move_weight": 0.0, "spacing": "distance"},
    "bidirectional+input_reference": {
        "topology": "bidirectional", "input_reference": "predecessor", "move_weight": 0.0, "spacing": "distance",
    },
    "bidirectional+input_reference+move": {
        "topology": "bidirectional", "input_reference": "predecessor", "move_weight": 1.0, "spacing": "distance",
    },
}


@dataclass(frozen=True)
class LinkModel:
    """``δη_i(k+1) = A δη_i(k) + B δη_j(k)``, link error ``e_i = C δη_i``.

    Attributes
    ----------
    A, B : ndarray, shape (n_η, n_η)
    C : ndarray, shape (d, n_η)
        Position rows of ``ε_i − ε_j``.
    dt : float
        Update period δ, s.
    """

    A: Array
    B: Array
    C: Array
    dt: float


def paper_layout(base: LinearModel, N: int) -> TermLayout:
    """The q layout of the paper's relative-model follower (one predecessor term)."""
    return TermLayout(("predecessor",), 0.0, "none", base.n_x, base.n_u, len(base.position_indices), N)


def local_law(st: DRHCStructure) -> Array:
    """``L`` of the unconstrained optimum ``U = L q``."""
    return np.asarray(-np.linalg.solve(st.problem.H, st.F), float)


def link_model(base: LinearModel, settings: DRHCSettings, st: DRHCStructure | None = None) -> LinkModel:
    """The link-to-link map of a homogeneous chain of followers (see the module docstring)."""
    if settings.model != "relative":
        raise ValueError("the string analysis covers the relative model (controller.model = 'relative')")
    if settings.preview:
        raise ValueError("the string analysis needs preview = false")
    if settings.topology == "bidirectional":
        raise ValueError("a bidirectional chain is not a cascade of links: the link analysis covers "
                         "topology = 'predecessor' and 'predecessor-leader'")
    st = st if st is not None else build_structure(base, settings, leader=False)
    lay = st.layout
    assert lay is not None
    if lay.paper:
        lay = paper_layout(base, settings.horizon_steps)
    n, m, N = base.n_x, base.n_u, settings.horizon_steps
    ne = n + N * m
    L = local_law(st)
    nq = st.T.shape[1]
    assert nq == lay.nq
    P_self = np.zeros((nq, ne))
    P_pred = np.zeros((nq, ne))
    eps, plan = slice(0, n), slice(n, ne)
    P_self[lay.z0("predecessor"), eps] = np.eye(n)
    P_pred[lay.z0("predecessor"), eps] = -np.eye(n)
    P_pred[lay.w("predecessor"), plan] = np.eye(N * m)
    if "leader" in lay.terms:
        P_self[lay.z0("leader"), eps] = np.eye(n)
    if "move" in lay.terms:
        P_self[lay.w("move"), plan] = np.eye(N * m)
    if lay.headway:
        P_self[lay.own_state, eps] = np.eye(n)
    Ad, Bd = base.discretize(settings.update_period)
    shift = np.zeros((N * m, N * m))
    shift[: (N - 1) * m, m:] = np.eye((N - 1) * m)
    Bv = np.zeros((ne, N * m))
    Bv[eps, :] = Bd @ np.eye(m, N * m)
    Bv[plan, :] = shift
    Bq = np.zeros((ne, nq))
    if settings.padding == "terminal":
        K = st.terminal.K
        rows = st.pad_rows
        Bv[n + (N - 1) * m :, :] += K @ st.EN_U[rows]
        Bq[n + (N - 1) * m :, :] = K @ st.EN_p[rows]
    A0 = np.zeros((ne, ne))
    A0[eps, eps] = Ad
    A = A0 + Bv @ L @ P_self + Bq @ P_self
    B = Bv @ L @ P_pred + Bq @ P_pred
    C = np.zeros((len(base.position_indices), ne))
    for a, i in enumerate(base.position_indices):
        C[a, i] = 1.0
    return LinkModel(A, B, C, settings.update_period)


def frequency_response(lm: LinkModel, n_freq: int = 400) -> dict[str, Array]:
    """Spectral radius and largest singular value of ``G(e^{jωδ})`` on a log grid of ω (rad/s)."""
    nyq = np.pi / lm.dt
    w = np.concatenate([[0.0], np.logspace(np.log10(nyq) - 4, np.log10(nyq), n_freq - 1)])
    I = np.eye(lm.A.shape[0])
    rho = np.empty(w.size)
    sig = np.empty(w.size)
    for k, om in enumerate(w):
        G = np.linalg.solve(np.exp(1j * om * lm.dt) * I - lm.A, lm.B)
        rho[k] = np.abs(np.linalg.eigvals(G)).max()
        sig[k] = np.linalg.norm(G, 2)
    return {"omega": w, "rho": rho, "sigma": sig}


def analyze(base: LinearModel, settings: DRHCSettings, n_freq: int = 400) -> dict[str, Any]:
    """Predicted string behaviour of one scheme: ``rho_peak``, ``hinf``, their frequencies."""
    lm = link_model(base, settings)
    fr = frequency_response(lm, n_freq)
    k = int(np.argmax(fr["rho"]))
    s = int(np.argmax(fr["sigma"]))
    return {
        "rho_peak": float(fr["rho"][k]),
        "rho_peak_omega": float(fr["omega"][k]),
        "hinf": float(fr["sigma"][s]),
        "hinf_omega": float(fr["omega"][s]),
        "rho_dc": float(fr["rho"][0]),
        "local_radius": float(np.abs(np.linalg.eigvals(lm.A)).max()),
        "string_stable": bool(fr["rho"][k] <= 1.0 + 1e-9),
        "response": {key: val.tolist() for key, val in fr.items()},
    }


def unconstrained(settings: DRHCSettings) -> DRHCSettings:
    """The settings the analysis assumes: no input bound and no compatibility constraint."""
    return replace(settings, u_max=None, compatibility=False)


def scheme_settings(settings: DRHCSettings, name: str) -> DRHCSettings:
    """``settings`` with the string options of scheme ``name`` (:data:`SCHEMES`, :data:`CHAIN_SCHEMES`)."""
    fields = dict(SCHEMES[name] if name in SCHEMES else CHAIN_SCHEMES[name])
    if fields.get("spacing") == "headway" and settings.headway > 0:
        fields["headway"] = settings.headway
    return replace(settings, **fields)


def measured_amplification(norms: Array, first: int = 2, floor: float = 1e-7) -> float | None:
    """Per-link factor of link-error norms along a chain, fitted over the links after ``first``.

    ``norms[k]`` is the norm of link ``k + 1`` (depth ``k + 1``). Links whose norm is
    below ``floor`` times the largest are left out (the solver's noise floor).
    """
    norms = np.asarray(norms, float)
    idx = np.arange(norms.size)
    keep = (idx >= first - 1) & (norms > floor * norms.max())
    if keep.sum() < 3:
        return None
    x = idx[keep].astype(float)
    y = np.log(norms[keep])
    x0 = x - x.mean()
    return float(np.exp((x0 * (y - y.mean())).sum() / (x0 * x0).sum()))


# -- finite chains: the bidirectional topology (and a check on the others) -------------------
#
# With ``topology = "bidirectional"`` a follower also listens to its own follower, so the
# chain is not a cascade and the link map above does not exist. The closed loop of a
# finite chain of ``n`` followers is still linear: stack every vehicle's state and the
# assumed plan it sent, ``s_b = (x_b, û_b)``, b = 0 (the leader) … n, then
#
#     X(k+1) = A X(k) + B ρ(k),      ρ = (p_r, v_r),
#
# with ``ρ`` the leader's reference (position and velocity, the leader's own DRHC law
# tracks it). Follower ``b`` reads blocks ``b − 1`` and ``b + 1`` only, so ``A`` is block
# tridiagonal (the root-leader terms of ``predecessor-leader`` add a first block column).
# The input is the leader's reference velocity ``v_r`` (``p_r`` its running integral,
# ``P_r(z) = δ V_r(z)/(z − 1)``); the outputs are the place errors
# ``ε_b = p_b − p_0 − D_b`` (the offset ``D_b`` to the leader composed along the chain,
# what ``place_error_*`` measures) and the leader's own tracking error ``p_0 − p_r``.


@dataclass(frozen=True)
class ChainModel:
    """The closed loop of a leader and ``n`` followers in a chain (see the comment above).

    Attributes
    ----------
    A : scipy.sparse.csr_matrix, shape (n_X, n_X)
        ``X(k+1) = A X(k) + B ρ(k)``; ``X`` stacks ``(x_b, û_b)`` for b = 0 … n.
    B : ndarray, shape (n_X, 2 d)
        Input map of the reference ``ρ = (p_r, v_r)`` (it drives the leader's block only).
    block : int
        ``n_x + N m``, the size of one vehicle's block.
    followers : int
        ``n``.
    position : tuple of int
        Position rows of a vehicle's state.
    dt : float
        Update period δ, s.
    """

    A: Any
    B: Array
    block: int
    followers: int
    position: tuple[int, ...]
    dt: float

    def place_rows(self, b: int) -> tuple[list[int], list[int]]:
        """Rows of ``X`` whose difference is vehicle ``b``'s place error: (own positions, the leader's)."""
        return [b * self.block + i for i in self.position], list(self.position)


def _law_rows(base: LinearModel, settings: DRHCSettings, st: DRHCStructure) -> tuple[Array, Array]:
    """``s_b(k+1) = Ad_blk s_b(k) + G q(k)`` of one vehicle under the unconstrained law: ``(Ad_blk, G)``.

    ``x_b`` moves with the first interval of ``U = L q``; the next assumed plan is the
    tail of ``U`` padded with zero or the terminal feedback (as the controller pads it).
    """
    n, m, N = base.n_x, base.n_u, settings.horizon_steps
    nb = n + N * m
    L = local_law(st)
    Ad, Bd = base.discretize(settings.update_period)
    G = np.zeros((nb, L.shape[1]))
    G[:n] = Bd @ L[:m]
    G[n : n + (N - 1) * m] = L[m:]
    if settings.padding == "terminal":
        rows = st.pad_rows
        G[n + (N - 1) * m :] = st.terminal.K @ (st.EN_U[rows] @ L + st.EN_p[rows])
    Ablk = np.zeros((nb, nb))
    Ablk[:n, :n] = Ad
    return Ablk, G


def chain_model(base: LinearModel, settings: DRHCSettings, followers: int) -> ChainModel:
    """The stacked closed loop of a leader and ``followers`` followers in a chain.

    Each follower's law is the unconstrained optimum ``U = L q`` of its local problem
    (:func:`local_law`), with ``q`` filled as :class:`~flotilla.control.drhc.controller.DRHCController`
    fills it; the constant offsets drop out (the fleet at rest in its places, with zero
    plans, is an equilibrium), so ``X`` is the deviation from that rest state.
    """
    from scipy import sparse

    if settings.model != "relative" or settings.preview:
        raise ValueError("the string analysis covers the relative model with preview = false")
    if followers < 1:
        raise ValueError("a chain needs at least one follower")
    n, m, N = base.n_x, base.n_u, settings.horizon_steps
    d = len(base.position_indices)
    nb = n + N * m
    nX = (followers + 1) * nb
    rows: list[Any] = []
    cols: list[Any] = []
    vals: list[Array] = []

    def put(b_row: int, b_col: int, M: Array, r0: int = 0, c0: int = 0) -> None:
        i, j = np.nonzero(M)
        rows.append(i + b_row * nb + r0)
        cols.append(j + b_col * nb + c0)
        vals.append(M[i, j])

    # the leader: q = (x_0, p_r, v_r)
    st0 = build_structure(base, settings, leader=True)
    Ablk, G0 = _law_rows(base, settings, st0)
    put(0, 0, Ablk[:, :n] + G0[:, :n])
    B = np.zeros((nX, 2 * d))
    B[:nb] = G0[:, n : n + 2 * d]
    cache: dict[int, tuple[Array, Array, TermLayout]] = {}  # by number of successors
    bidir = settings.topology == "bidirectional"
    for b in range(1, followers + 1):
        succ = [b + 1] if bidir and b < followers else []
        if len(succ) not in cache:
            stb = build_structure(base, settings, False, len(succ))
            assert stb.layout is not None
            cache[len(succ)] = (*_law_rows(base, settings, stb), stb.layout)
        Ablk, G, lay = cache[len(succ)]
        put(b, b, Ablk)
        # q = M X: the measured relative states and the neighbours' assumed plans
        xs, us = slice(0, n), slice(n, nb)
        pieces: list[tuple[slice, int, slice, float]] = [
            (lay.z0("predecessor"), b, xs, 1.0), (lay.z0("predecessor"), b - 1, xs, -1.0),
            (lay.w("predecessor"), b - 1, us, 1.0),
        ]
        if "leader" in lay.terms:
            pieces += [(lay.z0("leader"), b, xs, 1.0), (lay.z0("leader"), 0, xs, -1.0), (lay.w("leader"), 0, us, 1.0)]
        for term, s in zip(successor_terms(lay), succ):
            pieces += [(lay.z0(term), b, xs, 1.0), (lay.z0(term), s, xs, -1.0), (lay.w(term), s, us, 1.0)]
        if "move" in lay.terms:
            pieces.append((lay.w("move"), b, us, 1.0))
        if lay.headway:
            pieces.append((lay.own_state, b, xs, 1.0))
        for piece, blk, part, sign in pieces:
            assert piece.stop - piece.start == part.stop - part.start
            put(b, blk, sign * G[:, piece], 0, part.start)
    A = sparse.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nX, nX)
    )
    A.sum_duplicates()
    return ChainModel(A, B, nb, followers, tuple(base.position_indices), settings.update_period)


def chain_response(cm: ChainModel, z: Array) -> tuple[Array, Array]:
    """Place errors per unit reference velocity at the points ``z`` of the complex plane.

    Returns
    -------
    place : ndarray, shape (len(z), followers, d, d)
        ``T_b(z)``: follower ``b``'s place error per axis of the reference velocity.
    leader : ndarray, shape (len(z), d, d)
        The leader's tracking error ``p_0 − p_r`` per axis of the reference velocity.
    """
    from scipy import sparse
    from scipy.sparse.linalg import splu

    d = len(cm.position)
    nX = cm.A.shape[0]
    I = sparse.identity(nX, format="csc", dtype=complex)
    A = cm.A.tocsc().astype(complex)
    pos0 = list(cm.position)
    own = np.asarray([[b * cm.block + i for i in cm.position] for b in range(1, cm.followers + 1)])
    place = np.empty((z.size, cm.followers, d, d), complex)
    leader = np.empty((z.size, d, d), complex)
    for k, zk in enumerate(z):
        rho = np.vstack([cm.dt / (zk - 1.0) * np.eye(d), np.eye(d)])  # (p_r, v_r) per unit v_r
        X = splu((zk * I - A).tocsc()).solve(cm.B.astype(complex) @ rho)
        place[k] = X[own] - X[pos0][None]
        leader[k] = X[pos0] - rho[:d]
    return place, leader


def chain_radius(cm: ChainModel) -> float:
    """Spectral radius of the stacked closed loop (< 1: the chain is stable)."""
    return float(np.abs(np.linalg.eigvals(cm.A.toarray())).max())


def chain_analysis(
    base: LinearModel, settings: DRHCSettings, sizes: tuple[int, ...] = (10, 20, 50, 100), n_freq: int = 200
) -> dict[str, Any]:
    """H∞ norm of every follower's place-error response to the leader's reference velocity.

    For each chain length ``n`` of ``sizes``: ``radius``, the spectral radius of the
    stacked closed loop (``stable`` when < 1; otherwise the errors grow without bound
    and the unit-circle gains below are not ℓ2 gains); ``hinf[b]`` = max over ω of the
    largest singular value of ``T_b(e^{jωδ})`` (m of place error per m/s of a
    sinusoidal reference velocity), the leader's own ``hinf_leader``,
    ``tail_over_first`` = ``hinf[n]/hinf[1]``, ``max_over_first`` =
    ``max_b hinf[b]/hinf[1]`` (> 1: some follower's error exceeds the first
    follower's) and ``per_vehicle`` (the fitted factor per vehicle of ``hinf`` along
    the chain, from the second follower on). ``response`` holds ``|T_b|`` of the
    first, middle and last follower of the longest chain.
    """
    nyq = np.pi / settings.update_period
    w = np.logspace(np.log10(nyq) - 4, np.log10(nyq), n_freq)
    z = np.exp(1j * w * settings.update_period)
    out: dict[str, Any] = {"sizes": list(sizes), "chains": {}}
    for n in sizes:
        cm = chain_model(base, settings, n)
        place, leader = chain_response(cm, z)
        sig = np.linalg.svd(place, compute_uv=False)[..., 0]  # (freq, followers)
        hinf = sig.max(axis=0)
        lead = float(np.linalg.svd(leader, compute_uv=False)[..., 0].max())
        rad = chain_radius(cm)
        out["chains"][str(n)] = {
            "radius": rad,
            "stable": bool(rad < 1.0),
            "hinf": hinf.tolist(),
            "hinf_omega": w[sig.argmax(axis=0)].tolist(),
            "hinf_leader": lead,
            "tail_over_first": float(hinf[-1] / hinf[0]),
            "max_over_first": float(hinf.max() / hinf[0]),
            "per_vehicle": measured_amplification(hinf),
        }
        if n == max(sizes):
            picks = sorted({1, (n + 1) // 2, n})
            out["response"] = {"omega": w.tolist(), **{f"follower {b}": sig[:, b - 1].tolist() for b in picks}}
    return out


def chain_step_response(
    cm: ChainModel, steps: list[tuple[int, Array]], K: int, radius: float | None = None
) -> Array:
    """Place errors (K + 1 samples, followers, d) after reference velocity steps, from ``T_b(z)``.

    ``steps``: ``(k_l, Δv_l)``, the reference velocity changes by ``Δv_l`` at update
    ``k_l`` (from rest). The inverse z-transform of ``T_b(z) V(z)`` on a circle
    ``|z| = ρ`` outside every pole (``ρ`` a little above ``max(1, radius)``), sampled
    at ``M ≥ 4 (K + 1)`` points: exact up to an aliasing of ``e^{−25}``.
    """
    rad = max(1.0, chain_radius(cm) if radius is None else radius)
    M = 2 * int(np.ceil(2 * (K + 1)))
    rho = rad * np.exp(25.0 / M)
    theta = 2 * np.pi * np.arange(M // 2 + 1) / M  # the other half by conjugate symmetry
    z = rho * np.exp(1j * theta)
    place, _ = chain_response(cm, z)
    V = np.zeros((z.size, place.shape[-1]), complex)
    for k_l, dv in steps:
        V += (z ** (-k_l) / (1.0 - 1.0 / z))[:, None] * np.asarray(dv, float)[None]
    Y = np.einsum("fbij,fj->fbi", place, V)
    wgt = np.full(z.size, 2.0)
    wgt[0] = wgt[-1] = 1.0
    k = np.arange(K + 1)
    ph = (rho ** k)[:, None] * np.exp(1j * np.outer(k, theta)) * wgt[None]
    y = np.real(np.einsum("kf,fbi->kbi", ph, Y)) / M
    return np.asarray(y, float)
