"""PD with gravity compensation: the sanity baseline of every arm controller.

    U = -Kp e - Kd edot + G_model(q),   e = q - q_r

(Takegaki and Arimoto, 1981: globally asymptotically stable for a constant
reference with exact gravity compensation.)
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.controllers.base import ControlInfo, Controller
from phrikit.errors import ParameterError
from phrikit.robots.base import Robot
from phrikit.robots.two_link import TwoLinkArm

__all__ = ["PDGravity"]


class PDGravity(Controller):
    """Joint PD plus model gravity.

    Parameters
    ----------
    kp : array_like
        Stiffness ``diag(kp)``, > 0, N m/rad (default 400).
    kd : array_like
        Damping ``diag(kd)``, > 0, N m s/rad (default 40).
    model : Robot, optional
        Model whose ``gravity`` is compensated (default: the paper's arm).
    """

    kp: jax.Array
    kd: jax.Array
    model: Robot
    _n: int = eqx.field(static=True)
    PARAMETERS: ClassVar = (
        Parameter("kp", "N m/rad", description="stiffness diag(kp)", kind="per_joint", gt=0, ui_max=5000),
        Parameter("kd", "N m s/rad", description="damping diag(kd)", kind="per_joint", gt=0, ui_max=500),
    )

    def __init__(self, kp=400.0, kd=40.0, model: Robot | None = None):
        model = TwoLinkArm() if model is None else model
        if not isinstance(model, Robot):
            raise ParameterError("model", model, "a phrikit Robot")
        self._n = model.n_joints
        self.kp = v.vector("kp", kp, self._n, positive=True)
        self.kd = v.vector("kd", kd, self._n, positive=True)
        self.model = model

    @property
    def n_joints(self) -> int:
        return self._n

    def init(self, t0, measurement, reference):
        return ()

    def __call__(self, t, state, measurement, reference):
        e = measurement.q - reference.q_r
        edot = measurement.qdot - reference.qdot_r
        U = -self.kp * e - self.kd * edot + self.model.gravity(measurement.q)
        return U, (), ControlInfo(jnp.zeros(()), jnp.zeros(()))
