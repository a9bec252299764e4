"""Variable admittance: the damping adapted to the human's intent, read from the admittance's acceleration
(Lecours, Mayer-St-Onge and Gosselin, ICRA 2012) or from the force's derivative (Duchaine and Gosselin, WHC 2007).

A :class:`~phrikit.interaction.shaping.ReferenceShaper` of a
:class:`~phrikit.interaction.admittance.CartesianAdmittance` (files:
``reference.variable_admittance``). Equations: docs/passivity.md, numbered as here.
Units: SI (m, m/s, m/s^2, N, N/s, N s/m, s).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.interaction.passivity import V_FLOOR, _cartesian_only
from phrikit.interaction.shaping import ReferenceShaper, ShapingContext

__all__ = ["LAWS", "VariableAdmittance"]

#: The intent laws: Lecours et al.'s acceleration (V1) or Duchaine and Gosselin's force derivative (V4)-(V5).
LAWS = ("acceleration", "force_derivative")

#: Force floor (N) of the force-derivative law's direction ``F / sqrt(|F|^2 + F_FLOOR^2)`` (V5): the rate along
#: the force while ``|F| >> F_FLOOR``, zero at ``F = 0``, where the force has no direction.
F_FLOOR = 1e-3


class VariableAdmittance(ReferenceShaper):
    """The admittance's damping lowered while the human speeds the motion up and raised while it brakes it.

    Two intent laws (``law``), both on the damping ratio ``lambda`` of (V2)-(V3).

    ``law="acceleration"`` (default): Lecours, Mayer-St-Onge and Gosselin (ICRA
    2012) read the operator's intent from the admittance's own acceleration:
    accelerating along the motion (``xdot xddot > 0``) the damping falls,
    ``c = c_0 - alpha |xddot|``, and braking it rises, ``c = c_0 + alpha |xddot|``,
    so starting a motion takes less force and the robot helps to stop it. Here, on
    the deviation ``v = dxdot`` (m/s) and the acceleration ``a_in`` this stage
    receives, with ``alpha = Cd / a_ref``:

        (V1)  s = v . (a_in - xddot_d) / sqrt(|v|^2 + v0^2)      (m/s^2; v0: V_FLOOR)
        (V2)  lambda = clip(1 - s / s_ref, lambda_min, lambda_max)   (s_ref = a_ref)
        (V3)  a = a_in + (1 - lambda) Md^-1 Cd v                   (damping Cd -> lambda Cd)

    ``law="force_derivative"``: Duchaine and Gosselin (WHC 2007) read the intent from
    the force's derivative: a force growing along itself (``F dF/dt > 0``, the human
    pushes harder) asks for motion and the damping falls, ``c = c_0 - alpha |dF/dt|``;
    a force falling (``F dF/dt < 0``, the human lets go or pulls back) asks to stop
    and the damping rises, ``c = c_0 + alpha |dF/dt|``. The derivative is estimated by
    a first-order filter of time constant ``tau_f`` on ``F = F_h - F_d`` (its state
    ``z``, the low-passed force, starts at 0: the run starts unloaded):

        (V4)  dz/dt = (F - z) / tau_f,   Fdot = (F - z) / tau_f     (Fdot = s F / (tau_f s + 1))
        (V5)  s = F . Fdot / sqrt(|F|^2 + F0^2)                     (N/s; F0: F_FLOOR)

    and (V2)-(V3) with ``s_ref = Fdot_ref`` (``alpha = Cd / Fdot_ref``). ``s`` is the
    force's rate along itself, whatever the motion.

    In both, ``s > 0`` lowers the damping. Against the admittance's storage ``H``
    (docs/passivity.md, (P1)) the stage injects ``v^T Md da = (1 - lambda) v^T Cd v``:
    positive where the damping is lowered, the power the nominal admittance would have
    dissipated. While ``lambda >= 0`` the varied admittance still only dissipates;
    ``lambda_min < 0`` turns the damping into assistance (the robot pushes along the
    motion), an active action. An :class:`~phrikit.interaction.passivity.EnergyTank`
    after it in the chain meters the injection (filled by ``v^T Cd v``, drained by it,
    so only ``lambda < 0`` empties it) and, once empty, fades the stage out: the chain
    falls back to the fixed admittance.

    Recorded: ``damping_ratio`` ``lambda`` and ``intent`` ``s`` (m/s^2, or N/s with the
    force-derivative law).

    Parameters
    ----------
    acceleration : float
        ``a_ref``, the acceleration along the motion at which the damping would reach
        zero, m/s^2 (> 0, default 0.1): the acceleration law's sensitivity, ``alpha = Cd / a_ref``.
    min_ratio : float
        ``lambda_min``, the lowest damping as a fraction of ``Cd`` (-1 to 1, default 0.2; below 0: assistance).
    max_ratio : float
        ``lambda_max``, the highest (>= 1, default 2). ``min_ratio = max_ratio = 1``
        is the fixed admittance.
    law : str
        ``"acceleration"`` (default, (V1)) or ``"force_derivative"`` ((V4)-(V5)).
    force_rate : float
        ``Fdot_ref``, the force's rate along itself at which the damping would reach zero,
        N/s (> 0, default 1): the force-derivative law's sensitivity.
    force_filter : float
        ``tau_f``, the derivative filter's time constant, s (> 0, default 0.02: a 8 Hz
        corner). On a digital loop, whose firmware integrates the stage's state once a
        period ``T``, keep ``T / tau_f`` well under 2.
    """

    PARAMETERS: ClassVar = (
        Parameter("acceleration", "m/s^2", "a number > 0"),
        Parameter("min_ratio", "", "a number from -1 to 1"),
        Parameter("max_ratio", "", "a number >= 1"),
        Parameter("law", "", "'acceleration' or 'force_derivative'"),
        Parameter("force_rate", "N/s", "a number > 0"),
        Parameter("force_filter", "s", "a number > 0"),
    )

    acceleration: jax.Array
    min_ratio: jax.Array
    max_ratio: jax.Array
    force_rate: jax.Array
    force_filter: jax.Array
    law: str = eqx.field(static=True)

    def __init__(
        self, acceleration=0.1, min_ratio=0.2, max_ratio=2.0, law="acceleration", force_rate=1.0, force_filter=0.02
    ):
        self.acceleration = v.scalar("acceleration", acceleration, positive=True)
        low = v.number("min_ratio", min_ratio)
        if not -1.0 <= low <= 1.0:
            raise ParameterError("min_ratio", min_ratio, "a number from -1 to 1")
        high = v.number("max_ratio", max_ratio, positive=True)
        if high < 1.0:
            raise ParameterError("max_ratio", max_ratio, "a number >= 1")
        self.min_ratio, self.max_ratio = jnp.asarray(low), jnp.asarray(high)
        if law not in LAWS:
            raise ParameterError("law", law, "'acceleration' or 'force_derivative'")
        self.law = law
        self.force_rate = v.scalar("force_rate", force_rate, positive=True)
        self.force_filter = v.scalar("force_filter", force_filter, positive=True)

    def check(self, robot, admittance) -> None:
        _cartesian_only("variable_admittance", admittance)

    def init(self, t0, robot, admittance):
        if self.law == "acceleration":
            return ()
        return jnp.zeros(admittance.Md.shape[0])

    def __call__(self, ctx: ShapingContext, state, xddot_r):
        adm = ctx.admittance
        vel = ctx.dxdot
        if self.law == "acceleration":
            intent = vel @ (xddot_r - ctx.xddot_d) / jnp.sqrt(vel @ vel + V_FLOOR**2)  # (V1)
            scale, rate = self.acceleration, ()
        else:
            force = ctx.F_h - adm.desired_force
            rate = (force - state) / self.force_filter  # (V4): Fdot, and dz/dt
            intent = force @ rate / jnp.sqrt(force @ force + F_FLOOR**2)  # (V5)
            scale = self.force_rate
        ratio = jnp.clip(1.0 - intent / scale, self.min_ratio, self.max_ratio)  # (V2)
        out = xddot_r + (1.0 - ratio) * (adm.Md_inv @ (adm.Cd @ vel))  # (V3)
        return out, rate, {"damping_ratio": ratio, "intent": intent}
