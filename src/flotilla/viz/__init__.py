"""Figures (matplotlib). Reads results; nothing else imports this package."""

from flotilla.viz.figures import run_figures, save_figure

__all__ = ["run_figures", "save_figure"]
