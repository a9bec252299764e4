"""The analytic stability oracle: the coupled closed loop linearized at an operating point (docs/passivity.md).

Continuous form: ``A = d f / d X`` at ``(t*, X*)``, ``f`` the whole closed
loop's right-hand side (:meth:`phrikit.simulation.ClosedLoop.rhs`: the arm
under the inner loop, the admittance and its inverse kinematics, the shapers,
the operator's hand and grasp), by ``jax.jacfwd``; stable iff every
eigenvalue has ``Re(lambda) < 0``.

Sampled form: ``Phi = d S_{k+1} / d S_k``, the Jacobian of one period of the
digital loop (:meth:`phrikit.digital.DigitalSystem.period`: the sensors,
whole-period sensing and actuation delays, the firmware's discretized laws,
the zero-order hold and the plant's RK4 sub-steps under the held torque),
also by ``jax.jacfwd``; stable iff the spectral radius is below 1. The
discrete model is that Jacobian, not one rebuilt from the continuous
Jacobians: whatever the digital loop models (estimators, filters, delay
buffers, the trapezoid rule) is in it exactly; the plant's hold is RK4's, not
``expm``'s, which differs by RK4's local error (about ``(|lambda| h)^5 / 120``).

Time is frozen at ``t*`` (the path, the intent and the disturbance held at
their values there): the oracle answers for the loop about a rest point, as
the classical coupled-stability analyses do (Colgate & Hogan 1988; Keemink et
al. 2018). States that the linearization leaves alone (a zero row of ``A``, or
a row of the identity in ``Phi``: the elbow branch, the clocks, latched
modes, the random draws) are parameters of the rest, and dropping them is
exact (the matrix is block triangular in them). Terms with a zero derivative
almost everywhere (``sign`` in RISE, ARINNSE and SMC, dead zones, saturations)
linearize to their local slope: the oracle is the small-signal answer.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.flatten_util import ravel_pytree

from phrikit import _validation as v
from phrikit.digital.core import DigitalState, DigitalSystem
from phrikit.digital.loop import DigitalLoop, substeps
from phrikit.errors import ParameterError
from phrikit.interaction.forces import Interaction
from phrikit.simulation.integrate import rk4
from phrikit.simulation.system import ClosedLoop, SimState

__all__ = ["Linearization", "analyse", "coupled_system", "eigenvalues", "kept_states", "linearize", "operating_point",
           "spectral_radius", "stable", "traced_margin"]

#: Default relative tolerance of :func:`stable`: ``Re(lambda) < tol max|lambda|`` (continuous),
#: ``rho < 1 + tol`` (sampled). Loops with a continuum of equilibria (an adaptive network and an integral
#: both holding gravity) have eigenvalues at 0 up to rounding; the tolerance calls them marginal, not unstable.
TOLERANCE = 1e-9


@dataclasses.dataclass(frozen=True)
class Linearization:
    """The closed loop's linear model at one operating point.

    Attributes
    ----------
    matrix : np.ndarray
        ``A`` (1/s; continuous) or ``Phi`` (1; sampled), over the kept states.
    kind : str
        ``"continuous"`` or ``"sampled"``.
    period : float or None
        The sampled loop's period ``T_s``, s (None for continuous).
    states : tuple of str
        The kept states' names (pytree paths, ``[i]`` per element).
    dropped : tuple of str
        The states dropped as parameters (see the module docstring).
    residual : float
        How far the point is from rest: ``max |dX/dt|`` (continuous) or ``max |S_{k+1} - S_k|`` over the
        kept states (sampled), in the states' units (per second for continuous).
    """

    matrix: np.ndarray
    kind: str
    period: float | None
    states: tuple[str, ...]
    dropped: tuple[str, ...]
    residual: float

    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of :attr:`matrix` (1/s continuous; 1 sampled)."""
        return eigenvalues(self)

    def margin(self) -> float:
        """``max Re(lambda)`` (1/s, continuous) or the spectral radius minus 1 (sampled): < 0 is stable."""
        lam = eigenvalues(self)
        if lam.size == 0:
            return -np.inf
        return float(np.max(lam.real)) if self.kind == "continuous" else float(np.max(np.abs(lam))) - 1.0

    def continuous_equivalent(self) -> np.ndarray:
        """Sampled eigenvalues as continuous rates ``log(z) / T_s`` (1/s), for comparing the two forms."""
        if self.kind == "continuous":
            return eigenvalues(self)
        return np.log(eigenvalues(self).astype(complex)) / self.period


def eigenvalues(lin: Linearization) -> np.ndarray:
    """The eigenvalues of a :class:`Linearization` (continuous 1/s, sampled 1)."""
    if lin.matrix.size == 0:
        return np.zeros(0, complex)
    return np.linalg.eigvals(lin.matrix)


