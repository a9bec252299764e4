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
peak human force and the peak actuator torque, and the cost is the weighted
sum of the file's terms plus the torque-limit penalty. A scenario that fails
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
from phrikit.errors import ParameterError
from phrikit.experiments.schema import ExperimentFileError
from phrikit.simulation.checks import batch_inputs
from phrikit.simulation.harness import outside_limits
from phrikit.simulation.integrate import ContinuousStepper
from phrikit.simulation.system import ClosedLoop
from phrikit.sweeps.spec import Sweep, set_path
from phrikit.tuning.spec import Tuning

__all__ = ["Config", "Injection", "Problem", "injection", "problem"]


@dataclasses.dataclass(frozen=True)
class Injection:
    """Where each parameter enters the flattened :class:`ClosedLoop`: ``(leaf, flat indices, reciprocal, k)``."""

    slots: tuple[tuple[int, tuple[int, ...], bool, int], ...]


@dataclasses.dataclass(frozen=True)
class Config:
    """What shapes a scenario's cost (static: hashable): grid, terms, torque penalty, failure cost."""

    n_steps: int
    block: int
    t_final: float
    window: float
    terms: tuple[tuple[str, float, int], ...]  # (metric, weight, joint index or -1 for the sum)
    torque: tuple[tuple[float, ...], float, float] | None  # (limit per joint, margin, weight)
    penalty: float
    sign_width: float  # the surrogate's tanh width in the gradient programs (part of their cache key)


class _Acc(NamedTuple):
    e2: jax.Array
    U2: jax.Array
    ema: jax.Array
    e_max: jax.Array
    U_max: jax.Array
    tau_max: jax.Array
    F_max: jax.Array
    ok: jax.Array


def _parts(tuning: Tuning, data: dict) -> tuple[ClosedLoop, np.ndarray, np.ndarray, dict]:
    """The closed loop, ``q0``, ``qdot0`` and simulation section of one experiment dict."""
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
    return system, np.asarray(exp.initial_state.q0, float), np.asarray(exp.initial_state.qdot0, float), sim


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
    leaves_a = [np.asarray(x) for x in jax.tree.leaves(_parts(tuning, _with(base, paths, p0))[0])]
    slots = []
    for i, k in enumerate(ks):
        lo, hi = tuning.specs[k].bounds
        b = lo + 0.618 * (hi - lo) if not math.isclose(p0[i], lo + 0.618 * (hi - lo)) else lo + 0.382 * (hi - lo)
        values = p0.copy()
        values[i] = b
        leaves_b = [np.asarray(x) for x in
                    jax.tree.leaves(_parts(tuning, _with(tuning.train.for_controller(controller), paths, values))[0])]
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


def _add(acc: _Acc, s, w, in_window, live) -> _Acc:
    """One sample ``s`` added with trapezoid weight ``w``, where the scenario is still ``live``."""
    e = jnp.abs(s.q - s.q_r)
    keep = live.astype(e.dtype)
    return _Acc(
        acc.e2 + keep * w * e**2,
        acc.U2 + keep * w * s.U**2,
        jnp.where(live & in_window, jnp.maximum(acc.ema, e), acc.ema),
        jnp.where(live, jnp.maximum(acc.e_max, e), acc.e_max),
        jnp.where(live, jnp.maximum(acc.U_max, jnp.abs(s.U)), acc.U_max),
        jnp.where(live, jnp.maximum(acc.tau_max, jnp.abs(s.tau)), acc.tau_max),
        jnp.where(live, jnp.maximum(acc.F_max, jnp.sqrt(jnp.sum(s.F_h**2) + 1e-300)), acc.F_max),
        acc.ok,
    )


def scenario(p, system: ClosedLoop, q0, qdot0, t0, dt, cfg: Config, inj: Injection):
    """``(cost, (failed, metrics))`` of one scenario at parameters ``p`` (physical units); pure JAX."""
    system = inject(system, p, inj)
    stepper = ContinuousStepper(system, t0, dt)
    x0, unpack = stepper.pack(stepper.init(None, q0, qdot0))
    n = q0.shape[-1]
    z = jnp.zeros(n)
    acc0 = _Acc(z, z, z, z, z, z, jnp.zeros(()), jnp.asarray(True))
    limits = outside_limits(system.robot, q0) is not None
    window_start = t0 + cfg.t_final - cfg.window

    def step(c, k):
        x, acc = c
        x1, (s, _), margin, _, _ = stepper.advance(None, x, unpack, k, 1, True, None, None)
        bad = (margin <= 0) | ~stepper.finite(x1)
        if limits:
            bad = bad | outside_limits(system.robot, unpack(x1).q)
        t = t0 + k * dt
        acc = _add(acc, s, jnp.where(k == 0, 0.5, 1.0), t >= window_start - dt / 2, acc.ok)
        ok = acc.ok & ~bad
        return (jnp.where(ok, x1, x), acc._replace(ok=ok)), None

    def block(c, ks):
        return lax.scan(step, c, ks)[0], None

    ks = jnp.arange(cfg.n_steps).reshape(-1, cfg.block)
    (x, acc), _ = lax.scan(jax.checkpoint(block), (x0, acc0), ks)
    _, (s, _), _, _, _ = stepper.advance(None, x, unpack, cfg.n_steps, 1, False, None, None)
    acc = _add(acc, s, 0.5, jnp.asarray(True), acc.ok)
    tf = cfg.t_final
    metrics = {
        "E2a_e": jnp.sqrt(jnp.maximum(dt * acc.e2 / tf, 1e-300)),
        "E2a_U": jnp.sqrt(jnp.maximum(dt * acc.U2 / tf, 1e-300)),
        "Ema": acc.ema, "max_e": acc.e_max, "max_U": acc.U_max, "peak_F_h": acc.F_max, "max_tau": acc.tau_max,
    }
    cost = jnp.zeros(())
    for name, weight, joint in cfg.terms:
        m = metrics[name]
        cost = cost + weight * (m if name == "peak_F_h" else (jnp.sum(m) if joint < 0 else m[joint]))
    if cfg.torque is not None:
        limit, margin, weight = cfg.torque
        excess = jnp.maximum(acc.tau_max / jnp.asarray(limit) - (1 - margin), 0.0)
        cost = cost + weight * jnp.sum(excess**2)
    failed = ~acc.ok | ~jnp.isfinite(cost)
    return jnp.where(failed, cfg.penalty, cost), (failed, metrics)


