"""Latches: discrete outer-loop states (a cooperation mode, an emergency stop) with exact hysteresis.

A latch is the part of a :class:`~phrikit.interaction.shaping.ReferenceShaper`'s
state that changes only at a *decision instant*, never inside an integration
step. The mechanism (docs/model.md section 13):

- the shaper's :meth:`~phrikit.interaction.shaping.ReferenceShaper.decide` runs at
  each RK4 step's first stage, from the state there, exactly as the controller's
  ``switching`` value is taken (:class:`phrikit.simulation.system.Held`), and the
  value it returns is held over the step's other stages;
- :meth:`~phrikit.interaction.shaping.ReferenceShaper.latch` puts it into the state
  the shaper sees at every stage, and, after the step, into the state the next
  step starts from (:func:`phrikit.simulation.integrate.rk4_steps`, both layouts,
  and the failure replay); the latched leaves have zero derivative, so the
  integrator itself leaves them untouched;
- :class:`~phrikit.simulation.realtime.RealtimeLoop` and the digital firmware
  (:mod:`phrikit.digital.firmware`) decide once per tick, from the tick's state
  and measurement, and write the decision into the next tick's state.

So a switch happens at the first sample at or after a threshold crossing,
never between samples, and a force hovering between two thresholds cannot
make the latch chatter. Values are stored as floats in the flat state vector
and read by comparison (:func:`is_level`), never by equality.

This module holds the shared law, :func:`hysteresis`: "on" from the first
sample with ``level >= engage``; "off" at the first sample where
``level <= release`` has held for ``dwell`` seconds. Units: s, and those of
the level compared (N for a force).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["DWELL_TOLERANCE", "Hysteresis", "hysteresis", "is_level"]

#: Slack (s) on the dwell comparison ``t - since >= dwell``: the sample clock ``t0 + k dt`` is rounded,
#: and a dwell of a whole number of samples must not come out one sample late because of it.
DWELL_TOLERANCE = 1e-9


class Hysteresis(NamedTuple):
    """Latched state of one engage/release hysteresis (floats in the flat state).

    ``on`` is 1.0 while engaged, 0.0 otherwise; ``quiet`` is 1.0 while the level
    has been at or below the release threshold since ``since`` (s).
    """

    on: jax.Array
    quiet: jax.Array
    since: jax.Array

    @staticmethod
    def start(t0) -> Hysteresis:
        """Released, not quiet, at ``t0``."""
        t0 = jnp.asarray(t0, dtype=float)
        return Hysteresis(jnp.zeros_like(t0), jnp.zeros_like(t0), t0)


def is_level(value, level) -> jax.Array:
    """True where the latched float ``value`` stands for the integer ``level`` (read by comparison)."""
    return jnp.abs(value - level) < 0.5


def hysteresis(state: Hysteresis, t, level, engage, release, dwell) -> Hysteresis:
    """The latch at a decision instant ``t`` (s) for the measured ``level``.

    Engages at the first decision with ``level >= engage``; releases at the first
    decision where ``level <= release`` (``release < engage``) has held at every
    decision since ``since`` and ``t - since >= dwell`` (``dwell >= 0`` s; 0: the first
    sample at or below ``release``). A level between the two thresholds keeps the
    latch as it is.
    """
    quiet_now = level <= release
    since = jnp.where(quiet_now & ~is_level(state.quiet, 1), t, state.since)
    released = quiet_now & (t - since >= dwell - DWELL_TOLERANCE)
    on = jnp.where(is_level(state.on, 1), ~released, level >= engage)
    return Hysteresis(on.astype(float), quiet_now.astype(float), jnp.asarray(since, dtype=float))
