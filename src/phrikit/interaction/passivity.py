"""Passivity layers on the admittance port: an energy tank and a time-domain passivity observer/controller.

Both are :class:`~phrikit.interaction.shaping.ReferenceShaper` stages of a
:class:`~phrikit.interaction.admittance.CartesianAdmittance`, so they run on every
stepper (continuous, digital, MuJoCo plant) and in files (``reference.tank``,
``reference.observer``). Equations: docs/passivity.md, numbered as here.

The port is the human's force against the motion about the path,
``(F, w) = (F_h - F_d, J(q) qdot - xdot_d)``: the power ``F . w`` (W) is what
the human really puts into the robot (the path's own motion is the task, a
prescribed source). The admittance's virtual storage, with ``v = dxdot``
(the deviation's rate, m/s) and ``dx`` (m), is

    (P1)  H = v^T Md v / 2 + dx^T Gd dx / 2

and along its law with the chain's acceleration ``a = a_0 + da`` (``a_0`` the
law (1) alone)

    (P2)  dH/dt = F . w + F . (v - w) - v^T Cd v + v^T Md da.

``F . (v - w)`` is the active part of the admittance's power: the energy the
virtual model receives that the port did not deliver (the inner loop's
tracking lag makes it), the term that lets a stiff operator destabilise the
loop. ``v^T Md da`` is what a shaper injects. Without the measured state
(``ShapingContext.q`` None) ``w = v``: perfect tracking assumed.
Units: SI (J, W, N, m/s, N s/m, s).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.interaction.shaping import ReferenceShaper, ShapingContext

__all__ = ["EnergyTank", "PassivityObserver", "port", "smoothstep"]

#: Velocity floor (m/s) of the observer's damping law ``alpha = P / (|v|^2 + V_FLOOR^2)``: it dissipates
#: ``P`` while ``|v| >> V_FLOOR`` and stays finite at rest, where no damping on ``v`` can dissipate anything.
V_FLOOR = 1e-3

#: The ports an :class:`EnergyTank` can meter: the measured one ``(F, w)`` or the admittance's own ``(F, v)``.
PORTS = ("measured", "admittance")


def smoothstep(z):
    """``0`` below 0, ``1`` above 1, ``3 z^2 - 2 z^3`` between: a C1 switch."""
    z = jnp.clip(z, 0.0, 1.0)
    return z * z * (3.0 - 2.0 * z)


def port(ctx: ShapingContext):
    """``(F, v, w)`` at ``ctx``: ``F_h - F_d`` (N), the deviation rate ``dxdot`` and the measured
    ``J(q) qdot - xdot_d`` (m/s; ``v`` where ``ctx`` has no measured state)."""
    adm = ctx.admittance
    F = ctx.F_h - adm.desired_force
    vel = ctx.dxdot
    if ctx.q is None:
        return F, vel, vel
    return F, vel, ctx.xdot - ctx.xdot_d


def _storage(ctx: ShapingContext):
    """``H`` (P1), J."""
    adm = ctx.admittance
    return 0.5 * ctx.dxdot @ adm.Md @ ctx.dxdot + 0.5 * ctx.dx @ adm.Gd @ ctx.dx


def _nominal(ctx: ShapingContext):
    """``a_0``: the admittance law (1) alone, m/s^2."""
    adm = ctx.admittance
    return ctx.xddot_d + adm.law(ctx.F_h, ctx.dx, ctx.dxdot)


def _damping(power, vel, limit):
    """The damping (N s/m) that dissipates ``power`` (W, >= 0) on ``vel``, at most ``limit``."""
    return jnp.minimum(limit, jnp.maximum(power, 0.0) / (vel @ vel + V_FLOOR**2))


def _cartesian_only(field: str, admittance) -> None:
    """Raise :class:`ParameterError` naming ``field`` unless ``admittance`` is a Cartesian admittance."""
    if not all(hasattr(admittance, k) for k in ("Md", "Cd", "Gd", "law", "desired_force")):
        raise ParameterError(field, type(admittance).__name__, "a shaper of a CartesianAdmittance")


class EnergyTank(ReferenceShaper):
    """Energy tank (Ferraguti, Secchi and Fantuzzi, ICRA 2013) on the admittance port.

    A virtual storage ``T`` (J) with a lower bound, filled by the damping the
    admittance dissipates and drained by the non-passive actions: the injection
    ``v^T Md da`` of the shapers before it in the chain (a mode's assistance, a
    variable admittance's lowered damping) and the active part of the admittance's
    power ``F . (v - w)`` (module docstring, (P2)). With ``gamma`` the tank's gain,

        (T1)  gamma = smoothstep((T - T_min) / band)                 (1 full, 0 empty)
        (T2)  sigma = 1 - smoothstep((T - T_max + band) / band)      (1 below the top, 0 full)
        (T3)  d = (1 - gamma) d_max
        (T4)  a = a_0 + gamma da - Md^-1 d v
        (T5)  dT/dt = sigma (v^T Cd v + d |v|^2) - gamma v^T Md da - F . (v - w)

    As the tank empties the injection is faded out (``gamma``, (T4)) and a damping
    ``d`` fades in (T3) that slows the reference, the one lever the outer loop has
    on the active part; what it dissipates (T5) puts back into the tank. Above
    ``T_max`` the damping's energy is dissipated instead of stored (Ferraguti's
    ``sigma``), so a long passive stretch cannot bank energy for a later burst.
    By (P2), (T4) and (T5)

        (T6)  d(H + T)/dt = F . w - (1 - sigma)(v^T Cd v + d |v|^2)

    so while ``T >= 0`` the energy the outer loop lets the robot deliver to the
    operator, ``-int F . w dt``, is at most ``T(0) + H(0)`` (``H(0) = 0`` at the
    start). ``T`` is not kept above 0 by construction: once the reference is held
    by ``d``, the arm's own kinetic energy and the inner loop's tracking error
    (storage the outer loop does not see) still reach the port, and the tank
    records them as an overdraft (docs/passivity.md).

    With ``port="admittance"`` the tank is Ferraguti's exactly: (T5) without the
    active part ``F . (v - w)``, so

        (T7)  d(H + T)/dt = F . v - (1 - sigma)(v^T Cd v + d |v|^2)

    and since at ``T <= T_min`` the gain is 0 and ``dT/dt >= 0``, ``T >= T_min`` for
    all time: the admittance's own port ``(F, v)`` is passive, ``-int F . v dt <=
    T(0) - T_min + H(0)``. That is a guarantee about the virtual model only; the
    measured port ``(F, w)`` is not bounded by it (a stiff operator still drives
    the loop unstable through the inner loop's lag, which this tank does not see).

    Put the tank after the shapers whose injection it meters and before the safety
    layer and the emergency stop, whose actions must never be faded.

    Recorded: ``tank_level`` ``T`` (J); ``tank_filled`` ``int sigma (v^T Cd v + d |v|^2) dt``
    and ``tank_drained`` ``int (gamma v^T Md da + F . (v - w)) dt`` (J; without ``F . (v - w)``
    on the admittance port), so that
    ``tank_level + tank_drained - tank_filled = initial``; ``tank_gain`` ``gamma``;
    ``tank_damping`` ``d`` (N s/m).

    Parameters
    ----------
    initial : float
        ``T(0)``, J (> lower; default 1).
    lower : float
        ``T_min``, J (>= 0, default 0.1): below ``lower + band`` the actions fade out.
    upper : float
        ``T_max``, J (default 5; at least ``lower + 2 band`` and at least ``initial``).
    band : float
        Width of the switches (T1), (T2), J (> 0, default 0.1).
    max_damping : float
        ``d_max``, the largest damping the tank adds, N s/m (>= 0, default 200). With
        explicit RK4 at step ``dt`` keep ``d_max dt / Md`` well under 2.8.
    port : str
        ``"measured"`` (default): drained by the active part of the measured port, (T5);
        ``"admittance"``: by the shapers' injection only, (T7).
    """

    PARAMETERS: ClassVar = (
        Parameter("initial", "J", "a number > lower, at most upper"),
        Parameter("lower", "J", "a number >= 0"),
        Parameter("upper", "J", "a number >= lower + 2 band"),
        Parameter("band", "J", "a number > 0"),
        Parameter("max_damping", "N s/m", "a number >= 0"),
        Parameter("port", "", "'measured' or 'admittance'"),
    )

    initial: jax.Array
    lower: jax.Array
    upper: jax.Array
    band: jax.Array
    max_damping: jax.Array
    port: str = eqx.field(static=True)

    def __init__(self, initial=1.0, lower=0.1, upper=5.0, band=0.1, max_damping=200.0, port="measured"):
        lo = v.number("lower", lower, nonnegative=True)
        width = v.number("band", band, positive=True)
        top = v.number("upper", upper, positive=True)
        start = v.number("initial", initial, positive=True)
        if top < lo + 2 * width:
            raise ParameterError("upper", upper, f"a number >= lower + 2 band = {lo + 2 * width:g} J")
        if not lo < start <= top:
            raise ParameterError("initial", initial, f"a number > lower = {lo:g} J and <= upper = {top:g} J")
        self.initial, self.lower, self.upper, self.band = (jnp.asarray(x) for x in (start, lo, top, width))
        self.max_damping = v.scalar("max_damping", max_damping, nonnegative=True)
        if port not in PORTS:
            raise ParameterError("port", port, "'measured' or 'admittance'")
        self.port = port

    def check(self, robot, admittance) -> None:
        _cartesian_only("tank", admittance)

    def init(self, t0, robot, admittance):
        zero = jnp.zeros(())
        return (self.initial, zero, zero)

    def __call__(self, ctx: ShapingContext, state, xddot_r):
        level = state[0]
        adm = ctx.admittance
        F, vel, w = port(ctx)
        a0 = _nominal(ctx)
        da = xddot_r - a0
        gain = smoothstep((level - self.lower) / self.band)
        keep = 1.0 - smoothstep((level - self.upper + self.band) / self.band)
        p_damp = vel @ adm.Cd @ vel
        p_active = F @ (vel - w) if self.port == "measured" else jnp.zeros(())
        damping = (1.0 - gain) * self.max_damping
        filled = keep * (p_damp + damping * (vel @ vel))
        drained = gain * (vel @ adm.Md @ da) + p_active
        out = a0 + gain * da - adm.Md_inv @ (damping * vel)
        signals = {"tank_level": level, "tank_filled": state[1], "tank_drained": state[2],
                   "tank_gain": gain, "tank_damping": damping}
        return out, (filled - drained, filled, drained), signals


class PassivityObserver(ReferenceShaper):
    """Time-domain passivity observer and controller (Hannaford and Ryu 2002; Ryu, Kwon and Hannaford 2004).

    Causality: the robot under admittance control is an admittance at the port
    (the measured force in, the motion out). The controller acts inside it, on the
    admittance's own force balance, as a variable damper in parallel with ``Cd``:
    velocity ``v`` in, force ``-alpha v`` out (Hannaford and Ryu's impedance-type
    PC, applied to the virtual model; the series, admittance-type PC would change
    the velocity, which a shaper, acting on the acceleration, does not).

    The observer integrates the port power and subtracts what the admittance stores:

        (O1)  E_port = int F . w dt
        (O2)  E_obs = E_0 + E_port - H            (H of (P1); H = 0 at the start)

    ``E_obs >= 0`` is passivity at the port with storage ``H`` and initial energy ``E_0``
    (Ryu, Kwon and Hannaford 2004 count the initial stored energy in the observer):
    ``-int F . w dt <= E_0 + H(0)``. With ``E_0 = 0`` (default) the controller acts on
    any deficit; but the robot under its inner loop has storage the observer does not
    see (the arm's kinetic energy, the inner loop's tracking error), which returns a few
    millijoules at the start and during a push even where the plain loop is stable
    (docs/passivity.md, "Transparency"), and at ``v`` near 0 the damping cannot dissipate
    it, so it saturates. ``E_0`` is the reserve for that, as the tank's ``T(0)``. The controller
    dissipates the observed excess ``-E_obs`` within ``tau``:

        (O3)  alpha = min(alpha_max, max(0, -E_obs) / (tau (|v|^2 + v0^2)))   (v0: V_FLOOR)
        (O4)  a = a_in - Md^-1 alpha v

    so ``dE_obs/dt`` gains ``alpha |v|^2 = -E_obs / tau`` (``|v| >> v0``, below the cap).
    On a digital loop with Euler discretization and ``tau`` its period this is
    Hannaford and Ryu's one-sample law, ``alpha(n) = -E_obs(n) / (T |v(n)|^2)``.

    Recorded: ``observer_energy`` ``E_obs`` and ``observer_port_energy`` ``E_port`` (J),
    ``observer_damping`` ``alpha`` (N s/m).

    Parameters
    ----------
    time_constant : float
        ``tau``, s (> 0, default 0.01).
    max_damping : float
        ``alpha_max``, N s/m (>= 0, default 200); see :class:`EnergyTank`'s ``max_damping``.
    initial_energy : float
        ``E_0``, J (>= 0, default 0): the energy the port may return before the controller acts.
    """

    PARAMETERS: ClassVar = (
        Parameter("time_constant", "s", "a number > 0"),
        Parameter("max_damping", "N s/m", "a number >= 0"),
        Parameter("initial_energy", "J", "a number >= 0"),
    )

    time_constant: jax.Array
    max_damping: jax.Array
    initial_energy: jax.Array

    def __init__(self, time_constant=0.01, max_damping=200.0, initial_energy=0.0):
        self.time_constant = v.scalar("time_constant", time_constant, positive=True)
        self.max_damping = v.scalar("max_damping", max_damping, nonnegative=True)
        self.initial_energy = v.scalar("initial_energy", initial_energy, nonnegative=True)

    def check(self, robot, admittance) -> None:
        _cartesian_only("observer", admittance)

    def init(self, t0, robot, admittance):
        return jnp.zeros(())

    def __call__(self, ctx: ShapingContext, state, xddot_r):
        F, vel, w = port(ctx)
        observed = self.initial_energy + state - _storage(ctx)
        alpha = _damping(-observed / self.time_constant, vel, self.max_damping)
        out = xddot_r - ctx.admittance.Md_inv @ (alpha * vel)
        signals = {"observer_energy": observed, "observer_port_energy": state, "observer_damping": alpha}
        return out, F @ w, signals
