"""Variable admittance: the damping adapted to the human's intent (Lecours, Mayer-St-Onge and Gosselin, ICRA 2012).

A :class:`~phrikit.interaction.shaping.ReferenceShaper` of a
:class:`~phrikit.interaction.admittance.CartesianAdmittance` (files:
``reference.variable_admittance``). Equations: docs/passivity.md, numbered as here.
Units: SI (m, m/s, m/s^2, N, N s/m).
"""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.interaction.passivity import V_FLOOR, _cartesian_only
from phrikit.interaction.shaping import ReferenceShaper, ShapingContext

__all__ = ["VariableAdmittance"]


class VariableAdmittance(ReferenceShaper):
    """The admittance's damping lowered while the human accelerates the motion and raised while it brakes it.

    Lecours, Mayer-St-Onge and Gosselin (ICRA 2012) read the operator's intent from
    the admittance's own acceleration: accelerating along the motion
    (``xdot xddot > 0``) the damping falls, ``c = c_0 - alpha |xddot|``, and braking
    it rises, ``c = c_0 + alpha |xddot|``, so starting a motion takes less force and
    the robot helps to stop it (Duchaine and Gosselin, WHC 2007, read the same
    intent from the force's derivative). Here, on the deviation ``v = dxdot`` (m/s)
    and the acceleration ``a_in`` this stage receives, with ``alpha = Cd / a_ref``:

        (V1)  s = v . (a_in - xddot_d) / sqrt(|v|^2 + v0^2)      (m/s^2; v0: V_FLOOR)
        (V2)  lambda = clip(1 - s / a_ref, lambda_min, lambda_max)
        (V3)  a = a_in + (1 - lambda) Md^-1 Cd v                   (damping Cd -> lambda Cd)

    ``s`` is the acceleration along the motion (positive: the human speeds it up).
    Against the admittance's storage ``H`` (docs/passivity.md, (P1)) the stage
    injects ``v^T Md da = (1 - lambda) v^T Cd v``: positive where the damping is
    lowered, the power the nominal admittance would have dissipated. While
    ``lambda >= 0`` the varied admittance still only dissipates; ``lambda_min < 0``
    turns the damping into assistance (the robot pushes along the motion), an active
    action. An :class:`~phrikit.interaction.passivity.EnergyTank` after it in the
    chain meters the injection (filled by ``v^T Cd v``, drained by it, so only
    ``lambda < 0`` empties it) and, once empty, fades the stage out: the chain falls
    back to the fixed admittance.

    Recorded: ``damping_ratio`` ``lambda`` and ``intent`` ``s`` (m/s^2).

    Parameters
    ----------
    acceleration : float
        ``a_ref``, the acceleration along the motion at which the damping would reach
        zero, m/s^2 (> 0, default 0.1): the law's sensitivity, ``alpha = Cd / a_ref``.
    min_ratio : float
        ``lambda_min``, the lowest damping as a fraction of ``Cd`` (-1 to 1, default 0.2; below 0: assistance).
    max_ratio : float
        ``lambda_max``, the highest (>= 1, default 2). ``min_ratio = max_ratio = 1``
        is the fixed admittance.
    """

    PARAMETERS: ClassVar = (
        Parameter("acceleration", "m/s^2", "a number > 0"),
        Parameter("min_ratio", "", "a number from -1 to 1"),
        Parameter("max_ratio", "", "a number >= 1"),
    )

    acceleration: jax.Array
    min_ratio: jax.Array
    max_ratio: jax.Array

    def __init__(self, acceleration=0.1, min_ratio=0.2, max_ratio=2.0):
        self.acceleration = v.scalar("acceleration", acceleration, positive=True)
        low = v.number("min_ratio", min_ratio)
        if not -1.0 <= low <= 1.0:
            raise ParameterError("min_ratio", min_ratio, "a number from -1 to 1")
        high = v.number("max_ratio", max_ratio, positive=True)
        if high < 1.0:
            raise ParameterError("max_ratio", max_ratio, "a number >= 1")
        self.min_ratio, self.max_ratio = jnp.asarray(low), jnp.asarray(high)

    def check(self, robot, admittance) -> None:
        _cartesian_only("variable_admittance", admittance)

    def init(self, t0, robot, admittance):
        return ()

    def __call__(self, ctx: ShapingContext, state, xddot_r):
        adm = ctx.admittance
        vel = ctx.dxdot
        intent = vel @ (xddot_r - ctx.xddot_d) / jnp.sqrt(vel @ vel + V_FLOOR**2)
        ratio = jnp.clip(1.0 - intent / self.acceleration, self.min_ratio, self.max_ratio)
        out = xddot_r + (1.0 - ratio) * (adm.Md_inv @ (adm.Cd @ vel))
        return out, (), {"damping_ratio": ratio, "intent": intent}
