"""Shared fixtures and helpers for the test suite."""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from runtime_helpers import kill_naming


def has(module: str) -> bool:
    """True when an optional dependency is importable."""
    return importlib.util.find_spec(module) is not None


requires_casadi = pytest.mark.skipif(not has("casadi"), reason="casadi not installed")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def workdir(tmp_path: Path) -> Iterator[Path]:
    """The ``--out`` of one ``flotilla agents`` run (not created yet), in a folder of its own.

    At the end every process whose command line names that folder (launcher, plant,
    agents, also of a live folder beside ``--out``) is killed.
    """
    try:
        yield tmp_path / "run"
    finally:
        kill_naming(str(tmp_path))
