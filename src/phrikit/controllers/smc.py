"""Model-based sliding-mode control, the paper's Section 4.1 baseline.

The paper gives only ``lambda_smc = diag(5, 5)`` and ``beta_smc = 1.5``. A
model-free law with a 1.5 N m switching gain cannot hold the arm against
gravity (``b1 g = 34 N m``), and Table 1 shows SMC spending the same effort
as the others, so the law must be model-based (SPEC sections 5 and 8):

    s = edot + lambda e
    U = M(q)(qddot_r - lambda edot) + C(q, qdot) qdot + G(q) - beta sign(s)

with an optional boundary layer ``sign(s) -> clip(s / phi, -1, 1)``. The
model is the controller's own copy of the arm, not the plant.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit.controllers.base import ControlInfo, Controller
from phrikit.errors import ParameterError
from phrikit.robots.base import Robot
from phrikit.robots.two_link import TwoLinkArm

__all__ = ["SMC"]


class SMC(Controller):
    """Sliding-mode control with model compensation.

    Parameters
    ----------
    lam : array_like
        Sliding-surface slope ``diag(lambda)``, > 0, 1/s (paper: 5).
    beta : float
        Switching gain, >= 0, N m (paper: 1.5).
    boundary_layer : float
        ``phi`` of the saturation, rad/s; 0 (default) is the pure sign.
    model : Robot, optional
        The controller's model of the arm (default: the paper's two-link arm).
    """

    lam: jax.Array
    beta: jax.Array
    boundary_layer: jax.Array
    model: Robot
    _n: int = eqx.field(static=True)

    def __init__(self, lam=5.0, beta=1.5, boundary_layer=0.0, model: Robot | None = None):
        model = TwoLinkArm() if model is None else model
        if not isinstance(model, Robot):
            raise ParameterError("model", model, "a phrikit Robot")
        self._n = model.n_joints
        self.lam = v.vector("lam", lam, self._n, positive=True)
        self.beta = v.scalar("beta", beta, nonnegative=True)
        self.boundary_layer = v.scalar("boundary_layer", boundary_layer, nonnegative=True)
        self.model = model

    @property
    def n_joints(self) -> int:
        return self._n

    def init(self, t0, measurement, reference):
        return ()

    def __call__(self, t, state, measurement, reference):
        q, qdot = measurement.q, measurement.qdot
        e = q - reference.q_r
        edot = qdot - reference.qdot_r
        s = edot + self.lam * e
        phi = self.boundary_layer
        switch = jnp.where(phi > 0, jnp.clip(s / jnp.where(phi > 0, phi, 1.0), -1, 1), jnp.sign(s))
        M = self.model.mass_matrix(q)
        U = (
            M @ (reference.qddot_r - self.lam * edot)
            + self.model.coriolis_matrix(q, qdot) @ qdot
            + self.model.gravity(q)
            - self.beta * switch
        )
        return U, (), ControlInfo(jnp.zeros(()), self.beta)
