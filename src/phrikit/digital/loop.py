"""The container users pass: :class:`DigitalLoop`, every effect of a digital loop in one place."""

from __future__ import annotations

from typing import Any, ClassVar

import equinox as eqx
import jax
import numpy as np

from phrikit import _validation as v
from phrikit.digital.components import (
    Actuator,
    AntiWindup,
    Component,
    Encoder,
    ForceFilter,
    ForceSensor,
    Jitter,
    PacketLoss,
    Parameter,
    VelocityEstimator,
    _integer,
    _number,
    check_length,
)
from phrikit.errors import ParameterError

__all__ = ["DigitalLoop", "substeps", "whole_periods"]

#: The component fields of :class:`DigitalLoop` and the class each must be.
COMPONENTS: dict[str, type] = {
    "encoder": Encoder,
    "velocity": VelocityEstimator,
    "force_sensor": ForceSensor,
    "force_filter": ForceFilter,
    "jitter": Jitter,
    "packet_loss": PacketLoss,
    "actuator": Actuator,
    "anti_windup": AntiWindup,
}


class DigitalLoop(Component):
    """The controller as it runs on real hardware: sampled, with real sensors and actuators.

    Pass it to :func:`phrikit.simulate` (``digital=DigitalLoop(...)``, with a
    ``key``) or :func:`phrikit.simulate_batch` (``keys``, one per run). The
    controller then runs once per period ``T_s`` on sampled measurements and
    its torque is held between samples (zero-order hold); the plant is
    integrated by RK4 with ``T_s / dt`` sub-steps. Every effect is optional
    (None leaves it out); with all left out the loop is an ideal sampled
    loop that reads the true ``q``, ``qdot`` and ``F_h``.

    Controller side (what runs on the real controller; the same step serves
    a real arm): ``velocity``, ``force_filter``, ``actuator``, ``anti_windup``
    and ``discretization``. Simulation side (what the world adds):
    ``encoder``, ``force_sensor``, ``sensing_delay``, ``actuation_delay``,
    ``jitter`` and ``packet_loss``.

    Parameters
    ----------
    period : float
        Control period ``T_s``, s, > 0 (default 1e-3, 1 kHz).
    encoder : Encoder, optional
        Position quantization (default: exact positions).
    velocity : VelocityEstimator, optional
        Velocity from the position samples (default: the true velocity is read).
    force_sensor : ForceSensor, optional
        Force-sensor bias and noise (default: the exact force).
    force_filter : ForceFilter, optional
        Filtering of the measured force in the controller (default: none).
    sensing_delay : int
        Whole periods between a measurement and its use, >= 0 (default 0).
    actuation_delay : int
        Whole periods between a command and its arrival at the actuators, >= 0 (default 0).
    jitter : Jitter, optional
        Random true period lengths (default: exact periods).
    packet_loss : PacketLoss, optional
        Lost command packets (default: none lost).
    actuator : Actuator, optional
        Low-pass, torque and torque-rate limits of the command (default: none).
    anti_windup : AntiWindup, optional
        Anti-windup of the controller's integral (default: none, the integral
        winds up while the command is limited).
    discretization : {"euler", "trapezoid"}
        How the controller and outer-loop states advance once per period
        (default "euler", what firmware does). ``"euler"``:
        ``x_{k+1} = x_k + T_s f(x_k, y_k)``. ``"trapezoid"``: the trapezoidal
        (Tustin) rule closed on the newest sample ``y_k``,
        ``x_k = x_{k-1} + T_s/2 [f(x_{k-1}, y_{k-1}) + f(x~_k, y_k)]`` with the
        Euler predictor ``x~_k = x_{k-1} + T_s f(x_{k-1}, y_{k-1})``, and the
        output is computed from ``x_k`` and ``y_k``. The classical trapezoid
        needs ``f`` at the state being computed; the predictor makes it causal
        (Heun's method on the sampled measurements). Where ``f`` depends on
        the measurements only (the integrals of RISE and of ARINNSE's robust
        gain) it is exactly the trapezoid of the sampled integrand, with no
        lag. It costs a second evaluation of the law per period.
    """

    period: jax.Array
    encoder: Encoder | None
    velocity: VelocityEstimator | None
    force_sensor: ForceSensor | None
    force_filter: ForceFilter | None
    sensing_delay: int = eqx.field(static=True)
    actuation_delay: int = eqx.field(static=True)
    jitter: Jitter | None
    packet_loss: PacketLoss | None
    actuator: Actuator | None
    anti_windup: AntiWindup | None
    discretization: str = eqx.field(static=True)
    PARAMETERS: ClassVar = (
        Parameter("period", "s", "a number > 0"),
        Parameter("sensing_delay", "periods", "an integer >= 0"),
        Parameter("actuation_delay", "periods", "an integer >= 0"),
        Parameter("discretization", "", "one of 'euler', 'trapezoid'"),
    )

    def __init__(
        self,
        period: float = 1e-3,
        encoder: Encoder | None = None,
        velocity: VelocityEstimator | None = None,
        force_sensor: ForceSensor | None = None,
        force_filter: ForceFilter | None = None,
        sensing_delay: int = 0,
        actuation_delay: int = 0,
        jitter: Jitter | None = None,
        packet_loss: PacketLoss | None = None,
        actuator: Actuator | None = None,
        anti_windup: AntiWindup | None = None,
        discretization: str = "euler",
    ):
        self.period = _number(DigitalLoop, "period", period, 0.0, open_low=True)
        given = {
            "encoder": encoder, "velocity": velocity, "force_sensor": force_sensor, "force_filter": force_filter,
            "jitter": jitter, "packet_loss": packet_loss, "actuator": actuator, "anti_windup": anti_windup,
        }
        for name, value in given.items():
            cls = COMPONENTS[name]
            if value is not None and not isinstance(value, cls):
                raise ParameterError(name, value, f"a phrikit.digital.{cls.__name__} or None")
            setattr(self, name, value)
        self.sensing_delay = _integer(DigitalLoop, "sensing_delay", sensing_delay, 0)
        self.actuation_delay = _integer(DigitalLoop, "actuation_delay", actuation_delay, 0)
        self.discretization = v.choice("discretization", discretization, ("euler", "trapezoid"))
        if not v.is_traced(period):
            self._check_rates(float(self.period))

    def _check_rates(self, T: float) -> None:
        nyquist = 0.5 / T
        for field, comp in (("velocity.cutoff", self.velocity), ("force_filter.cutoff", self.force_filter)):
            if comp is not None and not float(comp.cutoff) < nyquist:
                raise ParameterError(
                    field, float(comp.cutoff), f"a cutoff below the Nyquist frequency 1 / (2 period) = {nyquist:g} Hz"
                )
        if self.anti_windup is not None and self.anti_windup.method == "back_calculation":
            if not float(self.anti_windup.gain) * T <= 1:
                raise ParameterError(
                    "anti_windup.gain", float(self.anti_windup.gain), f"a gain <= 1 / period = {1 / T:g} 1/s"
                )

    @property
    def random(self) -> bool:
        """Whether a run needs a key: jitter, packet loss or force noise is on."""
        noisy = self.force_sensor is not None and self.force_sensor.random
        return noisy or self.jitter is not None or self.packet_loss is not None

    def check(self, robot, controller) -> None:
        """Raise :class:`ParameterError` if a per-joint or per-axis value does not fit the problem."""
        n, m = robot.n_joints, robot.task_dim
        if self.actuator is not None:
            for name in ("torque_limit", "rate_limit"):
                value = getattr(self.actuator, name)
                if value is not None:
                    check_length(f"actuator.{name}", value, n)
        if self.force_sensor is not None:
            for name in ("noise_std", "bias"):
                check_length(f"force_sensor.{name}", getattr(self.force_sensor, name), m)
        if self.anti_windup is not None and getattr(controller, "windup_integral", None) is None:
            raise ParameterError(
                "anti_windup", "AntiWindup(...)",
                f"None for {type(controller).__name__}, which has no integral (RISE and ARINNSE have one)",
            )

    def describe(self) -> dict[str, Any]:
        """Every parameter, component by component, as plain JSON data (None for an effect left out)."""
        out: dict[str, Any] = super().describe()
        for name in COMPONENTS:
            comp = getattr(self, name)
            out[name] = None if comp is None else comp.describe()
        return out


