"""Array-native messages and measurements for a group of vehicles planned as one batch.

A batched controller (:class:`~flotilla.control.drhc.batched.BatchedDRHC`) commands many
vehicles. Building one :class:`~flotilla.control.base.AssumedControl` object per vehicle
and gathering its measurements from dictionaries costs more than its solve at 10,000
vehicles, so the simulator talks to such a controller in arrays:

- a :class:`BlockRequest` says what it measures (one row per member, one or more
  measurements each);
- :meth:`BlockController.block_links` says whom it listens to: any number of links
  per member (its predecessor, its root leader's broadcast, its successors), each kept
  by the network as its own (sender, receiver) link;
- a :class:`MessageBlock` carries the assumed controls of every member that planned at
  an update (one row per sender). The network still decides the fate of each
  (sender, receiver) link separately, so its counters are those of per-vehicle messages.

:meth:`MessageBlock.messages` expands a block into the per-vehicle messages it stands
for (what the multi-process runtime and per-vehicle receivers get).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from flotilla.control.base import AssumedControl, Plan

Array = NDArray[np.float64]
Index = NDArray[np.intp]


@dataclass(frozen=True)
class BlockRequest:
    """What each member of a group measures at every update.

    Parameters
    ----------
    kind : {"relative", "absolute_pair"}
        ``"relative"``: row ``i`` is ``x[vehicles[i]] − x[others[i]]`` (shape (B, n_x));
        ``"absolute_pair"``: row ``i`` is ``(x[vehicles[i]], x[others[i]])`` (shape (B, 2 n_x)).
    vehicles : tuple of str
        The members, who own the sensors (and their noise generators).
    others : tuple of str
        One other vehicle per member.
    assumed_shape : (int, int)
        ``(N, n_u)`` of the assumed controls each member reads from each of its links.
    extra : tuple of (str, tuple of (str or None)), optional
        Further measurements of each member, after the first: ``(kind, targets)`` with
        kind ``"relative"`` (``x[member] − x[target]``) or ``"absolute"`` (``x[target]``),
        one target per member (None: that member does not take this measurement; its
        columns are zero). Each adds ``n_x`` columns, in this order, and the noise of a
        member is drawn in this order from its own generator, as its own controller's
        measurement requests would draw it.
    """

    kind: str
    vehicles: tuple[str, ...]
    others: tuple[str, ...]
    assumed_shape: tuple[int, int]
    extra: tuple[tuple[str, tuple[str | None, ...]], ...] = ()


@dataclass(frozen=True)
class MessageBlock:
    """The assumed controls a group sends at one update, one row per sender.

    Parameters
    ----------
    group : tuple of str
        Every member of the group (fixed for the group's life).
    rows : ndarray of int, shape (S,)
        Which members sent (indices into ``group``).
    t0 : float
        Time at which ``controls[:, 0]`` starts, s (the same for every sender).
    dt : float
        Duration of each control interval, s.
    controls : ndarray, shape (S, N, n_u)
    seq : ndarray of int, shape (S,)
        Each sender's update counter.
    """

    group: tuple[str, ...]
    rows: Index
    t0: float
    dt: float
    controls: Array
    seq: NDArray[np.int64]

    @property
    def senders(self) -> tuple[str, ...]:
        """Names of the senders, in row order."""
        g = self.group
        return tuple(g[int(i)] for i in self.rows)

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    def messages(self) -> tuple[AssumedControl, ...]:
        """The per-vehicle messages this block stands for."""
        g, t0, dt = self.group, self.t0, self.dt
        return tuple(
            AssumedControl(g[int(i)], t0, dt, c, int(s))
            for i, c, s in zip(self.rows, self.controls, self.seq)
        )


@runtime_checkable
class BlockController(Protocol):
    """A controller the simulator can drive with arrays (see the module docstring).

    Its members are its ``vehicles``; each may plan or not at an update on its own
    (the schedule and outages are per vehicle, as for one controller per vehicle).
    """

    vehicles: tuple[str, ...]

    def block_request(self) -> BlockRequest:
        """The measurements of every member."""
        ...

    def block_links(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """``(receivers, senders)``: one network link per pair (receiver listens to sender).

        Every receiver is a member; a member may have several links. The links of one
        member are in the order its own controller lists its neighbours.
        """
        ...

    def plan_block(self, t: float, rows: Index, measured: Array, assumed: Array) -> Plan:
        """Plan for the members ``rows`` at ``t``.

        Parameters
        ----------
        rows : ndarray of int
            Members that plan (indices into ``vehicles``, increasing).
        measured : ndarray, shape (len(rows), ...)
            Their rows of the :class:`BlockRequest` (all its measurements, side by side).
        assumed : ndarray, shape (n_links, N, n_u)
            The assumed controls on every link of the members ``rows`` (as delivered by
            the network, shifted to ``t``), in the order of :meth:`block_links`.

        Returns
        -------
        Plan
            For the vehicles ``rows``; its ``block`` holds the outgoing messages.
        """
        ...

    def reset_rows(self, rows: Index) -> None:
        """Members ``rows`` forget their past (a restarted process)."""
        ...


__all__ = ["BlockController", "BlockRequest", "MessageBlock"]
