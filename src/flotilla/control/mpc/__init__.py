"""Shared pieces of the linear MPC families (condensing, prediction, state limits)."""
