"""The planar two-link arm of Chen et al. (2025), Section 4.

Equations (docs/model.md section 2; the paper's (31)-(34)):

    M(q)      = [[b1 + b2 + 2 b3 cos q2,  b2 + b3 cos q2],
                 [b2 + b3 cos q2,          b2           ]]
    C(q,qd)qd = [-b3 (2 qd1 qd2 + qd2^2) sin q2,  b3 qd1^2 sin q2]
    G(q)      = [b1 g cos q1 + b3 g cos(q1 + q2),  b3 g cos(q1 + q2)]

The paper prints ``A2 = b3 (2 qd1 + qd2^2) sin q2``; the form above, the
one that makes ``C qd`` the Coriolis vector of ``M``, follows docs/model.md. The
paper gives no link lengths; the defaults ``l1 = 0.26 m, l2 = 0.286 m`` are the
only pair that puts ``Psi([0.5, 0.9])`` on the Section 4.2 path start (docs/model.md section 8).
Every 2x2 solve is written out: a LAPACK call per step costs more than the
whole model. ``sin(q1 + q2)`` and ``cos(q1 + q2)`` come from the
angle-addition formulas, so one evaluation needs four transcendental calls.
"""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._math import sincos
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.robots.base import Robot

__all__ = ["TwoLinkArm"]


def _trig(q):
    """``(s1, c1, s2, c2, s12, c12)`` from two argument reductions (:func:`phrikit._math.sincos`)."""
    (s1, s2), (c1, c2) = sincos(q[:2])
    return s1, c1, s2, c2, s1 * c2 + c1 * s2, c1 * c2 - s1 * s2


