"""Cooperation modes with takeover: manual, assistive and autonomous, switched on the measured force.

A :class:`~phrikit.interaction.shaping.ReferenceShaper` (docs/model.md section 13): it
replaces the admittance's reference acceleration ``xddot_r`` by the law of the active
mode, so ``x_r`` and ``xdot_r`` stay continuous through every switch. Units: SI (m,
m/s, m/s^2, N, s, rad/s).
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.interaction.latch import Hysteresis, hysteresis, is_level
from phrikit.interaction.shaping import ReferenceShaper, ShapingContext

__all__ = ["ASSISTIVE", "AUTONOMOUS", "MANUAL", "NO_REQUEST", "CooperationModes", "ModesState"]

#: The recorded ``mode`` signal's coding.
MANUAL, ASSISTIVE, AUTONOMOUS = 0, 1, 2
#: The mode-request code that requests nothing (:attr:`CooperationModes.request`): the takeover latch alone decides.
NO_REQUEST = 3


class ModesState(NamedTuple):
    """The latch of :class:`CooperationModes` (all of its state; floats, read by comparison).

    ``engaged`` is the hysteresis on ``|F_h|`` (on: a human mode), ``manual`` 1.0 once
    ``|F_h| >= F_manual`` while engaged, ``mode`` the active mode, ``previous`` the mode
    before the last switch and ``t_switch`` (s) its time.
    """

    engaged: Hysteresis
    manual: jax.Array
    mode: jax.Array
    previous: jax.Array
    t_switch: jax.Array


class CooperationModes(ReferenceShaper):
    """Manual, assistive and autonomous cooperation, with a takeover policy on ``|F_h|``.

    The laws, on the Cartesian reference (docs/model.md section 13):

    - manual (hand-guiding, mode 0): ``Md xddot_r + Cd xdot_r = F_h - F_d``: the
      admittance's mass and damping, no stiffness and no pull to ``x_d``; released, the
      reference comes to rest where the hand left it;
    - assistive (mode 1): the acceleration this stage receives, the paper's admittance (1);
    - autonomous (mode 2): stiff, critically damped tracking of ``x_d``,
      ``xddot_r = xddot_d - 2 omega (xdot_r - xdot_d) - omega^2 (x_r - x_d)``; the human
      force is ignored (it acts only through the thresholds).

    Takeover policy, on the measured ``|F_h|`` (Euclidean norm) at each decision instant
    (:mod:`phrikit.interaction.latch`): autonomous at the start; a push ``>= F_assist``
    switches to assistive, ``>= F_manual`` (from either) to manual (takeover); once the
    force has stayed ``<= F_release`` for ``T_dwell`` it returns to autonomous (from
    either human mode). Between the thresholds the mode is kept (hysteresis).

    Mode request (a policy's or a supervisor's, :attr:`request`; the ``mode`` action of
    :mod:`phrikit.envs`): a code ``r`` (0 manual, 1 assistive, 2 autonomous, 3 =
    :data:`NO_REQUEST`) read at each decision instant. The active mode is the more
    human-led of the two, ``mode = min(h, r)``, with ``h`` the takeover policy's mode
    above (whose latch runs as it would without a request) and ``r = 3`` leaving ``h``.
    So the human keeps priority: a push ``>= F_manual`` (``h = 0``) is manual whatever
    is requested; while the human is engaged (``h = 1``) a request for autonomous is
    refused (the mode stays assistive), one for manual is granted; only with the human
    released (``h = 2``) does the request set the mode alone. Withdrawing a request
    hands back to ``h``. A switch a request causes blends like any other (``T_blend``).
    ``request`` None (every file, the sandbox: the default) is no request, and the
    latch's program is the one it was without the field.

    Blending: after a switch at ``t_s`` the output is
    ``w a_new + (1 - w) a_old`` with ``w = 3 u^2 - 2 u^3``, ``u = min((t - t_s) / T_blend, 1)``
    (``w = 1`` for ``T_blend = 0``), ``a_new`` and ``a_old`` the laws of the new and the
    previous mode at the same instant. Only accelerations are blended, so ``x_r`` and
    ``xdot_r`` are continuous whatever ``T_blend``; a blend is C1 in time. A switch
    during a blend starts a new blend from the mode being left.

    Recorded: ``mode`` (0 manual, 1 assistive, 2 autonomous) and ``blend`` (``w``).

    Parameters
    ----------
    F_assist : float
        Engage threshold of assistive mode, N (default 5).
    F_manual : float
        Takeover threshold of manual mode, N (default 15; above ``F_assist``).
    F_release : float
        Release threshold, N (default 2; at least 0, below ``F_assist``).
    T_dwell : float
        How long ``|F_h| <= F_release`` must hold before autonomous mode returns, s (default 0.5).
    T_blend : float
        Blending time after a switch, s (default 0.2; 0: switch at once).
    omega : float
        Bandwidth of the autonomous law, rad/s (default 10).

    Attributes
    ----------
    request : jax.Array or None
        The requested mode, a float code read by comparison (0, 1, 2; 3 or anything else:
        none), traced like any leaf, so every value shares one compile; None: no request
        input at all. Set it with :meth:`with_request`.
    """

    PARAMETERS: ClassVar = (
        Parameter("F_assist", "N", "a number > F_release"),
        Parameter("F_manual", "N", "a number > F_assist"),
        Parameter("F_release", "N", "a number >= 0, below F_assist"),
        Parameter("T_dwell", "s", "a number >= 0"),
        Parameter("T_blend", "s", "a number >= 0"),
        Parameter("omega", "rad/s", "a number > 0"),
    )

    F_assist: jax.Array
    F_manual: jax.Array
    F_release: jax.Array
    T_dwell: jax.Array
    T_blend: jax.Array
    omega: jax.Array
    request: jax.Array | None = None

    def __init__(self, F_assist=5.0, F_manual=15.0, F_release=2.0, T_dwell=0.5, T_blend=0.2, omega=10.0):
        release = v.number("F_release", F_release, nonnegative=True)
        assist = v.number("F_assist", F_assist, positive=True)
        manual = v.number("F_manual", F_manual, positive=True)
        if not assist > release:
            raise ParameterError("F_assist", F_assist, f"a number > F_release = {release:g} N")
        if not manual > assist:
            raise ParameterError("F_manual", F_manual, f"a number > F_assist = {assist:g} N")
        self.F_assist, self.F_manual, self.F_release = (jnp.asarray(x) for x in (assist, manual, release))
        self.T_dwell = v.scalar("T_dwell", T_dwell, nonnegative=True)
        self.T_blend = v.scalar("T_blend", T_blend, nonnegative=True)
        self.omega = v.scalar("omega", omega, positive=True)
        self.request = None

    def with_request(self, code) -> CooperationModes:
        """This stage with the mode request ``code`` (0 manual, 1 assistive, 2 autonomous, 3 none; may be traced)."""
        code = jnp.asarray(code, dtype=float)
        return eqx.tree_at(lambda s: s.request, self, code, is_leaf=lambda x: x is None)

    def init(self, t0, robot, admittance) -> ModesState:
        t0 = jnp.asarray(t0, dtype=float)
        auto = jnp.full_like(t0, AUTONOMOUS)
        return ModesState(Hysteresis.start(t0), jnp.zeros_like(t0), auto, auto, t0)

    def decide(self, ctx: ShapingContext, state: ModesState) -> ModesState:
        force = jnp.sqrt(jnp.sum(ctx.F_h**2))
        engaged = hysteresis(state.engaged, ctx.t, force, self.F_assist, self.F_release, self.T_dwell)
        on = is_level(engaged.on, 1)
        manual = on & (is_level(state.manual, 1) | (force >= self.F_manual))
        mode = jnp.where(on, jnp.where(manual, MANUAL, ASSISTIVE), AUTONOMOUS).astype(float)
        if self.request is not None:
            # The more human-led of the latch's mode and the request (3: none): the human keeps priority.
            r = self.request
            asked = jnp.where(is_level(r, MANUAL), MANUAL, jnp.where(
                is_level(r, ASSISTIVE), ASSISTIVE, jnp.where(is_level(r, AUTONOMOUS), AUTONOMOUS, NO_REQUEST)))
            mode = jnp.minimum(mode, asked).astype(float)
        switched = ~is_level(mode, state.mode)
        return ModesState(
            engaged, manual.astype(float), mode,
            jnp.where(switched, state.mode, state.previous), jnp.where(switched, ctx.t, state.t_switch),
        )

    def latch(self, state, decision):
        return decision

    def laws(self, ctx: ShapingContext, xddot_r) -> jax.Array:
        """The three modes' reference accelerations, rows in the ``mode`` coding, m/s^2."""
        adm = ctx.admittance
        manual = adm.Md_inv @ (ctx.F_h - adm.desired_force - adm.Cd @ ctx.xdot_r)
        w = self.omega
        autonomous = ctx.xddot_d - 2.0 * w * ctx.dxdot - w**2 * ctx.dx
        return jnp.stack([manual, xddot_r, autonomous])

    def blend_weight(self, t, state: ModesState) -> jax.Array:
        """``w`` of the blend from ``state.previous`` to ``state.mode`` at ``t`` (s)."""
        positive = self.T_blend > 0
        u = jnp.clip((t - state.t_switch) / jnp.where(positive, self.T_blend, 1.0), 0.0, 1.0)
        u = jnp.where(positive & ~is_level(state.previous, state.mode), u, 1.0)
        return u * u * (3.0 - 2.0 * u)

    def __call__(self, ctx: ShapingContext, state: ModesState, xddot_r):
        a = self.laws(ctx, xddot_r)
        w = self.blend_weight(ctx.t, state)
        new = _row(a, state.mode)
        old = _row(a, state.previous)
        out = jnp.where(w >= 1.0, new, w * new + (1.0 - w) * old)
        return out, jax.tree.map(jnp.zeros_like, state), {"mode": state.mode, "blend": w}


def _row(a, mode):
    """Row ``mode`` (a latched float) of the stacked laws, by comparison."""
    return jnp.where(is_level(mode, MANUAL), a[MANUAL], jnp.where(is_level(mode, ASSISTIVE), a[ASSISTIVE], a[2]))
