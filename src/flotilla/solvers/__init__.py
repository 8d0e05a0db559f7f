"""QP / SOCP / NLP problem types and solver backends behind one interface."""

from flotilla.solvers.base import (
    QP,
    SOC,
    QPSolver,
    Solution,
    SolveStatus,
    available_solvers,
    make_solver,
    solver_defaults,
)

__all__ = [
    "QP",
    "SOC",
    "QPSolver",
    "Solution",
    "SolveStatus",
    "available_solvers",
    "make_solver",
    "solver_defaults",
]
