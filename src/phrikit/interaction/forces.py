"""Human force profiles and joint disturbances (docs/model.md sections 2 and 8).

Sign convention (docs/model.md section 2): ``F_h`` is the force of the human on the
end-effector, N. The plant (3) sees ``tau_f = J^T F_r`` with ``F_r = -F_h``
the force the robot exerts on the human, so a push adds ``J^T F_h`` to the
joint torques. The disturbance ``f_d(t)`` (N m) enters (3) on the left-hand
side: ``M qddot + C qdot + G + f_d = tau - tau_f``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._math import sincos
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.interaction.operators import Operator
from phrikit.trajectories.signals import Constant, Signal, Sinusoid

__all__ = ["FORCE_PROFILES", "ConstantPulse", "HalfSinePulse", "HalfSinePulses", "Interaction"]


class _Window(Signal):
    """Shared fields of force profiles active on ``[t_start, t_end)``."""

    amplitude: jax.Array
    t_start: jax.Array
    t_end: jax.Array
    PARAMETERS: ClassVar = (
        Parameter("amplitude", "N", description="force while active", kind="vector"),
        Parameter("t_start", "s", description="start of the push", ge=0),
        Parameter("t_end", "s", description="end of the push", ge=0),
    )

    def __init__(self, amplitude, t_start: float, t_end: float):
        self.amplitude = v.vector("amplitude", amplitude)
        self.t_start = v.scalar("t_start", t_start, nonnegative=True)
        self.t_end = v.scalar("t_end", t_end)
        if not v.is_traced(t_end) and not float(self.t_end) > float(self.t_start):
            raise ParameterError("t_end", t_end, f"a time > t_start = {float(self.t_start)} s")

    @property
    def dim(self) -> int:
        return self.amplitude.shape[-1]

    def _active(self, t):
        return (t >= self.t_start) & (t < self.t_end)


class ConstantPulse(_Window):
    """``F(t) = amplitude`` on ``[t_start, t_end)``, zero elsewhere (N)."""

    def value(self, t):
        return jnp.where(self._active(t), self.amplitude, 0.0)

    def derivatives(self, t):
        zero = jnp.zeros_like(self.amplitude)
        return self.value(t), zero, zero


class HalfSinePulse(_Window):
    """``F(t) = amplitude sin(pi (t - t_start) / (t_end - t_start))`` on the window (N).

    Continuous at both edges, which keeps RK4 at its order; docs/model.md's
    Section 4.2 push is ``HalfSinePulse([0.05, 0], 10, 15)``.
    """

    def value(self, t):
        return self.derivatives(t)[0]

    def derivatives(self, t):
        w = jnp.pi / (self.t_end - self.t_start)
        arg = w * (t - self.t_start)
        on = self._active(t)
        a = self.amplitude
        s, c = sincos(arg)
        return (
            jnp.where(on, a * s, 0.0),
            jnp.where(on, a * w * c, 0.0),
            jnp.where(on, -a * w**2 * s, 0.0),
        )


class HalfSinePulses(Signal):
    """A sequence of half-sine pulses: the sum of ``HalfSinePulse(amplitudes[i], t_starts[i], t_ends[i])`` (N).

    A scripted push that rises above and falls below thresholds several times (the
    takeover experiment, docs/model.md section 13). Each pulse is continuous at its
    edges; windows may touch or overlap (the pulses then add).

    Parameters
    ----------
    amplitudes : array_like
        Peak force of each pulse, N, shape ``(k, dim)``.
    t_starts, t_ends : array_like
        Start and end of each pulse's window, s, length ``k``; ``t_ends[i] > t_starts[i] >= 0``.
    """

    amplitudes: jax.Array
    t_starts: jax.Array
    t_ends: jax.Array
    PARAMETERS: ClassVar = (
        Parameter("amplitudes", "N", description="peak force of each pulse", kind="vectors"),
        Parameter("t_starts", "s", description="start of each pulse", kind="per_pulse", ge=0),
        Parameter("t_ends", "s", description="end of each pulse", kind="per_pulse", ge=0),
    )

    def __init__(self, amplitudes, t_starts, t_ends):
        a = v.np_array("amplitudes", amplitudes)
        if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
            raise ParameterError("amplitudes", amplitudes, "a non-empty list of force vectors (one per pulse), N")
        k = a.shape[0]
        starts = v.np_vector("t_starts", t_starts, k)
        ends = v.np_vector("t_ends", t_ends, k)
        for i, (start, end) in enumerate(zip(starts, ends, strict=True)):
            if not start >= 0:
                raise ParameterError(f"t_starts[{i}]", float(start), "a time >= 0 s")
            if not end > start:
                raise ParameterError(f"t_ends[{i}]", float(end), f"a time > t_starts[{i}] = {float(start):g} s")
        self.amplitudes, self.t_starts, self.t_ends = (jnp.asarray(x) for x in (a, starts, ends))

    @property
    def dim(self) -> int:
        return self.amplitudes.shape[-1]

    def value(self, t):
        return self.derivatives(t)[0]

    def derivatives(self, t):
        w = jnp.pi / (self.t_ends - self.t_starts)
        on = (t >= self.t_starts) & (t < self.t_ends)
        s, c = sincos(w * (t - self.t_starts))
        gains = (jnp.where(on, s, 0.0), jnp.where(on, w * c, 0.0), jnp.where(on, -(w**2) * s, 0.0))
        return tuple(g @ self.amplitudes for g in gains)


#: The force profiles an experiment file names by ``type:`` (the human force, the joint disturbance, an
#: operator's intent offset), each with its ``PARAMETERS``: the schema's force sections are generated from it.
FORCE_PROFILES: dict[str, Callable[..., Signal]] = {
    "half_sine_pulse": HalfSinePulse, "constant_pulse": ConstantPulse, "half_sine_pulses": HalfSinePulses,
    "sinusoid": Sinusoid, "constant": Constant,
}


class Interaction(eqx.Module):
    """What acts on the robot besides its actuators.

    Parameters
    ----------
    disturbance : Signal, optional
        Joint disturbance ``f_d(t)`` (N m), shape ``(n_joints,)``; default none.
    human_force : Signal, optional
        Human force on the end-effector ``F_h(t)`` (N), shape ``(task_dim,)``;
        default none.
    operator : Operator, optional
        A simulated operator (:class:`~phrikit.interaction.operators.ImpedanceOperator`)
        whose force comes out of the coupled state instead of a scripted
        ``human_force``; the two exclude each other. Default none.
    """

    disturbance: Signal | None = None
    human_force: Signal | None = None
    operator: Operator | None = None

    def __check_init__(self):
        for name in ("disturbance", "human_force"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, Signal):
                raise ParameterError(name, value, "a phrikit Signal (e.g. Sinusoid, HalfSinePulse) or None")
        if self.operator is not None:
            if not isinstance(self.operator, Operator):
                raise ParameterError("operator", self.operator, "a phrikit Operator (e.g. ImpedanceOperator) or None")
            if self.human_force is not None:
                raise ParameterError(
                    "operator", type(self.operator).__name__,
                    "None when human_force is given (the operator's force replaces the scripted one: give one)",
                )

    @property
    def has_force(self) -> bool:
        """Whether anything pushes on the end-effector (a scripted force or an operator)."""
        return self.human_force is not None or self.operator is not None

    def joint_disturbance(self, t, n: int):
        if self.disturbance is None:
            return jnp.zeros(n)
        return self.disturbance.value(t)

    def force(self, t, m: int):
        if self.human_force is None:
            return jnp.zeros(m)
        return self.human_force.value(t)

