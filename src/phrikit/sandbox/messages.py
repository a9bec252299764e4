"""Every message a sandbox page may send, as pydantic models (SI units).

A message is one JSON object whose ``type`` names its model; unknown types,
unknown fields (``extra="forbid"``), wrong types (``strict``), NaN or inf and
out-of-range values are refused with one error reply naming the field, and
the session goes on. The controller messages are generated from the
registered controllers' ``PARAMETERS`` (:class:`ControllerMessage`): lower
bounds as the experiment files have them, upper bounds the declared
``ui_max``, chosen so that a 1 kHz loop stays stable and a page cannot ask
for absurd values; the other messages' upper bounds are the sandbox's. The digital-loop options are checked a
second time by constructing the :mod:`phrikit.digital` components, whose
``PARAMETERS`` tables state what they allow (a cutoff under the Nyquist
frequency, for instance).

The shapers' messages (:class:`ShaperMessage`: ``modes``, ``variable_admittance``,
``tank``, ``observer``, ``safety``, one per entry of
:data:`phrikit.sandbox.session.SHAPERS`) are generated from each class's
``PARAMETERS``: each parameter a field taking a number, a list of numbers, a
boolean or null (a word where the class's default is one: the tank's
``port``), checked by constructing the class (their ``PARAMETERS`` state what
they allow in words). Lists are as long as the arm needs (one per joint or
per task axis): the server checks the lengths against the session's arm.
"""

from __future__ import annotations

import functools
import inspect
import operator
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, TypeAdapter, create_model
from pydantic_core import PydanticCustomError

from phrikit.interaction.admittance import CartesianAdmittance
from phrikit.yamlfile import tagged_union

__all__ = ["MAX_MESSAGE_BYTES", "SPEEDS", "ClientMessage", "ControllerMessage", "ShaperMessage", "parse"]

#: Largest client message, bytes (a settings message is under 400).
MAX_MESSAGE_BYTES = 4096


def _real(ge=None, gt=None, le=None, lt=None):
    return Annotated[float, Field(strict=True, allow_inf_nan=False, ge=ge, gt=gt, le=le, lt=lt)]


#: Most entries of a per-joint or per-axis list (the server checks a list against the session's arm).
MAX_ENTRIES = 16


def _list(ge=None, gt=None, le=None, min_length=1, max_length=MAX_ENTRIES):
    return Annotated[list[_real(ge=ge, gt=gt, le=le)], Field(min_length=min_length, max_length=max_length)]


def _axes(ge=None, gt=None, le=None):
    """One number per task axis: two (a planar arm) or three."""
    return _list(ge=ge, gt=gt, le=le, min_length=2, max_length=3)


class _Message(BaseModel):
    # Strict types (an int is a float, a string is not a number); no extra keys; frozen.
    model_config = ConfigDict(extra="forbid", frozen=True)


class Pointer(_Message):
    """The cursor (m) in the plane of the view dragged in, and whether the end-effector is grabbed.

    The view's two coordinates are given (``x`` and ``y`` for the top view,
    ``x`` and ``z`` for the side view; all three for a 3-D spring); a
    coordinate left out is held at the end-effector's, so the spring pulls
    in the view's plane only.
    """

    type: Literal["pointer"]
    x: _real(ge=-2.0, le=2.0)
    y: _real(ge=-2.0, le=2.0) | None = None
    z: _real(ge=-2.0, le=2.0) | None = None
    down: Annotated[bool, Field(strict=True)]

    def position(self) -> dict[str, float]:
        """The coordinates given, by axis name."""
        return {a: getattr(self, a) for a in "xyz" if getattr(self, a) is not None}


class ControllerMessage(_Message):
    """Switch to the registered controller ``name``, with all its ``gains`` (None: the ones the session has).

    One subclass per controller of :data:`phrikit.controllers.CONTROLLERS`,
    generated from its ``PARAMETERS``: the numbers and per-joint numbers
    (as many as the session's arm has joints), with the declared lower
    bounds and ``ui_max`` as the upper bound (none where it has none).
    Nested sections (ARINNSE's ``rbf``) stay as the experiment file sets them.
    """

    type: Literal["controller"]


def _gain(p):
    if p.kind == "per_joint":
        return _list(ge=p.ge, gt=p.gt, le=p.ui_max)
    return _real(ge=p.ge, gt=p.gt, lt=p.lt, le=p.ui_max)


def _controller_message(name: str, cls: type):
    gains = create_model(f"{name}Gains", __base__=_Message, __module__=__name__,
                         __doc__=f"The gains of {cls.__qualname__} the page may set (its PARAMETERS; SI units).",
                         **{p.name: (_gain(p), ...) for p in cls.PARAMETERS if p.kind in ("real", "per_joint")})
    model = create_model(f"Controller{name}", __base__=ControllerMessage, __module__=__name__,
                         name=(Literal[name], ...), gains=(gains | None, None))
    globals()[gains.__name__], globals()[model.__name__] = gains, model
    return model


