"""Reference shaping: what acts on the admittance's reference acceleration before the inner loop sees it.

This room of :mod:`phrikit.interaction` holds the interface only. The
cooperation modes and the safety layer (:mod:`phrikit.safety`) implement it;
:class:`~phrikit.interaction.admittance.CartesianAdmittance` applies its
``shapers`` in order, between the admittance law and the inverse kinematics.

Why the acceleration: the admittance integrates its reference ``(x_r, xdot_r)``
from an acceleration, so a shaper that only ever changes ``xddot_r`` cannot
make ``x_r`` or ``xdot_r`` jump when it engages or releases; the reference the
inner loop tracks stays continuous in position and velocity by construction.
Units: SI (m, m/s, m/s^2, N).
"""

from __future__ import annotations

import abc
from typing import Any, NamedTuple

import equinox as eqx
import jax

__all__ = ["ReferenceShaper", "ShapingContext"]


class ShapingContext(NamedTuple):
    """The outer loop at one instant, as a shaper sees it (m, m/s, m/s^2, N, rad).

    ``x_r = x_d + dx`` and ``xdot_r = xdot_d + dxdot`` are the admittance's
    reference before this instant's acceleration is applied; ``q_r`` its joint
    reference (closed-form inverse kinematics of ``x_r``, or the differential-IK
    state); ``admittance`` the :class:`~phrikit.interaction.CartesianAdmittance`
    itself (its ``Md, Cd, Gd, Md_inv, desired_force``). ``q`` and ``qdot`` are the
    measured joint state (rad, rad/s) and ``xdot = J(q) qdot`` (m/s) the end-effector
    velocity the arm really has (computed once for the whole chain; a chain that does
    not read it does not compute it, XLA drops it); all three None where the caller
    passed none (a generator called without ``measured``, and in
    :meth:`ReferenceShaper.decide`).
    """

    t: jax.Array
    x_d: jax.Array
    xdot_d: jax.Array
    xddot_d: jax.Array
    x_r: jax.Array
    xdot_r: jax.Array
    dx: jax.Array
    dxdot: jax.Array
    F_h: jax.Array
    q_r: jax.Array
    robot: Any
    admittance: Any
    q: jax.Array | None = None
    qdot: jax.Array | None = None
    xdot: jax.Array | None = None


class ReferenceShaper(eqx.Module):
    """Interface of one stage between the admittance law and the inner loop.

    A shaper has explicit state, integrated with the closed loop: ``init``
    builds it, ``__call__`` maps the reference acceleration ``xddot_r`` (m/s^2)
    it receives to the one it passes on and returns its state's derivative and
    the signals it records (a dict of arrays, merged into
    :attr:`~phrikit.interaction.admittance.Reference.signals`; names must be
    unique across a chain).
    """

    @abc.abstractmethod
    def init(self, t0, robot, admittance):
        """The shaper's state at ``t0`` (a pytree; ``()`` for none)."""

    @abc.abstractmethod
    def __call__(self, ctx: ShapingContext, state, xddot_r) -> tuple[jax.Array, Any, dict]:
        """``(xddot_r passed on, d state / dt, recorded signals)``."""

    def check(self, robot, admittance) -> None:
        """Raise :class:`~phrikit.errors.ParameterError` if this shaper does not fit ``robot``."""

    def check_start(self, t0, x_r0, robot, admittance) -> None:
        """Raise :class:`~phrikit.errors.ParameterError` if the run cannot start at reference ``x_r0`` (m) at ``t0``.

        Concrete values; called once before a run (default: any start is fine).
        """

    # A latch: a discrete part of the state (a mode, a stop flag) that changes only at a decision instant
    # (phrikit.interaction.latch). ``decide`` runs once per integration step, at its first stage (or once
    # per tick of a sampled loop); the value it returns is held over the step's other stages, ``latch``
    # puts it into the state that ``__call__`` sees at every stage and, after the step, into the state the
    # next step starts from. The latched leaves' derivatives must be zero.

    def decide(self, ctx: ShapingContext, state) -> Any:
        """The latched values at this decision instant (a pytree of float arrays); None: no latch (default)."""
        return None

    def latch(self, state, decision):
        """``state`` with its latched part replaced by ``decision`` (default: no latch, ``state``)."""
        return state