@eqx.filter_jit
def _values(P, system, axes, q0, qdot0, t0, dt, cfg, inj):
    """Costs of ``P`` parameter vectors (rows) on every scenario: ``(P, S)`` costs, failures and metrics."""
    one = functools.partial(scenario, cfg=cfg, inj=inj)
    per_scenario = jax.vmap(one, in_axes=(None, axes, 0, 0, None, None))
    return jax.vmap(per_scenario, in_axes=(0, None, None, None, None, None))(P, system, q0, qdot0, t0, dt)


@eqx.filter_jit
def _grads(p, system, axes, q0, qdot0, t0, dt, cfg, inj):
    """Per-scenario ``((cost, (failed, metrics)), d cost / d p)`` at one parameter vector."""
    g = jax.value_and_grad(functools.partial(scenario, cfg=cfg, inj=inj), has_aux=True)
    with sign_surrogate(cfg.sign_width):  # entered while tracing: the width is baked into this program
        return jax.vmap(g, in_axes=(None, axes, 0, 0, None, None))(p, system, q0, qdot0, t0, dt)


@eqx.filter_jit
def _jacobian(p, system, axes, q0, qdot0, t0, dt, cfg, inj):
    """:func:`_grads` by forward mode (``jax.jacfwd``: one tangent per parameter, nothing stored for a reverse
    pass), which for a few parameters compiles in a fraction of the reverse program's time."""
    one = functools.partial(scenario, cfg=cfg, inj=inj)
    g = jax.jacfwd(lambda x, s, a, b: _pair(one(x, s, a, b, t0, dt)), has_aux=True)
    with sign_surrogate(cfg.sign_width):
        jac, (cost, aux) = jax.vmap(g, in_axes=(None, axes, 0, 0))(p, system, q0, qdot0)
    return (cost, aux), jac


def _pair(out):
    cost, aux = out
    return cost, (cost, aux)


#: Parameters up to which ``gradient: auto`` takes forward mode (measured in docs/tuning.md).
FORWARD_UP_TO = 8


class Problem:
    """One controller's objective on one scenario set: costs and gradients at parameter values (physical units)."""

    def __init__(self, system, axes, q0, qdot0, t0: float, dt: float, cfg: Config, inj: Injection,
                 aggregate: str, alpha: float, mode: str = "reverse", rows: int = 1):
        self.system, self.axes, self.q0, self.qdot0, self.mode, self.rows = system, axes, q0, qdot0, mode, rows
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
                                       self.qdot0, self.t0, self.dt, self.cfg, self.inj))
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
            self.cfg, self.inj))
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
    systems, q0s, qdot0s, sim = [], [], [], None
    for i, row in enumerate(sweep.values()):
        try:
            system, q0, qdot0, sim = _parts(tuning, _with(sweep.experiment(controller, row), paths, p0))
        except ParameterError as exc:
            raise ExperimentFileError(tuning.source, "scenarios", f"<scenario {i}>",
                                      f"scenarios every experiment accepts ({exc})") from None
        systems.append(system)
        q0s.append(q0)
        qdot0s.append(qdot0)
    q0, qdot0, stacked, axes, _ = batch_inputs([s.robot for s in systems], [s.controller for s in systems],
                                                [s.reference for s in systems], [s.interaction for s in systems],
                                                np.stack(q0s), np.stack(qdot0s))
    n_steps = round(sim["t_final"] / sim["dt"])
    block = max(d for d in range(1, math.isqrt(n_steps) + 1) if n_steps % d == 0)
    n = q0.shape[1]
    terms = tuple((t.metric, float(t.weight), -1 if t.joint is None else t.joint - 1) for t in f.objective.terms)
    tl = f.constraints.torque_limit
    torque = None if tl is None else (
        tuple(float(x) for x in (tl.limit if isinstance(tl.limit, list) else [tl.limit] * n)), float(tl.margin),
        float(tl.weight))
    cfg = Config(n_steps, block, sim["t_final"], sim["metrics_window"], terms, torque, float(f.failure_penalty),
                 float(f.sign_width))
    mode = f.gradient if f.gradient != "auto" else ("forward" if len(ks) <= FORWARD_UP_TO else "reverse")
    return Problem(stacked, axes, q0, qdot0, 0.0, sim["dt"], cfg, inj, f.objective.aggregate, f.objective.alpha,
                   mode, f.batch)