_CONTROLLER_MESSAGES: dict[str, type[ControllerMessage]] = {}


def _controller_union():
    from phrikit.controllers import CONTROLLERS

    return tagged_union(CONTROLLERS, _CONTROLLER_MESSAGES,
                        lambda name: _controller_message(name, CONTROLLERS[name]), "name")


Controller = _controller_union()


class _AdmittanceBase(_Message):
    type: Literal["admittance"]


#: ``Md (xddot_r - xddot_d) + Cd (xdot_r - xdot_d) + Gd (x_r - x_d) = F_h - F_d``, diagonal, one number per task
#: axis: the keys, units and bounds of ``CartesianAdmittance.PARAMETERS`` (``ui_min``/``ui_max`` on the page).
Admittance = create_model(
    "Admittance", __base__=_AdmittanceBase, __module__=__name__,
    __doc__="The admittance's diagonal Md (kg), Cd (N s/m), Gd (N/m), one number per task axis.",
    **{p.name: (_axes(ge=p.ge if p.ui_min is None else p.ui_min, gt=p.gt if p.ui_min is None else None,
                      le=p.ui_max), ...) for p in CartesianAdmittance.PARAMETERS})


class Disturbance(_Message):
    """Joint disturbance ``f_d(t) = amplitude sin(omega t)`` (N m, one per joint; rad/s)."""

    type: Literal["disturbance"]
    amplitude: _list(ge=0, le=50)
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
    torque_limit: _list(gt=0, le=1000) | None = None  # N m, one per joint (None: the session's)
    rate_limit: _real(gt=0, le=1e5) = 1000.0  # N m/s
    actuator_cutoff: _real(gt=0, lt=500) = 100.0  # Hz


class ShaperMessage(_Message):
    """Turn a reference shaper on (with any of its parameters; those left out keep the session's) or off.

    One subclass per shaper the page controls (:data:`phrikit.sandbox.session.SHAPERS`: the cooperation
    modes, the variable admittance, the energy tank, the passivity observer, the safety layer), generated
    from its ``PARAMETERS``.
    """

    enabled: Annotated[bool, Field(strict=True)]


#: What a shaper parameter may be given as; its class's constructor checks the value.
_VALUE = Annotated[bool, Field(strict=True)] | _real() | _list() | None
#: A parameter whose default is a word (the tank's ``port``): a short string, checked by the class.
_WORD = Annotated[str, Field(strict=True, max_length=32)]


def _shaper_message(kind: str, cls: type):
    defaults = inspect.signature(cls.__init__).parameters
    fields = {p.name: (_WORD if isinstance(defaults[p.name].default, str) else _VALUE, None)
              for p in cls.PARAMETERS}
    model = create_model(f"{cls.__name__}Message", __base__=ShaperMessage, __module__=__name__,
                         __doc__=f"The page's {kind} control: {cls.__qualname__}'s PARAMETERS (SI units).",
                         type=(Literal[kind], ...), **fields)
    globals()[model.__name__] = model
    return model


def _shapers():
    from phrikit.sandbox.session import SHAPERS

    return tuple(_shaper_message(kind, cls) for kind, cls in SHAPERS.items())


#: The shapers' messages, in the order of :data:`phrikit.sandbox.session.SHAPERS`, and their union.
SHAPER_MESSAGES = _shapers()
Shaper = functools.reduce(operator.or_, SHAPER_MESSAGES)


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


def _client_message():
    return Annotated[
        Pointer | Controller | Admittance | Disturbance | Spring | Digital | Shaper | Pause | Resume | Reset
        | Speed | Record | Ping,
        Field(discriminator="type"),
    ]


ClientMessage = _client_message()
_ADAPTER = TypeAdapter(ClientMessage)


def _controllers_registered() -> None:
    """A controller was registered (:func:`phrikit.controllers.register`): the page may now switch to it."""
    global Controller, ClientMessage, _ADAPTER
    Controller = _controller_union()
    ClientMessage = _client_message()
    _ADAPTER = TypeAdapter(ClientMessage)


def _subscribe() -> None:
    from phrikit.controllers.registry import subscribe

    subscribe(_controllers_registered)


_subscribe()

#: The message types, for the error reply and the tests.
TYPES = ("pointer", "controller", "admittance", "disturbance", "spring", "digital",
         *(m.model_fields["type"].annotation.__args__[0] for m in SHAPER_MESSAGES), "pause", "resume", "reset",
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
