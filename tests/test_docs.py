"""Public API is documented, and the examples in docstrings run."""

from __future__ import annotations

import doctest
import importlib
import inspect
import pkgutil

import pytest

import flotilla

MODULES = sorted(
    m.name
    for m in pkgutil.walk_packages(flotilla.__path__, "flotilla.")
    if not m.name.endswith("__main__")
)


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name: str) -> None:
    mod = importlib.import_module(name)
    result = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0


@pytest.mark.parametrize(
    "package",
    [
        "flotilla.models",
        "flotilla.formation",
        "flotilla.solvers",
        "flotilla.control",
        "flotilla.sim",
        "flotilla.families",
        "flotilla.bench",
    ],
)
def test_every_public_name_has_a_docstring(package: str) -> None:
    mod = importlib.import_module(package)
    for name in mod.__all__:
        obj = getattr(mod, name)
        assert inspect.getdoc(obj), f"{package}.{name} has no docstring"
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_") or not callable(member):
                    continue
                assert inspect.getdoc(getattr(obj, attr)), (
                    f"{package}.{name}.{attr} has no docstring"
                )
