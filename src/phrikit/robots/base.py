"""The interface every robot model implements, and the one reader of a robot's joint limits."""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


class Robot(eqx.Module):
    """Rigid-body manipulator ``M(q) qddot + C(q, qdot) qdot + G(q) = tau``.

    Units: rad, rad/s, N m, m. All methods are pure JAX functions of their
    arguments and the model's parameters.

    Attributes
    ----------
    closed_form_ik : bool
        Class constant: True when :meth:`inverse_kinematics` has a closed
        form (the outer loop then maps the reference path to joints directly);
        False for arms that need differential inverse kinematics
        (:class:`phrikit.interaction.DifferentialIK`).
    """

    closed_form_ik: ClassVar[bool] = True

    @property
    @abc.abstractmethod
    def n_joints(self) -> int:
        """Number of joints ``n``."""

    @property
    @abc.abstractmethod
    def task_dim(self) -> int:
        """Dimension of the end-effector position ``x``."""

    @abc.abstractmethod
    def mass_matrix(self, q: jax.Array) -> jax.Array:
        """Inertia matrix ``M(q)``, ``(n, n)``, kg m^2."""

    @abc.abstractmethod
    def coriolis_matrix(self, q: jax.Array, qdot: jax.Array) -> jax.Array:
        """Christoffel-form Coriolis matrix ``C(q, qdot)`` (``Mdot - 2C`` is skew)."""

    @abc.abstractmethod
    def gravity(self, q: jax.Array) -> jax.Array:
        """Gravity torque ``G(q)``, N m."""

    @abc.abstractmethod
    def potential_energy(self, q: jax.Array) -> jax.Array:
        """Potential ``P(q)`` with ``G = dP/dq``, J."""

    @abc.abstractmethod
    def forward_dynamics(self, q: jax.Array, qdot: jax.Array, tau: jax.Array) -> jax.Array:
        """Joint acceleration ``M^-1 (tau - C qdot - G)`` for net joint torque ``tau``."""

    def joint_friction(self, qdot: jax.Array) -> jax.Array:
        """Friction torque the plant adds to the joints, N m; none (zeros) unless a model has it.

        Not in :meth:`forward_dynamics` (the controllers' model): see
        :meth:`phrikit.robots.Arm.joint_friction`.
        """
        return jnp.zeros_like(qdot)

    @abc.abstractmethod
    def forward_kinematics(self, q: jax.Array) -> jax.Array:
        """End-effector position ``x = Psi(q)``, m."""

    @abc.abstractmethod
    def jacobian(self, q: jax.Array) -> jax.Array:
        """``J(q) = dPsi/dq``, ``(task_dim, n)``."""

    @abc.abstractmethod
    def jacobian_dot(self, q: jax.Array, qdot: jax.Array) -> jax.Array:
        """Time derivative of the Jacobian along ``qdot``."""

    @abc.abstractmethod
    def solve_jacobian(self, q: jax.Array, rhs: jax.Array) -> jax.Array:
        """``J^+(q) rhs``, the pseudo-inverse of the Jacobian applied to ``rhs`` (docs/model.md eq. (4))."""

    @abc.abstractmethod
    def inverse_kinematics(self, x: jax.Array, branch: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Closed-form ``q`` with ``Psi(q) = x`` on the given branch.

        Returns ``(q, margin)``; ``margin > 0`` when ``x`` is reachable and
        away from a singularity, ``<= 0`` otherwise (the caller stops the run).
        """

    @abc.abstractmethod
    def branch_of(self, q: jax.Array) -> jax.Array:
        """The inverse-kinematics branch that configuration ``q`` lies on."""


def position_limits(robot: Robot):
    """The arm's joint range ``(n, 2)`` (rad, m for a slide), or None when the model states none.

    :class:`~phrikit.robots.TwoLinkArm` states none (the paper gives no
    limits); an :class:`~phrikit.robots.Arm` always has the array, with
    ``-inf, inf`` on joints its file leaves unlimited. Batched robots give
    ``(B, n, 2)``.
    """
    return getattr(robot, "position_limit", None)


def velocity_limits(robot: Robot):
    """The arm's joint speed limits ``(n,)`` (rad/s, m/s), or None when the model states none."""
    return getattr(robot, "velocity_limit", None)


def torque_limits(robot: Robot):
    """The arm's actuator torque limits ``(n,)`` (N m, N), or None when the model states none."""
    return getattr(robot, "torque_limit", None)


def limit_excess(robot: Robot, q):
    """How far ``q`` lies outside the joint range, per joint (rad; 0 inside), as a JAX array.

    None when the robot has no range (the check is then not compiled at
    all). Traced-friendly: the simulators call it inside the compiled loop.
    """
    lim = position_limits(robot)
    if lim is None:
        return None
    return jnp.maximum(jnp.maximum(lim[..., 0] - q, q - lim[..., 1]), 0.0)


def describe_limit_violation(robot: Robot, q, field: str = "q", limits=None) -> str | None:
    """One line naming the first joint of ``q`` (rad) outside the arm's range, or None if every joint is inside.

    Concrete values only (NumPy). ``limits`` ``(n, 2)`` replaces the robot's
    own (one run's row of a batch of stacked arms). Where the arm's file used
    MuJoCo's default angle unit (degrees), the line says what its ranges
    were read as.
    """
    lim = position_limits(robot) if limits is None else limits
    if lim is None:
        return None
    lim, q = np.asarray(lim, dtype=float), np.asarray(q, dtype=float)
    out = np.flatnonzero((q < lim[:, 0]) | (q > lim[:, 1]))
    if out.size == 0:
        return None
    j = int(out[0])
    names = getattr(robot, "joint_names", None)
    name = f"joint {j}" + (f" ({names[j]})" if names else "")
    line = (
        f"{field}[{j}] = {q[j]:.6g} is outside the range of {name}, [{lim[j, 0]:.6g}, {lim[j, 1]:.6g}] "
        f"({out.size} of {q.size} joints outside)"
    )
    if getattr(robot, "angle_unit", "radian") == "degree":
        line += (
            "; the model file has no <compiler angle=\"radian\"/>, so MuJoCo read its joint ranges in degrees "
            f"(this range is [{np.degrees(lim[j, 0]):.6g}, {np.degrees(lim[j, 1]):.6g}] in the file): add "
            "angle=\"radian\" if the file means radians"
        )
    return line
