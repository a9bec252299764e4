"""Simulated operators: a human whose force comes out of the coupled state (docs/model.md section 11).

A scripted profile (:mod:`~phrikit.interaction.forces`) prescribes ``F_h(t)``
whatever the robot does. An :class:`ImpedanceOperator` is a hand with its own
state, coupled to the end-effector, that pulls toward the operator's intended
path ``x_i(t)`` (which may differ from the robot's ``x_d``); ``F_h`` then
depends on how the robot yields, so the admittance/human loop can be stable
or not.

Sign convention as in :mod:`~phrikit.interaction.forces`: ``F_h`` is the force
of the human on the end-effector, N.
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.trajectories.signals import Signal

__all__ = ["ImpedanceOperator", "Operator", "OperatorState"]

#: Largest ``|lambda| dt`` of the hand's own dynamics that :meth:`ImpedanceOperator.check_step` accepts.
#: RK4's local error per step is about ``(|lambda| dt)^5 / 120``: below 2e-5 of the state here, and the
#: step is far inside RK4's stability region (``|lambda| dt < 2.78`` on the real axis, 2.83 on the imaginary).
MAX_STEP_RATIO = 0.3


class OperatorState(NamedTuple):
    """The hand's position (m) and velocity (m/s) in task space."""

    x_h: jax.Array
    xdot_h: jax.Array


class Operator(eqx.Module):
    """Interface of a simulated operator with explicit state.

    ``init(t0, x, xdot)`` builds the state from the end-effector's initial
    position and velocity; ``force(t, state, x, xdot)`` is ``F_h`` (N) and
    ``derivative(t, state, x, xdot)`` the state's time derivative.
    """

    @property
    def dim(self) -> int:
        raise NotImplementedError

    def init(self, t0, x, xdot):
        raise NotImplementedError

    def force(self, t, state, x, xdot):
        raise NotImplementedError

    def derivative(self, t, state, x, xdot, F_h):
        raise NotImplementedError

    def check_step(self, dt: float, field: str = "operator") -> None:
        """Raise :class:`ParameterError` if RK4 at step ``dt`` (s) cannot resolve this operator."""


