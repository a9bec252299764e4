"""The robust sign term as a relay: when the adaptive robust gain of RISE-type controllers drifts (docs/passivity.md).

The linearization at rest (:mod:`phrikit.stability.oracle`) gives ``sign`` its
local slope, zero, so the term ``beta sign(gamma)`` of RISE's and ARINNSE's
``Udot`` (ARINNSE (24)-(30), RISE; docs/model.md) is invisible to it. A relay in
a loop is the textbook case of the describing function (Gelb and Vander Velde,
*Multiple-Input Describing Functions and Nonlinear System Design*, 1968): for an
oscillation ``gamma_i = A sin(w t)`` the relay's first harmonic is
``N(A) gamma_i`` with

    (R1)  N(A) = 4 beta / (pi A)              (N m/s per rad/s)

so the loop with the relay behaves as the linearized loop with the sign channel
closed through the gain ``n``:

    (R2)  A_n = A + n B C

(``B``: the unit input on the controller's integral state, whose rate carries
``+beta sign(gamma)``; ``C = d gamma / d X``, ``gamma = qdot - qdot_r + eta e``
(RISE (12)); both by ``jax.jacfwd`` of the closed loop phrikit simulates, the same
gain on every joint). If ``A_n`` turns unstable from a gain ``n*`` on
(:func:`critical_gain`), a small oscillation (``N`` large) grows and a large one
(``N`` small) decays: the relay sustains a limit cycle where ``N(A) = n*``,

    (R3)  A* = 4 beta / (pi n*)                (rad/s, each joint's gamma amplitude)

proportional to the gain ``beta``. With a constant ``beta`` (RISE) that is a
bounded oscillation. ARINNSE's ``beta`` integrates ``||gamma||_1`` while it
exceeds the dead zone ``epsilon`` (29)-(30): if ``A* > epsilon`` the cycle itself
raises ``beta``, which raises ``A*``, without bound (:func:`drifts`): the slow
growing oscillation of the operator-study map's ``Md = 0.21 kg`` band. This is a
first-harmonic approximation (the loop must filter the relay's harmonics), and
``beta`` is the value the run has reached (an amplitude-dependent answer needs
the amplitude the run gave it).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit.errors import ParameterError
from phrikit.simulation.system import ClosedLoop, SimState
from phrikit.stability.oracle import _jacobian_continuous, _split

__all__ = ["SignChannel", "critical_gain", "drifts", "limit_cycle_amplitude", "sign_channel"]

#: The gains :func:`critical_gain` searches, N m/s per rad/s (log-spaced, then bisected).
GAIN_RANGE = (1e-2, 1e7)
#: ``max Re lambda`` (1/s) above which ``A_n`` counts as unstable: above the marginal adaptation modes
#: (about -3e-7 1/s on the operator-study map) and the rounding of the eigenvalues.
GROWTH_FLOOR = 1e-6


@dataclasses.dataclass(frozen=True)
class SignChannel:
    """The linearized loop and its sign channel, over the states the oracle keeps.

    Attributes
    ----------
    A : np.ndarray
        ``d f / d X`` at the operating point, 1/s.
    B : np.ndarray
        ``(states, joints)``: where the sign term enters, the controller's integral rates.
    C : np.ndarray
        ``(joints, states)``: ``d gamma / d X``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    def growth(self, n: float) -> float:
        """``max Re lambda(A + n B C)``, 1/s (R2)."""
        return float(np.max(np.linalg.eigvals(self.A + n * self.B @ self.C).real))


@eqx.filter_jit
def _gamma_jacobian(closed: ClosedLoop, t, X: SimState):
    """``d gamma / d X``, ``gamma = (qdot - qdot_r) + eta (q - q_r)``; ``A`` itself is the oracle's Jacobian."""
    flat, rebuild, _ = _split(X)
    eta = closed.controller.eta

    def gamma(y):
        s = closed.rhs(t, rebuild(y))[1]
        return s.qdot - s.qdot_r + eta * (s.q - s.q_r)

    return jax.jacfwd(gamma)(flat)


def sign_channel(closed: ClosedLoop, state: SimState, *, t=0.0) -> SignChannel:
    """The :class:`SignChannel` of ``closed`` at ``state`` (from :func:`~phrikit.stability.operating_point`), time
    frozen at ``t`` (s). The controller must be RISE-type: an ``integral`` state whose rate carries
    ``beta sign(gamma)``, and the error filter ``eta`` (RISE, ARINNSE)."""
    ctrl = closed.controller
    if not (hasattr(ctrl, "eta") and hasattr(state.controller, "integral")):
        raise ParameterError("controller", type(ctrl).__name__, "a RISE-type controller (RISE, ARINNSE)")
    t = jnp.asarray(t, jnp.float64)
    # The oracle's own compiled Jacobian of the right-hand side (one program for both, shared per structure).
    J, G = np.asarray(_jacobian_continuous(closed, t, state)[0]), np.asarray(_gamma_jacobian(closed, t, state))
    names = _split(state)[2]
    # The integral term's entries: the pytree path of the controller state's `integral` field.
    inputs = [i for i, name in enumerate(names) if ".controller" in name and ".integral" in name
              and "beta" not in name]
    if len(inputs) != ctrl.n_joints:
        raise ParameterError("controller", type(ctrl).__name__, "a controller state with an (n,) integral term")
    keep = ~np.all(J == 0.0, axis=1)
    keep[inputs] = True
    B = np.zeros((J.shape[0], len(inputs)))
    B[inputs, np.arange(len(inputs))] = 1.0
    return SignChannel(J[np.ix_(keep, keep)], B[keep], G[:, keep])


def critical_gain(channel: SignChannel, gains: tuple[float, float] = GAIN_RANGE) -> float:
    """``n*`` (N m/s per rad/s): the smallest gain on the sign channel that makes ``A + n B C`` unstable
    (``max Re lambda > GROWTH_FLOOR``), ``inf`` if none in ``gains`` does, 0 if the loop is unstable already."""
    if channel.growth(0.0) > GROWTH_FLOOR:
        return 0.0
    grid = np.geomspace(*gains, 50)
    unstable = [channel.growth(n) > GROWTH_FLOOR for n in grid]
    if not any(unstable):
        return float("inf")
    k = unstable.index(True)
    lo, hi = (0.0 if k == 0 else grid[k - 1]), grid[k]
    for _ in range(40):
        mid = 0.5 * (lo + hi) if lo == 0.0 else float(np.sqrt(lo * hi))
        lo, hi = (lo, mid) if channel.growth(mid) > GROWTH_FLOOR else (mid, hi)
    return float(hi)


def limit_cycle_amplitude(beta: float, n_star: float) -> float:
    """``A* = 4 beta / (pi n*)`` (R3), rad/s: 0 without a critical gain, ``inf`` where the loop is unstable."""
    if not np.isfinite(n_star):
        return 0.0
    return float("inf") if n_star == 0.0 else 4.0 * float(beta) / (np.pi * n_star)


def drifts(beta: float, n_star: float, epsilon: float) -> bool:
    """Whether the relay's limit cycle exceeds the adaptive gain's dead zone, ``A* > epsilon`` (rad/s): then
    ``beta`` grows on the cycle and the cycle with it."""
    return limit_cycle_amplitude(beta, n_star) > float(epsilon)
