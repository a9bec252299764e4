"""Model-based sliding-mode control, the paper's Section 4.1 baseline.

The paper gives only ``lambda_smc = diag(5, 5)`` and ``beta_smc = 1.5``. A
model-free law with a 1.5 N m switching gain cannot hold the arm against
gravity (``b1 g = 34 N m``), and Table 1 shows SMC spending the same effort
as the others, so the law must be model-based (docs/model.md sections 5 and 8):

    s = edot + lambda e
    U = M(q)(qddot_r - lambda edot) + C(q, qdot) qdot + G(q) - beta sign(s)

with an optional boundary layer ``sign(s) -> clip(s / phi, -1, 1)``. The
model is the controller's own copy of the arm, not the plant.

The switching term enters ``U`` directly, so :func:`phrikit.simulate` holds
it over each integration step (:meth:`SMC.switching`, evaluated at the
step's start). With the exact model the loop is ``M(q) sdot = -beta sign(s)``:
a sign re-evaluated at every RK4 stage flips between stages once ``|s|`` is
below about ``beta dt / (2 m)`` (``m`` the joint's effective inertia), and
the stage weights ``(1, 2, 2, 1) / 6`` of the alternating signs
``-, +, -, +`` cancel, so ``s`` freezes at a value of one sign off the
surface and the metrics jump with ``dt``. Held, ``s`` crosses zero and
chatters in a band ``O(beta dt / m)`` that shrinks with ``dt``, as the
sampled implementation of the law does.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._math import sign
from phrikit._validation import Parameter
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
        Switching gain, >= 0, N m (paper: 1.5): ``beta sign(s)`` is a term of ``U``.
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
    PARAMETERS: ClassVar = (
        Parameter("lam", "1/s", description="sliding-surface slope diag(lambda)", kind="per_joint", gt=0,
                  ui_max=100),
        Parameter("beta", "N m", description="switching gain", ge=0, ui_max=100),
        Parameter("boundary_layer", "rad/s", description="saturation width phi (0 is the pure sign)", ge=0,
                  ui_max=10),
    )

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

    def switching(self, t, state, measurement, reference):
        """``sign(s)``, or ``clip(s / phi, -1, 1)`` with a boundary layer: the term a simulator holds over a step."""
        e = measurement.q - reference.q_r
        s = measurement.qdot - reference.qdot_r + self.lam * e
        phi = self.boundary_layer
        return jnp.where(phi > 0, jnp.clip(s / jnp.where(phi > 0, phi, 1.0), -1, 1), sign(s))

    def __call__(self, t, state, measurement, reference, switching=None):
        q, qdot = measurement.q, measurement.qdot
        edot = qdot - reference.qdot_r
        switch = self.switching(t, state, measurement, reference) if switching is None else switching
        M = self.model.mass_matrix(q)
        U = (
            M @ (reference.qddot_r - self.lam * edot)
            + self.model.coriolis_matrix(q, qdot) @ qdot
            + self.model.gravity(q)
            - self.beta * switch
        )
        return U, (), ControlInfo(jnp.zeros(()), self.beta)
