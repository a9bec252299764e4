"""Every message a sandbox page may send, as pydantic models (SI units).

A message is one JSON object whose ``type`` names its model; unknown types,
unknown fields (``extra="forbid"``), wrong types (``strict``), NaN or inf and
out-of-range values are refused with one error reply naming the field, and
the session goes on. Lower bounds are those of the experiment-file schema
(:mod:`phrikit.experiments.schema`, which repeats the classes' own checks);
upper bounds are the sandbox's, chosen so that a 1 kHz loop stays stable and
a page cannot ask for absurd values. The digital-loop options are checked a
second time by constructing the :mod:`phrikit.digital` components, whose
``PARAMETERS`` tables state what they allow (a cutoff under the Nyquist
frequency, for instance).

Room for the safety options and operator models of issue #12: add a model
here and a branch in :meth:`phrikit.sandbox.server.apply`; the page's
``Safety`` fieldset is where their controls go.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, TypeAdapter
from pydantic_core import PydanticCustomError

__all__ = ["MAX_MESSAGE_BYTES", "SPEEDS", "ClientMessage", "parse"]

#: Largest client message, bytes (a settings message is under 400).
MAX_MESSAGE_BYTES = 4096


def _real(ge=None, gt=None, le=None, lt=None):
    return Annotated[float, Field(strict=True, allow_inf_nan=False, ge=ge, gt=gt, le=le, lt=lt)]


def _pair(ge=None, gt=None, le=None):
    return Annotated[list[_real(ge=ge, gt=gt, le=le)], Field(min_length=2, max_length=2)]


class _Message(BaseModel):
    # Strict types (an int is a float, a string is not a number); no extra keys; frozen.
    model_config = ConfigDict(extra="forbid", frozen=True)


class Pointer(_Message):
    """The cursor in the arm's plane (m) and whether the end-effector is grabbed."""

    type: Literal["pointer"]
    x: _real(ge=-2.0, le=2.0)
    y: _real(ge=-2.0, le=2.0)
    down: Annotated[bool, Field(strict=True)]


class ARINNSEGains(_Message):
    ks: _real(gt=0, le=1000)  # N m s/rad
    kw: _real(ge=0, le=100)
    kn: _real(ge=0, le=100)
    xi: _real(gt=0, le=1000)  # 1/s
    eta: _pair(gt=0, le=100)  # 1/s
    epsilon: _real(ge=0, le=1)  # rad/s


class RISEGains(_Message):
    ks: _real(gt=0, le=1000)
    beta: _real(ge=0, le=100)
    xi: _real(gt=0, le=1000)
    eta: _pair(gt=0, le=100)


class SMCGains(_Message):
    lam: _pair(gt=0, le=100)  # 1/s
    beta: _real(ge=0, le=100)  # N m
    boundary_layer: _real(ge=0, le=10)  # rad/s


class PDGains(_Message):
    kp: _pair(gt=0, le=5000)  # N m/rad
    kd: _pair(gt=0, le=500)  # N m s/rad


class ControllerARINNSE(_Message):
    type: Literal["controller"]
    name: Literal["ARINNSE"]
    gains: ARINNSEGains | None = None


class ControllerRISE(_Message):
    type: Literal["controller"]
    name: Literal["RISE"]
    gains: RISEGains | None = None


class ControllerSMC(_Message):
    type: Literal["controller"]
    name: Literal["SMC"]
    gains: SMCGains | None = None


class ControllerPD(_Message):
    type: Literal["controller"]
    name: Literal["PD"]
    gains: PDGains | None = None


Controller = Annotated[ControllerARINNSE | ControllerRISE | ControllerSMC | ControllerPD, Field(discriminator="name")]


class Admittance(_Message):
    """``Md (xddot_r - xddot_d) + Cd (xdot_r - xdot_d) + Gd (x_r - x_d) = F_h - F_d``, diagonal (kg, N s/m, N/m)."""

    type: Literal["admittance"]
    # Md >= 0.1 kg: with Cd <= 100 N s/m the 1 kHz Euler step of the admittance stays stable (dt Cd / Md < 2).
    Md: _pair(ge=0.1, le=100)
    Cd: _pair(ge=0, le=100)
    Gd: _pair(ge=0, le=100)


