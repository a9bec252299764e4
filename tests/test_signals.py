"""Signals of time: values and exact derivatives, the paper's trajectories, force pulses.

Derivatives are checked against ``jax.jacfwd`` of ``value`` (an independent
differentiation of the same function) and against closed forms.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from conftest import L1, L2
from phrikit.errors import ParameterError

TIMES = np.linspace(0.0, 12.0, 7)


def _autodiff_derivatives(signal, times):
    """Value, first and second derivative of ``signal.value`` by forward-mode autodiff, batched over times."""
    value = signal.value
    d1 = jax.jacfwd(value)
    d2 = jax.jacfwd(d1)
    t = jnp.asarray(times, dtype=jnp.float64)
    return tuple(np.asarray(jax.jit(jax.vmap(f))(t)) for f in (value, d1, d2))


SIGNALS = {
    "sinusoid": pk.Sinusoid(amplitude=[0.5, 2.0], omega=[1.0, 3.0], phase=[0.1, -0.4], offset=[1.0, -1.0]),
    "paper-tracking": pk.paper_tracking_trajectory(),
    "polynomial": pk.Polynomial([[1.0, -2.0, 0.5, 0.1], [0.0, 0.0, 0.0, -0.02]]),
    "paper-hri-path": pk.paper_hri_path(),
    "minimum-jerk": pk.minimum_jerk([0.1, 0.2], [0.3, -0.1], 12.0),
    "constant": pk.Constant([0.3, -0.2]),
    "function": pk.FunctionSignal(lambda t: jnp.stack([jnp.sin(t) ** 2, jnp.exp(-0.1 * t)]), dim=2),
}


@pytest.mark.parametrize("name", list(SIGNALS))
def test_derivatives_match_autodiff_of_value(name):
    signal = SIGNALS[name]
    pos, vel, acc = (np.asarray(a) for a in jax.vmap(signal.derivatives)(jnp.asarray(TIMES)))
    v0, v1, v2 = _autodiff_derivatives(signal, TIMES)
    assert pos.shape == vel.shape == acc.shape == (TIMES.size, signal.dim)
    np.testing.assert_allclose(pos, v0, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(vel, v1, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(acc, v2, rtol=1e-12, atol=1e-14)


def test_paper_tracking_trajectory_is_sin_cos():
    signal = pk.paper_tracking_trajectory()
    assert signal.dim == 2
    for t in TIMES:
        pos, vel, acc = signal.derivatives(t)
        np.testing.assert_allclose(pos, [np.sin(t), np.cos(t)], atol=1e-15)
        np.testing.assert_allclose(vel, [np.cos(t), -np.sin(t)], atol=1e-15)
        np.testing.assert_allclose(acc, [-np.sin(t), -np.cos(t)], atol=1e-15)


def test_sinusoid_closed_form():
    s = SIGNALS["sinusoid"]
    a, w, ph, off = np.array([0.5, 2.0]), np.array([1.0, 3.0]), np.array([0.1, -0.4]), np.array([1.0, -1.0])
    t = 2.3
    pos, vel, acc = s.derivatives(t)
    np.testing.assert_allclose(pos, off + a * np.sin(w * t + ph), rtol=1e-14)
    np.testing.assert_allclose(vel, a * w * np.cos(w * t + ph), rtol=1e-14)
    np.testing.assert_allclose(acc, -a * w**2 * np.sin(w * t + ph), rtol=1e-14)


def test_sinusoid_broadcasts_scalars_to_dim():
    s = pk.Sinusoid(amplitude=10.0, omega=1.0, dim=2)
    assert s.dim == 2
    np.testing.assert_allclose(s.value(0.5), 10 * np.sin(0.5) * np.ones(2), rtol=1e-15)


def test_polynomial_closed_form():
    s = SIGNALS["polynomial"]
    t = 1.7
    pos, vel, acc = s.derivatives(t)
    np.testing.assert_allclose(pos, [1 - 2 * t + 0.5 * t**2 + 0.1 * t**3, -0.02 * t**3], rtol=1e-14)
    np.testing.assert_allclose(vel, [-2 + t + 0.3 * t**2, -0.06 * t**2], rtol=1e-14)
    np.testing.assert_allclose(acc, [1 + 0.6 * t, -0.12 * t], rtol=1e-14)


@pytest.mark.parametrize("coefficients", [[[0.3], [0.4]], [[0.3, 1.0], [0.4, -1.0]]], ids=["degree0", "degree1"])
def test_low_degree_polynomials(coefficients):
    s = pk.Polynomial(coefficients)
    c = np.asarray(coefficients)
    pos, vel, acc = s.derivatives(2.0)
    np.testing.assert_allclose(pos, c[:, 0] + (2.0 * c[:, 1] if c.shape[1] > 1 else 0.0))
    np.testing.assert_allclose(vel, c[:, 1] if c.shape[1] > 1 else 0.0)
    np.testing.assert_array_equal(acc, np.zeros(2))


def test_minimum_jerk_boundary_conditions():
    start, goal, T = np.array([0.1, 0.2]), np.array([0.3, -0.1]), 12.0
    s = pk.minimum_jerk(start, goal, T)
    p0, v0, a0 = s.derivatives(0.0)
    p1, v1, a1 = s.derivatives(T)
    np.testing.assert_allclose(p0, start, atol=1e-15)
    np.testing.assert_allclose(p1, goal, atol=1e-14)
    for d in (v0, a0, v1, a1):
        np.testing.assert_allclose(d, 0.0, atol=1e-14)
    # Symmetric profile: halfway in time is halfway in space.
    np.testing.assert_allclose(s.value(T / 2), (start + goal) / 2, atol=1e-14)


def test_paper_hri_path_starts_at_rest_on_the_arm():
    """docs/model.md section 8: with l1 = 0.26, l2 = 0.286, Psi([0.5, 0.9]) = x_d(0) to 2e-5 m."""
    s = pk.paper_hri_path()
    p0, v0, a0 = s.derivatives(0.0)
    np.testing.assert_array_equal(np.asarray(p0), [0.2768, 0.4065])
    np.testing.assert_array_equal(np.asarray(v0), [0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(a0), [0.0, 0.0])
    arm = pk.TwoLinkArm(l1=L1, l2=L2)
    assert np.max(np.abs(np.asarray(arm.forward_kinematics(jnp.array([0.5, 0.9]))) - p0)) < 2e-5
    # docs/model.md section 7: x_d1(t) = 0.2768 - 1.4795e-5 t^3 + 7.3975e-7 t^4 - 9.8634e-9 t^5.
    t = 30.0
    expected = 0.2768 - 1.4795e-5 * t**3 + 7.3975e-7 * t**4 - 9.8634e-9 * t**5
    np.testing.assert_allclose(float(s.value(t)[0]), expected, rtol=1e-13)


def test_constant_has_zero_derivatives():
    s = pk.Constant([0.3, -0.2])
    pos, vel, acc = s.derivatives(5.0)
    np.testing.assert_array_equal(np.asarray(pos), [0.3, -0.2])
    np.testing.assert_array_equal(np.asarray(vel), [0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(acc), [0.0, 0.0])


def test_constant_pulse_window_is_half_open():
    s = pk.ConstantPulse([1.5, -0.5], 1.0, 2.0)
    assert s.dim == 2
    np.testing.assert_array_equal(np.asarray(s.value(0.999)), [0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(s.value(1.0)), [1.5, -0.5])
    np.testing.assert_array_equal(np.asarray(s.value(1.999)), [1.5, -0.5])
    np.testing.assert_array_equal(np.asarray(s.value(2.0)), [0.0, 0.0])


def test_half_sine_pulse_shape_and_derivatives():
    a, t0, t1 = np.array([0.05, 0.0]), 10.0, 15.0
    s = pk.HalfSinePulse(a, t0, t1)
    w = np.pi / (t1 - t0)
    for t in (10.5, 12.5, 14.0):
        pos, vel, acc = s.derivatives(t)
        np.testing.assert_allclose(pos, a * np.sin(w * (t - t0)), atol=1e-16)
        np.testing.assert_allclose(vel, a * w * np.cos(w * (t - t0)), atol=1e-16)
        np.testing.assert_allclose(acc, -a * w**2 * np.sin(w * (t - t0)), atol=1e-16)
    np.testing.assert_allclose(float(s.value(12.5)[0]), 0.05, rtol=1e-15)
    for t in (9.0, 15.0, 20.0):
        assert np.all(np.asarray(s.value(t)) == 0.0)
    # Continuous at both edges.
    assert np.max(np.abs(np.asarray(s.value(t0 + 1e-9)))) < 1e-10
    assert np.max(np.abs(np.asarray(s.value(t1 - 1e-9)))) < 1e-10


def test_signals_are_traceable_under_jit():
    s = pk.minimum_jerk([0.0, 0.0], [1.0, 2.0], 4.0)
    f = jax.jit(lambda sig, t: sig.value(t))
    np.testing.assert_allclose(np.asarray(f(s, 1.0)), np.asarray(s.value(1.0)), rtol=1e-15)


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: pk.Polynomial([1.0, 2.0]), "coefficients"),
        (lambda: pk.Polynomial([[1.0, np.nan]]), "coefficients"),
        (lambda: pk.Polynomial([[1.0, 2.0], [1.0]]), "coefficients"),  # ragged rows
        (lambda: pk.Polynomial([["0.2", 1.0]]), "coefficients"),
        (lambda: pk.Sinusoid(amplitude="10"), "amplitude"),
        (lambda: pk.Sinusoid(amplitude=[10.0, True]), "amplitude"),
        (lambda: pk.Sinusoid(amplitude=[1.0, 2.0], omega=-1.0), "omega"),
        (lambda: pk.Constant([[1.0]]), "level"),
        (lambda: pk.ConstantPulse([1.0, 0.0], 2.0, 1.0), "t_end"),
        (lambda: pk.HalfSinePulse([1.0, 0.0], -1.0, 1.0), "t_start"),
        (lambda: pk.minimum_jerk([0.0, 0.0], [1.0, 1.0], 0.0), "duration"),
        (lambda: pk.minimum_jerk([0.0, 0.0], [1.0, 1.0, 1.0], 1.0), "goal"),
        (lambda: pk.FunctionSignal(lambda t: jnp.stack([t, t, t]), dim=2), "fn"),
        (lambda: pk.FunctionSignal(3.0, dim=1), "fn"),
    ],
)
def test_bad_signal_parameters_raise_parameter_error(make, field):
    with pytest.raises(ParameterError, match=rf"^{field} = ") as info:
        make()
    assert info.value.field == field