def substeps(loop: DigitalLoop, dt: float) -> int:
    """``T_s / dt`` as an integer, or a :class:`ParameterError` on ``dt``."""
    T = float(loop.period)
    n = round(T / dt)
    if n < 1 or not np.isclose(n * dt, T, rtol=1e-9, atol=0.0):
        raise ParameterError("dt", dt, f"a step that divides the period {T:g} s into a whole number of sub-steps")
    return int(n)


def whole_periods(loop: DigitalLoop, t_final) -> int:
    """``t_final / T_s`` as an integer, or a :class:`ParameterError` on ``t_final``."""
    T = float(loop.period)
    tf = v.number("t_final", t_final, positive=True)
    n = round(tf / T)
    if n < 1 or not np.isclose(n * T, tf, rtol=1e-9, atol=1e-12):
        raise ParameterError("t_final", t_final, f"a whole number (>= 1) of periods T_s = {T:g} s")
    delay = loop.sensing_delay + loop.actuation_delay
    if delay >= n:
        # No command computed from a measurement would reach the arm before the run ends.
        field = "actuation_delay" if loop.actuation_delay else "sensing_delay"
        raise ParameterError(
            f"digital.{field}", getattr(loop, field),
            f"a delay shorter than the run: sensing_delay + actuation_delay = {delay} periods, but the run has "
            f"{n} (t_final = {tf:g} s at T_s = {T:g} s), so no command would reach the arm",
        )
    return int(n)

