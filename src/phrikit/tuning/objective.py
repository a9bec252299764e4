"""The tuning objective as one JAX function of the parameters, over a batch of scenarios (``vmap``).

Each scenario is the continuous closed loop of the repository's own stepper
(:class:`~phrikit.simulation.integrate.ContinuousStepper`, one RK4 step of the
whole loop a step, ``stepper.advance`` one step at a time so that the loop is
a ``lax.scan`` ``jax.grad`` can reverse). The tuned values are traced leaves
of the objects: :func:`injection` finds, by building the base experiment at
two values of each parameter, which leaves (and which elements) hold the value
or its inverse (the admittance keeps ``Md^-1``), and :meth:`Problem.system`
writes the traced values there.

Per scenario the metrics of docs/model.md section 6 are accumulated at every
step (the trapezoid rule of ``simulate_batch``'s online metrics), plus the
peak human force and the peak actuator torque; with a human force also the
interaction energy ``int |F_h . xdot| dt`` (J) and the human effort
``sqrt(int |F_h|^2 dt / T)`` (N), with a simulated operator its intent error
``sqrt(int |x - x_i|^2 dt / T)`` (m). The cost is the weighted sum of the
file's terms plus the constraints' penalties, each ``weight * max(0,
required - achieved)^2`` on a margin: the torque margin ``1 - max|tau_j| /
limit_j`` per joint, the ISO/TS 15066 audit's worst margin ``1 - v / v_max``
(:func:`_extras`), the safety layer's smallest barrier value ``h`` per group, the stability oracle's decay at
the settled rest point (:func:`phrikit.stability.traced_margin`). A scenario that fails
(a bad reference margin, a non-finite state, a joint outside its range)
freezes at its last good state and costs the file's ``failure_penalty``; its
gradient is 0 (the penalty is a constant), never NaN.

The ``sign`` terms: the gradient pass is traced inside
:func:`phrikit._math.sign_surrogate`, a straight-through estimator (forward
``sign`` exactly, backward the derivative of ``tanh(s / sign_width)``); the
value-only pass (reports, Optuna, CMA-ES) is the true law. Memory: the scan
runs in blocks of about ``sqrt(n_steps)`` steps, each under ``jax.checkpoint``,
so the reverse pass keeps one state per block and recomputes a block's steps
(docs/tuning.md has the measured memory).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from phrikit._math import sign_surrogate
from phrikit.digital.core import DigitalStepper, DigitalSystem
from phrikit.digital.loop import substeps
from phrikit.errors import ParameterError
from phrikit.experiments.schema import ExperimentFileError
from phrikit.safety.iso15066 import select_regions
from phrikit.safety.layer import GROUPS
from phrikit.simulation.checks import batch_inputs, stack
from phrikit.simulation.harness import OK, outside_limits
from phrikit.simulation.integrate import ContinuousStepper
from phrikit.simulation.system import ClosedLoop
from phrikit.stability.oracle import traced_margin
from phrikit.sweeps.spec import Sweep, set_path
from phrikit.tuning.spec import Tuning

__all__ = ["Config", "Injection", "Limits", "Problem", "injection", "limits", "problem"]


@dataclasses.dataclass(frozen=True)
class Injection:
    """Where each parameter enters the flattened :class:`ClosedLoop`: ``(leaf, flat indices, reciprocal, k)``."""

    slots: tuple[tuple[int, tuple[int, ...], bool, int], ...]


@dataclasses.dataclass(frozen=True)
class Config:
    """What shapes a scenario's cost (static: hashable): grid, terms, which constraints, failure cost.

    The constraints' numbers (limits, required margins, weights) are :class:`Limits`, traced, so files that
    differ only in them share one compiled program.
    """

    n_steps: int
    block: int
    t_final: float
    window: float
    terms: tuple[tuple[str, float, int], ...]  # (metric, weight, joint index or -1 for the sum)
    torque: bool  # the torque-limit penalty
    penalty: float
    sign_width: float  # the surrogate's tanh width in the gradient programs (part of their cache key)
    iso_regions: int = 0  # ISO/TS 15066 regions of the audit-margin penalty (0: none)
    safety_groups: tuple[str, ...] = ()  # safety-layer groups of the barrier penalty
    energy: bool = False  # a human force: accumulate the interaction energy and the human effort
    operator: bool = False  # a simulated operator: accumulate the intent error
    n_sub: int = 0  # the digital loop's plant sub-steps per period (0: the continuous loop)
    stability: bool = False  # the stability oracle's margin as a penalty
    stability_steps: int = 0  # its settling steps (of dt; the digital loop's periods)
    stability_keep: tuple[int, ...] = ()  # the states its linearization keeps (phrikit.stability.kept_states)


class Limits(NamedTuple):
    """The constraints' numbers (traced): torque limit per joint (N m), ISO regions' ``F_max`` (N), ``k`` (N/m),
    ``m_H`` (kg), the payload (kg), the safety groups' required ``h``; each penalty's required margin and weight."""

    torque_limit: jax.Array
    torque_margin: jax.Array
    torque_weight: jax.Array
    iso_force: jax.Array
    iso_k: jax.Array
    iso_mass: jax.Array
    iso_payload: jax.Array
    iso_margin: jax.Array
    iso_weight: jax.Array
    safety_margin: jax.Array
    safety_weight: jax.Array
    torque_fail: jax.Array  # a scenario whose max|tau_j| passes torque_fail * torque_limit_j has failed (inf: never)
    stability_margin: jax.Array = 0.0  # the oracle's required decay (1/s, or 1 - spectral radius)
    stability_weight: jax.Array = 0.0
    stability_t: jax.Array = 0.0  # its frozen time, s
    stability_smoothing: jax.Array = 1.0  # the softmax width of its maximum, in the margin's unit


class _Acc(NamedTuple):
    e2: jax.Array
    U2: jax.Array
    ema: jax.Array
    e_max: jax.Array
    U_max: jax.Array
    tau_max: jax.Array
    F_max: jax.Array
    ok: jax.Array
    energy: jax.Array  # trapezoid sum of |F_h . xdot| (J / dt)
    F2: jax.Array  # of |F_h|^2
    i2: jax.Array  # of |x - x_i|^2
    iso2: jax.Array  # (R,) max over time of (v / v_max)^2 per region
    h_min: jax.Array  # (G,) smallest barrier value per safety group


#: Speeds at or below this count as no motion in the ISO margin, m/s (the audit's default ``rest_speed``).
REST_SPEED = 1e-6


class _Parts(NamedTuple):
    system: ClosedLoop
    q0: np.ndarray
    qdot0: np.ndarray
    sim: dict
    loop: object  # the digital loop (mode digital), else None
    key: object  # jax.random.key(implementation.seed) for a digital loop, else None


def _parts(tuning: Tuning, data: dict) -> _Parts:
    """The closed loop, ``q0``, ``qdot0``, simulation section and digital loop of one experiment dict."""
    from pydantic import ValidationError

    from phrikit.experiments.runner import build
    from phrikit.experiments.schema import Experiment
    from phrikit.yamlfile import explain

    try:
        exp = Experiment.model_validate(data, context={"base_dir": tuning.base_dir})
    except ValidationError as exc:
        raise ParameterError(*explain(exc.errors()[0], Experiment)) from None
    b = build(exp)
    (label,) = b.controllers
    system = ClosedLoop(b.robot, b.controllers[label], b.reference, b.interaction)
    sim = {k: float(getattr(exp.simulation, k)) for k in ("t_final", "dt", "metrics_window")}
    return _Parts(system, np.asarray(exp.initial_state.q0, float), np.asarray(exp.initial_state.qdot0, float), sim,
                  b.loop_for(label), b.key)


def _with(data: dict, paths: list[str], values) -> dict:
    for path, value in zip(paths, values, strict=True):
        set_path(data, path, float(value))
    return data


def injection(tuning: Tuning, controller: str, ks: list[int], p0: np.ndarray) -> Injection:
    """Find the leaves of ``controller``'s closed loop that hold each parameter ``ks`` (or its inverse).

    The base experiment is built with every parameter at ``p0`` and once more per parameter at another value
    inside its bounds; an element that changes must equal the value (or 1 / value) at both. A parameter that
    enters otherwise is refused with one line.
    """
    paths = [tuning.paths[k] for k in ks]
    base = tuning.train.for_controller(controller)
    leaves_a = [np.asarray(x) for x in jax.tree.leaves(_parts(tuning, _with(base, paths, p0)).system)]
    slots = []
    for i, k in enumerate(ks):
        lo, hi = tuning.specs[k].bounds
        b = lo + 0.618 * (hi - lo) if not math.isclose(p0[i], lo + 0.618 * (hi - lo)) else lo + 0.382 * (hi - lo)
        values = p0.copy()
        values[i] = b
        changed = _parts(tuning, _with(tuning.train.for_controller(controller), paths, values)).system
        leaves_b = [np.asarray(x) for x in jax.tree.leaves(changed)]
        found = False
        for j, (la, lb) in enumerate(zip(leaves_a, leaves_b, strict=True)):
            if la.shape != lb.shape or not np.issubdtype(la.dtype, np.floating):
                continue
            idx = np.flatnonzero(la.reshape(-1) != lb.reshape(-1))
            if idx.size == 0:
                continue
            fa, fb = la.reshape(-1)[idx], lb.reshape(-1)[idx]
            if np.allclose(fa, p0[i], rtol=1e-12, atol=0) and np.allclose(fb, b, rtol=1e-12, atol=0):
                recip = False
            elif np.allclose(fa, 1 / p0[i], rtol=1e-12, atol=0) and np.allclose(fb, 1 / b, rtol=1e-12, atol=0):
                recip = True
            else:
                raise ExperimentFileError(
                    tuning.source, f"parameters.{tuning.paths[k]}", tuning.specs[k].bounds,
                    "a key stored as its value or its inverse in the loop's objects (this one is transformed "
                    "further, so it cannot be a traced leaf)")
            slots.append((j, tuple(int(x) for x in idx), recip, i))
            found = True
        if not found:
            raise ExperimentFileError(tuning.source, f"parameters.{tuning.paths[k]}", tuning.specs[k].bounds,
                                      f"a key that changes controller {controller!r}'s closed loop")
    return Injection(tuple(slots))


def inject(system: ClosedLoop, p, inj: Injection) -> ClosedLoop:
    """``system`` (one scenario's, unbatched) with the traced parameters ``p`` written into their leaves."""
    leaves, treedef = jax.tree.flatten(system)
    for j, idx, recip, i in inj.slots:
        leaf = jnp.asarray(leaves[j])
        value = 1 / p[i] if recip else p[i]
        leaves[j] = leaf.reshape(-1).at[jnp.asarray(idx)].set(value.astype(leaf.dtype)).reshape(leaf.shape)
    return jax.tree.unflatten(treedef, leaves)


def _extras(system: ClosedLoop, s, t, cfg: Config, lim: Limits):
    """Per sample: ``(|F_h . xdot| (W), |F_h|^2, |x - x_i|^2, (v / v_max)^2 per ISO region, h per safety group)``.

    The ISO ratio is the audit's (:func:`phrikit.safety.audit`): ``v = |xdot|``, ``xdot = J qdot``,
    ``m_R = 1 / (u^T A u) + payload`` along ``u = xdot / v`` with ``A = J M^-1 J^T``, ``mu = (1/m_H +
    1/m_R)^-1`` and ``(v / v_max)^2 = mu v^2 k / F_max^2``, written with ``w = xdot^T A xdot = v^2 u^T A u``
    as ``mu v^2 = v^2 (v^2 + p w) / ((v^2 + p w) / m_H + w)``, which is smooth in ``xdot`` away from rest.
    """
    zero = jnp.zeros(())
    power, F2, i2 = zero, zero, zero
    iso2, h = jnp.zeros(cfg.iso_regions), jnp.zeros(len(cfg.safety_groups))
    if cfg.energy or cfg.operator or cfg.iso_regions:
        x, xdot = system.end_effector(s.q, s.qdot)
        if cfg.energy:
            power, F2 = jnp.abs(jnp.dot(s.F_h, xdot)), jnp.sum(s.F_h**2)
        if cfg.operator:
            i2 = jnp.sum((x - system.interaction.operator.intended(t)[0]) ** 2)
        if cfg.iso_regions:
            robot = system.robot
            J = robot.jacobian(s.q)
            A = J @ jnp.linalg.solve(robot.mass_matrix(s.q), J.T)
            w, v2 = xdot @ A @ xdot, xdot @ xdot
            moving = v2 > REST_SPEED**2
            pw = v2 + lim.iso_payload * w
            den = jnp.where(moving, pw / lim.iso_mass + w, 1.0)
            mu_v2 = jnp.where(moving, v2 * pw / den, 0.0)
            iso2 = mu_v2 * lim.iso_k / lim.iso_force**2
    if cfg.safety_groups:
        signals = s.outer.split(s.outer.flat)
        h = jnp.stack([signals[f"safety_h_{g}"] for g in cfg.safety_groups])
    return power, F2, i2, iso2, h


def _add(acc: _Acc, s, ex, w, in_window, live) -> _Acc:
    """One sample ``s`` (and its :func:`_extras` ``ex``) added with trapezoid weight ``w``, where ``live``."""
    e = jnp.abs(s.q - s.q_r)
    keep = live.astype(e.dtype)
    power, F2, i2, iso2, h = ex
    return _Acc(
        acc.e2 + keep * w * e**2,
        acc.U2 + keep * w * s.U**2,
        jnp.where(live & in_window, jnp.maximum(acc.ema, e), acc.ema),
        jnp.where(live, jnp.maximum(acc.e_max, e), acc.e_max),
        jnp.where(live, jnp.maximum(acc.U_max, jnp.abs(s.U)), acc.U_max),
        jnp.where(live, jnp.maximum(acc.tau_max, jnp.abs(s.tau)), acc.tau_max),
        jnp.where(live, jnp.maximum(acc.F_max, jnp.sqrt(jnp.sum(s.F_h**2) + 1e-300)), acc.F_max),
        acc.ok,
        acc.energy + keep * w * power,
        acc.F2 + keep * w * F2,
        acc.i2 + keep * w * i2,
        jnp.where(live, jnp.maximum(acc.iso2, iso2), acc.iso2),
        jnp.where(live, jnp.minimum(acc.h_min, h), acc.h_min),
    )


def _shortfall(required, achieved):
    """``max(0, required - achieved)^2``: the penalties' one shape (0 while the margin holds)."""
    return jnp.maximum(required - achieved, 0.0) ** 2


def scenario(p, system: ClosedLoop, q0, qdot0, t0, dt, lim: Limits, loop, key, cfg: Config, inj: Injection):
    """``(cost, (failed, metrics))`` of one scenario at parameters ``p`` (physical units); pure JAX.

    ``loop`` None: the continuous loop, one RK4 step of ``dt`` a step. A :class:`~phrikit.digital.DigitalLoop`:
    the digital loop, one period ``dt = T_s`` a step (``cfg.n_sub`` RK4 sub-steps), its random effects drawn
    from ``key``, the scenario's own and fixed, so that every parameter value sees the same draws.
    """
    system = inject(system, p, inj)
    if loop is None:
        stepper = ContinuousStepper(system, t0, dt)
    else:
        stepper = DigitalStepper(DigitalSystem(system, loop), t0, cfg.n_sub)
    x0, unpack = stepper.pack(stepper.init(key, q0, qdot0))
    n = q0.shape[-1]
    z, zero = jnp.zeros(n), jnp.zeros(())
    acc0 = _Acc(z, z, z, z, z, z, zero, jnp.asarray(True), zero, zero, zero, jnp.zeros(cfg.iso_regions),
                jnp.full(len(cfg.safety_groups), jnp.inf))
    limits = outside_limits(system.robot, q0) is not None
    window_start = t0 + cfg.t_final - cfg.window

    def step(c, k):
        x, acc = c
        x1, (s, _), margin, code, _ = stepper.advance(key, x, unpack, k, 1, True, None, None)
        bad = (margin <= 0) | ~stepper.finite(x1) | (code != OK)
        if limits:
            bad = bad | outside_limits(system.robot, stepper.joints(unpack(x1))[0])
        t = t0 + k * dt
        acc = _add(acc, s, _extras(system, s, t, cfg, lim), jnp.where(k == 0, 0.5, 1.0),
                   t >= window_start - dt / 2, acc.ok)
        ok = acc.ok & ~bad
        return (jax.tree.map(lambda a, b: jnp.where(ok, a, b), x1, x), acc._replace(ok=ok)), None

    def block(c, ks):
        return lax.scan(step, c, ks)[0], None

    ks = jnp.arange(cfg.n_steps).reshape(-1, cfg.block)
    (x, acc), _ = lax.scan(jax.checkpoint(block), (x0, acc0), ks)
    _, (s, _), _, _, _ = stepper.advance(key, x, unpack, cfg.n_steps, 1, False, None, None)
    acc = _add(acc, s, _extras(system, s, t0 + cfg.n_steps * dt, cfg, lim), 0.5, jnp.asarray(True), acc.ok)
    tf = cfg.t_final

    def rms(sum_sq):
        return jnp.sqrt(jnp.maximum(dt * sum_sq / tf, 1e-300))

    metrics = {
        "E2a_e": rms(acc.e2), "E2a_U": rms(acc.U2),
        "Ema": acc.ema, "max_e": acc.e_max, "max_U": acc.U_max, "peak_F_h": acc.F_max, "max_tau": acc.tau_max,
    }
    if cfg.energy:
        metrics["interaction_energy"], metrics["human_effort"] = dt * acc.energy, rms(acc.F2)
    if cfg.operator:
        metrics["intent_error"] = rms(acc.i2)
    cost = jnp.zeros(())
    for name, weight, joint in cfg.terms:
        m = metrics[name]
        cost = cost + weight * (jnp.sum(m) if joint < 0 else m[joint])
    if cfg.torque:
        cost = cost + lim.torque_weight * jnp.sum(_shortfall(lim.torque_margin, 1 - acc.tau_max / lim.torque_limit))
    if cfg.iso_regions:
        metrics["iso_margin"] = 1 - jnp.sqrt(jnp.maximum(jnp.max(acc.iso2), 1e-300))
        cost = cost + lim.iso_weight * _shortfall(lim.iso_margin, metrics["iso_margin"])
    if cfg.safety_groups:
        metrics["safety_h"] = acc.h_min
        cost = cost + lim.safety_weight * jnp.sum(_shortfall(lim.safety_margin, acc.h_min))
    stab_ok = jnp.asarray(True)
    if cfg.stability:
        exact, smooth = traced_margin(system if loop is None else (DigitalSystem(system, loop), cfg.n_sub), q0, qdot0,
                                      cfg.stability_keep, t=lim.stability_t, n=cfg.stability_steps, dt=dt, key=key,
                                      smoothing=lim.stability_smoothing)
        metrics["stability_margin"] = exact
        stab_ok = jnp.isfinite(smooth)  # the settling diverged: no rest point, the scenario failed
        cost = cost + lim.stability_weight * _shortfall(lim.stability_margin, jnp.where(stab_ok, smooth, 0.0))
    # A loop that rings without diverging (torques far past the limit, every state finite) fails too, so that
    # an optimiser's line search meets the failure penalty there and backs off (docs/tuning.md).
    failed = ~acc.ok | ~stab_ok | ~jnp.isfinite(cost) | jnp.any(acc.tau_max > lim.torque_fail * lim.torque_limit)
    return jnp.where(failed, cfg.penalty, cost), (failed, metrics)


@eqx.filter_jit
def _values(P, system, axes, q0, qdot0, t0, dt, lim, loop, keys, cfg, inj):
    """Costs of ``P`` parameter vectors (rows) on every scenario: ``(P, S)`` costs, failures and metrics."""
    one = functools.partial(scenario, cfg=cfg, inj=inj)
    per_scenario = jax.vmap(one, in_axes=(None, axes, 0, 0, None, None, None, loop[1], _key_axis(keys)))
    return jax.vmap(per_scenario, in_axes=(0,) + (None,) * 8)(P, system, q0, qdot0, t0, dt, lim, loop[0], keys)


def _key_axis(keys):
    return None if keys is None else 0


@eqx.filter_jit
def _grads(p, system, axes, q0, qdot0, t0, dt, lim, loop, keys, cfg, inj):
    """Per-scenario ``((cost, (failed, metrics)), d cost / d p)`` at one parameter vector."""
    g = jax.value_and_grad(functools.partial(scenario, cfg=cfg, inj=inj), has_aux=True)
    with sign_surrogate(cfg.sign_width):  # entered while tracing: the width is baked into this program
        return jax.vmap(g, in_axes=(None, axes, 0, 0, None, None, None, loop[1], _key_axis(keys)))(
            p, system, q0, qdot0, t0, dt, lim, loop[0], keys)


@eqx.filter_jit
def _jacobian(p, system, axes, q0, qdot0, t0, dt, lim, loop, keys, cfg, inj):
    """:func:`_grads` by forward mode (``jax.jacfwd``: one tangent per parameter, nothing stored for a reverse
    pass), which for a few parameters compiles in a fraction of the reverse program's time."""
    one = functools.partial(scenario, cfg=cfg, inj=inj)
    g = jax.jacfwd(lambda x, s, a, b, d, k: _pair(one(x, s, a, b, t0, dt, lim, d, k)), has_aux=True)
    with sign_surrogate(cfg.sign_width):
        jac, (cost, aux) = jax.vmap(g, in_axes=(None, axes, 0, 0, loop[1], _key_axis(keys)))(
            p, system, q0, qdot0, loop[0], keys)
    return (cost, aux), jac


def _pair(out):
    cost, aux = out
    return cost, (cost, aux)


#: Parameters up to which ``gradient: auto`` takes forward mode (measured in docs/tuning.md).
FORWARD_UP_TO = 8


class Problem:
    """One controller's objective on one scenario set: costs and gradients at parameter values (physical units)."""

    def __init__(self, system, axes, q0, qdot0, t0: float, dt: float, lim: Limits, cfg: Config, inj: Injection,
                 aggregate: str, alpha: float, mode: str = "reverse", rows: int = 1, loop=(None, None), keys=None):
        self.system, self.axes, self.q0, self.qdot0, self.mode, self.rows = system, axes, q0, qdot0, mode, rows
        self.lim, self.loop, self.keys = lim, loop, keys  # loop: (the digital loop or None, its vmap axes)
        self.t0, self.dt, self.cfg, self.inj = np.float64(t0), np.float64(dt), cfg, inj
        self.aggregate, self.alpha = aggregate, alpha

    @property
    def n_scenarios(self) -> int:
        return int(self.q0.shape[0])

    def weights(self, costs: np.ndarray) -> np.ndarray:
        """The aggregate's weight of each scenario's cost (mean: 1/S; CVaR: 1/k on the k worst)."""
        S = costs.shape[-1]
        if self.aggregate == "mean":
            return np.full(costs.shape, 1.0 / S)
        k = max(1, math.ceil((1 - self.alpha) * S))
        order = np.argsort(-costs, axis=-1, kind="stable")[..., :k]
        w = np.zeros(costs.shape)
        np.put_along_axis(w, order, 1.0 / k, axis=-1)
        return w

    def values(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
        """``(objective per row of P, scenario costs (P, S), metrics)``: the true law (no surrogate)."""
        P = np.atleast_2d(np.asarray(P, dtype=float))
        n = P.shape[0]
        # In chunks of the file's batch, the last padded with its last row: every call of a tuning (the
        # trials', the report's) is then one compiled program.
        padded = np.concatenate([P, np.repeat(P[-1:], -n % self.rows, axis=0)])
        outs = [jax.device_get(_values(jnp.asarray(padded[i:i + self.rows]), self.system, self.axes, self.q0,
                                       self.qdot0, self.t0, self.dt, self.lim, self.loop, self.keys, self.cfg,
                                       self.inj))
                for i in range(0, len(padded), self.rows)]
        costs, (failed, metrics) = jax.tree.map(lambda *x: np.concatenate(x)[:n], *outs)
        metrics = {"failed": failed, **metrics}
        return np.sum(self.weights(costs) * costs, axis=-1), costs, metrics

    def gradient(self, p: np.ndarray) -> tuple[float, np.ndarray, int]:
        """``(objective, d objective / d p, failed scenarios)`` at ``p``; the sign terms by the surrogate.

        ``mode`` ``reverse``: ``jax.grad`` through the checkpointed scan; ``forward``: ``jax.jacfwd``.

        A failed scenario (or one whose gradient is not finite) adds the penalty and no gradient.
        """
        core = _grads if self.mode == "reverse" else _jacobian
        (costs, (failed, _)), g = jax.device_get(core(
            jnp.asarray(p, dtype=jnp.float64), self.system, self.axes, self.q0, self.qdot0, self.t0, self.dt,
            self.lim, self.loop, self.keys, self.cfg, self.inj))
        costs, g, failed = np.asarray(costs), np.asarray(g), np.asarray(failed)
        dead = failed | ~np.all(np.isfinite(g), axis=-1)
        g = np.where(dead[:, None], 0.0, g)
        w = self.weights(costs)
        return float(np.sum(w * costs)), w @ g, int(np.sum(dead))


def problem(tuning: Tuning, controller: str, sweep: Sweep, ks: list[int], p0: np.ndarray,
            inj: Injection | None = None) -> Problem:
    """The :class:`Problem` of ``controller`` on the scenario set ``sweep`` (train or held-out), parameters ``ks``."""
    f = tuning.file
    paths = [tuning.paths[k] for k in ks]
    inj = injection(tuning, controller, ks, p0) if inj is None else inj
    parts = []
    for i, row in enumerate(sweep.values()):
        try:
            parts.append(_parts(tuning, _with(sweep.experiment(controller, row), paths, p0)))
        except ParameterError as exc:
            raise ExperimentFileError(tuning.source, "scenarios", f"<scenario {i}>",
                                      f"scenarios every experiment accepts ({exc})") from None
    systems, q0s, qdot0s, sim = [x.system for x in parts], [x.q0 for x in parts], [x.qdot0 for x in parts], \
        parts[0].sim
    q0, qdot0, stacked, axes, _ = batch_inputs([s.robot for s in systems], [s.controller for s in systems],
                                                [s.reference for s in systems], [s.interaction for s in systems],
                                                np.stack(q0s), np.stack(qdot0s))
    loop, keys, dt, n_sub = (None, None), None, sim["dt"], 0
    if parts[0].loop is not None:
        first = parts[0].loop
        loop = stack("digital", [x.loop for x in parts], len(parts))
        dt, n_sub = float(first.period), substeps(first, sim["dt"])
        # The random effects with fixed keys: scenario i draws from fold_in(key(seed), i), whatever p is.
        keys = jnp.stack([jax.random.fold_in(parts[0].key, i) for i in range(len(parts))]) if first.random \
            else None
    n_steps = round(sim["t_final"] / dt)
    block = max(d for d in range(1, math.isqrt(n_steps) + 1) if n_steps % d == 0)
    n = q0.shape[1]
    terms = tuple((t.metric, float(t.weight), -1 if t.joint is None else t.joint - 1) for t in f.objective.terms)
    lim, structure = limits(tuning, n)
    # The human force's metrics are accumulated wherever there is one (the report shows them), named or not.
    inter = systems[0].interaction
    stability = _stability(tuning, parts[0], sim["dt"]) if f.constraints.stability is not None else {}
    cfg = Config(n_steps, block, sim["t_final"], sim["metrics_window"], terms, f.constraints.torque_limit is not None,
                 float(f.failure_penalty), float(f.sign_width), energy=bool(inter.has_force),
                 operator=inter.operator is not None, n_sub=n_sub, **structure, **stability)
    if cfg.safety_groups:
        _check_groups(tuning, systems[0], q0[0], qdot0[0], sim["dt"], cfg.safety_groups, parts[0])
    mode = f.gradient if f.gradient != "auto" else ("forward" if len(ks) <= FORWARD_UP_TO else "reverse")
    return Problem(stacked, axes, q0, qdot0, 0.0, dt, lim, cfg, inj, f.objective.aggregate,
                   f.objective.alpha, mode, f.batch, loop, keys)


def limits(tuning: Tuning, n_joints: int) -> tuple[Limits, dict]:
    """The file's constraints as :class:`Limits` (traced) and the :class:`Config` fields that shape them."""
    c = tuning.file.constraints
    a = functools.partial(jnp.asarray, dtype=jnp.float64)
    none = a(np.zeros(0))
    tl = c.torque_limit
    torque = (a(tl.limit if isinstance(tl.limit, list) else [tl.limit] * n_joints), a(tl.margin), a(tl.weight)) \
        if tl is not None else (a(np.ones(n_joints)), a(0.0), a(0.0))
    iso, regions = c.iso, ()
    if iso is not None:
        regions = [r for r in select_regions(iso.regions) if r.max_force(iso.contact) > 0]
        iso_part = (a([r.max_force(iso.contact) for r in regions]), a([r.spring_constant for r in regions]),
                    a([r.effective_mass for r in regions]), a(iso.payload), a(iso.margin), a(iso.weight))
    else:
        iso_part = (none, none, none, a(0.0), a(0.0), a(0.0))
    sf = c.safety
    groups = tuple(g for g in GROUPS if sf is not None and g in sf.margin)
    safety = (a([sf.margin[g] for g in groups]), a(sf.weight)) if groups else (none, a(0.0))
    fail = a(tl.fail_above if tl is not None and tl.fail_above is not None else np.inf)
    st = c.stability
    stab = (a(st.margin), a(st.weight), a(st.t), a(st.smoothing)) if st is not None else (a(0.0), a(0.0), a(0.0),
                                                                                          a(1.0))
    return Limits(*torque, *iso_part, *safety, fail, *stab), {"iso_regions": len(regions), "safety_groups": groups}


def _stability(tuning: Tuning, part: _Parts, dt: float) -> dict:
    """The :class:`Config` fields of the stability penalty (settling steps, kept states), from the oracle run on
    the first scenario at the base values; a base the oracle does not answer for is refused in one line."""
    from phrikit.stability.oracle import TOLERANCE, coupled_system, eigenvalues, kept_states, linearize, operating_point

    st = tuning.file.constraints.stability
    system = coupled_system(part.system.robot, part.system.controller, part.system.reference,
                            part.system.interaction, part.loop, dt)
    key = part.key if part.key is not None else None
    state = operating_point(system, part.q0, part.qdot0, t=st.t, settle=st.settle, dt=dt, key=key)

    def refuse(why):
        raise ExperimentFileError(tuning.source, "constraints.stability", "<the base at the base values>",
                                  "a base the stability oracle answers for: " + why)

    if not all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(state) if
               np.issubdtype(np.asarray(x).dtype, np.inexact)):
        refuse(f"its settling from q0 diverges within settle = {st.settle:g} s (no rest point)")
    lin = linearize(system, state, t=st.t, key=key)
    lam = eigenvalues(lin)
    if lam.size == 0:
        refuse("its linearization keeps no state")
    if not np.all(np.isfinite(lam)):
        refuse("its linearization is not finite")
    if lin.kind == "continuous" and abs(np.max(lam.real)) <= TOLERANCE * max(1.0, float(np.max(np.abs(lam)))):
        refuse("max Re(lambda) is 0 to the oracle's tolerance (a continuum of rest points, e.g. an integral and "
               "an adaptive term both holding gravity), so the margin cannot be asked of it")
    if lin.kind == "sampled" and abs(float(np.max(np.abs(lam))) - 1.0) <= TOLERANCE:
        refuse("the period map's spectral radius is 1 to the oracle's tolerance (a marginal mode), so the margin "
               "cannot be asked of it")
    period = part.loop is not None
    n = round(st.settle / (float(part.loop.period) if period else dt))
    return {"stability": True, "stability_steps": n, "stability_keep": kept_states(lin, state)}


def _check_groups(tuning: Tuning, system: ClosedLoop, q0, qdot0, dt: float, groups, part: _Parts) -> None:
    """Each safety group of the penalty is one the base's safety layer records (its rows exist)."""
    if part.loop is None:
        stepper = ContinuousStepper(system, 0.0, dt)
    else:
        stepper = DigitalStepper(DigitalSystem(system, part.loop), 0.0, substeps(part.loop, dt))
    x0, unpack = stepper.pack(stepper.init(part.key, q0, qdot0))
    _, (s, _), _, _, _ = jax.eval_shape(lambda x: stepper.advance(part.key, x, unpack, 0, 1, False, None, None), x0)
    have = [n.removeprefix("safety_h_") for n in (s.outer.names if s.outer is not None else ())
            if n.startswith("safety_h_")]
    for g in groups:
        if g not in have:
            raise ExperimentFileError(tuning.source, f"constraints.safety.margin.{g}",
                                      tuning.file.constraints.safety.margin[g],
                                      f"a group the base's safety layer configures ({', '.join(have) or 'none'})")
