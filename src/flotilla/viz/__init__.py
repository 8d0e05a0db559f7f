"""Figures (matplotlib), animations, and the Foxglove and ROS 2 topics of a run. Reads results.

``run_figures`` and ``save_figure`` are imported on first use, so that the topics
(:mod:`flotilla.viz.topics`, used while a run goes by ``--live``) do not import matplotlib.
"""

from typing import Any

__all__ = ["run_figures", "save_figure"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from flotilla.viz import figures

        return getattr(figures, name)
    raise AttributeError(f"module 'flotilla.viz' has no attribute {name!r}")
