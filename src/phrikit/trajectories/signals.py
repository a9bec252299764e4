"""Vector-valued signals of time with exact first and second derivatives.

A :class:`Signal` is a pytree (an ``equinox.Module``), so its parameters are
traced by ``jit`` and can be batched by ``vmap``. Units are those of the
quantity the signal stands for (rad for joint trajectories, m for Cartesian
paths, N m for joint disturbances, N for forces); time is in s.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit._math import sincos
from phrikit._validation import Parameter
from phrikit.errors import ParameterError

__all__ = [
    "SIGNALS",
    "Constant",
    "FunctionSignal",
    "Polynomial",
    "Signal",
    "Sinusoid",
    "minimum_jerk",
    "paper_hri_path",
    "paper_tracking_trajectory",
]


class Signal(eqx.Module):
    """Interface of a signal ``s(t)`` in R^dim."""

    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """Length of the signal's value."""

    @abc.abstractmethod
    def value(self, t):
        """Value at time ``t`` (s), shape ``(dim,)``."""

    @abc.abstractmethod
    def derivatives(self, t):
        """``(s, ds/dt, d2s/dt2)`` at time ``t``, each of shape ``(dim,)``."""


class Sinusoid(Signal):
    """``s(t) = offset + amplitude * sin(omega t + phase)``, element-wise.

    The paper's Section 4.1 trajectory ``q_d = [sin t, cos t]`` is
    ``Sinusoid(amplitude=1, omega=1, phase=[0, pi/2])``; its Section 4.2
    disturbance ``d(t) = 10 sin t [1, 1]`` is ``Sinusoid(amplitude=10, omega=1)``
    with ``dim=2``.
    """

    amplitude: jax.Array
    omega: jax.Array
    phase: jax.Array
    offset: jax.Array
    PARAMETERS: ClassVar = (
        Parameter("amplitude", "", description="amplitude, in the signal's unit", kind="vector"),
        Parameter("omega", "rad/s", description="angular frequency", kind="vector", ge=0),
        Parameter("phase", "rad", description="phase", kind="vector"),
        Parameter("offset", "", description="offset, in the signal's unit", kind="vector"),
    )

    def __init__(self, amplitude=1.0, omega=1.0, phase=0.0, offset=0.0, *, dim: int | None = None):
        sizes = {np.size(a) for a in (amplitude, omega, phase, offset)} - {1}
        if dim is None:
            dim = sizes.pop() if sizes else 1
        self.amplitude = v.vector("amplitude", amplitude, dim)
        self.omega = v.vector("omega", omega, dim, nonnegative=True)
        self.phase = v.vector("phase", phase, dim)
        self.offset = v.vector("offset", offset, dim)

    @property
    def dim(self) -> int:
        return self.amplitude.shape[-1]

    def value(self, t):
        return self.offset + self.amplitude * sincos(self.omega * t + self.phase)[0]

    def derivatives(self, t):
        s, c = sincos(self.omega * t + self.phase)
        a = self.amplitude
        return self.offset + a * s, a * self.omega * c, -a * self.omega**2 * s


class Polynomial(Signal):
    """``s_i(t) = sum_k coefficients[i, k] t^k`` (ascending powers).

    Used for the paper's minimum-jerk Cartesian path of Section 4.2.
    """

    coefficients: jax.Array
    PARAMETERS: ClassVar = (
        Parameter("coefficients", "", description="one row of ascending-power coefficients per coordinate",
                  kind="vectors"),
    )

    def __init__(self, coefficients):
        allowed = "a 2-D array of real numbers (dim, degree + 1), ascending powers, every row the same length"
        try:
            arr = v.np_array("coefficients", coefficients)
        except ParameterError as err:
            if "finite" in err.allowed:
                raise
            # Ragged rows: NumPy's own message speaks of an "inhomogeneous shape".
            raise ParameterError("coefficients", coefficients, allowed) from None
        if arr.ndim != 2 or arr.shape[1] < 1:
            raise ParameterError("coefficients", coefficients, allowed)
        self.coefficients = jnp.asarray(arr)

    @property
    def dim(self) -> int:
        return self.coefficients.shape[-2]

    def value(self, t):
        return self.derivatives(t)[0]

    def derivatives(self, t):
        c = self.coefficients
        deg = c.shape[-1] - 1
        k = jnp.arange(deg + 1, dtype=c.dtype)
        # Horner is not worth it for degree 5; powers keep the three sums aligned.
        powers = jnp.concatenate([jnp.ones(1, c.dtype), jnp.cumprod(jnp.full(deg, t, c.dtype))])
        pos = c @ powers
        vel = (c[..., 1:] * k[1:]) @ powers[:-1] if deg >= 1 else jnp.zeros(self.dim)
        acc = (c[..., 2:] * (k[2:] * (k[2:] - 1))) @ powers[:-2] if deg >= 2 else jnp.zeros(self.dim)
        return pos, vel, acc


