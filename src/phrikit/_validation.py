"""Input checks shared by every parameter dataclass.

Checks run on concrete values only: when JAX rebuilds a module from traced
leaves (inside ``jit`` or ``vmap``) there is nothing to check, and the value
was checked when the user built it.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from phrikit.errors import ParameterError


class Parameter(NamedTuple):
    """One parameter of a component: its name, SI unit and what values are allowed.

    A class lists its own in a ``PARAMETERS`` table; the experiment-file
    schema (``phrikit.experiments.schema``), the sandbox's messages and the
    sweep factors' checks are generated from it, so a parameter's name,
    unit, bounds and default (the class's ``__init__`` default) are stated
    once.

    The fields after ``allowed`` are optional; the components whose checks
    are their constructor's (``phrikit.digital``, the safety layer) state
    ``allowed`` in words only. The controllers state their bounds as numbers
    too, from which ``allowed`` is written when left empty:

    - ``description``: what the parameter is (``"feedback gain"``), shown with its unit;
    - ``kind``: ``"real"`` (a number), ``"per_joint"`` (one number per joint; the class broadcasts
      a number, a file gives the list), ``"per_axis"`` (one number per task coordinate),
      ``"integer"``, ``"section"`` (a nested mapping whose parameters are ``section``), or, for
      signals, ``"vector"`` (a list of numbers, one per coordinate of the signal: a file gives
      every such key of one length), ``"vectors"`` (a list of such lists) and ``"per_pulse"`` (a list
      of numbers, one per row of the ``"vectors"`` key: the class checks the count);
    - ``gt``, ``ge``, ``lt``: strict lower, lower and strict upper bound;
    - ``ui_max``: the largest value an interactive page offers (the sandbox's upper bound, so a
      1 kHz loop stays stable and a page cannot ask for absurd values), not a physical limit;
      ``ui_min`` the smallest, where stability needs one above the physical bound.
    """

    name: str
    unit: str
    allowed: str = ""
    description: str = ""
    kind: str = "real"
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    ui_max: float | None = None
    section: tuple = ()
    ui_min: float | None = None

    @property
    def what_is_allowed(self) -> str:
        """``allowed``, or the words for the bounds (``"a number > 0"``) when it is empty."""
        if self.allowed:
            return self.allowed
        what = {"integer": "an integer", "per_joint": "numbers, one per joint", "section": "a mapping",
                "per_axis": "numbers, one per task coordinate",
                "vector": "a list of numbers", "vectors": "a list of lists of numbers",
                "per_pulse": "numbers, one per pulse"}.get(
            self.kind, "a number")
        bounds = [f"{op} {limit:g}" for op, limit in ((">", self.gt), (">=", self.ge), ("<", self.lt))
                  if limit is not None]
        if not bounds:
            return what
        each = self.kind in ("per_joint", "per_axis", "vector", "vectors", "per_pulse")
        return f"{what}, each {' and '.join(bounds)}" if each else f"{what} {' and '.join(bounds)}"

    def admits(self, value: float) -> bool:
        """Whether the number ``value`` is within the bounds (``gt``, ``ge``, ``lt``)."""
        return ((self.gt is None or value > self.gt) and (self.ge is None or value >= self.ge)
                and (self.lt is None or value < self.lt))


def is_traced(value: Any) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(value))


def _has_non_number(value: Any) -> bool:
    """True if ``value`` holds a string or a boolean anywhere, or is an array of them.

    NumPy reads ``"0.001"`` as 0.001 and ``True`` as 1.0; the experiment files
    reject both, so the Python API does too: a quoted number or a flag passed
    where a gain belongs is a mistake, not a value.
    """
    if isinstance(value, str | bytes | bool | np.bool_):
        return True
    if isinstance(value, list | tuple):
        return any(_has_non_number(item) for item in value)
    kind = np.dtype(value.dtype).kind if hasattr(value, "dtype") else ""
    if kind == "O":
        return any(_has_non_number(item) for item in np.asarray(value).ravel())
    return kind in ("b", "U", "S")


def _concrete(field: str, value: Any) -> np.ndarray:
    allowed = "a real number or array of real numbers (not a string or a boolean)"
    if _has_non_number(value):
        raise ParameterError(field, value, allowed)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(field, value, allowed) from None
    if not np.all(np.isfinite(arr)):
        # A batch of initial states is too long to print: say where the bad entries are instead.
        shown = value if arr.size <= 4 else f"<array of shape {arr.shape} with NaN or inf>"
        raise ParameterError(field, shown, "finite numbers (no NaN or inf)")
    return arr


def np_array(field: str, value: Any) -> np.ndarray:
    """``value`` as a finite float64 NumPy array of any shape (ragged nesting is refused)."""
    return _concrete(field, value)


def _checked_scalar(field: str, value: Any, positive: bool, nonnegative: bool) -> np.ndarray:
    arr = _concrete(field, value)
    if arr.shape != ():
        raise ParameterError(field, value, "a scalar")
    if positive and not arr > 0:
        raise ParameterError(field, value, "a number > 0")
    if nonnegative and not arr >= 0:
        raise ParameterError(field, value, "a number >= 0")
    return arr


def scalar(field: str, value: Any, *, positive: bool = False, nonnegative: bool = False):
    """Return ``value`` as a float64 JAX scalar after checking its range."""
    if is_traced(value):
        return value
    return jnp.asarray(_checked_scalar(field, value, positive, nonnegative), dtype=jnp.float64)


def number(field: str, value: Any, *, positive: bool = False, nonnegative: bool = False) -> float:
    """:func:`scalar` as a Python float, for per-call arguments (no device array is made)."""
    return float(_checked_scalar(field, value, positive, nonnegative))


def _checked_vector(
    field: str, value: Any, n: int | None, positive: bool, nonnegative: bool, broadcast: bool = True
) -> np.ndarray:
    arr = _concrete(field, value)
    if arr.ndim == 0 and n is not None and broadcast:
        arr = np.full(n, float(arr))
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f"a vector of length {n}" if n is not None else "a 1-D vector"
        raise ParameterError(field, value, f"{want} (got shape {arr.shape})")
    if positive and not np.all(arr > 0):
        raise ParameterError(field, value, "all entries > 0")
    if nonnegative and not np.all(arr >= 0):
        raise ParameterError(field, value, "all entries >= 0")
    return arr


def vector(
    field: str,
    value: Any,
    n: int | None = None,
    *,
    positive: bool = False,
    nonnegative: bool = False,
):
    """Return ``value`` as a float64 vector of length ``n``; a scalar is broadcast."""
    if is_traced(value):
        return value
    return jnp.asarray(_checked_vector(field, value, n, positive, nonnegative), dtype=jnp.float64)


def np_vector(field: str, value: Any, n: int | None = None) -> np.ndarray:
    """A NumPy float64 vector of exactly ``n`` entries, for per-call arguments such as ``q0``.

    Unlike :func:`vector` (gains, where ``eta=1.5`` means the same gain on
    every joint) a scalar is not broadcast: ``q0=0.5`` for a two-joint arm
    is more likely a slip than a wish for ``[0.5, 0.5]``. A device array per
    argument costs tens of microseconds in the Python dispatch of every
    call; ``jit`` moves NumPy arguments in C++.
    """
    return _checked_vector(field, value, n, False, False, broadcast=False)


def spd_matrix(field: str, value: Any, n: int, *, semidefinite: bool = False):
    """Return a symmetric positive (semi)definite ``n x n`` matrix.

    A scalar or a vector is read as a diagonal, which is how the paper states
    its gain and admittance matrices (``diag(10, 10)``).
    """
    if is_traced(value):
        return value
    arr = _concrete(field, value)
    if arr.ndim == 0:
        arr = np.eye(n) * float(arr)
    elif arr.ndim == 1 and arr.shape[0] == n:
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ParameterError(field, value, f"a scalar, a length-{n} diagonal or an {n}x{n} matrix")
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=1e-12):
        raise ParameterError(field, value, "a symmetric matrix")
    eig_min = float(np.linalg.eigvalsh(arr).min())
    if semidefinite and eig_min < -1e-12:
        raise ParameterError(field, value, "a positive semidefinite matrix (eigenvalues >= 0)")
    if not semidefinite and eig_min <= 0:
        raise ParameterError(field, value, "a positive definite matrix (eigenvalues > 0)")
    return jnp.asarray(arr, dtype=jnp.float64)


def choice(field: str, value: Any, allowed: tuple) -> Any:
    if value not in allowed:
        raise ParameterError(field, value, "one of " + ", ".join(repr(a) for a in allowed))
    return value
