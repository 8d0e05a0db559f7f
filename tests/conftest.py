"""Shared fixtures and helpers for the test suite."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest


def has(module: str) -> bool:
    """True when an optional dependency is importable."""
    return importlib.util.find_spec(module) is not None


requires_casadi = pytest.mark.skipif(not has("casadi"), reason="casadi not installed")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