class Disturbance(_Message):
    """Joint disturbance ``f_d(t) = amplitude sin(omega t)`` (N m, rad/s)."""

    type: Literal["disturbance"]
    amplitude: _pair(ge=0, le=50)
    omega: _real(ge=0, le=20)


class Spring(_Message):
    """The mouse spring: ``F_h = stiffness (x_cursor - x)`` (N/m), length clipped to ``max_force`` (N)."""

    type: Literal["spring"]
    stiffness: _real(ge=0, le=500)
    max_force: _real(gt=0, le=50)


class Digital(_Message):
    """The digital loop's controller side (phrikit.digital): on or off, and its parts' settings."""

    type: Literal["digital"]
    enabled: Annotated[bool, Field(strict=True)]
    velocity_cutoff: _real(gt=0, lt=500) = 100.0  # Hz, low-pass of the backward-difference velocity
    force_coefficient: _real(gt=0, le=1) = 0.05  # exponential force filter
    torque_limit: _pair(gt=0, le=1000) = [60.0, 16.0]  # N m
    rate_limit: _real(gt=0, le=1e5) = 1000.0  # N m/s
    actuator_cutoff: _real(gt=0, lt=500) = 100.0  # Hz


class Pause(_Message):
    type: Literal["pause"]


class Resume(_Message):
    type: Literal["resume"]


class Reset(_Message):
    type: Literal["reset"]


#: The speeds the page offers, simulated seconds per wall-clock second.
SPEEDS = (0.1, 0.25, 0.5, 1.0)


def _speed(value: float) -> float:
    # A number, then a member of SPEEDS: a Literal of floats would take true for 1.0 (True == 1) and
    # need 1 and 1.0 both listed, which its error message then prints twice.
    if value not in SPEEDS:
        allowed = ", ".join(f"{s:g}" for s in SPEEDS[:-1]) + f" or {SPEEDS[-1]:g}"
        raise PydanticCustomError("speed", "Input should be " + allowed)
    return value


class Speed(_Message):
    """Simulated seconds per wall-clock second (1 is real time): one of :data:`SPEEDS`."""

    type: Literal["speed"]
    value: Annotated[_real(), AfterValidator(_speed)]


class Record(_Message):
    """Start a recording, or stop it and save it as a result file."""

    type: Literal["record"]
    action: Literal["start", "stop"]


class Ping(_Message):
    type: Literal["ping"]


ClientMessage = Annotated[
    Pointer | Controller | Admittance | Disturbance | Spring | Digital | Pause | Resume | Reset | Speed | Record | Ping,
    Field(discriminator="type"),
]

_ADAPTER = TypeAdapter(ClientMessage)

#: The message types, for the error reply and the tests.
TYPES = ("pointer", "controller", "admittance", "disturbance", "spring", "digital", "pause", "resume", "reset",
         "speed", "record", "ping")


def parse(text: str | bytes):
    """The message in ``text`` (JSON), or ``ValueError`` with a one-line reason naming the field."""
    from pydantic import ValidationError

    size = len(text.encode() if isinstance(text, str) else text)
    if size > MAX_MESSAGE_BYTES:
        raise ValueError(f"message of {size} bytes: at most {MAX_MESSAGE_BYTES} allowed")
    try:
        return _ADAPTER.validate_json(text)
    except ValidationError as err:
        first = err.errors(include_url=False)[0]
        where = ".".join(str(p) for p in first["loc"]) or "message"
        kind = first["type"]
        if kind == "json_invalid":
            raise ValueError(f"not valid JSON ({first['msg']})") from None
        if kind == "union_tag_invalid" or kind == "union_tag_not_found":
            raise ValueError(f"{where}: {first['msg']}; one of " + ", ".join(TYPES)) from None
        value = first.get("input")
        shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
        raise ValueError(f"{where} = {shown} is invalid: {first['msg']}") from None
