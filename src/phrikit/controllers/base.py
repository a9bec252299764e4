"""The controller interface and the signals a controller may read."""

from __future__ import annotations

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax

from phrikit.interaction.admittance import Reference


class Measurement(NamedTuple):
    """What the sensors give the inner loop: no acceleration, by construction.

    Attributes
    ----------
    q : joint positions, rad
    qdot : joint velocities, rad/s
    tau_f : joint-space interaction torque ``J^T F_r``, N m (SPEC (3))
    """

    q: jax.Array
    qdot: jax.Array
    tau_f: jax.Array


class ControlInfo(NamedTuple):
    """Internal signals worth plotting: ``||W_hat||_F`` and the robust gain ``beta``.

    Controllers without a network report ``W_hat_norm = 0``; controllers with
    a constant robust gain report that constant.
    """

    W_hat_norm: jax.Array
    beta: jax.Array


class Controller(eqx.Module):
    """Interface of an inner-loop controller with explicit state.

    ``state = controller.init(t0, measurement, reference)`` then
    ``U, state_dot, info = controller(t, state, measurement, reference)``.
    ``U`` is the paper's control output ``U = tau - tau_f`` (N m); the
    simulator integrates ``state_dot`` with the plant.

    ``windup_integral`` names the state field that integrates into ``U``
    with a minus sign (``U = ... - state.<windup_integral>``) and
    ``windup_adaptation`` the adaptation states; the digital loop's
    anti-windup (:class:`phrikit.digital.AntiWindup`) corrects their rates
    while the torque command is limited. None and ``()`` for a controller
    without them.
    """

    windup_integral: ClassVar[str | None] = None
    windup_adaptation: ClassVar[tuple[str, ...]] = ()

    @property
    @abc.abstractmethod
    def n_joints(self) -> int:
        """Number of joints the controller is built for."""

    @abc.abstractmethod
    def init(self, t0, measurement: Measurement, reference: Reference):
        """Controller state at ``t0`` from the first measurement."""

    @abc.abstractmethod
    def __call__(self, t, state, measurement: Measurement, reference: Reference):
        """``(U, state_dot, info)`` at time ``t`` (s)."""
