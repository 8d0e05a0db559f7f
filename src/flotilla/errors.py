"""Exceptions raised by flotilla.

Every error a user can provoke with bad input is a :class:`ScenarioError`
(a ``ValueError``); the command line prints its one-line message and exits
with status 2.
"""

from __future__ import annotations


class FlotillaError(Exception):
    """Base class of flotilla's own exceptions."""


class ScenarioError(FlotillaError, ValueError):
    """A scenario (file, ``--set`` override or Python object) is invalid.

    Parameters
    ----------
    key : str
        Dotted path of the offending key, e.g. ``"controller.horizon"``.
    message : str
        What is wrong with it.
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.message = message
        super().__init__(f"{key}: {message}" if key else message)


class SolverError(FlotillaError, RuntimeError):
    """A solver backend is missing or was used outside its capabilities."""
