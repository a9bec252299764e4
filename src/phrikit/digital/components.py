"""The effects of a digital loop, each a small frozen module of validated parameters.

Each component states, in one place, every parameter's name, unit, bound and
default: the numpydoc ``Parameters`` section, the constructor's signature
(defaults) and its :data:`PARAMETERS` table ``(name, unit, allowed)``, which
the constructor's checks use for their messages. A component is either on
the controller side (``SIDE = "firmware"``: it runs in the real controller,
beside a real arm) or on the simulation side (``SIDE = "plant"``: it stands
for what the world adds and exists only in simulation).

Every bad value raises one :class:`~phrikit.errors.ParameterError` naming the
field.
"""

from __future__ import annotations

from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.special
import numpy as np

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.errors import ParameterError

__all__ = [
    "Actuator",
    "AntiWindup",
    "Encoder",
    "ForceFilter",
    "ForceSensor",
    "Jitter",
    "PacketLoss",
    "Parameter",
    "VelocityEstimator",
]


def _allowed(cls, name: str) -> str:
    return next(p.allowed for p in cls.PARAMETERS if p.name == name)


def _integer(cls, name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ParameterError(name, value, _allowed(cls, name))
    return int(value)


def _number(cls, name: str, value, low: float, high: float = np.inf, *, open_low=False, open_high=False):
    """A float64 JAX scalar in the interval (low/[low, high]/high)."""
    if v.is_traced(value):
        return value
    try:
        x = float(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        raise ParameterError(name, value, _allowed(cls, name)) from None
    if np.ndim(value) != 0 or not np.isfinite(x):
        raise ParameterError(name, value, _allowed(cls, name))
    bad_low = x <= low if open_low else x < low
    bad_high = x >= high if open_high else x > high
    if bad_low or bad_high:
        raise ParameterError(name, value, _allowed(cls, name))
    return jnp.asarray(x, dtype=jnp.float64)


def _per_axis(cls, name: str, value, *, positive: bool):
    """A float64 scalar or 1-D vector (one entry per joint or axis), finite, >= 0 or > 0."""
    if v.is_traced(value):
        return value
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, value, _allowed(cls, name)) from None
    ok = arr.ndim <= 1 and arr.size >= 1 and np.all(np.isfinite(arr))
    ok = ok and bool(np.all(arr > 0) if positive else np.all(arr >= 0))
    if not ok:
        raise ParameterError(name, value, _allowed(cls, name))
    return jnp.asarray(arr, dtype=jnp.float64)


def _per_axis_signed(cls, name: str, value):
    if v.is_traced(value):
        return value
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, value, _allowed(cls, name)) from None
    if arr.ndim > 1 or arr.size < 1 or not np.all(np.isfinite(arr)):
        raise ParameterError(name, value, _allowed(cls, name))
    return jnp.asarray(arr, dtype=jnp.float64)


def _value(x) -> Any:
    """A parameter as plain JSON data (for ``describe`` and the result's info)."""
    if x is None or isinstance(x, str | bool | int):
        return x
    arr = np.asarray(x)
    return arr.item() if arr.ndim == 0 else arr.tolist()


class Component(eqx.Module):
    """Shared behaviour: the parameter table and a JSON description."""

    PARAMETERS: ClassVar[tuple[Parameter, ...]] = ()
    SIDE: ClassVar[str] = "firmware"

    def describe(self) -> dict[str, Any]:
        """``{parameter: value}`` as plain JSON data."""
        return {p.name: _value(getattr(self, p.name)) for p in self.PARAMETERS}


def check_length(field: str, value, n: int) -> None:
    """Raise unless ``value`` is a scalar or has ``n`` entries (one per joint or axis)."""
    shape = np.shape(value)
    if shape not in ((), (n,)):
        raise ParameterError(field, _value(value), f"a scalar or {n} entries (got shape {shape})")


# --- simulation side ---------------------------------------------------------------


class Encoder(Component):
    """Joint encoders: each position is read as the nearest whole number of counts.

    Parameters
    ----------
    counts_per_rev : int
        Counts per revolution, an integer >= 1 (default 614,400, the encoders of
        Xian and Dixon's RISE test rigs). The resolution is ``2 pi / counts_per_rev`` rad.
    """

    counts_per_rev: jax.Array
    PARAMETERS: ClassVar = (Parameter("counts_per_rev", "counts/rev", "an integer >= 1"),)
    SIDE: ClassVar[str] = "plant"

    def __init__(self, counts_per_rev: int = 614_400):
        self.counts_per_rev = jnp.asarray(float(_integer(Encoder, "counts_per_rev", counts_per_rev, 1)))

    def measure(self, q):
        """``q`` (rad) rounded to the nearest count, rad."""
        per_rad = self.counts_per_rev / (2 * jnp.pi)
        return jnp.round(q * per_rad) / per_rad


