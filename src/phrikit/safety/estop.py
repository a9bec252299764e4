"""Emergency stop on the measured human force: brake the reference to rest and hold it, with hysteresis.

A :class:`~phrikit.interaction.shaping.ReferenceShaper`, the last stage of the chain
(docs/model.md section 13). It acts on the reference acceleration only, so the
reference's position and velocity stay continuous when it engages and releases.
Units: SI (m, m/s, m/s^2, N, s).
"""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.interaction.latch import Hysteresis, hysteresis, is_level
from phrikit.interaction.shaping import ReferenceShaper, ShapingContext

__all__ = ["EmergencyStop"]


class EmergencyStop(ReferenceShaper):
    """Controlled stop of the reference on ``|F_h| >= F_stop``, released at ``|F_h| <= F_release``.

    Engaged (from the first decision instant with ``|F_h| >= F_stop``, Euclidean norm of
    the measured force; :mod:`phrikit.interaction.latch`), the reference acceleration is
    replaced by the braking law ``xddot_r = -xdot_r / T_stop``: the reference velocity
    decays as ``exp(-t / T_stop)`` from the value it had (no jump), the reference comes
    to rest at most ``|xdot_r| T_stop`` further on and is held there; the human force
    and ``x_d`` are ignored while engaged. The inner loop keeps its power and tracks the
    held reference: a controlled stop with power available to the actuators, stop
    category 2 of IEC 60204-1 (a category 0 or 1 stop removes power, which this
    simulated reference cannot do). It releases at the first decision instant where
    ``|F_h| <= F_release`` has held for ``T_dwell`` (hysteresis, ``F_release < F_stop``);
    the acceleration received is then passed on again, and the admittance returns the
    reference to ``x_d`` along its own dynamics (from the held position, with zero
    velocity: continuous).

    Recorded: ``estop`` (1.0 engaged, 0.0 released).

    Parameters
    ----------
    F_stop : float
        Activation threshold, N (default 50).
    F_release : float
        Release threshold, N (default 10; at least 0, below ``F_stop``).
    T_stop : float
        Time constant of the braking law, s (default 0.1).
    T_dwell : float
        How long ``|F_h| <= F_release`` must hold before release, s (default 0: the first sample).
    """

    PARAMETERS: ClassVar = (
        Parameter("F_stop", "N", "a number > F_release"),
        Parameter("F_release", "N", "a number >= 0, below F_stop"),
        Parameter("T_stop", "s", "a number > 0"),
        Parameter("T_dwell", "s", "a number >= 0"),
    )

    F_stop: jax.Array
    F_release: jax.Array
    T_stop: jax.Array
    T_dwell: jax.Array

    def __init__(self, F_stop=50.0, F_release=10.0, T_stop=0.1, T_dwell=0.0):
        release = v.number("F_release", F_release, nonnegative=True)
        stop = v.number("F_stop", F_stop, positive=True)
        if not stop > release:
            raise ParameterError("F_stop", F_stop, f"a number > F_release = {release:g} N")
        self.F_stop, self.F_release = jnp.asarray(stop), jnp.asarray(release)
        self.T_stop = v.scalar("T_stop", T_stop, positive=True)
        self.T_dwell = v.scalar("T_dwell", T_dwell, nonnegative=True)

    def init(self, t0, robot, admittance) -> Hysteresis:
        return Hysteresis.start(t0)

    def decide(self, ctx: ShapingContext, state: Hysteresis) -> Hysteresis:
        force = jnp.sqrt(jnp.sum(ctx.F_h**2))
        return hysteresis(state, ctx.t, force, self.F_stop, self.F_release, self.T_dwell)

    def latch(self, state, decision):
        return decision

    def __call__(self, ctx: ShapingContext, state: Hysteresis, xddot_r):
        out = jnp.where(is_level(state.on, 1), -ctx.xdot_r / self.T_stop, xddot_r)
        return out, jax.tree.map(jnp.zeros_like, state), {"estop": state.on}
