"""Problem types, the solver status enum, and the backend interface.

Every backend lives in its own module, is imported lazily (so an optional
dependency is needed only when it is used), declares its capabilities, and maps
its native status codes onto :class:`SolveStatus`.

The quadratic program is::

    minimize    ½ xᵀ H x + fᵀ x
    subject to  lb ≤ x ≤ ub
                lower ≤ A x ≤ upper
                ‖F_k x + g_k‖₂ ≤ r_k          (second-order cones, optional)

Receding-horizon controllers set a problem up once and, per update, change only
the vectors (``f``, bounds, cone offsets) through :meth:`QPSolver.update`.
"""

from __future__ import annotations

import enum
import importlib
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from flotilla.errors import SolverError

Array = NDArray[np.float64]


class SolveStatus(enum.Enum):
    """Outcome of a solve, shared by every backend."""

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    MAX_ITER = "max_iter"
    NUMERICAL = "numerical"
    ERROR = "error"

    @property
    def ok(self) -> bool:
        """True when the solution may be applied."""
        return self in (SolveStatus.OPTIMAL, SolveStatus.INACCURATE)


@dataclass(frozen=True)
class SOC:
    """A second-order cone constraint ``‖F x + g‖₂ ≤ r``.

    Parameters
    ----------
    F : ndarray, shape (k, n)
    g : ndarray, shape (k,)
    r : float
    """

    F: Array
    g: Array
    r: float


@dataclass
class QP:
    """A convex quadratic program (see the module docstring).

    Parameters
    ----------
    H : ndarray or scipy.sparse matrix, shape (n, n)
        Symmetric positive (semi)definite Hessian.
    f : ndarray, shape (n,)
    lb, ub : ndarray, shape (n,)
        Simple bounds; ``±inf`` where absent.
    A : ndarray or scipy.sparse matrix, shape (m, n), optional
    lower, upper : ndarray, shape (m,), optional
    soc : tuple of SOC
        Second-order cone constraints.
    binary : ndarray of bool, shape (m,), optional
        Rows of ``A`` of which one bound must hold with equality (for MIQPs).
    binary_vars : ndarray of bool, shape (n,), optional
        Variables that must sit at one of their (finite) simple bounds, ``x_i ∈ {lb_i, ub_i}``
        (binary variables of MIQPs; DAQP branches on these more robustly than on rows).
    """

    H: Any
    f: Array
    lb: Array
    ub: Array
    A: Any = None
    lower: Array | None = None
    upper: Array | None = None
    soc: tuple[SOC, ...] = field(default_factory=tuple)
    binary: NDArray[np.bool_] | None = None
    binary_vars: NDArray[np.bool_] | None = None

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.f.shape[0])

    @property
    def m(self) -> int:
        """Number of general linear constraints."""
        return 0 if self.A is None else int(self.A.shape[0])

    def objective(self, x: Array) -> float:
        """``½ xᵀ H x + fᵀ x``."""
        return float(0.5 * x @ (self.H @ x) + self.f @ x)


@dataclass(frozen=True)
class Solution:
    """What a backend returns.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Primal solution (meaningful only when ``status.ok``).
    status : SolveStatus
    cost : float
        ``½ xᵀ H x + fᵀ x`` at ``x``.
    time : float
        Wall time of the backend's solve, s.
    iterations : int
    """

    x: Array
    status: SolveStatus
    cost: float
    time: float
    iterations: int = 0


class QPSolver(ABC):
    """A QP backend: ``setup`` once, then ``update`` vectors and ``solve`` per step.

    Implementers set the capability flags, implement the three methods, and map
    native statuses onto :class:`SolveStatus`. ``solve`` never raises for an
    infeasible or failed problem: it returns a non-ok status.
    """

    name: ClassVar[str]
    supports_soc: ClassVar[bool] = False
    supports_binary: ClassVar[bool] = False

    def __init__(self, **settings: Any) -> None:
        self.settings = settings
        self.qp: QP | None = None

    def setup(self, qp: QP) -> None:
        """Store the problem structure and prepare the backend."""
        if qp.soc and not self.supports_soc:
            raise SolverError(f"solver {self.name!r} does not support second-order cones")
        has_binary = (qp.binary is not None and qp.binary.any()) or (
            qp.binary_vars is not None and qp.binary_vars.any()
        )
        if has_binary and not self.supports_binary:
            raise SolverError(f"solver {self.name!r} does not support binary constraints")
        self.qp = qp
        self._setup(qp)

    @abstractmethod
    def _setup(self, qp: QP) -> None: ...

    def update(
        self,
        f: Array | None = None,
        lb: Array | None = None,
        ub: Array | None = None,
        lower: Array | None = None,
        upper: Array | None = None,
        soc_g: tuple[Array, ...] | None = None,
    ) -> None:
        """Replace vectors of the set-up problem (its matrices stay)."""
        qp = self._require()
        if f is not None:
            qp.f = f
        if lb is not None:
            qp.lb = lb
        if ub is not None:
            qp.ub = ub
        if lower is not None:
            qp.lower = lower
        if upper is not None:
            qp.upper = upper
        if soc_g is not None:
            qp.soc = tuple(SOC(c.F, g, c.r) for c, g in zip(qp.soc, soc_g, strict=True))
        self._update(f, lb, ub, lower, upper, soc_g is not None)

    def _update(
        self,
        f: Array | None,
        lb: Array | None,
        ub: Array | None,
        lower: Array | None,
        upper: Array | None,
        soc_changed: bool,
    ) -> None:
        """Backend-specific update; the default re-runs ``_setup``."""
        self._setup(self._require())

    @abstractmethod
    def solve(self) -> Solution:
        """Solve the current problem."""

    def _require(self) -> QP:
        if self.qp is None:
            raise SolverError(f"solver {self.name!r}: call setup() before solve()")
        return self.qp


_BACKENDS = {
    "daqp": "flotilla.solvers.daqp_backend:DAQPSolver",
    "osqp": "flotilla.solvers.osqp_backend:OSQPSolver",
    "clarabel": "flotilla.solvers.clarabel_backend:ClarabelSolver",
    "scip": "flotilla.solvers.scip_backend:SCIPSolver",
    "enumerate": "flotilla.solvers.enumerate_backend:EnumerateSolver",
}


def available_solvers() -> tuple[str, ...]:
    """Names accepted by :func:`make_solver`."""
    return tuple(_BACKENDS)


def solver_defaults(name: str) -> dict[str, Any]:
    """Tight-feasibility settings of a backend for the mixed-integer local problems.

    Used unless told otherwise by the Fukushima family's MIQP and by the exact keep-out rows
    (DAQP's branch and bound, or the enumeration): ``primal_tol = 1e-9``; none for other backends.
    """
    if name in ("daqp", "enumerate"):
        return {"primal_tol": 1e-9}
    return {}


def make_solver(name: str, **settings: Any) -> QPSolver:
    """Create a QP backend by name (``"daqp"``, ``"osqp"``, ``"clarabel"``).

    Raises
    ------
    SolverError
        If the name is unknown or the backend's package is not installed.
    """
    try:
        target = _BACKENDS[name]
    except KeyError:
        raise SolverError(
            f"unknown QP solver {name!r} (choose from {', '.join(_BACKENDS)})"
        ) from None
    module, cls = target.split(":")
    try:
        backend = getattr(importlib.import_module(module), cls)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise SolverError(f"solver {name!r} is not installed: {exc}") from exc
    solver: QPSolver = backend(**settings)
    return solver
