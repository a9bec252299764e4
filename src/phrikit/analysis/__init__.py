"""Metrics and plots computed from results; nothing here runs a simulation.

:func:`plot_result` is imported on first use (PEP 562 ``__getattr__``), so
``import phrikit`` does not import matplotlib.
"""

from phrikit.analysis.metrics import (
    e2a,
    e2a_control,
    e2a_error,
    ema,
    max_abs,
    performance_indices,
)

__all__ = ["e2a", "e2a_control", "e2a_error", "ema", "max_abs", "performance_indices", "plot_result"]


def __getattr__(name: str):
    if name == "plot_result":
        from phrikit.analysis.plots import plot_result

        return plot_result
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
