"""analysis.metrics: E2a (RMS by the trapezoid rule), Ema (final-window max), max_abs, performance_indices.

Every expected value is computed by hand from a synthetic signal: whole
periods of a sinusoid (where the trapezoid rule is exact), a ramp (where the
trapezoid error h^2 T / 6 of the integral of t^2 is known in closed form),
and piecewise-linear signals for the window maxima.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import phrikit as pk
from phrikit.analysis import e2a, e2a_control, e2a_error, ema, max_abs, performance_indices
from phrikit.errors import ParameterError


@pytest.mark.parametrize(("A", "w", "periods"), [(1.0, 1.0, 3), (0.2, 2 * np.pi, 5), (7.0, 3.0, 1)])
def test_e2a_of_sinusoid_over_whole_periods(A, w, periods):
    """RMS of A sin(w t) over whole periods is A / sqrt(2); the trapezoid rule is exact there."""
    T = periods * 2 * np.pi / w
    t = np.linspace(0.0, T, 1001)
    y = np.stack([A * np.sin(w * t), A * np.cos(w * t + 0.3)], axis=1)
    np.testing.assert_allclose(e2a(t, y), [A / np.sqrt(2)] * 2, rtol=1e-12)


def test_e2a_of_ramp_uses_trapezoid_rule():
    """y = t on [0, T] with step h: trapezoid gives int t^2 = T^3 / 3 + h^2 T / 6, so
    E2a = sqrt(T^2 / 3 + h^2 / 6) (a rectangle rule would give a different, O(h) error)."""
    T, n = 4.0, 41
    h = T / (n - 1)
    t = np.linspace(0.0, T, n)
    np.testing.assert_allclose(e2a(t, t), np.sqrt(T**2 / 3 + h**2 / 6), rtol=1e-13)
    # The time offset does not matter, only the duration.
    np.testing.assert_allclose(e2a(t + 10.0, t), np.sqrt(T**2 / 3 + h**2 / 6), rtol=1e-13)


def test_e2a_of_constant_and_non_uniform_grid():
    t = np.array([0.0, 0.1, 0.5, 2.0, 2.2])
    np.testing.assert_allclose(e2a(t, np.full((5, 2), -3.0)), [3.0, 3.0], rtol=1e-14)
    # Piecewise linear y on a non-uniform grid: trapezoid of y^2 by hand.
    y = np.array([0.0, 1.0, 1.0, 0.0, 2.0])
    integral = 0.1 * (0 + 1) / 2 + 0.4 * (1 + 1) / 2 + 1.5 * (1 + 0) / 2 + 0.2 * (0 + 4) / 2
    np.testing.assert_allclose(e2a(t, y), np.sqrt(integral / 2.2), rtol=1e-14)


def test_ema_over_final_window_of_ramp():
    """y = 10 - t on [0, 10]: max |y| over [8, 10] is 2 (at the window's first sample)."""
    t = np.linspace(0.0, 10.0, 1001)
    y = np.stack([10.0 - t, -(10.0 - t)], axis=1)
    np.testing.assert_allclose(ema(t, y), [2.0, 2.0], rtol=1e-12)
    np.testing.assert_allclose(ema(t, y, window=5.0), [5.0, 5.0], rtol=1e-12)
    np.testing.assert_allclose(max_abs(y), [10.0, 10.0])


def test_ema_ignores_peaks_before_the_window():
    t = np.linspace(0.0, 20.0, 2001)
    y = np.where(t < 17.99, 100.0, 0.0) + 0.5 * np.sin(t)  # a large early error, small late error
    expected = np.max(np.abs(0.5 * np.sin(t[t >= 18.0])))
    assert ema(t, y)[()] == pytest.approx(expected, rel=1e-14)
    assert max_abs(y) > 99.0


def test_max_abs_per_column():
    np.testing.assert_array_equal(max_abs([[1.0, -3.0], [-2.0, 2.0], [0.5, 0.0]]), [2.0, 3.0])


def _synthetic_result():
    t = np.linspace(0.0, 20.0, 2001)  # whole periods of sin(2 pi t / 4)
    w = 2 * np.pi / 4
    q_r = np.stack([np.sin(t), np.cos(t)], axis=1)
    e = np.stack([0.1 * np.sin(w * t), 0.02 * (1 - t / 20.0)], axis=1)
    U = np.stack([30.0 * np.cos(w * t), np.full_like(t, 1.5)], axis=1)
    return SimpleNamespace(t=t, q=q_r + e, q_r=q_r, U=U)


def test_performance_indices_hand_computed():
    res = _synthetic_result()
    idx = performance_indices(res)
    assert set(idx) == {"joint1", "joint2"}
    assert set(idx["joint1"]) == {"E2a_e", "Ema", "E2a_U", "max_e", "max_U"}
    h = 0.01
    j1, j2 = idx["joint1"], idx["joint2"]
    np.testing.assert_allclose(j1["E2a_e"], 0.1 / np.sqrt(2), rtol=1e-9)
    np.testing.assert_allclose(j1["E2a_U"], 30.0 / np.sqrt(2), rtol=1e-12)
    np.testing.assert_allclose(j1["Ema"], 0.1, rtol=1e-9)  # t = 19 is in [18, 20], sin(w 19) = -1
    np.testing.assert_allclose(j1["max_e"], 0.1, rtol=1e-9)
    np.testing.assert_allclose(j1["max_U"], 30.0, rtol=1e-14)
    # Joint 2: e = 0.02 (1 - t / 20), a ramp: E2a = 0.02 sqrt(1/3 + (h/20)^2 / 6), Ema = e(18) = 0.002.
    np.testing.assert_allclose(j2["E2a_e"], 0.02 * np.sqrt(1 / 3 + (h / 20) ** 2 / 6), rtol=1e-9)
    np.testing.assert_allclose(j2["Ema"], 0.002, rtol=1e-9)
    np.testing.assert_allclose(j2["max_e"], 0.02, rtol=1e-12)
    np.testing.assert_allclose(j2["E2a_U"], 1.5, rtol=1e-14)
    # Window length is honoured.
    np.testing.assert_allclose(performance_indices(res, window=10.0)["joint2"]["Ema"], 0.01, rtol=1e-9)
    np.testing.assert_allclose(e2a_error(res), [j1["E2a_e"], j2["E2a_e"]], rtol=1e-15)
    np.testing.assert_allclose(e2a_control(res), [j1["E2a_U"], j2["E2a_U"]], rtol=1e-15)


def test_result_metrics_method_is_performance_indices(robot, tracking_reference):
    res = pk.simulate(robot, pk.ARINNSE(), tracking_reference, q0=[0.0, 1.0], t_final=2.0)
    assert res.metrics() == performance_indices(res)
    assert res.metrics(window=0.5) == performance_indices(res, window=0.5)
    assert res.metrics(window=0.5)["joint1"]["Ema"] <= res.metrics()["joint1"]["Ema"]


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: e2a([0.0, 1.0, 0.5], [1.0, 2.0, 3.0]), "t"),
        (lambda: e2a([0.0], [1.0]), "t"),
        (lambda: e2a([0.0, 1.0, 2.0], [1.0, 2.0]), "y"),
        (lambda: ema([0.0, 1.0, 2.0], [1.0, 2.0, 3.0], window=0.0), "window"),
        (lambda: ema([0.0, 1.0, 2.0], [1.0, 2.0, 3.0], window=-1.0), "window"),
    ],
)
def test_metric_input_errors(call, field):
    with pytest.raises(ParameterError, match=rf"^{field} = ") as info:
        call()
    assert info.value.field == field
