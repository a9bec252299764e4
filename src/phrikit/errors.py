"""Exceptions raised by phrikit.

Every error a user can trigger with bad input is a :class:`ParameterError`
whose message names the field, the value given and what is allowed. Every
run that has to stop early raises a :class:`SimulationError` that carries the
part of the result computed before the stop, so nothing is lost.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "DivergenceError",
    "JointLimitError",
    "PacketLossError",
    "ParameterError",
    "PhrikitError",
    "ReferenceSingularityError",
    "SimulationError",
]


class PhrikitError(Exception):
    """Base class of every error phrikit raises on purpose."""


class ParameterError(PhrikitError, ValueError):
    """A parameter, config key or argument is out of its allowed range.

    Parameters
    ----------
    field : str
        Name of the offending field (dotted path for nested values).
    value : Any
        The value that was given.
    allowed : str
        Plain-language statement of what is allowed.
    """

    def __init__(self, field: str, value: Any, allowed: str):
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {_short(value)} is invalid: {allowed}")


class SimulationError(PhrikitError, RuntimeError):
    """A run stopped before its final time.

    Attributes
    ----------
    result : SimulationResult or None
        The samples computed before the stop (cut at the last valid sample).
    time : float
        Start of the step in which the run failed, s (the result ends at or before it).
    """

    def __init__(self, message: str, *, time: float, result: Any = None):
        self.time = time
        self.result = result
        super().__init__(message)


class DivergenceError(SimulationError):
    """The closed-loop state became non-finite (NaN or inf)."""


class ReferenceSingularityError(SimulationError):
    """The reference left the reachable workspace or hit a kinematic singularity."""


class JointLimitError(SimulationError):
    """A joint left the arm's range (``position_limit``); a real arm stops there with a reflex."""


class PacketLossError(SimulationError):
    """A digital loop lost too many consecutive command packets and the arm stopped."""


def _short(value: Any) -> str:
    # "<...>" strings are descriptions of a value too large or opaque to print.
    text = value if isinstance(value, str) and value.startswith("<") else repr(value)
    return text if len(text) <= 120 else text[:117] + "..."
