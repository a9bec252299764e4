"""The interface every robot model implements (no behaviour lives here)."""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax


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