def spectral_radius(lin: Linearization) -> float:
    """``max |lambda|`` of a sampled :class:`Linearization` (< 1 is stable)."""
    if lin.kind != "sampled":
        raise ParameterError("lin.kind", lin.kind, "a sampled linearization (from a DigitalSystem)")
    lam = eigenvalues(lin)
    return float(np.max(np.abs(lam))) if lam.size else 0.0


def stable(lin: Linearization, tol: float = TOLERANCE) -> bool:
    """Whether the linear model is asymptotically stable (up to the marginal tolerance ``tol``, relative)."""
    tol = v.number("tol", tol, nonnegative=True)
    lam = eigenvalues(lin)
    if lam.size == 0:
        return True
    if lin.kind == "continuous":
        return bool(np.max(lam.real) <= tol * max(1.0, float(np.max(np.abs(lam)))))
    return bool(np.max(np.abs(lam)) <= 1.0 + tol)


# --- states as one vector ---------------------------------------------------------------------------


def _split(tree):
    """``(flat float64 vector of the floating leaves, rebuild(flat) -> tree, names of the vector's entries)``.

    Integer leaves (a period counter, a loss count) are held as they are: they have no tangent.
    """
    leaves, treedef = jax.tree.flatten(tree)
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]
    floating = [i for i, x in enumerate(leaves) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]
    shapes = [jnp.shape(leaves[i]) for i in floating]
    names = []
    for i, shape in zip(floating, shapes, strict=True):
        names += [paths[i] + ("" if not shape else str(list(idx))) for idx in np.ndindex(*shape)]
    flat = (jnp.concatenate([jnp.ravel(jnp.asarray(leaves[i], jnp.float64)) for i in floating])
            if floating else jnp.zeros(0))

    def rebuild(y):
        out, start = list(leaves), 0
        for i, shape in zip(floating, shapes, strict=True):
            size = int(np.prod(shape, dtype=int))
            out[i] = y[start:start + size].reshape(shape)
            start += size
        return jax.tree.unflatten(treedef, out)

    return flat, rebuild, tuple(names)


def _reduce(J: np.ndarray, residual: np.ndarray, names, kind: str, period):
    """Drop the states the linearization leaves alone (zero rows, or identity rows of a period map)."""
    passive = np.all(J == 0.0, axis=1) if kind == "continuous" else np.all(J == np.eye(J.shape[0]), axis=1)
    keep = ~passive
    return Linearization(
        J[np.ix_(keep, keep)], kind, period, tuple(np.asarray(names)[keep]), tuple(np.asarray(names)[passive]),
        float(np.max(np.abs(residual[keep]))) if np.any(keep) else 0.0,
    )


# --- the operating point ----------------------------------------------------------------------------


def _relaxed_hand(closed: ClosedLoop, t, q, qdot):
    """The operator's state with the hand resting on the end-effector (no grasp force), or () without one."""
    op = closed.interaction.operator
    return () if op is None else op.init(t, *closed.end_effector(q, qdot))


def _settling_step(closed: ClosedLoop, t, rebuild, dt):
    """One RK4 step of the settling (time frozen at ``t``) on the flat state vector."""

    def rate(y):
        # The hand put on the end-effector at every stage: no grasp force, whatever the operator's stiffness.
        X = rebuild(y)
        X = X._replace(operator=_relaxed_hand(closed, t, X.q, X.qdot))
        dX = closed.rhs(t, X)[0]
        return _split(dX._replace(operator=jax.tree.map(jnp.zeros_like, dX.operator)))[0]

    return lambda y: rk4(lambda s, y: rate(y), t, y, dt)


def _settled_continuous(closed: ClosedLoop, t, X: SimState, dt, n):
    """``X`` after ``n`` settling steps of ``dt`` (s), the hand then put on the end-effector.

    A traced ``n`` is a while loop (:func:`operating_point`, compiled once for any ``n``); a Python int a
    scan, which reverse mode runs through (:func:`traced_margin`).
    """
    _, rebuild, _ = _split(X)
    step = _settling_step(closed, t, rebuild, dt)
    X = rebuild(lax.fori_loop(0, n, lambda _, y: step(y), _split(X)[0]))
    return X._replace(operator=_relaxed_hand(closed, t, X.q, X.qdot))


_settle_continuous = eqx.filter_jit(_settled_continuous)


def _digital_hand(system: DigitalSystem, S: DigitalState, t):
    closed = system.closed
    if closed.interaction.operator is None:
        return S
    n = closed.robot.n_joints
    q, qdot = S.x[:n], S.x[n:2 * n]
    hand = ravel_pytree(_relaxed_hand(closed, t, q, qdot))[0]
    return S._replace(x=jnp.concatenate([S.x[:2 * n], hand]))


