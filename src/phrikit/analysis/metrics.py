"""Performance indices of the paper's Section 4.1 (docs/model.md section 6), per joint.

    E2a[e] = sqrt( (1/Tf) integral_0^Tf e(t)^2 dt )    RMS tracking error, rad
    Ema    = max over [Tf - 2, Tf] of |e(t)|           final accuracy, rad
    E2a[U] = sqrt( (1/Tf) integral_0^Tf U(t)^2 dt )    RMS control effort, N m

with ``e = q - q_r``. Integrals use the trapezoid rule on the samples. All
functions are pure, work on NumPy arrays, and take either arrays or a result
object (anything with ``t``, ``q``, ``q_r`` and ``U`` attributes).
"""

from __future__ import annotations

import numpy as np

from phrikit.errors import ParameterError

__all__ = ["e2a", "e2a_control", "e2a_error", "ema", "max_abs", "performance_indices"]


def _time_series(t, y, name: str):
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ParameterError("t", f"<array of shape {t.shape}>", "a 1-D time grid with >= 2 samples")
    if y.shape[0] != t.size:
        raise ParameterError(name, f"<array of shape {y.shape}>", f"first axis of length {t.size}")
    if np.any(np.diff(t) <= 0):
        raise ParameterError("t", "<non-increasing grid>", "strictly increasing times")
    return t, y


def e2a(t, y) -> np.ndarray:
    """RMS of ``y`` over ``[t[0], t[-1]]`` by the trapezoid rule, per column."""
    t, y = _time_series(t, y, "y")
    duration = t[-1] - t[0]
    return np.sqrt(np.trapezoid(y**2, t, axis=0) / duration)


def ema(t, y, window: float = 2.0) -> np.ndarray:
    """Max of ``|y|`` over the final ``window`` seconds ``[t[-1] - window, t[-1]]``."""
    t, y = _time_series(t, y, "y")
    if not window > 0:
        raise ParameterError("window", window, "a duration > 0 s")
    mask = t >= t[-1] - window - 1e-9 * max(1.0, abs(t[-1]))
    return np.max(np.abs(y[mask]), axis=0)


def max_abs(y) -> np.ndarray:
    """Max of ``|y|`` over all samples, per column."""
    return np.max(np.abs(np.asarray(y, dtype=float)), axis=0)


def e2a_error(result) -> np.ndarray:
    """``E2a[e]`` of a result, rad, per joint."""
    return e2a(result.t, result.q - result.q_r)


def e2a_control(result) -> np.ndarray:
    """``E2a[U]`` of a result, N m, per joint."""
    return e2a(result.t, result.U)


def performance_indices(result, window: float = 2.0) -> dict[str, dict[str, float]]:
    """All indices of a result: ``{"joint1": {"E2a_e", "Ema", "E2a_U", "max_e", "max_U"}, ...}``."""
    e = result.q - result.q_r
    rows = {
        "E2a_e": e2a(result.t, e),
        "Ema": ema(result.t, e, window),
        "E2a_U": e2a(result.t, result.U),
        "max_e": max_abs(e),
        "max_U": max_abs(result.U),
    }
    n = e.shape[1]
    return {f"joint{j + 1}": {k: float(val[j]) for k, val in rows.items()} for j in range(n)}