class Constant(Signal):
    """A constant signal; ``Constant(jnp.zeros(2))`` is "no disturbance"."""

    level: jax.Array
    PARAMETERS: ClassVar = (Parameter("level", "", description="the value, in the signal's unit", kind="vector"),)

    def __init__(self, level):
        self.level = v.vector("level", level)

    @property
    def dim(self) -> int:
        return self.level.shape[-1]

    def value(self, t):
        return self.level

    def derivatives(self, t):
        zero = jnp.zeros_like(self.level)
        return self.level, zero, zero


class FunctionSignal(Signal):
    """Any JAX-traceable function ``fn(t) -> array (dim,)``; derivatives by autodiff.

    ``fn`` is a static part of the module: changing it recompiles, changing
    what it closes over does not need to.
    """

    fn: Callable = eqx.field(static=True)
    _dim: int = eqx.field(static=True)

    def __init__(self, fn: Callable, dim: int):
        if not callable(fn):
            raise ParameterError("fn", fn, "a callable fn(t) -> array of shape (dim,)")
        out = np.shape(jax.eval_shape(fn, jnp.zeros((), jnp.float64)))
        if out != (dim,):
            raise ParameterError("fn", fn, f"a function returning shape ({dim},), got {out}")
        self.fn = fn
        self._dim = int(dim)

    @property
    def dim(self) -> int:
        return self._dim

    def value(self, t):
        return jnp.asarray(self.fn(t), dtype=jnp.float64)

    def derivatives(self, t):
        def first(tt):
            return jax.jvp(self.value, (tt,), (jnp.ones_like(tt),))

        (pos, vel), (_, acc) = jax.jvp(first, (t,), (jnp.ones_like(t),))
        return pos, vel, acc


def paper_tracking_trajectory() -> Sinusoid:
    """Section 4.1 of Chen et al. (2025): ``q_d(t) = [sin t, cos t]`` rad."""
    return Sinusoid(amplitude=1.0, omega=1.0, phase=[0.0, np.pi / 2], dim=2)


# Section 4.2 of Chen et al. (2025), as printed (metres, seconds).
_PAPER_HRI_COEFFS = (
    (0.2768, 0.0, 0.0, -1.4795e-5, 7.3975e-7, -9.8634e-9),
    (0.4065, 0.0, 0.0, 2.1242e-5, -1.0621e-6, 1.4162e-8),
)


def paper_hri_path() -> Polynomial:
    """Section 4.2 of Chen et al. (2025): the minimum-jerk Cartesian path ``x_d(t)``, m."""
    return Polynomial(_PAPER_HRI_COEFFS)


def minimum_jerk(start, goal, duration: float) -> Polynomial:
    """Minimum-jerk move from ``start`` to ``goal`` (at rest at both ends) in ``duration`` s.

    ``s(t) = s0 + (s1 - s0)(10 tau^3 - 15 tau^4 + 6 tau^5)``, ``tau = t / T``;
    valid on ``[0, T]`` (the polynomial is not clamped beyond ``T``).
    """
    s0 = v.vector("start", start)
    s1 = v.vector("goal", goal, s0.shape[0])
    T = float(v.scalar("duration", duration, positive=True))
    d = np.asarray(s1 - s0)
    zeros = np.zeros_like(d)
    coeffs = np.stack(
        [np.asarray(s0), zeros, zeros, 10 * d / T**3, -15 * d / T**4, 6 * d / T**5], axis=1
    )
    return Polynomial(coeffs)


#: The parameters of :func:`minimum_jerk`, as a class declares its ``PARAMETERS``.
minimum_jerk.PARAMETERS = (
    Parameter("start", "", description="start point, in the signal's unit", kind="vector"),
    Parameter("goal", "", description="goal point, in the signal's unit", kind="vector"),
    Parameter("duration", "s", description="move duration", gt=0),
)

#: The signals an experiment file names by ``type:`` (trajectories, paths, the operator's intent), each
#: with its ``PARAMETERS``: the schema's signal sections are generated from this table.
SIGNALS: dict[str, Callable[..., Signal]] = {
    "sinusoid": Sinusoid, "polynomial": Polynomial, "minimum_jerk": minimum_jerk, "constant": Constant,
}
