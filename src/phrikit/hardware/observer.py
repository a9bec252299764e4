"""External joint torque and end-effector force from the generalized momentum (De Luca and Mattone, ICRA 2005).

With ``p = M(q) qdot`` the arm's generalized momentum, the model (armature and
joint damping included, as :class:`~phrikit.robots.Arm` has them) gives
``pdot = tau + tau_passive(qdot) + C(q, qdot)^T qdot - G(q) + tau_ext``. The
residual

    r(t) = K (p(t) - p(0) - integral_0^t (tau + tau_passive + C^T qdot - G + r) ds)

needs no acceleration and obeys ``rdot = K (tau_ext - r)``: ``r`` is
``tau_ext`` through a first-order low-pass of bandwidth ``K`` (1/s). ``C^T
qdot`` is ``Mdot qdot - C qdot`` (one tangent pass of ``M`` along ``qdot``
and one recursive Newton-Euler pass, cheaper than the Christoffel matrix). The
force on the end-effector is the least-squares ``F = (J^T)^+ r`` (N), the
human's force ``F_h`` in phrikit's sign convention (``tau_ext = J^T F_h``).
Whatever the model leaves out (friction, a payload not in the model) appears
in ``r`` too. Units: SI (rad, rad/s, N m, N, s).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit.robots.base import Robot

__all__ = ["MomentumObserver", "ObserverState"]


class ObserverState(NamedTuple):
    """``p0`` the momentum at the start (N m s), ``integral`` the integral term (N m s), ``r`` the residual (N m)."""

    p0: jax.Array
    integral: jax.Array
    r: jax.Array


class MomentumObserver(eqx.Module):
    """The generalized-momentum observer of ``robot``, gain ``gain`` (1/s, > 0; default 50: a 20 ms lag).

    ``init(q, qdot)`` starts it with ``r = 0``; ``update(state, q, qdot, tau, dt)`` takes the joint
    torque the motors applied over the last ``dt`` seconds (N m, gravity included) and returns the
    next state, whose ``r`` is the external joint torque estimate; ``force(q, r)`` maps it to the
    end-effector force, N.
    """

    robot: Robot
    gain: jax.Array

    def __init__(self, robot: Robot, gain: float = 50.0):
        self.robot = robot
        self.gain = v.scalar("gain", gain, positive=True)

    def momentum(self, q, qdot):
        return self.robot.mass_matrix(q) @ qdot

    def init(self, q, qdot) -> ObserverState:
        p0 = self.momentum(q, qdot)
        return ObserverState(p0, jnp.zeros_like(p0), jnp.zeros_like(p0))

    def update(self, state: ObserverState, q, qdot, tau, dt) -> ObserverState:
        robot = self.robot
        M, M_dot = jax.jvp(robot.mass_matrix, (q,), (qdot,))
        # C^T qdot - G = Mdot qdot - (C qdot + G): one recursive Newton-Euler pass for the bias.
        passive = robot.passive_torque(qdot) if hasattr(robot, "passive_torque") else jnp.zeros_like(qdot)
        if hasattr(robot, "bias"):
            bias = robot.bias(q, qdot)
        else:
            bias = robot.coriolis_matrix(q, qdot) @ qdot + robot.gravity(q)
        rate = tau + passive + M_dot @ qdot - bias + state.r
        integral = state.integral + dt * rate
        r = self.gain * (M @ qdot - state.p0 - integral)
        return ObserverState(state.p0, integral, r)

    def force(self, q, r):
        """``(J^T)^+ r``: the end-effector force whose joint torque best explains ``r``, N."""
        J = self.robot.jacobian(q)
        # The normal equations of a (task_dim, n) Jacobian of full row rank: one small solve, no SVD in the tick.
        return jnp.linalg.solve(J @ J.T, J @ r)
