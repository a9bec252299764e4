"""One control period at a time, as a real-time loop next to an arm runs it.

:class:`RealtimeLoop` holds no state: ``reset`` builds the loop state from
the first measurement, ``step`` maps ``(state, q, qdot, F_h)`` to the actuator
torque and the next state. Between samples the measurement is held (zero-order
hold) and the controller and outer-loop states advance by one forward-Euler
step of the period ``dt``, the usual discrete implementation of a
continuous-time law; as ``dt -> 0`` it converges to the law :func:`simulate`
integrates with RK4.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from phrikit import _validation as v
from phrikit.controllers.base import Controller
from phrikit.errors import ParameterError
from phrikit.interaction.admittance import ReferenceGenerator
from phrikit.robots.base import Robot
from phrikit.simulation.system import dual_loop, initial_states, interaction_torque

__all__ = ["LoopState", "RealtimeLoop"]


class LoopState(NamedTuple):
    """``t`` (s), controller state and outer-loop (admittance) state."""

    t: jax.Array
    controller: object
    outer: object


class RealtimeLoop(eqx.Module):
    """Sampled-data form of the dual loop.

    Parameters
    ----------
    robot : Robot
        Used for kinematics only (inverse kinematics, ``J^T F``), never for dynamics.
    controller : Controller
    reference : ReferenceGenerator
    dt : float
        Control period, s (e.g. 1e-3 for 1 kHz).
    """

    robot: Robot
    controller: Controller
    reference: ReferenceGenerator
    dt: jax.Array

    def __init__(self, robot: Robot, controller: Controller, reference: ReferenceGenerator, dt: float = 1e-3):
        if not isinstance(robot, Robot):
            raise ParameterError("robot", robot, "a phrikit Robot")
        if not isinstance(controller, Controller):
            raise ParameterError("controller", controller, "a phrikit Controller")
        if not isinstance(reference, ReferenceGenerator):
            raise ParameterError("reference", reference, "a phrikit ReferenceGenerator")
        reference.check(robot)
        self.robot, self.controller, self.reference = robot, controller, reference
        self.dt = v.scalar("dt", dt, positive=True)

    def reset(self, t0, q, qdot, human_force=None) -> LoopState:
        """Loop state at ``t0`` from the first measurement ``(q, qdot)``."""
        F_h = self._force(human_force)
        tau_f = interaction_torque(self.robot, q, F_h)
        ctrl, outer = initial_states(self.robot, self.controller, self.reference, t0, q, qdot, F_h, tau_f)
        return LoopState(jnp.asarray(t0, dtype=jnp.float64), ctrl, outer)

    def step(self, state: LoopState, q, qdot, human_force=None):
        """``(tau, next_state, margin)`` for one period; ``margin <= 0`` flags a bad reference."""
        F_h = self._force(human_force)
        c = dual_loop(
            self.robot, self.controller, self.reference, state.t, state.controller, state.outer, q, qdot, F_h,
            interaction_torque(self.robot, q, F_h),
        )
        dt = self.dt
        nxt = LoopState(
            state.t + dt,
            jax.tree.map(lambda x, dx: x + dt * dx, state.controller, c.d_controller),
            jax.tree.map(lambda x, dx: x + dt * dx, state.outer, c.d_outer),
        )
        return c.tau, nxt, c.margin

    def _force(self, human_force):
        if human_force is None:
            return jnp.zeros(self.robot.task_dim)
        return jnp.asarray(human_force, dtype=jnp.float64)

    def compile(self, q, qdot, human_force=None):
        """AOT-compiled flat-array ``(reset, step)``: the lowest call overhead from Python.

        ``reset(t0, q, qdot, F_h) -> x`` and ``step(x, q, qdot, F_h) -> (tau, x_next, margin)``
        where ``x`` is the loop state raveled into one float64 vector;
        :meth:`unflatten` turns it back into a :class:`LoopState`. ``step``
        hands the compiled program one packed input ``[q, qdot, F_h]`` and
        gets one packed output back, so a call moves two arrays across the
        Python/XLA boundary instead of seven; ``tau`` and ``x_next`` are NumPy
        views of that output.
        """
        q, qdot = jnp.asarray(q, jnp.float64), jnp.asarray(qdot, jnp.float64)
        F = self._force(human_force)
        _, unravel = ravel_pytree(self.reset(0.0, q, qdot, F))
        n, m = self.robot.n_joints, self.robot.task_dim

        def reset(t0, a, b, f):
            return ravel_pytree(self.reset(t0, a, b, f))[0]

        def packed_step(x, meas):
            tau, nxt, margin = self.step(unravel(x), meas[:n], meas[n : 2 * n], meas[2 * n :])
            return jnp.concatenate([tau, ravel_pytree(nxt)[0], margin[None]])

        x0 = reset(0.0, q, qdot, F)
        compiled_reset = jax.jit(reset).lower(0.0, q, qdot, F).compile()
        compiled_step = jax.jit(packed_step).lower(x0, jnp.zeros(2 * n + m)).compile()

        def step(x, a, b, f):
            out = np.asarray(compiled_step(x, np.concatenate([a, b, f], dtype=np.float64)))
            return out[:n], out[n:-1], out[-1]

        return compiled_reset, step

    def unflatten(self, x, q, qdot) -> LoopState:
        """The :class:`LoopState` held in a flat vector from :meth:`compile`'s callables."""
        template = self.reset(0.0, jnp.asarray(q, jnp.float64), jnp.asarray(qdot, jnp.float64))
        return ravel_pytree(template)[1](jnp.asarray(x))