class ForceSensor(Component):
    """The force/torque sensor's errors on the human force ``F_h``: bias and Gaussian noise.

    The sensor reads ``F_h + bias + noise`` with ``noise ~ N(0, noise_std^2)``
    drawn independently per axis and per period.

    Parameters
    ----------
    noise_std : float or array_like
        Standard deviation per task axis, N, >= 0 (default 0).
    bias : float or array_like
        Constant offset per task axis, N (default 0).
    """

    noise_std: jax.Array
    bias: jax.Array
    PARAMETERS: ClassVar = (
        Parameter("noise_std", "N", "finite numbers >= 0, a scalar or one per task axis"),
        Parameter("bias", "N", "finite numbers, a scalar or one per task axis"),
    )
    SIDE: ClassVar[str] = "plant"

    def __init__(self, noise_std=0.0, bias=0.0):
        self.noise_std = _per_axis(ForceSensor, "noise_std", noise_std, positive=False)
        self.bias = _per_axis_signed(ForceSensor, "bias", bias)

    @property
    def random(self) -> bool:
        return bool(np.any(np.asarray(self.noise_std) > 0))

    def measure(self, F, u):
        """The reading of the true force ``F`` (N); ``u`` holds this period's uniforms in (0, 1), one per axis."""
        noise = self.noise_std * (jnp.sqrt(2.0) * jax.scipy.special.erfinv(2 * u - 1))
        return F + self.bias + noise


class Jitter(Component):
    """Timing jitter: each period truly lasts ``T_s (1 + eps)``, ``eps ~ U[-amplitude, amplitude]``.

    The plant integrates the true interval; the controller believes ``T_s``.

    Parameters
    ----------
    amplitude : float
        Largest relative deviation of a period, in [0, 1) (dimensionless, default 0.05).
    """

    amplitude: jax.Array
    PARAMETERS: ClassVar = (Parameter("amplitude", "1", "a number in [0, 1)"),)
    SIDE: ClassVar[str] = "plant"

    def __init__(self, amplitude: float = 0.05):
        self.amplitude = _number(Jitter, "amplitude", amplitude, 0.0, 1.0, open_high=True)

    def relative_error(self, u):
        """This period's ``eps`` from a uniform ``u`` in (0, 1)."""
        return self.amplitude * (2 * u - 1)


class PacketLoss(Component):
    """Lost command packets: the plant then holds the last torque it received.

    ``max_consecutive`` losses in a row stop the run with status
    ``"packet_loss"``, as the Franka FCI stops the arm.

    Parameters
    ----------
    probability : float
        Probability that a period's command is lost, in [0, 1] (default 1e-3).
    max_consecutive : int
        Consecutive losses that stop the run, an integer >= 1 (default 20, the Franka FCI's).
    """

    probability: jax.Array
    max_consecutive: jax.Array
    PARAMETERS: ClassVar = (
        Parameter("probability", "1", "a number in [0, 1]"),
        Parameter("max_consecutive", "periods", "an integer >= 1"),
    )
    SIDE: ClassVar[str] = "plant"

    def __init__(self, probability: float = 1e-3, max_consecutive: int = 20):
        self.probability = _number(PacketLoss, "probability", probability, 0.0, 1.0)
        self.max_consecutive = jnp.asarray(_integer(PacketLoss, "max_consecutive", max_consecutive, 1))

    def lost(self, u):
        """Whether this period's packet is lost, from a uniform ``u`` in (0, 1): ``u < probability``."""
        return u < self.probability


# --- controller side ---------------------------------------------------------------


def _tustin_k(cutoff, period):
    """``tan(pi f_c T_s)``: the bilinear (Tustin) map with the cutoff prewarped."""
    return jnp.tan(jnp.pi * cutoff * period)


