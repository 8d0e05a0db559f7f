"""Condensed quadratic program of a linear local problem, built once per controller.

The decision is the input sequence ``U = (u_0, …, u_{N−1})``. Everything that
changes between updates is collected in the parameter vector
``p = (z_0, c_0, …, c_N, w_0, …, w_{N−1})``: the measured initial state, the
reference at each interval start, and the neighbour's assumed inputs. The cost

    J = Σ_k ∫_{t_k}^{t_k+δ} (‖e(s)‖²_Q + ‖u_k‖²_R) ds + ‖e_N‖²_P

is integrated exactly under the zero-order hold (Van Loan), so ``J`` is the
continuous-time cost of the paper, and it is a quadratic form in ``y = (U, p)``::

    J = ½ Uᵀ H U + (F p)ᵀ U + pᵀ K p

Per update only ``F p`` (one matrix-vector product) and the bounds change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flotilla.control.mpc.prediction import PredictionModel
from flotilla.models.base import Array
from flotilla.models.discretize import zoh_cost


@dataclass(frozen=True)
class DiscreteInterval:
    """Exact per-interval matrices of a prediction model under the ZOH.

    ``z_{k+1} = Az z_k + Bu u_k + Bw w_k`` and the interval's cost is
    ``ζᵀ Qd ζ + 2 ζᵀ Md v + vᵀ Rd v`` with ``ζ = (z_k, c_k)``, ``v = (u_k, w_k)``.
    """

    Az: Array
    Bu: Array
    Bw: Array
    Qd: Array
    Md: Array
    Rd: Array


def discretize_interval(
    pm: PredictionModel, Q: Array, R: Array, dt: float, u_ref: Array | None = None
) -> DiscreteInterval:
    """Discretize a prediction model and its running cost over one interval ``dt`` (s).

    With ``u_ref`` (shape (m, mw)) the input cost is ``‖u − u_ref w‖²_R`` (an input
    reference taken from the neighbours' assumed inputs), else ``‖u‖²_R``.
    """
    nz, ne, m, mw = pm.nz, pm.ne, pm.m, pm.mw
    nzeta, nv = nz + ne, m + mw
    A = np.zeros((nzeta, nzeta))
    A[:nz, :nz] = pm.Az
    A[nz:, nz:] = pm.A_ref
    B = np.zeros((nzeta, nv))
    B[:nz, :m] = pm.Bu
    B[:nz, m:] = pm.Bw
    S = np.hstack([pm.C, -np.eye(ne)])
    Qz = S.T @ Q @ S
    Rv = np.zeros((nv, nv))
    Rv[:m, :m] = R
    if u_ref is not None:
        Sv = np.hstack([np.eye(m), -np.asarray(u_ref, float)])
        Rv = Sv.T @ R @ Sv
    Ad, Bd, Qd, Md, Rd = zoh_cost(A, B, Qz, Rv, dt)
    return DiscreteInterval(Ad[:nz, :nz], Bd[:nz, :m], Bd[:nz, m:], Qd, Md, Rd)


class CondensedProblem:
    """The quadratic form of a linear local problem over ``N`` intervals of ``dt``.

    Parameters
    ----------
    pm : PredictionModel
    Q : ndarray, shape (ne, ne)
        Running weight on the error ``e``.
    R : ndarray, shape (m, m)
        Running weight on the own input.
    P : ndarray, shape (ne, ne)
        Terminal weight on ``e_N``.
    dt : float
        Interval (update period δ), s.
    N : int
        Number of intervals (horizon T = N dt).
    u_ref : ndarray, shape (m, mw), optional
        Input reference ``u_ref = u_ref · w`` of the input cost (see :func:`discretize_interval`).

    Attributes
    ----------
    H : ndarray, shape (N m, N m)
        Hessian of ``½ Uᵀ H U``.
    F : ndarray, shape (N m, n_p)
        ``f = F p``.
    K : ndarray, shape (n_p, n_p)
        Constant term ``pᵀ K p``.
    Z : ndarray, shape ((N+1) nz, N m + n_p)
        Predicted states ``(z_0, …, z_N) = Z y``.
    EN : ndarray, shape (ne, N m + n_p)
        Terminal error ``e_N = EN y``.
    H0 : ndarray, shape (N m + n_p, N m + n_p)
        First interval's cost ``yᵀ H0 y``.
    E : ndarray, shape ((N+1) ne, N m + n_p)
        Predicted errors ``(e_0, …, e_N) = E y``.
    """

    def __init__(
        self,
        pm: PredictionModel,
        Q: Array,
        R: Array,
        P: Array,
        dt: float,
        N: int,
        u_ref: Array | None = None,
    ) -> None:
        self.pm, self.dt, self.N = pm, float(dt), int(N)
        self.interval = iv = discretize_interval(pm, Q, R, dt, u_ref)
        nz, ne, m, mw = pm.nz, pm.ne, pm.m, pm.mw
        nu = N * m
        self.nu = nu
        self.np_ = nz + (N + 1) * ne + N * mw
        ny = nu + self.np_
        i_z0, i_c, i_w = nu, nu + nz, nu + nz + (N + 1) * ne
        #: where z0, c and w sit in the parameter vector p
        self.slices = {
            "z0": slice(0, nz),
            "c": slice(nz, nz + (N + 1) * ne),
            "w": slice(nz + (N + 1) * ne, self.np_),
        }

        def sel(start: int, width: int) -> Array:
            s = np.zeros((width, ny))
            s[:, start : start + width] = np.eye(width)
            return s

        Zk = sel(i_z0, nz)
        Zs = [Zk]
        Hfull = np.zeros((ny, ny))
        W = np.block([[iv.Qd, iv.Md], [iv.Md.T, iv.Rd]])
        self.H0 = np.zeros((ny, ny))
        for k in range(N):
            Ck = sel(i_c + k * ne, ne)
            Uk = sel(k * m, m)
            Wk = sel(i_w + k * mw, mw)
            Sk = np.vstack([Zk, Ck, Uk, Wk])
            term = Sk.T @ W @ Sk
            Hfull += term
            if k == 0:
                self.H0 = term
            Zk = iv.Az @ Zk + iv.Bu @ Uk + iv.Bw @ Wk
            Zs.append(Zk)
        self.EN = pm.C @ Zk - sel(i_c + N * ne, ne)
        Hfull += self.EN.T @ P @ self.EN
        Hfull = 0.5 * (Hfull + Hfull.T)
        self.Z = np.vstack(Zs)
        self.H = 2.0 * Hfull[:nu, :nu]
        self.F = 2.0 * Hfull[:nu, nu:]
        self.K = Hfull[nu:, nu:]
        #: predicted errors ``(e_0, …, e_N) = E y``
        self.E = np.vstack([pm.C @ z - sel(i_c + k * ne, ne) for k, z in enumerate(Zs)])

    def parameters(self, z0: Array, c: Array, w: Array | None) -> Array:
        """Stack ``p = (z0, c_0..c_N, w_0..w_{N−1})``.

        Parameters
        ----------
        z0 : ndarray, shape (nz,)
        c : ndarray, shape (N+1, ne)
        w : ndarray, shape (N, mw), optional
        """
        parts = [np.asarray(z0, float).ravel(), np.asarray(c, float).ravel()]
        if self.pm.mw:
            assert w is not None
            parts.append(np.asarray(w, float).ravel())
        return np.concatenate(parts)

    def cost(self, U: Array, p: Array) -> float:
        """Total cost J of inputs ``U`` (flat) for parameters ``p``."""
        return float(0.5 * U @ (self.H @ U) + (self.F @ p) @ U + p @ (self.K @ p))

    def errors(self, U: Array, p: Array) -> Array:
        """Predicted errors ``e_0..e_N``, shape (N+1, ne)."""
        return (self.E @ np.concatenate([U, p])).reshape(self.N + 1, self.pm.ne)

    def states(self, U: Array, p: Array) -> Array:
        """Predicted states ``z_0..z_N``, shape (N+1, nz)."""
        return (self.Z @ np.concatenate([U, p])).reshape(self.N + 1, self.pm.nz)
