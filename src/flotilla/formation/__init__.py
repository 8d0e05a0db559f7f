"""Formations: leader-follower graphs, desired offsets in time, leader references."""

from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import (
    FunctionReference,
    OffsetSchedule,
    PiecewiseLinearReference,
    Reference,
)
from flotilla.formation.spec import Formation

__all__ = [
    "Formation",
    "FunctionReference",
    "LeaderFollowerGraph",
    "OffsetSchedule",
    "PiecewiseLinearReference",
    "Reference",
]