class VelocityEstimator(Component):
    """Joint velocity from position samples: backward difference, then a low-pass filter.

    ``v_k = (q_k - q_{k-1}) / T_s`` is filtered by a first-order low-pass
    (``"lowpass"``), a second-order Butterworth (``"butterworth"``), both
    discretised by the bilinear (Tustin) transform with the cutoff prewarped,
    or not at all (``"none"``). The filter starts at rest at the initial
    velocity it is given.

    Parameters
    ----------
    filter : {"lowpass", "butterworth", "none"}
        The filter after the difference (default "lowpass").
    cutoff : float
        Cutoff frequency, Hz, > 0 and below the Nyquist frequency ``1 / (2 T_s)``
        (default 100).
    """

    filter: str = eqx.field(static=True)
    cutoff: jax.Array
    PARAMETERS: ClassVar = (
        Parameter("filter", "", "one of 'lowpass', 'butterworth', 'none'"),
        Parameter("cutoff", "Hz", "a number > 0, below the Nyquist frequency 1 / (2 period)"),
    )

    def __init__(self, filter: str = "lowpass", cutoff: float = 100.0):
        self.filter = v.choice("filter", filter, ("lowpass", "butterworth", "none"))
        self.cutoff = _number(VelocityEstimator, "cutoff", cutoff, 0.0, open_low=True)

    def init(self, q, qdot, period):
        """State for a filter at rest at ``qdot``, with ``q`` the first sample to come."""
        q_prev = q - period * qdot
        if self.filter == "none":
            return (q_prev,)
        if self.filter == "lowpass":
            return (q_prev, qdot, qdot)
        return (q_prev, qdot, qdot, qdot, qdot)

    def update(self, state, q, period):
        """``(qdot estimate, next state)`` from the new sample ``q``."""
        raw = (q - state[0]) / period
        if self.filter == "none":
            return raw, (q,)
        K = _tustin_k(self.cutoff, period)
        if self.filter == "lowpass":
            _, x1, y1 = state
            y = (K * (raw + x1) - (K - 1) * y1) / (1 + K)
            return y, (q, raw, y)
        _, x1, x2, y1, y2 = state
        b0, b1, b2, a1, a2 = butterworth_coefficients(K)
        y = b0 * raw + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        return y, (q, raw, x1, y, y1)


def butterworth_coefficients(K):
    """``(b0, b1, b2, a1, a2)`` of the Tustin second-order Butterworth low-pass, ``K = tan(pi f_c T_s)``."""
    r2 = jnp.sqrt(2.0)
    norm = 1 / (1 + r2 * K + K * K)
    b0 = K * K * norm
    return b0, 2 * b0, b0, 2 * (K * K - 1) * norm, (1 - r2 * K + K * K) * norm


class ForceFilter(Component):
    """Filtering of the measured force in the controller.

    ``"exponential"``: ``y_k = c x_k + (1 - c) y_{k-1}``, the exponential
    smoothing of ros2_control's admittance_controller with its
    ``filter_coefficient`` ``c``; ``"lowpass"``: a first-order low-pass at
    ``cutoff``, discretised by the bilinear (Tustin) transform with prewarping.
    The filter starts at rest at the first reading.

    Parameters
    ----------
    kind : {"exponential", "lowpass"}
        The filter (default "exponential").
    coefficient : float
        Weight of the new sample in (0, 1] (dimensionless, default 0.05,
        admittance_controller's ``filter_coefficient``); used by "exponential".
    cutoff : float
        Cutoff frequency, Hz, > 0 and below the Nyquist frequency (default 10);
        used by "lowpass".
    """

    kind: str = eqx.field(static=True)
    coefficient: jax.Array
    cutoff: jax.Array
    PARAMETERS: ClassVar = (
        Parameter("kind", "", "one of 'exponential', 'lowpass'"),
        Parameter("coefficient", "1", "a number in (0, 1]"),
        Parameter("cutoff", "Hz", "a number > 0, below the Nyquist frequency 1 / (2 period)"),
    )

    def __init__(self, kind: str = "exponential", coefficient: float = 0.05, cutoff: float = 10.0):
        self.kind = v.choice("kind", kind, ("exponential", "lowpass"))
        self.coefficient = _number(ForceFilter, "coefficient", coefficient, 0.0, 1.0, open_low=True)
        self.cutoff = _number(ForceFilter, "cutoff", cutoff, 0.0, open_low=True)

    def init(self, F):
        return (F, F)

    def update(self, state, F, period):
        """``(filtered force, next state)`` from the new reading ``F`` (N)."""
        x1, y1 = state
        if self.kind == "exponential":
            y = self.coefficient * F + (1 - self.coefficient) * y1
        else:
            K = _tustin_k(self.cutoff, period)
            y = (K * (F + x1) - (K - 1) * y1) / (1 + K)
        return y, (F, y)


class CommandState(NamedTuple):
    """``filtered``: the low-pass output (N m); ``sent``: the last torque command sent (N m)."""

    filtered: jax.Array
    sent: jax.Array