def _frozen_period(system: DigitalSystem, key, S: DigitalState, n_sub: int) -> DigitalState:
    """One period with the controller's clock held (the frozen-time map)."""
    nxt = system.period(key, S, n_sub)[0]
    return nxt._replace(firmware=nxt.firmware._replace(k=S.firmware.k))


def _settled_digital(system: DigitalSystem, key, S: DigitalState, n_sub: int, n):
    """``S`` after ``n`` frozen periods, the hand put on the end-effector after each (``n`` as in
    :func:`_settled_continuous`)."""
    t = S.firmware.t0 + S.firmware.k * system.loop.period

    def step(_, S):
        return _digital_hand(system, _frozen_period(system, key, S, n_sub), t)

    return lax.fori_loop(0, n, step, S)


_settle_digital = eqx.filter_jit(_settled_digital)


def coupled_system(robot, controller, reference, interaction=None, digital=None, dt: float = 1e-3):
    """The loop :func:`operating_point` and :func:`linearize` take: a :class:`~phrikit.simulation.ClosedLoop`, or
    with ``digital`` (a :class:`~phrikit.digital.DigitalLoop`) the pair ``(DigitalSystem, n_sub)``, ``n_sub``
    plant steps of ``dt`` (s) a period."""
    closed = ClosedLoop(robot, controller, reference, Interaction() if interaction is None else interaction)
    if digital is None:
        return closed
    if not isinstance(digital, DigitalLoop):
        raise ParameterError("digital", digital, "None or a phrikit DigitalLoop")
    return DigitalSystem(closed, digital), substeps(digital, dt)


def operating_point(system, q0, qdot0=None, *, t=0.0, settle: float = 8.0, dt: float = 1e-3, key=None):
    """The rest point the oracle linearizes at: the loop settled with time frozen at ``t`` (s).

    ``system`` is a :class:`~phrikit.simulation.ClosedLoop` (returns a
    :class:`~phrikit.simulation.system.SimState`) or a pair
    ``(DigitalSystem, n_sub)`` (returns a :class:`~phrikit.digital.DigitalState`).
    From the loop's initial state at ``(q0, qdot0)`` (rad, rad/s) the loop runs
    ``settle`` seconds at step ``dt`` (s; the digital loop one period a step)
    with the path, intent and disturbance held at ``t``, and the operator's hand
    held on the end-effector (no grasp force), so the settling does not depend
    on how stiff the operator is (and converges where the coupled loop would
    not); the hand is then where an operator whose intent is the rest point
    holds it. :attr:`Linearization.residual` says how close to rest the point is.
    """
    settle = v.number("settle", settle, nonnegative=True)
    dt = v.number("dt", dt, positive=True)
    t = jnp.asarray(t, jnp.float64)
    if isinstance(system, ClosedLoop):
        q0 = jnp.asarray(q0, jnp.float64)
        qdot0 = jnp.zeros_like(q0) if qdot0 is None else jnp.asarray(qdot0, jnp.float64)
        X = system.init(t, q0, qdot0)
        n = round(settle / dt)
        return X if n == 0 else _settle_continuous(system, t, X, dt, jnp.asarray(n))
    digital, n_sub = system
    q0 = jnp.asarray(q0, jnp.float64)
    qdot0 = jnp.zeros_like(q0) if qdot0 is None else jnp.asarray(qdot0, jnp.float64)
    key = jax.random.key(0) if key is None else key
    S = digital.init(key, t, q0, qdot0)
    n = round(settle / float(digital.loop.period))
    return S if n == 0 else _settle_digital(digital, key, S, n_sub, jnp.asarray(n))


def _continuous_jacobian(closed: ClosedLoop, t, X: SimState):
    """``(d rhs / dX, rhs)`` at ``X`` on the flat state vector (1/s; the state's units per second)."""
    flat, rebuild, _ = _split(X)

    def f(y):
        return _split(closed.rhs(t, rebuild(y))[0])[0]

    return jax.jacfwd(f)(flat), f(flat)


def _digital_jacobian(system: DigitalSystem, key, S: DigitalState, n_sub: int):
    """``(d S_{k+1} / d S_k, S_{k+1} - S_k)`` of the frozen period map at ``S`` on the flat state vector."""
    flat, rebuild, _ = _split(S)

    def f(y):
        return _split(_frozen_period(system, key, rebuild(y), n_sub))[0]

    return jax.jacfwd(f)(flat), f(flat) - flat


_jacobian_continuous = eqx.filter_jit(_continuous_jacobian)
_jacobian_digital = eqx.filter_jit(_digital_jacobian)


