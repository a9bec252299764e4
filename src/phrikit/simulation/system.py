"""The closed loop as one ODE: plant, inner loop and outer loop together.

State ``X = (q, qdot, controller_state, outer_state)``. One right-hand-side
evaluation at time ``t`` (SPEC section 1, Fig. 2 of the paper):

1. outer loop: ``x_r, q_r, qdot_r, qddot_r`` from the admittance state and
   the measured human force ``F_h(t)``;
2. interaction torque ``tau_f = J(q)^T F_r = -J(q)^T F_h`` (SPEC (3));
3. inner loop: ``U`` from ``(q, qdot, tau_f)`` and the reference, no
   acceleration; the actuators apply ``tau = U + tau_f``;
4. plant (3): ``M qddot + C qdot + G + f_d = tau - tau_f``.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit.controllers.base import Controller, Measurement
from phrikit.interaction.admittance import ReferenceGenerator
from phrikit.interaction.forces import Interaction
from phrikit.robots.base import Robot


class SimState(NamedTuple):
    """Everything integrated together by RK4."""

    q: jax.Array
    qdot: jax.Array
    controller: object
    outer: object


class Sample(NamedTuple):
    """The signals recorded at one instant (SI units: rad, rad/s, m, N m, N)."""

    q: jax.Array
    qdot: jax.Array
    q_r: jax.Array
    qdot_r: jax.Array
    qddot_r: jax.Array
    q_d: jax.Array
    x: jax.Array
    x_r: jax.Array
    x_d: jax.Array
    U: jax.Array
    tau: jax.Array
    F_h: jax.Array
    W_hat_norm: jax.Array
    beta: jax.Array


class ClosedLoop(eqx.Module):
    """Robot + controller + reference generator + interaction, as one pytree."""

    robot: Robot
    controller: Controller
    reference: ReferenceGenerator
    interaction: Interaction

    def init(self, t0, q0, qdot0) -> SimState:
        outer = self.reference.init(t0, q0, self.robot)
        F_h = self.interaction.force(t0, self.robot.task_dim)
        ref, _, _ = self.reference(t0, outer, self.robot, F_h)
        meas = Measurement(q0, qdot0, self.interaction_torque(q0, F_h))
        return SimState(q0, qdot0, self.controller.init(t0, meas, ref), outer)

    def interaction_torque(self, q, F_h):
        """``tau_f = J(q)^T F_r = -J(q)^T F_h`` (SPEC (3)); exactly 0 with no human force."""
        if self.interaction.human_force is None:
            # Known zero at trace time: skip the Jacobian instead of multiplying it by 0.
            return jnp.zeros(self.robot.n_joints)
        return -self.robot.jacobian(q).T @ F_h

    def rhs(self, t, X: SimState):
        """``(dX/dt, sample, margin)`` at time ``t``; ``margin <= 0`` flags a bad reference."""
        robot = self.robot
        F_h = self.interaction.force(t, robot.task_dim)
        ref, d_outer, margin = self.reference(t, X.outer, robot, F_h)
        tau_f = self.interaction_torque(X.q, F_h)
        U, d_ctrl, info = self.controller(t, X.controller, Measurement(X.q, X.qdot, tau_f), ref)
        tau = U + tau_f
        f_d = self.interaction.joint_disturbance(t, robot.n_joints)
        qddot = robot.forward_dynamics(X.q, X.qdot, tau - tau_f - f_d)
        sample = Sample(
            X.q, X.qdot, ref.q_r, ref.qdot_r, ref.qddot_r, ref.q_d,
            robot.forward_kinematics(X.q), ref.x_r, ref.x_d, U, tau, F_h,
            info.W_hat_norm, info.beta,
        )
        return SimState(X.qdot, qddot, d_ctrl, d_outer), sample, margin
