"""The controller interface and the signals a controller may read."""

from __future__ import annotations

import abc
import inspect
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax

from phrikit._validation import Parameter
from phrikit.interaction.admittance import Reference


class Measurement(NamedTuple):
    """What the sensors give the inner loop: no acceleration, by construction.

    Attributes
    ----------
    q : joint positions, rad
    qdot : joint velocities, rad/s
    tau_f : joint-space interaction torque ``J^T F_r``, N m (docs/model.md eq. (3))
    """

    q: jax.Array
    qdot: jax.Array
    tau_f: jax.Array


class ControlInfo(NamedTuple):
    """Internal signals worth plotting: ``||W_hat||_F`` and the robust gain ``beta``.

    Controllers without a network report ``W_hat_norm = 0``; controllers with
    a constant robust gain report that constant. The unit of ``beta`` is the
    law's: N m for SMC (``beta sign(s)`` is a term of ``U``), N m/s for RISE
    and ARINNSE (``beta sign(gamma)`` is a term of ``Udot``; ARINNSE's
    adaptive ``beta(t)`` is built from ``||gamma||_1`` in rad/s, so the
    paper's law (29) carries an implicit unit gain of 1 N m/rad).
    """

    W_hat_norm: jax.Array
    beta: jax.Array


class Controller(eqx.Module):
    """Interface of an inner-loop controller with explicit state.

    ``state = controller.init(t0, measurement, reference)`` then
    ``U, state_dot, info = controller(t, state, measurement, reference)``.
    ``U`` is the paper's control output ``U = tau - tau_f`` (N m); the
    simulator integrates ``state_dot`` with the plant.

    A law with a discontinuous term that enters ``U`` directly (SMC's
    ``sign(s)``) also overrides :meth:`switching` and accepts its value as
    ``__call__``'s ``switching`` keyword. The simulator then evaluates it once
    per integration step, at the step's start, and holds it over the RK4
    stages (a sample-and-hold at rate ``1/dt``, as a digital controller
    would): re-evaluated at every stage, a sign that flips within a step makes
    RK4 average the two branches into a spurious equilibrium off the sliding
    surface, and the results do not converge as ``dt`` shrinks. A
    discontinuity that only enters through an integral (RISE, ARINNSE) needs
    no hold; those laws keep the default.

    ``windup_integral`` names the state field that integrates into ``U``
    with a minus sign (``U = ... - state.<windup_integral>``) and
    ``windup_adaptation`` the adaptation states; the digital loop's
    anti-windup (:class:`phrikit.digital.AntiWindup`) corrects their rates
    while the torque command is limited. None and ``()`` for a controller
    without them.

    ``PARAMETERS`` declares the constructor's parameters (name, SI unit,
    bounds: :class:`phrikit._validation.Parameter`); their defaults are the
    ``__init__`` defaults. The experiment-file section of a registered
    controller (:func:`phrikit.controllers.register`), the sandbox's
    controller message and the sweeps' factor checks are generated from it;
    :meth:`for_robot` builds the controller from those values.
    """

    windup_integral: ClassVar[str | None] = None
    windup_adaptation: ClassVar[tuple[str, ...]] = ()
    PARAMETERS: ClassVar[tuple[Parameter, ...]] = ()

    @classmethod
    def for_robot(cls, robot, **values: Any) -> Controller:
        """The controller for ``robot`` from the values of its ``PARAMETERS`` (a file's section, a page's gains).

        The default passes the arm itself as ``model`` (a model-based law)
        when the constructor takes one, else the arm's joint count as
        ``n_joints`` when it takes that; a law that needs more (ARINNSE's
        network from its ``rbf`` section) overrides this.
        """
        taken = inspect.signature(cls.__init__).parameters
        if "model" in taken:
            values["model"] = robot
        elif "n_joints" in taken:
            values["n_joints"] = robot.n_joints
        return cls(**values)

    @classmethod
    def defaults(cls, n_joints: int) -> dict[str, Any]:
        """The ``__init__`` defaults of the ``PARAMETERS`` that are numbers, per-joint ones as ``n_joints`` numbers.

        What a page offers for a controller a file does not list (integers,
        nested sections and parameters without a default are left out).
        """
        taken = inspect.signature(cls.__init__).parameters
        out: dict[str, Any] = {}
        for p in cls.PARAMETERS:
            default = taken[p.name].default if p.name in taken else inspect.Parameter.empty
            if p.kind not in ("real", "per_joint") or default is inspect.Parameter.empty or default is None:
                continue
            out[p.name] = [float(default)] * n_joints if p.kind == "per_joint" else float(default)
        return out

    @property
    @abc.abstractmethod
    def n_joints(self) -> int:
        """Number of joints the controller is built for."""

    @abc.abstractmethod
    def init(self, t0, measurement: Measurement, reference: Reference):
        """Controller state at ``t0`` from the first measurement."""

    def switching(self, t, state, measurement: Measurement, reference: Reference):
        """The discontinuous part of the law to hold over a step (a pytree), or None (default: nothing held)."""
        return None

    @abc.abstractmethod
    def __call__(self, t, state, measurement: Measurement, reference: Reference, switching=None):
        """``(U, state_dot, info)`` at time ``t`` (s).

        ``switching`` is a held value of :meth:`switching` (None: evaluate it
        now). The simulator passes it only to a law whose :meth:`switching`
        returns a value, so a law without one may omit the keyword.
        """