class ImpedanceOperator(Operator):
    """A human hand, an impedance pulling toward an intended path, holding the end-effector.

    The hand is a mass ``m_h`` with state ``(x_h, xdot_h)`` driven by the
    operator's arm impedance toward the intended path ``x_i(t)``, and it holds
    the end-effector through a grasp (a stiff spring-damper)::

        m_h xddot_h = K_h (x_i - x_h) + D_h (xdot_i - xdot_h) - F_h
        F_h         = k_g (x_h - x) + d_g (xdot_h - xdot)

    with ``x = FK(q)`` and ``xdot = J(q) qdot`` the end-effector's position and
    velocity. ``F_h`` is what the force sensor measures; no acceleration is
    measured and there is no algebraic loop. All gains are diagonal (one
    entry per task axis, or a scalar for all). Initial state: the hand on the
    end-effector at its velocity, so ``F_h(0) = 0``; an intent elsewhere
    builds the force up through the hand's dynamics.

    In static equilibrium the operator pushes with ``F_h = K_eff (x_i - x)``,
    ``K_eff = K_h k_g / (K_h + k_g)`` (the two springs in series).

    Parameters
    ----------
    intent : Signal
        The operator's intended path ``x_i(t)``, m (say, the robot's ``x_d``
        with an offset; see ``intent_offset``).
    mass : array_like
        Effective hand/arm mass ``m_h``, kg (default 1.5).
    damping : array_like
        Arm damping ``D_h``, N s/m (default 25).
    stiffness : array_like
        Arm stiffness ``K_h``, N/m (default 300, a relaxed arm).
    grasp_stiffness : array_like
        Grasp stiffness ``k_g``, N/m (default 2e4).
    grasp_damping : array_like
        Grasp damping ``d_g``, N s/m (default 150).
    intent_offset : Signal, optional
        Added to ``intent``: ``x_i(t) = intent(t) + intent_offset(t)``, m
        (default none). Lets the intent be "the robot's path, 2 cm off for a
        while" without writing the path twice.

    Notes
    -----
    Typical values (not a standard; they vary with the person, posture,
    direction and task):

    - endpoint stiffness of the human arm about 100-1,000 N/m relaxed and up to
      several kN/m when co-contracted (Mussa-Ivaldi, Hogan & Bizzi 1985,
      J. Neurosci. 5(10); Tsumugiwa, Yokogawa & Hara 2002, IEEE ICRA; Rahman,
      Ikeura & Mizutani 1999/2002, JSME Int. J.: 100-700 N/m in cooperative
      carrying);
    - endpoint damping about 10-60 N s/m (Tsumugiwa et al. 2002; Dimeas &
      Aspragathos 2016, IEEE Trans. Haptics 9(1), who model the operator as a
      mass-spring-damper for admittance-stability analysis);
    - effective hand/arm mass about 1-3 kg (Rahman et al. 1999; Dimeas &
      Aspragathos 2016).

    The grasp is stiffer than the arm (soft tissue of a firm grip, about
    1e4-5e4 N/m). Its only role is to couple the hand to the end-effector
    without an algebraic loop, so it is chosen stiff but resolvable by RK4:
    :meth:`check_step` refuses a step with ``|lambda|_max dt > 0.3``
    (:data:`MAX_STEP_RATIO`), ``lambda`` the eigenvalues of the hand on a
    fixed end-effector (total stiffness ``K_h + k_g``, damping ``D_h + d_g``,
    mass ``m_h``). The defaults give ``|lambda| dt = 0.12`` at ``dt = 1e-3``.
    """

    PARAMETERS: ClassVar = (
        Parameter("mass", "kg", "a number > 0, or one per task axis"),
        Parameter("damping", "N s/m", "a number >= 0, or one per task axis"),
        Parameter("stiffness", "N/m", "a number >= 0, or one per task axis"),
        Parameter("grasp_stiffness", "N/m", "a number > 0, or one per task axis"),
        Parameter("grasp_damping", "N s/m", "a number >= 0, or one per task axis"),
    )

    intent: Signal
    mass: jax.Array
    damping: jax.Array
    stiffness: jax.Array
    grasp_stiffness: jax.Array
    grasp_damping: jax.Array
    intent_offset: Signal | None

    def __init__(
        self,
        intent: Signal,
        mass=1.5,
        damping=25.0,
        stiffness=300.0,
        grasp_stiffness=2.0e4,
        grasp_damping=150.0,
        intent_offset: Signal | None = None,
    ):
        if not isinstance(intent, Signal):
            raise ParameterError("intent", intent, "a phrikit Signal (the intended path x_i(t), m)")
        m = intent.dim
        if intent_offset is not None:
            if not isinstance(intent_offset, Signal):
                raise ParameterError("intent_offset", intent_offset, "None or a phrikit Signal (m)")
            if intent_offset.dim != m:
                raise ParameterError(
                    "intent_offset", f"<{type(intent_offset).__name__} of dim {intent_offset.dim}>",
                    f"dimension {m}, like intent",
                )
        self.intent = intent
        self.intent_offset = intent_offset
        self.mass = v.vector("mass", mass, m, positive=True)
        self.damping = v.vector("damping", damping, m, nonnegative=True)
        self.stiffness = v.vector("stiffness", stiffness, m, nonnegative=True)
        self.grasp_stiffness = v.vector("grasp_stiffness", grasp_stiffness, m, positive=True)
        self.grasp_damping = v.vector("grasp_damping", grasp_damping, m, nonnegative=True)

    @property
    def dim(self) -> int:
        return self.intent.dim

    def intended(self, t):
        """``(x_i, xdot_i)`` at ``t``: m, m/s."""
        x_i, xd_i, _ = self.intent.derivatives(t)
        if self.intent_offset is not None:
            o, od, _ = self.intent_offset.derivatives(t)
            x_i, xd_i = x_i + o, xd_i + od
        return x_i, xd_i

    def init(self, t0, x, xdot) -> OperatorState:
        return OperatorState(jnp.asarray(x), jnp.asarray(xdot))

    def force(self, t, state: OperatorState, x, xdot):
        """``F_h = k_g (x_h - x) + d_g (xdot_h - xdot)``, N."""
        return self.grasp_stiffness * (state.x_h - x) + self.grasp_damping * (state.xdot_h - xdot)

    def derivative(self, t, state: OperatorState, x, xdot, F_h) -> OperatorState:
        """``(xdot_h, xddot_h)`` given the grasp force ``F_h`` (from :meth:`force`)."""
        x_i, xd_i = self.intended(t)
        pull = self.stiffness * (x_i - state.x_h) + self.damping * (xd_i - state.xdot_h)
        return OperatorState(state.xdot_h, (pull - F_h) / self.mass)

    def step_ratio(self, dt: float) -> float:
        """``max |lambda| dt`` of the hand on a fixed end-effector (see Notes)."""
        m = np.asarray(self.mass)
        k = np.asarray(self.stiffness) + np.asarray(self.grasp_stiffness)
        c = np.asarray(self.damping) + np.asarray(self.grasp_damping)
        worst = 0.0
        for mi, ki, ci in zip(np.ravel(m), np.ravel(k), np.ravel(c), strict=True):
            roots = np.roots([mi, ci, ki])
            worst = max(worst, float(np.max(np.abs(roots))))
        return worst * dt

    def check_step(self, dt: float, field: str = "operator") -> None:
        if v.is_traced(self.mass) or v.is_traced(self.grasp_stiffness):
            return
        ratio = self.step_ratio(dt)
        if ratio > MAX_STEP_RATIO:
            # Name the grasp stiffness, the usual culprit, with the largest value that fits at this mass.
            m = float(np.min(np.asarray(self.mass)))
            k_max = (MAX_STEP_RATIO / dt) ** 2 * m
            raise ParameterError(
                f"{field}.grasp_stiffness", _show(self.grasp_stiffness),
                f"a grasp RK4 can resolve at dt = {dt} s: max |lambda| dt <= {MAX_STEP_RATIO} (now {ratio:.3g}; "
                f"with mass {m} kg that is grasp_stiffness + stiffness <= about {k_max:.3g} N/m, and "
                f"(grasp_damping + damping) / mass <= {MAX_STEP_RATIO / dt:.3g} 1/s)",
            )


def _show(x) -> float | list:
    arr = np.asarray(x)
    return float(arr[0]) if np.all(arr == arr.ravel()[0]) else arr.tolist()


def effective_stiffness(operator: ImpedanceOperator) -> np.ndarray:
    """``K_h k_g / (K_h + k_g)``, N/m: the static stiffness of arm and grasp in series."""
    K, kg = np.asarray(operator.stiffness), np.asarray(operator.grasp_stiffness)
    return K * kg / (K + kg)

