"""The arithmetic sin/cos/exp of phrikit._fastmath agree with the C library to 2 ulp."""

import jax
import numpy as np
import pytest

import phrikit  # noqa: F401  (enables float64)
from phrikit import _fastmath as fm


def _ulp_error(got, want):
    got, want = np.asarray(got), np.asarray(want)
    return np.max(np.abs(got - want) / np.spacing(np.maximum(np.abs(want), np.finfo(float).tiny)))


@pytest.mark.parametrize("scale", [1.0, 10.0, 1e3, 1e6])
def test_sincos_within_two_ulp(scale):
    x = np.random.default_rng(1).uniform(-scale, scale, 100_000)
    s, c = jax.jit(fm.sincos)(x)
    # Near a zero of sin/cos the relative ulp blows up; bound those by an absolute 2^-53.
    far = (np.abs(np.sin(x)) > 1e-8) & (np.abs(np.cos(x)) > 1e-8)
    assert _ulp_error(np.asarray(s)[far], np.sin(x)[far]) <= 2
    assert _ulp_error(np.asarray(c)[far], np.cos(x)[far]) <= 2
    assert np.max(np.abs(np.asarray(s) - np.sin(x))) <= 2.3e-16
    assert np.max(np.abs(np.asarray(c) - np.cos(x))) <= 2.3e-16


def test_sincos_exact_points_and_quadrants():
    x = np.array([0.0, np.pi / 2, np.pi, 3 * np.pi / 2, -np.pi / 2, 2 * np.pi, 1e-300, -0.0])
    s, c = fm.sincos(x)
    np.testing.assert_allclose(s, np.sin(x), atol=3e-16, rtol=0)
    np.testing.assert_allclose(c, np.cos(x), atol=3e-16, rtol=0)
    assert fm.sin(1.0) == pytest.approx(np.sin(1.0), rel=3e-16)
    assert fm.cos(1.0) == pytest.approx(np.cos(1.0), rel=3e-16)


@pytest.mark.parametrize(("lo", "hi"), [(-1.0, 1.0), (-50.0, 50.0), (-708.0, 709.0)])
def test_exp_within_one_ulp(lo, hi):
    x = np.random.default_rng(2).uniform(lo, hi, 100_000)
    assert _ulp_error(jax.jit(fm.exp)(x), np.exp(x)) <= 1


def test_exp_underflow_and_zero():
    assert float(fm.exp(-1000.0)) == 0.0
    assert float(fm.exp(0.0)) == 1.0
    assert np.isfinite(float(fm.exp(709.0)))


def test_gradients_match_library_functions():
    # Controllers are differentiated in tests and by users (jax.grad through a run).
    for f, ref in ((fm.sin, np.cos), (fm.exp, np.exp)):
        assert float(jax.grad(f)(0.7)) == pytest.approx(ref(0.7), rel=1e-14)
