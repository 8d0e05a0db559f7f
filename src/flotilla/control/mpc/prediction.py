"""What a local controller predicts, in one form for every linear DRHC variant.

A local problem predicts a state ``z`` driven by its own input ``u`` and a
neighbour's assumed input ``w``, and penalises the error ``e = C z − c`` against a
reference ``c`` that evolves freely (``c' = A_ref c``) within each interval::

    z' = Az z + Bu u + Bw w,          e = C z − c

- leader (tracks its own reference): ``z = x_i``, no ``w``, ``C = I``;
- relative model (Wang et al., Case B): ``z = x_ij``, ``w = û_j``, ``Bw = −B``;
- absolute model (Dunbar & Murray, Case A): ``z = (x_i, x̂_j)``, ``C = [I, −I]``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import block_diag

from flotilla.models.base import Array, LinearModel
from flotilla.models.relative import RelativePairModel


@dataclass(frozen=True)
class PredictionModel:
    """Linear prediction model of a local problem (see the module docstring).

    Parameters
    ----------
    Az : ndarray, shape (nz, nz)
    Bu : ndarray, shape (nz, m)
    Bw : ndarray, shape (nz, mw)
    C : ndarray, shape (ne, nz)
    A_ref : ndarray, shape (ne, ne)
    f_casadi : callable
        ``f_casadi(z, u, w)`` -> CasADi expression of ``z'`` (from the vehicle model).
    ref_casadi : callable
        ``ref_casadi(c)`` -> CasADi expression of ``c'``.
    """

    Az: Array
    Bu: Array
    Bw: Array
    C: Array
    A_ref: Array
    f_casadi: Callable[[Any, Any, Any], Any]
    ref_casadi: Callable[[Any], Any]

    @property
    def nz(self) -> int:
        return int(self.Az.shape[0])

    @property
    def m(self) -> int:
        return int(self.Bu.shape[1])

    @property
    def mw(self) -> int:
        return int(self.Bw.shape[1])

    @property
    def ne(self) -> int:
        return int(self.C.shape[0])

    @classmethod
    def leader(cls, base: LinearModel) -> PredictionModel:
        """A vehicle tracking its own reference with its absolute model."""
        n = base.n_x
        return cls(
            base.A,
            base.B,
            np.zeros((n, 0)),
            np.eye(n),
            base.A,
            lambda z, u, w: base.f_casadi(z, u),
            lambda c: base.f_casadi(c, _zeros_like_input(base)),
        )

    @classmethod
    def relative(cls, base: LinearModel) -> PredictionModel:
        """Follower with the relative model ``x_ij' = A x_ij + B u_i − B û_j``."""

        pair = RelativePairModel(base)
        n = base.n_x
        return cls(
            pair.A,
            pair.B_self,
            pair.B_other,
            np.eye(n),
            base.A,
            lambda z, u, w: pair.f_casadi(z, _vcat(u, w)),
            lambda c: base.f_casadi(c, _zeros_like_input(base)),
        )

    @classmethod
    def absolute(cls, base: LinearModel) -> PredictionModel:
        """Follower with two absolute models: its own state and its leader's assumed one."""
        n, m = base.n_x, base.n_u
        Az = block_diag(base.A, base.A)
        Bu = np.vstack([base.B, np.zeros((n, m))])
        Bw = np.vstack([np.zeros((n, m)), base.B])
        C = np.hstack([np.eye(n), -np.eye(n)])

        def f(z: Any, u: Any, w: Any) -> Any:
            return _vcat(base.f_casadi(z[:n], u), base.f_casadi(z[n:], w))

        return cls(Az, Bu, Bw, C, base.A, f, lambda c: base.f_casadi(c, _zeros_like_input(base)))


def _vcat(a: Any, b: Any) -> Any:
    import casadi as ca

    return ca.vertcat(a, b)


def _zeros_like_input(base: LinearModel) -> Any:
    import casadi as ca

    return ca.DM.zeros(base.n_u, 1)
