"""The entry points: :func:`simulate` (one run) and :func:`simulate_batch` (many runs), on any stepper.

Each builds the stepper its arguments ask for (the continuous loop,
:class:`~phrikit.simulation.integrate.ContinuousStepper`; ``digital=``, the
sampled loop, :class:`~phrikit.digital.core.DigitalStepper`; ``plant=``, the
MuJoCo host loop of :mod:`phrikit.simulation.mujoco_plant`) and runs it
through the one harness (:func:`phrikit.simulation.harness.run`) compiled
with ``jit``; the batch adds ``vmap``. Inputs are checked here, once, in
Python, so the compiled code never sees a bad value; the failure replay, its
report and the result assembly are the same for every stepper.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit.controllers.base import Controller
from phrikit.digital.core import DigitalStepper, DigitalSystem
from phrikit.digital.loop import substeps, whole_periods
from phrikit.errors import (
    ParameterError,
)
from phrikit.interaction.admittance import ReferenceGenerator
from phrikit.interaction.forces import Interaction
from phrikit.robots.base import Robot
from phrikit.simulation import checks, harness, programs
from phrikit.simulation.harness import SINGULAR
from phrikit.simulation.integrate import ContinuousStepper
from phrikit.simulation.result import (
    CHANNELS,
    OUTER_PREFIX,
    BatchResult,
    DigitalResult,
    SimulationResult,
    outer_series,
)
from phrikit.simulation.system import ClosedLoop, Sample

__all__ = ["SimulationWarning", "simulate", "simulate_batch"]

#: Issued when a run stops early and ``on_failure="warn"`` (the harness's).
SimulationWarning = harness.SimulationWarning


OnFailure = Literal["raise", "warn", "ignore"]


def simulate(
    robot: Robot,
    controller: Controller,
    reference: ReferenceGenerator,
    *,
    q0,
    qdot0=None,
    t_final: float,
    dt: float = 1e-3,
    interaction: Interaction | None = None,
    t0: float = 0.0,
    save_every: int = 1,
    metrics_window: float = 2.0,
    on_failure: OnFailure = "raise",
    unroll: int = 1,
    digital=None,
    key=None,
    plant=None,
) -> SimulationResult:
    """Simulate the closed loop with fixed-step RK4 over all states together.

    Parameters
    ----------
    robot : Robot
        The simulated plant.
    controller : Controller
        Inner loop (ARINNSE, RISE, SMC, PDGravity or your own).
    reference : ReferenceGenerator
        Outer loop: ``JointReference`` (``q_r = q_d``), ``JointAdmittance`` or
        ``CartesianAdmittance``.
    q0, qdot0 : array_like, shape (n,)
        Initial joint positions (rad) and velocities (rad/s, default 0).
    t_final : float
        Final time, s; must be a whole number of steps ``dt``, at most
        :data:`MAX_STEPS` of them, and the recorded samples (``sample_bytes``
        each, 208 bytes for two joints) must fit in :func:`memory_limit`; a
        longer run is refused before anything is compiled, with the longest
        ``t_final`` and the smallest ``save_every`` that fit.
    dt : float
        Step, s (default 1e-3).
    interaction : Interaction, optional
        Joint disturbance and human force (default: none).
    t0 : float
        Initial time, s.
    save_every : int
        Record every ``save_every``-th step (must divide the step count);
        memory grows with the samples, not the steps. The result's
        ``metrics()`` are computed from the recorded samples, so on a coarse
        record they are those of the coarse grid; :func:`simulate_batch` with
        one run accumulates them at full resolution while it runs.
    metrics_window : float
        Length of the final window of ``Ema`` (s) for the online metrics.
    on_failure : {"raise", "warn", "ignore"}
        What a run that stops early does: raise :class:`DivergenceError` or
        :class:`ReferenceSingularityError` (the cut result is on ``.result``),
        warn and return the cut result, or return it silently.
    unroll : int
        Steps per loop iteration of the scan (speed only; results are identical;
        1, the default, compiles fastest, and larger values measured no faster,
        see benchmarks/README.md).
    digital : phrikit.digital.DigitalLoop, optional
        Run the controller as a digital loop (sampled, with its sensors,
        delays and actuator) instead of in continuous time (the default).
        ``t_final`` must then be a whole number of periods, the period a whole
        number of ``dt`` (the plant's RK4 sub-step) and ``save_every`` counts
        periods; the result is a :class:`phrikit.digital.DigitalResult`.
    key : jax.Array or int, optional
        ``jax.random.key(seed)`` (or the seed) for a digital loop's random
        effects; required when it has any.
    plant : phrikit.digital.MujocoPlant, optional
        Step the arm's physics in MuJoCo (its MJCF file, RK4 at ``dt``, an
        optional environment of contact planes) instead of the JAX plant
        (None, the default); needs ``digital=``. Same result type and signals
        (see :mod:`phrikit.simulation.mujoco_plant`).

    Returns
    -------
    SimulationResult
    """
    if plant is not None:
        # MuJoCo's C plant steps outside JAX: its host loop (it checks that digital= is given).
        from phrikit.simulation.mujoco_plant import simulate_mujoco

        return simulate_mujoco(
            robot, controller, reference, q0=q0, qdot0=qdot0, t_final=t_final, dt=dt, interaction=interaction,
            t0=t0, save_every=save_every, metrics_window=metrics_window, on_failure=on_failure, unroll=unroll,
            digital=digital, key=key, plant=plant,
        )
    if digital is None:
        if key is not None:
            raise ParameterError("key", key, "None without digital= (the continuous loop has no randomness)")
        system, q0, qdot0, grid = checks.prepare(
            robot, controller, reference, interaction, q0, qdot0, t_final, dt, t0, save_every,
            metrics_window, on_failure, unroll,
        )
        stepper, info = continuous_stepper(system, grid), checks.run_info(system, grid)
    else:
        loop, dt_v, n_sub, system, q0, qdot0, grid = checks.prepare_digital(
            robot, controller, reference, q0=q0, qdot0=qdot0, t_final=t_final, dt=dt, interaction=interaction,
            t0=t0, save_every=save_every, metrics_window=metrics_window, on_failure=on_failure, unroll=unroll,
            digital=digital,
        )
        key = checks.prng_key("key", key, loop.random)
        stepper = DigitalStepper(DigitalSystem(system, loop), np.asarray(grid[0]), n_sub)
        info = checks.digital_info(system, loop, grid, dt_v, n_sub, np.asarray(jax.random.key_data(key)).tolist())
    out = jax.device_get(_run_single(stepper, key, q0, qdot0, *_core_grid(grid), unroll))
    if int(out.code) == SINGULAR and int(out.fail_step) == 0:
        checks.check_initial_reference(system, grid[0], q0)
    result = assemble(out, None, grid, lambda: (stepper, key), info)
    if not result.completed:
        harness.report(result, on_failure)
    return result


def simulate_batch(
    robot: Robot | Sequence[Robot],
    controller: Controller | Sequence[Controller],
    reference: ReferenceGenerator | Sequence[ReferenceGenerator],
    *,
    q0,
    qdot0=None,
    t_final: float,
    dt: float = 1e-3,
    interaction: Interaction | Sequence[Interaction] | None = None,
    t0: float = 0.0,
    save_every: int | None = None,
    metrics_window: float = 2.0,
    unroll: int = 1,
    workers: int | None = None,
    digital=None,
    keys=None,
    plant=None,
) -> BatchResult:
    """Simulate ``B`` runs in one vectorised call (``jax.vmap`` of :func:`simulate`'s core).

    ``q0`` (and ``qdot0``) have shape ``(B, n)``. Each of ``robot``,
    ``controller``, ``reference`` and ``interaction`` is either one object
    shared by all runs or a sequence of ``B`` objects of the same kind (say,
    perturbed gains), stacked into one batched pytree. Runs that stop early
    do not stop the batch: their status says why.

    ``save_every`` defaults to the number of steps in 0.1 s, so memory stays
    ``O(B t_final / 0.1)``; the metrics are accumulated at full resolution.
    The limits on ``t_final`` are those of :func:`simulate`, the memory of
    the samples counted for all ``B`` runs.

    The batch runs as ``workers`` equal chunks (default: two per CPU core)
    of one compiled program, started together from threads; JAX releases
    the GIL while they run. Results do not depend on ``workers`` beyond
    rounding (about 1e-14).

    ``digital`` (a :class:`phrikit.digital.DigitalLoop`, or one per run of
    one structure) runs every run as a digital loop, as in :func:`simulate`;
    ``keys`` then holds one key per run (``jax.random.split(key, B)`` or B
    seeds), and ``save_every`` counts periods.

    ``plant`` (a :class:`phrikit.digital.MujocoPlant`, or one per run, with ``digital``) runs
    the batch on the MuJoCo plant by process parallelism: the runs are split
    into ``workers`` equal chunks (default: one per CPU core), each simulated
    run by run in a worker process started by ``spawn`` (JAX does not survive
    ``fork``), which compiles the period once. Each run is bit for bit the
    same :func:`simulate` call; the metrics are accumulated every period, as
    on the JAX plant, and a run's samples after it stopped are NaN.
    """
    if plant is not None:
        from phrikit.simulation import mujoco_plant

        for item in plant if isinstance(plant, list | tuple) else [plant]:
            mujoco_plant.check_plant(item)
        mujoco_plant.needs_digital(digital)
    if keys is not None and digital is None:
        raise ParameterError("keys", "<keys>", "None without digital= (the continuous loop has no randomness)")
    q0, qdot0, system, axes, first = checks.batch_inputs(robot, controller, reference, interaction, q0, qdot0)
    B = q0.shape[0]
    step = dt
    if digital is not None:
        loop0 = digital[0] if isinstance(digital, list | tuple) and digital else digital
        loop0 = checks.check_loop(loop0, *first[:2])
        loops, ax_d = checks.stack("digital", digital, B)
        whole_periods(loop0, t_final)
        dt_v = v.number("dt", dt, positive=True)
        n_sub = substeps(loop0, dt_v)
        step = float(loop0.period)
        if ax_d is not None and not np.allclose(np.asarray(loops.period), step, rtol=0, atol=0):
            raise ParameterError("digital", "<loops of differing periods>", "digital loops of one period")
    if save_every is None:
        save_every = checks.default_save_every(t_final, step)
    if isinstance(interaction, list | tuple) and not isinstance(dt, bool) and isinstance(dt, int | float):
        # prepare checks the first run's operator; each run's own grasp must fit the step too.
        for i, item in enumerate(interaction[1:], 1):
            if isinstance(item, Interaction) and item.operator is not None:
                item.operator.check_step(float(dt), f"interaction[{i}].operator")
    # Validate once on the first run's objects; stacking already forced equal structure.
    system0, _, _, grid = checks.prepare(
        *first, q0[0], qdot0[0], t_final, step, t0, save_every, metrics_window, "ignore", unroll, runs=B,
        plant_dt=None if digital is None else dt_v,
    )
    if plant is not None:
        if isinstance(plant, list | tuple) and len(plant) != B:
            raise ParameterError("plant", f"<{len(plant)} plants>", f"one MujocoPlant, or B = {B} of them")
        random = loop0.random if ax_d is None else any(d.random for d in digital)
        keys = checks.prng_keys(keys, B, random)
        cores = checks.usable_cores() if workers is None else checks.workers(workers)
        members = [
            dict(robot=_member(robot, i), controller=_member(controller, i), reference=_member(reference, i),
                 interaction=_member(interaction, i), digital=_member(digital, i), q0=q0[i], qdot0=qdot0[i],
                 t_final=t_final, dt=dt, t0=t0, save_every=save_every, metrics_window=metrics_window, unroll=unroll,
                 plant=_member(plant, i), key_data=np.asarray(jax.random.key_data(keys[i])),
                 key_impl=str(jax.random.key_impl(keys[i])))
            for i in range(B)
        ]
        key_list = np.asarray(jax.random.key_data(keys)).tolist()
        return _mujoco_batch(mujoco_plant.run_members(members, cores), grid, key_list)
    t0_ = np.asarray(grid[0])
    if digital is None:
        stepper, stepper_axes = continuous_stepper(system, grid), ContinuousStepper(axes, None, None)
        info, key_axis = checks.run_info(system0, grid), None
    else:
        random = loop0.random if ax_d is None else any(d.random for d in digital)
        keys = checks.prng_keys(keys, B, random)
        stepper = DigitalStepper(DigitalSystem(system, loops), t0_, n_sub)
        stepper_axes = DigitalStepper(DigitalSystem(axes, ax_d), None, n_sub)
        info = checks.digital_info(system0, loop0, grid, dt_v, n_sub, np.asarray(jax.random.key_data(keys)).tolist())
        key_axis = 0
    out = _run_chunks(stepper, stepper_axes, keys, key_axis, q0, qdot0, grid, unroll, checks.workers(workers))
    # A run's own (unbatched) stepper is only needed to diagnose a failure.
    runs = [
        assemble(out, i, grid, lambda i=i: (run_slice(stepper, stepper_axes, i), None if keys is None else keys[i]),
                 info, arrays=False)
        for i in range(B)
    ]
    q_final, qdot_final = stepper.joints(out.final_state)
    series = {k: np.asarray(getattr(out.samples, k)) for k in CHANNELS}
    series.update({OUTER_PREFIX + k: val for k, val in outer_series(out.samples).items()})
    return _batch_result(series, out.acc, runs, grid, info, q_final, qdot_final)


def _member(arg, i: int):
    """Run ``i``'s object of a batch argument: its ``i``-th item, or the one object all runs share."""
    return arg[i] if isinstance(arg, list | tuple) else arg


def _mujoco_batch(outs, grid, keys: list) -> BatchResult:
    """The :class:`BatchResult` of a MuJoCo batch's runs ``(result, accumulators)``: NaN after a run stopped."""
    results = [r for r, _ in outs]
    n_rows = checks.sample_times(grid).shape[0]

    def padded(arrays):
        out = np.full((len(arrays), n_rows, *arrays[0].shape[1:]), np.nan)
        for b, a in enumerate(arrays):
            out[b, : a.shape[0]] = a
        return out

    series = {k: padded([getattr(r, k) for r in results]) for k in CHANNELS}
    series.update({OUTER_PREFIX + k: padded([r.outer[k] for r in results]) for k in results[0].outer})
    series["F_env"] = padded([r.F_env for r in results])
    acc = harness.Accumulators(*(np.stack(a) for a in zip(*(a for _, a in outs), strict=True)))
    runs = [(r.status, r.message, r.t.shape[0]) for r in results]
    info = {k: val for k, val in results[0].info.items() if k not in ("failure_time", "failure_period")}
    info["key"] = keys
    q_final = np.stack([r.q[-1] for r in results])
    return _batch_result(series, acc, runs, grid, info, q_final, np.stack([r.qdot[-1] for r in results]))


def _batch_result(series, acc, runs, grid, info, q_final, qdot_final) -> BatchResult:
    """The :class:`BatchResult` of a batch's ``series``, accumulators and runs' ``(status, message, n_valid)``."""
    status = np.array([r[0] for r in runs])
    metrics = _batch_metrics(acc, series, grid, status)
    info = {**info, "n_valid": np.array([r[2] for r in runs])}
    return BatchResult(
        checks.sample_times(grid), series, status, metrics, np.asarray(q_final), np.asarray(qdot_final),
        tuple(r[1] for r in runs), info,
    )


def _core_grid(grid):
    """The grid as the compiled cores take it: ``window_start`` and ``save_every`` traced (``t0`` and ``dt``
    are the stepper's traced leaves), so a new ``dt`` with the same number of samples reuses the program;
    only the sizes are static."""
    _, _, window_start, n_steps, save_every = grid
    # NumPy scalars: jit moves them in C++, where jnp.asarray would cost a Python device_put each.
    return np.float64(window_start), n_steps // save_every, np.int64(save_every), checks.grid_block(grid)


def continuous_stepper(system: ClosedLoop, grid) -> ContinuousStepper:
    """The continuous stepper of ``system`` on ``grid`` (its ``t0`` and ``dt`` traced leaves, 0-d arrays)."""
    return ContinuousStepper(system, np.asarray(grid[0], dtype=np.float64), np.asarray(grid[1], dtype=np.float64))


def _single(stepper, key, q0, qdot0, window_start, n_saved, save_every, block, unroll):
    return harness.run(stepper, key, stepper.init(key, q0, qdot0), n_saved, save_every, window_start, block, unroll)


_single_arrays = jax.jit(_single, static_argnames=("n_saved", "block", "unroll"))


_single_filtered = eqx.filter_jit(_single)


def _run_single(stepper, key, q0, qdot0, window_start, n_saved, save_every, block, unroll):
    """:func:`_single` compiled: by ``jax.jit`` when every leaf of ``stepper`` is an array.

    That is every phrikit module; ``jax.jit`` dispatches in C++ in tens of
    microseconds where ``eqx.filter_jit`` spends about half a millisecond
    sorting the leaves first. A user's module with other leaves (a Python
    number or function as a field) takes ``filter_jit``, which holds them static.
    """
    if not arrays_only(stepper):
        return _single_filtered(stepper, key, q0, qdot0, window_start, n_saved=n_saved, save_every=save_every,
                                block=block, unroll=unroll)
    static = {"n_saved": n_saved, "block": block, "unroll": unroll}
    # With the persistent compilation cache on, a process that has run this structure before skips the trace.
    out = programs.stored_call("simulate", _single_stored, (stepper, key, q0, qdot0, window_start, save_every), static)
    if out is not None:
        return out
    return _single_arrays(stepper, key, q0, qdot0, window_start, save_every=save_every, **static)


def _single_stored(stepper, key, q0, qdot0, window_start, save_every, *, n_saved, block, unroll):
    """:func:`_single` with its traced arguments first, as :func:`~phrikit.simulation.programs.stored_call` calls it."""
    return _single(stepper, key, q0, qdot0, window_start, n_saved, save_every, block, unroll)


def arrays_only(tree) -> bool:
    """Whether every leaf of ``tree`` is an array (then ``jax.jit`` can take it whole)."""
    return all(isinstance(x, jax.Array | np.ndarray) for x in jax.tree.leaves(tree))


@eqx.filter_jit
def _run_batch(stepper, keys, q0, qdot0, window_start, n_saved, save_every, block, unroll, axes, key_axis):
    n = stepper.robot.n_joints

    def one(s, key, a, b):
        acc0 = harness.Accumulators(*(jnp.zeros(n) for _ in range(5)))
        return harness.run(s, key, s.init(key, a, b), n_saved, save_every, window_start, block, unroll, acc0)

    return jax.vmap(one, in_axes=(axes, key_axis, 0, 0))(stepper, keys, q0, qdot0)


def _run_chunks(stepper, axes, keys, key_axis, q0, qdot0, grid, unroll: int, workers: int):
    """:func:`_run_batch` over ``workers`` equal chunks of the runs (:func:`in_chunks`); NumPy output."""
    core = _core_grid(grid)

    def chunk(rows):
        part = run_slice(stepper, axes, rows)
        k = None if keys is None else keys[rows]
        return jax.device_get(_run_batch(
            part, k, jnp.asarray(q0[rows]), jnp.asarray(qdot0[rows]), *core, unroll, axes, key_axis
        ))

    return in_chunks(chunk, q0.shape[0], workers)


def in_chunks(chunk, B: int, workers: int):
    """``chunk(rows)`` over ``workers`` equal chunks of the ``B`` runs' indices, concurrently; joined, NumPy output.

    The last chunk is padded with copies of the last run, so every chunk has
    the same shape and they share one compiled program.
    """
    k = min(workers, B)
    size = -(-B // k)
    index = np.minimum(np.arange(k * size), B - 1).reshape(k, size)
    if k == 1:
        return chunk(index[0])
    with ThreadPoolExecutor(k) as pool:
        outs = list(pool.map(chunk, index))
    return jax.tree.map(lambda *xs: np.concatenate(xs)[:B], *outs)


def run_slice(tree, axes, i):
    """The stepper (or closed loop) of run ``i`` (an integer: unbatched), or of the runs ``i`` (an index array).

    ``axes`` is its ``vmap`` axes, a prefix of the tree: None where one object is shared by every run.
    """
    return jax.tree.map(
        lambda ax, sub: sub if ax is None else jax.tree.map(lambda x: x[i], sub), axes, tree,
        is_leaf=lambda x: x is None,
    )


def _pick(tree, i):
    return jax.tree.map(lambda x: np.asarray(x) if i is None else np.asarray(x)[i], tree)


def assemble(out, i, grid, get_stepper, info, arrays: bool = True):
    """Status, message and (unless ``arrays`` is False) the cut result of run ``i`` (None: a single run).

    ``get_stepper()`` returns the run's ``(stepper, key)``; it is called only
    for a run that failed, whose block :func:`~phrikit.simulation.harness.locate_failure`
    replays. A digital run's result is a :class:`DigitalResult` with its signals.
    """
    samples = _pick(out.samples, i)
    t0, dt, _, n_steps, save_every = grid
    periods = info.get("mode") == "digital"
    code = int(np.asarray(out.code if i is None else out.code[i]))
    status, message, n_valid = "completed", "completed", n_steps // save_every + 1
    if code != harness.OK:
        stepper, key = get_stepper()
        k0 = int(np.asarray(out.fail_step if i is None else out.fail_step[i]))
        n_replay = save_every * checks.grid_block(grid)
        failure = harness.locate_failure(stepper, key, _pick(out.final_state, i), k0, n_replay)
        k = failure.step
        n_valid = k // save_every + 1
        if failure.code == harness.NONFINITE:
            n_valid = _finite_rows(samples, n_valid)
        q, qdot = (np.asarray(a) for a in stepper.joints(jax.tree.map(np.asarray, failure.state)))
        loss = stepper.system.loop.packet_loss if periods else None
        status, message = harness.failure_report(
            failure, t0=t0, step=dt, periods=periods, controller=info["controller"], q=q, qdot=qdot,
            x_r=samples.x_r[n_valid - 1], q_r=samples.q_r[n_valid - 1],
            packet_limit=None if loss is None else int(np.asarray(loss.max_consecutive)),
        )
        message += harness.kept(n_valid, t0, save_every * dt)
        info = {**info, "failure_time": t0 + k * dt, **({"failure_period": k} if periods else {})}
    if not arrays:
        return status, message, n_valid
    series = {k_: np.asarray(getattr(samples, k_))[:n_valid] for k_ in CHANNELS}
    kw = dict(t=checks.sample_times(grid)[:n_valid], **series, status=status, message=message, info=info,
              outer=outer_series(samples, n_valid))
    if not periods:
        return SimulationResult(**kw)
    signals = {k_: np.asarray(v_)[:n_valid] for k_, v_ in _pick(out.extras, i)._asdict().items()}
    return DigitalResult(**kw, signals=signals)


def _finite_rows(samples: Sample, n_valid: int) -> int:
    """How many of the first ``n_valid`` samples to keep so that every kept signal is finite.

    The state at the last kept sample is finite, but a signal computed from it
    need not be: the torque of a huge but finite velocity can overflow.
    """
    while n_valid > 1 and not all(np.all(np.isfinite(np.asarray(x)[n_valid - 1])) for x in jax.tree.leaves(samples)):
        n_valid -= 1
    return n_valid


def _batch_metrics(acc, series, grid, status):
    _, dt, _, n_steps, _ = grid
    acc = jax.tree.map(np.asarray, acc)
    Tf = n_steps * dt
    e0 = series["q"][:, 0] - series["q_r"][:, 0]
    eN = series["q"][:, -1] - series["q_r"][:, -1]
    U0, UN = series["U"][:, 0], series["U"][:, -1]
    metrics = {
        "E2a_e": np.sqrt(dt * (acc.e2 - (e0**2 + eN**2) / 2) / Tf),
        "Ema": acc.ema,
        "E2a_U": np.sqrt(dt * (acc.U2 - (U0**2 + UN**2) / 2) / Tf),
        "max_e": acc.e_max,
        "max_U": acc.U_max,
    }
    bad = status != "completed"
    return {k: np.where(bad[:, None], np.nan, val) for k, val in metrics.items()}