def traced_margin(system, q0, qdot0, keep, *, t, n: int, dt, key=None, smoothing=None):
    """:func:`analyse`'s margin as a traced JAX function (jit, vmap, ``jax.grad``, ``jax.jacfwd``).

    ``system`` and ``key`` as in :func:`operating_point`; the loop is settled for ``n`` steps of ``dt`` (s; static
    ``n``, a ``lax.scan``, so reverse mode runs through it; the digital loop one period a step, ``dt`` unused),
    time frozen at ``t`` (s), then linearized by ``jax.jacfwd``; ``keep`` (static indices into the flat state,
    :func:`kept_states`) are the states :func:`linearize` keeps. Returns ``(decay, smooth)``: ``decay =
    -max Re(lambda)`` (1/s, continuous) or ``1 - max |lambda|`` (sampled), so ``-``:meth:`Linearization.margin`
    (> 0 stable), and ``smooth``, the same with the maximum replaced by the softmax-weighted mean
    ``sum_i w_i r_i``, ``w = softmax(r / smoothing)`` (``r`` the real parts or moduli; ``smoothing`` in their
    unit, None: the plain maximum). The eigenvalues' derivative is ``jnp.linalg.eigvals``' (``diag(V^-1 dA
    V)``, for eigenvalues only), which is exact for a diagonalizable matrix; the weighted mean is a symmetric
    function of the eigenvalues, so eigenvalues that cross or coincide (a conjugate pair, a cluster) change
    it smoothly, where the maximum has a kink.
    """
    keep = jnp.asarray(keep, dtype=int)
    t = jnp.asarray(t, jnp.float64)
    n = int(n)  # static: the settling is a scan (reverse mode runs through it)
    if isinstance(system, ClosedLoop):
        X = system.init(t, q0, qdot0)
        X = _settled_continuous(system, t, X, dt, n) if n else X  # as operating_point
        J = _continuous_jacobian(system, t, X)[0]
        lam = jnp.linalg.eigvals(J[keep][:, keep])
        r = jnp.real(lam)
    else:
        digital, n_sub = system
        key = jax.random.key(0) if key is None else key
        S = digital.init(key, t, q0, qdot0)
        S = _settled_digital(digital, key, S, n_sub, n) if n else S
        J = _digital_jacobian(digital, key, S, n_sub)[0]
        lam = jnp.linalg.eigvals(J[keep][:, keep])
        r = jnp.sqrt(jnp.real(lam) ** 2 + jnp.imag(lam) ** 2 + 1e-300)
    offset = 0.0 if isinstance(system, ClosedLoop) else 1.0  # decay: -max Re(lambda), or 1 - max |lambda|
    exact = offset - jnp.max(r)
    if smoothing is None:
        return exact, exact
    w = jax.nn.softmax(r / smoothing)
    return exact, offset - jnp.sum(w * r)


def kept_states(lin: Linearization, state) -> tuple[int, ...]:
    """Indices into ``state``'s flat vector (:func:`traced_margin`'s ``keep``) of the states ``lin`` keeps."""
    names = _split(state)[2]
    kept = set(lin.states)
    return tuple(i for i, name in enumerate(names) if name in kept)


def linearize(system, state, *, t=0.0, key=None) -> Linearization:
    """The closed loop's :class:`Linearization` at ``state``: ``jax.jacfwd`` of its right-hand side or period.

    ``system`` and ``state`` as in :func:`operating_point` (whose result is the usual ``state``); ``t`` the
    frozen time, s (continuous; the digital state carries its own clock).
    """
    if isinstance(system, ClosedLoop):
        J, rate = _jacobian_continuous(system, jnp.asarray(t, jnp.float64), state)
        names = _split(state)[2]
        return _reduce(np.asarray(J), np.asarray(rate), names, "continuous", None)
    digital, n_sub = system
    key = jax.random.key(0) if key is None else key
    J, step = _jacobian_digital(digital, key, state, n_sub)
    names = _split(state)[2]
    return _reduce(np.asarray(J), np.asarray(step), names, "sampled", float(digital.loop.period))


def analyse(
    robot, controller, reference, *, q0, qdot0=None, interaction=None, digital=None, t: float = 0.0,
    settle: float = 8.0, dt: float = 1e-3, key=None,
) -> Linearization:
    """:func:`operating_point` then :func:`linearize` for the loop :func:`phrikit.simulate` would run.

    The arguments are :func:`phrikit.simulate`'s (``digital`` a :class:`~phrikit.digital.DigitalLoop` for
    the sampled form, ``dt`` its plant sub-step, s); ``t`` the frozen time and ``settle`` the settling
    time, s.
    """
    system = coupled_system(robot, controller, reference, interaction, digital, dt)
    state = operating_point(system, q0, qdot0, t=t, settle=settle, dt=dt, key=key)
    return linearize(system, state, t=t, key=key)