class Actuator(Component):
    """Shaping of the torque command, in the order libfranka applies it.

    A first-order low-pass (libfranka's ``lowpassFilter``,
    ``y_k = g x_k + (1 - g) y_{k-1}``, ``g = T_s / (T_s + 1 / (2 pi f_c))``),
    then the symmetric per-joint torque limits, then the torque-rate limit
    (``|tau_k - tau_{k-1}| <= rate_limit T_s``). The command sent therefore
    obeys both limits exactly. What the limits remove (the low-pass output
    minus the command) is the excess anti-windup acts on.

    Parameters
    ----------
    torque_limit : float or array_like, optional
        ``|tau_i| <= torque_limit_i``, N m, > 0, one per joint or a scalar
        (default None: no limit).
    rate_limit : float or array_like, optional
        ``|dtau_i/dt| <= rate_limit_i``, N m/s, > 0 (default 1000, the Franka
        FCI's; None: no limit).
    cutoff : float, optional
        Low-pass cutoff, Hz, > 0 (default 100, libfranka's default; None: no filter).
    """

    torque_limit: jax.Array | None
    rate_limit: jax.Array | None
    cutoff: jax.Array | None
    PARAMETERS: ClassVar = (
        Parameter("torque_limit", "N m", "numbers > 0 (a scalar or one per joint), or None"),
        Parameter("rate_limit", "N m/s", "numbers > 0 (a scalar or one per joint), or None"),
        Parameter("cutoff", "Hz", "a number > 0, or None"),
    )

    def __init__(self, torque_limit=None, rate_limit=1000.0, cutoff: float | None = 100.0):
        self.torque_limit = None if torque_limit is None else _per_axis(
            Actuator, "torque_limit", torque_limit, positive=True
        )
        self.rate_limit = None if rate_limit is None else _per_axis(Actuator, "rate_limit", rate_limit, positive=True)
        self.cutoff = None if cutoff is None else _number(Actuator, "cutoff", cutoff, 0.0, open_low=True)

    def init(self, tau):
        """State as if ``tau`` (N m) had been requested for ever."""
        return CommandState(tau, self._clip(tau))

    def _clip(self, tau):
        return tau if self.torque_limit is None else jnp.clip(tau, -self.torque_limit, self.torque_limit)

    def shape(self, state: CommandState, tau, period):
        """``(command sent, excess, next state)`` for the requested torque ``tau`` (N m)."""
        filtered = tau
        if self.cutoff is not None:
            g = period / (period + 1 / (2 * jnp.pi * self.cutoff))
            filtered = g * tau + (1 - g) * state.filtered
        sent = self._clip(filtered)
        if self.rate_limit is not None:
            step = self.rate_limit * period
            change = sent - state.sent
            # Where the rate is within the limit the command is the clipped value itself (no
            # rounding), so the excess is exactly 0 unless a limit acts.
            sent = jnp.where(jnp.abs(change) <= step, sent, self._clip(state.sent + jnp.sign(change) * step))
        return sent, filtered - sent, CommandState(filtered, sent)


class AntiWindup(Component):
    """Anti-windup of a controller's integral while the command is limited.

    The controller names its integral (``Controller.windup_integral``, a
    state field that enters ``U`` with a minus sign, as in RISE and ARINNSE)
    and its adaptation states (``Controller.windup_adaptation``). With the
    excess ``e = request - command`` of :class:`Actuator`, per joint:

    - ``"clamping"`` (conditional integration, the default): the integral
      stops wherever its rate would push ``U`` further into the limit
      (``rate * e < 0``); it may always unwind;
    - ``"back_calculation"``: ``rate += gain * e``, which drives the request
      back to the limit with time constant ``1 / gain``.

    With ``freeze_adaptation`` the adaptation states (ARINNSE's ``W_hat`` and
    the integral of its robust gain) stop while any joint is limited.

    Parameters
    ----------
    method : {"clamping", "back_calculation"}
        Default "clamping".
    gain : float
        Back-calculation gain, 1/s, > 0 with ``gain * period <= 1`` (default 100).
    freeze_adaptation : bool
        Default True.
    """

    method: str = eqx.field(static=True)
    gain: jax.Array
    freeze_adaptation: bool = eqx.field(static=True)
    PARAMETERS: ClassVar = (
        Parameter("method", "", "one of 'clamping', 'back_calculation'"),
        Parameter("gain", "1/s", "a number > 0 with gain * period <= 1"),
        Parameter("freeze_adaptation", "", "True or False"),
    )

    def __init__(self, method: str = "clamping", gain: float = 100.0, freeze_adaptation: bool = True):
        self.method = v.choice("method", method, ("clamping", "back_calculation"))
        self.gain = _number(AntiWindup, "gain", gain, 0.0, open_low=True)
        if not isinstance(freeze_adaptation, bool):
            raise ParameterError("freeze_adaptation", freeze_adaptation, _allowed(AntiWindup, "freeze_adaptation"))
        self.freeze_adaptation = freeze_adaptation

    def correct(self, controller, d_state, excess):
        """``d_state`` with the integral's rate (and the adaptation's) corrected for ``excess`` (N m)."""
        name = controller.windup_integral
        rate = getattr(d_state, name)
        if self.method == "clamping":
            rate = jnp.where(rate * excess < 0, 0.0, rate)
        else:
            rate = rate + self.gain * excess
        d_state = d_state._replace(**{name: rate})
        if self.freeze_adaptation and controller.windup_adaptation:
            limited = jnp.any(excess != 0)
            d_state = d_state._replace(
                **{f: jnp.where(limited, 0.0, getattr(d_state, f)) for f in controller.windup_adaptation}
            )
        return d_state
