"""The controller side of the digital loop: what runs on the real controller, once per period.

:class:`Firmware` is a pure ``init``/``step`` on an explicit
:class:`FirmwareState`. A step takes the period's measurements
``(q, qdot, F)`` (the position samples, possibly quantized; the velocity
sensor's reading, used only without a :class:`VelocityEstimator`; the
force-sensor reading, N) and returns the torque command to send. In order:

1. velocity estimate from the position samples (or the reading itself);
2. force filtering, then ``tau_f = -J(q)^T F``;
3. the dual loop (:func:`phrikit.simulation.system.dual_loop`) at the
   controller's clock ``t_k = t0 + k T_s``;
4. command shaping (:class:`Actuator`: low-pass, torque limits, rate limit);
5. anti-windup of the controller's integral from the command's excess;
6. the controller and outer-loop states advance by one period
   (forward Euler, or the trapezoidal rule closed on the newest sample; see
   :class:`~phrikit.digital.loop.DigitalLoop`).

The simulator (:mod:`phrikit.digital.core`) wraps this step with what the
world adds; a real-time loop beside an arm calls the same step.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit.controllers.base import ControlInfo, Controller
from phrikit.digital.loop import DigitalLoop
from phrikit.interaction.admittance import Reference, ReferenceGenerator
from phrikit.robots.base import Robot
from phrikit.simulation.system import dual_loop, initial_states, interaction_torque

__all__ = ["Firmware", "FirmwareOutput", "FirmwareState"]


class FirmwareState(NamedTuple):
    """Everything the controller keeps between periods.

    Attributes
    ----------
    t0 : () start of the controller's clock, s
    k : () index of the next period
    loop : ``(controller_state, outer_state)``: the states to use at period
        ``k`` (Euler) or those of period ``k - 1`` (trapezoid)
    rate : their derivatives at period ``k - 1`` (trapezoid; ``()`` for Euler)
    velocity : the velocity estimator's state (``()`` without one)
    force : the force filter's state (``()`` without one)
    command : the actuator's :class:`~phrikit.digital.components.CommandState` (``()`` without one)
    """

    t0: jax.Array
    k: jax.Array
    loop: tuple
    rate: tuple
    velocity: tuple
    force: tuple
    command: tuple


class FirmwareOutput(NamedTuple):
    """What one step computed besides the command (SI units)."""

    U: jax.Array  # the law's output, N m
    request: jax.Array  # U + tau_f before shaping, N m
    excess: jax.Array  # what the limits removed from the (filtered) request, N m
    reference: Reference
    info: ControlInfo
    margin: jax.Array  # <= 0 flags a bad reference
    qdot: jax.Array  # the velocity the controller used, rad/s
    F: jax.Array  # the force the controller used, N


def _axpy(a, x, y):
    """``y + a x`` leaf by leaf."""
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


class Firmware(eqx.Module):
    """The digital controller: dual loop, estimators, filters and command shaping at period ``T_s``.

    Parameters
    ----------
    robot : Robot
        Kinematics only (``J^T F``, inverse kinematics of the outer loop).
    controller : Controller
    reference : ReferenceGenerator
    loop : DigitalLoop
        Its controller-side parts are used; the simulation-side ones are ignored.
    force_input : bool
        False when the force reading is known to be zero (no human force and no
        force sensor): ``J^T F`` is then skipped.
    """

    robot: Robot
    controller: Controller
    reference: ReferenceGenerator
    loop: DigitalLoop
    force_input: bool = eqx.field(static=True, default=True)

    @property
    def period(self):
        return self.loop.period

    def _force_torque(self, q, F):
        if not self.force_input:
            return jnp.zeros(self.robot.n_joints)
        return interaction_torque(self.robot, q, F)

    def init(self, t0, q, qdot, F) -> FirmwareState:
        """State at ``t0`` from the first measurement (the estimators start at rest at ``qdot`` and ``F``)."""
        L, T = self.loop, self.period
        t0 = jnp.asarray(t0, dtype=jnp.float64)
        tau_f = self._force_torque(q, F)
        ctrl, outer = x0 = initial_states(self.robot, self.controller, self.reference, t0, q, qdot, F, tau_f)
        rate = () if L.discretization == "euler" else jax.tree.map(jnp.zeros_like, x0)
        velocity = () if L.velocity is None else L.velocity.init(q, qdot, T)
        force = () if L.force_filter is None else L.force_filter.init(F)
        command = ()
        if L.actuator is not None:
            c = dual_loop(self.robot, self.controller, self.reference, t0, ctrl, outer, q, qdot, F, tau_f)
            command = L.actuator.init(c.tau)
        return FirmwareState(t0, jnp.asarray(0), x0, rate, velocity, force, command)

    def step(self, state: FirmwareState, q, qdot, F):
        """``(tau, next_state, output)`` for period ``k = state.k``: ``tau`` is the command sent, N m."""
        L, T = self.loop, self.period
        t = state.t0 + state.k * T
        velocity, force = state.velocity, state.force
        if L.velocity is not None:
            qdot, velocity = L.velocity.update(velocity, q, T)
        if L.force_filter is not None:
            F, force = L.force_filter.update(force, F, T)
        tau_f = self._force_torque(q, F)

        def evaluate(x):
            c = dual_loop(self.robot, self.controller, self.reference, t, x[0], x[1], q, qdot, F, tau_f)
            sent, excess, command = c.tau, jnp.zeros_like(c.tau), state.command
            if L.actuator is not None:
                sent, excess, command = L.actuator.shape(state.command, c.tau, T)
            d_ctrl = c.d_controller
            if L.anti_windup is not None:
                d_ctrl = L.anti_windup.correct(self.controller, d_ctrl, excess)
            return c, (d_ctrl, c.d_outer), sent, excess, command

        if L.discretization == "euler":
            x = state.loop
            c, f, sent, excess, command = evaluate(x)
            margin = c.margin
            loop, rate = _axpy(T, f, x), ()
        else:
            x_prev, f_prev = state.loop, state.rate
            c1, f1, *_ = evaluate(_axpy(T, f_prev, x_prev))
            # At k = 0 there is no previous sample: the state is the initial one.
            half = jnp.where(state.k == 0, 0.0, T / 2)
            x = _axpy(half, jax.tree.map(jnp.add, f_prev, f1), x_prev)
            c, f, sent, excess, command = evaluate(x)
            margin = jnp.minimum(c1.margin, c.margin)
            loop, rate = x, f
        if c.decision is not None:
            # The outer loop's latch, decided at this tick, is the state of the next (its derivative is 0).
            loop = (loop[0], self.reference.latch(loop[1], c.decision))
        nxt = FirmwareState(state.t0, state.k + 1, loop, rate, velocity, force, command)
        out = FirmwareOutput(c.U, c.tau, excess, c.reference, c.info, margin, qdot, F)
        return sent, nxt, out
