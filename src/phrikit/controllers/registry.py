"""The controllers known by name: the one table experiment files, sweeps, the sandbox and the digital study read.

``CONTROLLERS`` maps a name (the ``type:`` of an experiment file's
controller, the ``name`` of a sandbox controller message) to its class.
A class declares its parameters once, in ``PARAMETERS``
(:class:`phrikit._validation.Parameter`: name, SI unit, bounds; the
defaults are its ``__init__``'s), and builds itself for an arm with
:meth:`~phrikit.controllers.Controller.for_robot`; from those the schema
generates its file section, the sandbox its message and controls, and the
sweeps check their factors. A new controller is its module plus one
:func:`register` line below (from outside the package: one
``phrikit.controllers.register(MyController)`` call in your code, before the
files that name it are read).

Registering is the one change to this table after import; the modules that
generate from it (the schema, the sandbox's messages) subscribe with
:func:`subscribe` and regenerate at each registration.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable

from phrikit.controllers.arinnse import ARINNSE
from phrikit.controllers.base import Controller
from phrikit.controllers.pd import PDGravity
from phrikit.controllers.rise import RISE
from phrikit.controllers.smc import SMC
from phrikit.errors import ParameterError

__all__ = ["CONTROLLERS", "register", "subscribe"]

#: Name -> controller class, in registration order (the order files' error messages list them in).
CONTROLLERS: dict[str, type[Controller]] = {}
_SUBSCRIBERS: list[Callable[[], None]] = []
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_KINDS = ("real", "per_joint", "integer", "section")


def register(cls: type[Controller], name: str | None = None) -> type[Controller]:
    """Make ``cls`` known as ``name`` (default its class name) to experiment files, sweeps and the sandbox.

    Returns ``cls``, so it also works as a class decorator. Registering a
    name again with the same class changes nothing; another class under a
    taken name is refused.

    Raises
    ------
    ParameterError
        ``cls`` is not a :class:`Controller`, ``name`` is not an identifier
        (a letter, then letters, digits or ``_``) or is taken, or a
        ``PARAMETERS`` entry is not a constructor argument or has an unknown
        ``kind``.
    """
    if not (inspect.isclass(cls) and issubclass(cls, Controller)):
        raise ParameterError("controller", cls, "a subclass of phrikit.controllers.Controller")
    name = cls.__name__ if name is None else name
    if not isinstance(name, str) or not _NAME.match(name):
        raise ParameterError("name", name, "an identifier: a letter, then letters, digits or _")
    if CONTROLLERS.get(name, cls) is not cls:
        raise ParameterError("name", name, f"a name not taken (taken by {CONTROLLERS[name].__qualname__}; "
                             f"known: {', '.join(CONTROLLERS)})")
    taken = inspect.signature(cls.__init__).parameters
    for p in cls.PARAMETERS:
        if p.kind not in _KINDS:
            raise ParameterError(f"{cls.__name__}.PARAMETERS[{p.name!r}].kind", p.kind,
                                 "one of " + ", ".join(repr(k) for k in _KINDS))
        # A section is taken apart by for_robot (ARINNSE's rbf); every other entry is an argument.
        if p.kind != "section" and p.name not in taken:
            raise ParameterError(f"{cls.__name__}.PARAMETERS", p.name,
                                 f"names of {cls.__name__}.__init__ arguments ({', '.join(list(taken)[1:])})")
    if name in CONTROLLERS:
        return cls
    CONTROLLERS[name] = cls
    for fn in _SUBSCRIBERS:
        fn()
    return cls


def subscribe(fn: Callable[[], None]) -> None:
    """Call ``fn()`` after every later :func:`register` (a module that generates from :data:`CONTROLLERS`)."""
    _SUBSCRIBERS.append(fn)


register(SMC)
register(RISE)
register(ARINNSE)
register(PDGravity, "PD")
