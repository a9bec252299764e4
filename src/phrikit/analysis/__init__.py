"""Metrics and plots computed from results; nothing here runs a simulation."""

from phrikit.analysis.metrics import (
    e2a,
    e2a_control,
    e2a_error,
    ema,
    max_abs,
    performance_indices,
)

__all__ = ["e2a", "e2a_control", "e2a_error", "ema", "max_abs", "performance_indices"]