class TwoLinkArm(Robot):
    """Planar two-link arm with lumped inertia parameters.

    Parameters
    ----------
    b1, b2, b3 : float
        Lumped inertia parameters, kg m^2 (paper: 3.473, 0.196, 0.242).
        ``b1 b2 > b3^2`` keeps ``M`` positive definite for every ``q``.
    g : float
        Gravity, m/s^2 (paper: 9.8).
    l1, l2 : float
        Link lengths for the kinematics, m.
    singularity_margin : float
        Smallest ``|sin q2|`` an inverse-kinematics solution may have before
        the run is stopped as singular (dimensionless, default 1e-2).
    """

    b1: jax.Array
    b2: jax.Array
    b3: jax.Array
    g: jax.Array
    l1: jax.Array
    l2: jax.Array
    singularity_margin: jax.Array

    PARAMETERS: ClassVar = (
        Parameter("b1", "kg m^2", description="lumped inertia", gt=0),
        Parameter("b2", "kg m^2", description="lumped inertia", gt=0),
        Parameter("b3", "kg m^2", description="lumped inertia, b3^2 < b1 b2", ge=0),
        Parameter("g", "m/s^2", description="gravity", ge=0),
        Parameter("l1", "m", description="link 1 length", gt=0),
        Parameter("l2", "m", description="link 2 length", gt=0),
        Parameter("singularity_margin", "", description="smallest |sin q2| allowed on the reference", gt=0, lt=1),
    )

    def __init__(
        self,
        b1: float = 3.473,
        b2: float = 0.196,
        b3: float = 0.242,
        g: float = 9.8,
        l1: float = 0.26,
        l2: float = 0.286,
        singularity_margin: float = 1e-2,
    ):
        self.b1 = v.scalar("b1", b1, positive=True)
        self.b2 = v.scalar("b2", b2, positive=True)
        self.b3 = v.scalar("b3", b3, nonnegative=True)
        self.g = v.scalar("g", g, nonnegative=True)
        self.l1 = v.scalar("l1", l1, positive=True)
        self.l2 = v.scalar("l2", l2, positive=True)
        self.singularity_margin = v.scalar("singularity_margin", singularity_margin, positive=True)
        if not v.is_traced(b1) and not float(self.b1 * self.b2) > float(self.b3) ** 2:
            raise ParameterError(
                "b3", b3, f"b3^2 < b1*b2 = {float(self.b1 * self.b2):.6g} (M(q) must be positive definite)"
            )
        if not v.is_traced(singularity_margin) and not float(self.singularity_margin) < 1:
            raise ParameterError("singularity_margin", singularity_margin, "a number in (0, 1)")

    @property
    def n_joints(self) -> int:
        return 2

    @property
    def task_dim(self) -> int:
        return 2

    # --- dynamics -------------------------------------------------------------

    def mass_matrix(self, q):
        c2 = jnp.cos(q[1])
        m11 = self.b1 + self.b2 + 2 * self.b3 * c2
        m12 = self.b2 + self.b3 * c2
        return jnp.array([[m11, m12], [m12, self.b2 + 0 * c2]])

    def coriolis_matrix(self, q, qdot):
        h = -self.b3 * jnp.sin(q[1])
        return jnp.array([[h * qdot[1], h * (qdot[0] + qdot[1])], [-h * qdot[0], 0 * h]])

    def coriolis(self, q, qdot):
        """Coriolis and centripetal vector ``C(q, qdot) qdot``, N m."""
        s2 = jnp.sin(q[1])
        return self.b3 * s2 * jnp.array([-(2 * qdot[0] * qdot[1] + qdot[1] ** 2), qdot[0] ** 2])

    def gravity(self, q):
        _, c1, _, _, _, c12 = _trig(q)
        return self.g * jnp.array([self.b1 * c1 + self.b3 * c12, self.b3 * c12])

    def potential_energy(self, q):
        s1, _, _, _, s12, _ = _trig(q)
        return self.g * (self.b1 * s1 + self.b3 * s12)

    def kinetic_energy(self, q, qdot):
        """``1/2 qdot^T M(q) qdot``, J."""
        return 0.5 * qdot @ self.mass_matrix(q) @ qdot

    def forward_dynamics(self, q, qdot, tau):
        _, c1, s2, c2, _, c12 = _trig(q)
        b1, b2, b3, g = self.b1, self.b2, self.b3, self.g
        m11 = b1 + b2 + 2 * b3 * c2
        m12 = b2 + b3 * c2
        m22 = b2
        r1 = tau[0] + b3 * s2 * (2 * qdot[0] * qdot[1] + qdot[1] ** 2) - g * (b1 * c1 + b3 * c12)
        r2 = tau[1] - b3 * s2 * qdot[0] ** 2 - g * b3 * c12
        det = m11 * m22 - m12 * m12
        return jnp.stack([(m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det])

    # --- kinematics -----------------------------------------------------------

    def forward_kinematics(self, q):
        s1, c1, _, _, s12, c12 = _trig(q)
        return jnp.stack([self.l1 * c1 + self.l2 * c12, self.l1 * s1 + self.l2 * s12])

    def jacobian(self, q):
        s1, c1, _, _, s12, c12 = _trig(q)
        l1, l2 = self.l1, self.l2
        return jnp.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])

    def jacobian_dot(self, q, qdot):
        s1, c1, _, _, s12, c12 = _trig(q)
        l1, l2 = self.l1, self.l2
        w1, w12 = qdot[0], qdot[0] + qdot[1]
        return jnp.array(
            [
                [-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12],
                [-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12],
            ]
        )

    def inverse_kinematics(self, x, branch):
        l1, l2 = self.l1, self.l2
        c2 = (x[0] ** 2 + x[1] ** 2 - l1**2 - l2**2) / (2 * l1 * l2)
        s2_sq = 1 - c2**2
        # Clamping keeps the arithmetic finite; ``margin`` reports the violation.
        s2 = branch * jnp.sqrt(jnp.maximum(s2_sq, 0.0))
        q2 = jnp.arctan2(s2, c2)
        q1 = jnp.arctan2(x[1], x[0]) - jnp.arctan2(l2 * s2, l1 + l2 * c2)
        margin = jnp.sqrt(jnp.maximum(s2_sq, 0.0)) - self.singularity_margin
        margin = jnp.where(s2_sq > 0, margin, s2_sq - self.singularity_margin)
        return jnp.stack([q1, q2]), margin

    def branch_of(self, q):
        return jnp.where(jnp.sin(q[1]) >= 0, 1.0, -1.0)

    def solve_jacobian(self, q, rhs):
        """``J(q)^-1 rhs`` by the explicit 2x2 inverse (J is square for this arm)."""
        J = self.jacobian(q)
        det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
        return jnp.stack(
            [(J[1, 1] * rhs[0] - J[0, 1] * rhs[1]) / det, (J[0, 0] * rhs[1] - J[1, 0] * rhs[0]) / det]
        )

