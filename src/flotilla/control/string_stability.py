"""String stability of DRHC chains: the link-to-link map of the unconstrained local law.

Without active constraints (no ``u_max``, no compatibility bound) the optimum of a
follower's local QP is linear in its parameter vector, ``U = L q`` with
``L = −H⁻¹ F`` (:class:`~flotilla.control.drhc.DRHCStructure`). Write each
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

from flotilla.control.drhc import DRHCSettings, DRHCStructure, build_structure
from flotilla.control.drhc_terms import TermLayout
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
    """``settings`` with the string options of scheme ``name`` (:data:`SCHEMES`)."""
    fields = dict(SCHEMES[name])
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
