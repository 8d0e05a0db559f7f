"""The one registry of controller families: names and controller types to :class:`~flotilla.families.Family`.

A family is found by its name (``"drhc"``) or by one of its controller types
(``controller.type = "centralized"`` belongs to ``"drhc"``). The built-in families
are listed here by module; other packages add theirs without editing flotilla,
either with an entry point in the group ``flotilla.families`` (its object: a
``Family`` instance, or a class made with no arguments) or by calling
:func:`register`.

This module sits below every other layer (it imports no flotilla module): the
scenario loader asks it for a family's checks, the metrics for a family's metrics,
:func:`flotilla.build.build` for its parts. A family module is imported the first
time it is looked up (a plugin lookup, as the entry points are).
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

#: entry point group of third-party families
GROUP = "flotilla.families"

#: the built-in families: "module:attribute" of each Family object
BUILTIN = (
    "flotilla.families.drhc:FAMILY",
    "flotilla.families.consensus:FAMILY",
    "flotilla.families.wheeled:FAMILY",
    "flotilla.families.fukushima:FAMILY",
)


class Registry:
    """Families by name; each family's controller types point to it.

    A registered object needs ``name`` (str) and ``controller_types`` (tuple of str);
    :class:`flotilla.families.Family` has everything else the loader, the builder and
    the metrics use.
    """

    def __init__(self) -> None:
        self._families: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._loaded = False

    def register(self, family: Any, replace: bool = False) -> Any:
        """Add a family (returned, so this works as a class decorator's last step).

        Parameters
        ----------
        family : Family
            Or a Family subclass, made with no arguments.
        replace : bool
            Replace a family of the same name (else a clash raises ``ValueError``).
        """
        if isinstance(family, type):
            family = family()
        name = str(family.name)
        types = tuple(family.controller_types) or (name,)
        self._load()
        if not replace:
            if name in self._families and self._families[name] is not family:
                raise ValueError(f"a family named {name!r} is already registered")
            for t in types:
                owner = self._types.get(t)
                if owner is not None and owner != name:
                    raise ValueError(f"controller type {t!r} already belongs to family {owner!r}")
        old = self._families.get(name)
        if old is not None:
            for t in tuple(old.controller_types) or (name,):
                self._types.pop(t, None)
        self._families[name] = family
        for t in types:
            self._types[t] = name
        return family

    def unregister(self, name: str) -> None:
        """Remove the family ``name`` (and its controller types); unknown names are ignored."""
        self._load()
        family = self._families.pop(name, None)
        if family is not None:
            for t in tuple(family.controller_types) or (name,):
                if self._types.get(t) == name:
                    del self._types[t]

    def get(self, key: str) -> Any:
        """The family named ``key``, or owning controller type ``key``.

        Raises
        ------
        KeyError
            With the known names in its message.
        """
        self._load()
        if key in self._families:
            return self._families[key]
        if key in self._types:
            return self._families[self._types[key]]
        raise KeyError(f"no controller family or type {key!r} (known types: {', '.join(self.types())})")

    def families(self) -> list[Any]:
        """Every registered family, built-ins first."""
        self._load()
        return list(self._families.values())

    def types(self) -> list[str]:
        """Every registered controller type."""
        self._load()
        return list(self._types)

    def _load(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        for target in BUILTIN:
            module, attr = target.split(":")
            self._add(getattr(importlib.import_module(module), attr))
        for ep in entry_points(group=GROUP):
            if ep.name in self._families:
                continue
            self._add(ep.load())

    def _add(self, family: Any) -> None:
        if isinstance(family, type):
            family = family()
        self._families[str(family.name)] = family
        for t in tuple(family.controller_types) or (family.name,):
            self._types[t] = str(family.name)


#: the registry every lookup in flotilla uses
REGISTRY = Registry()


def register(family: Any, replace: bool = False) -> Any:
    """Register a controller family (see :class:`Registry.register`)."""
    return REGISTRY.register(family, replace)


def unregister(name: str) -> None:
    """Remove a registered family (see :class:`Registry.unregister`)."""
    REGISTRY.unregister(name)


def get(key: str) -> Any:
    """The family of a name or a controller type (see :class:`Registry.get`)."""
    return REGISTRY.get(key)


def families() -> list[Any]:
    """Every registered family."""
    return REGISTRY.families()


def types() -> list[str]:
    """Every registered controller type."""
    return REGISTRY.types()


__all__ = ["BUILTIN", "GROUP", "REGISTRY", "Registry", "families", "get", "register", "types", "unregister"]
