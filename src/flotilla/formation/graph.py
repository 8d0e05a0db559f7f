"""Leader-follower graphs: a forest in which each follower has exactly one leader."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class LeaderFollowerGraph:
    """Who follows whom.

    Parameters
    ----------
    vehicles : tuple of str
        All vehicle ids, in a fixed order.
    leader_of : mapping of str to str
        ``leader_of[i] = j`` when follower ``i`` follows ``j``. Vehicles not in the
        mapping are leaders (roots) that track their own reference.

    Raises
    ------
    ValueError
        If a leader does not exist, a vehicle follows itself, or the graph has a cycle.

    Examples
    --------
    >>> g = LeaderFollowerGraph(("1", "2", "3"), {"2": "1", "3": "2"})
    >>> g.roots, g.depth("3")
    (('1',), 2)
    """

    vehicles: tuple[str, ...]
    leader_of: Mapping[str, str]

    def __post_init__(self) -> None:
        known = set(self.vehicles)
        if len(known) != len(self.vehicles):
            raise ValueError("vehicle ids are not unique")
        for follower, leader in self.leader_of.items():
            if follower not in known:
                raise ValueError(f"follower {follower!r} is not a vehicle")
            if leader not in known:
                raise ValueError(f"leader {leader!r} of vehicle {follower!r} does not exist")
            if leader == follower:
                raise ValueError(f"vehicle {follower!r} follows itself")
        rooted: set[str] = set()
        for v in self.vehicles:
            seen = {v}
            j = v
            while j in self.leader_of and j not in rooted:
                j = self.leader_of[j]
                if j in seen:
                    raise ValueError(f"the leader graph has a cycle through vehicle {v!r}")
                seen.add(j)
            rooted.update(seen)

    @property
    def roots(self) -> tuple[str, ...]:
        """The leaders: vehicles that follow nobody."""
        return tuple(v for v in self.vehicles if v not in self.leader_of)

    @property
    def pairs(self) -> tuple[tuple[str, str], ...]:
        """``(follower, leader)`` pairs in vehicle order."""
        return tuple((v, self.leader_of[v]) for v in self.vehicles if v in self.leader_of)

    def is_leader(self, vehicle: str) -> bool:
        """True when ``vehicle`` follows nobody."""
        return vehicle not in self.leader_of

    def root_of(self, vehicle: str) -> str:
        """The leader at the root of ``vehicle``'s tree."""
        while vehicle in self.leader_of:
            vehicle = self.leader_of[vehicle]
        return vehicle

    def depth(self, vehicle: str) -> int:
        """Number of edges from ``vehicle`` to its root."""
        d = 0
        while vehicle in self.leader_of:
            vehicle = self.leader_of[vehicle]
            d += 1
        return d

    def followers(self, vehicle: str) -> tuple[str, ...]:
        """Direct followers of ``vehicle``."""
        return tuple(f for f, j in self.pairs if j == vehicle)
