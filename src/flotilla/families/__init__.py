"""Controller families: each turns a scenario into the parts of a run (see :mod:`flotilla.families.base`).

Built in: :mod:`~flotilla.families.drhc` (``drhc``, ``centralized``),
:mod:`~flotilla.families.consensus` (``consensus``), :mod:`~flotilla.families.wheeled`
(``fblin_mpc``, ``nmpc``) and :mod:`~flotilla.families.fukushima` (``fukushima``).
A family of your own: subclass :class:`Family`, then :func:`register` it (or name it
in an entry point of the group ``flotilla.families``); see ``docs/extending.md``.
"""

from flotilla.families.base import Family, FleetParts, make_meta
from flotilla.registry import families, get, register, types, unregister

__all__ = ["Family", "FleetParts", "families", "get", "make_meta", "register", "types", "unregister"]
