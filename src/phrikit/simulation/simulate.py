"""The entry points: :func:`simulate` (one run) and :func:`simulate_batch` (many runs).

Both compile the same pure-JAX core (:func:`phrikit.simulation.integrate.run`)
with ``jit``; the batch adds ``vmap``. Inputs are checked here, once, in
Python, so the compiled code never sees a bad value.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit.controllers.base import Controller
from phrikit.errors import (
    DivergenceError,
    JointLimitError,
    PacketLossError,
    ParameterError,
    ReferenceSingularityError,
)
from phrikit.interaction.admittance import ReferenceGenerator
from phrikit.interaction.forces import Interaction
from phrikit.robots.base import Robot, describe_limit_violation, position_limits
from phrikit.simulation import integrate
from phrikit.simulation.result import CHANNELS, OUTER_PREFIX, BatchResult, SimulationResult, outer_series
from phrikit.simulation.system import ClosedLoop, Sample

__all__ = ["SimulationWarning", "simulate", "simulate_batch"]

OnFailure = Literal["raise", "warn", "ignore"]

#: Most steps one run may take: at about 1 us per RK4 step (benchmarks/README.md) that is over an hour,
#: so a larger count is a mistyped ``t_final`` or ``dt`` rather than a run anyone waits for.
MAX_STEPS = 2**32


class SimulationWarning(RuntimeWarning):
    """Issued when a run stops early and ``on_failure="warn"``."""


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
        (see :mod:`phrikit.digital.mujoco_plant`).

    Returns
    -------
    SimulationResult
    """
    if digital is not None or plant is not None:
        _no_operator(interaction)
        # A digital run, on the JAX plant or on MuJoCo's (which checks that digital= is given).
        args = dict(
            q0=q0, qdot0=qdot0, t_final=t_final, dt=dt, interaction=interaction, t0=t0, save_every=save_every,
            metrics_window=metrics_window, on_failure=on_failure, unroll=unroll, digital=digital, key=key,
        )
        if plant is not None:
            from phrikit.digital.mujoco_plant import simulate_mujoco

            return simulate_mujoco(robot, controller, reference, **args, plant=plant)
        from phrikit.digital.run import simulate_digital

        return simulate_digital(robot, controller, reference, **args)
    if key is not None:
        raise ParameterError("key", key, "None without digital= (the continuous loop has no randomness)")
    system, q0, qdot0, grid = _prepare(
        robot, controller, reference, interaction, q0, qdot0, t_final, dt, t0, save_every,
        metrics_window, on_failure, unroll,
    )
    out = jax.device_get(_run_single(system, q0, qdot0, *_core_grid(grid), unroll))
    if int(out.code) == integrate.SINGULAR and int(out.fail_step) == 0:
        _check_initial_reference(system, grid[0], q0)
    result = _assemble(out, None, grid, lambda: system, _info(system, grid))
    if not result.completed:
        _report(result, on_failure)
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
    seeds), and ``save_every`` counts periods. ``plant`` must be None (the
    JAX plant): a MuJoCo plant runs one run per :func:`simulate` call.
    """
    if plant is not None:
        raise ParameterError(
            "plant", plant, "None: simulate_batch runs the JAX plant (run a MuJoCo plant with simulate, one run a call)"
        )
    if digital is not None:
        _no_operator(interaction)
        from phrikit.digital.run import simulate_batch_digital

        return simulate_batch_digital(
            robot, controller, reference, q0=q0, qdot0=qdot0, t_final=t_final, dt=dt, interaction=interaction,
            t0=t0, save_every=save_every, metrics_window=metrics_window, unroll=unroll, workers=workers,
            digital=digital, keys=keys,
        )
    if keys is not None:
        raise ParameterError("keys", "<keys>", "None without digital= (the continuous loop has no randomness)")
    q0, qdot0, system, axes, first = _batch_inputs(robot, controller, reference, interaction, q0, qdot0)
    B = q0.shape[0]
    if save_every is None:
        save_every = _default_save_every(t_final, dt)
    if isinstance(interaction, list | tuple) and not isinstance(dt, bool) and isinstance(dt, int | float):
        # _prepare checks the first run's operator; each run's own grasp must fit the step too.
        for i, item in enumerate(interaction[1:], 1):
            if isinstance(item, Interaction) and item.operator is not None:
                item.operator.check_step(float(dt), f"interaction[{i}].operator")
    # Validate once on the first run's objects; stacking already forced equal structure.
    system0, _, _, grid = _prepare(
        *first, q0[0], qdot0[0], t_final, dt, t0, save_every, metrics_window, "ignore", unroll, runs=B
    )
    workers = _workers(workers)
    out = _run_chunks(system, axes, q0, qdot0, grid, unroll, workers)
    info = _info(system0, grid)
    # A run's own (unbatched) system is only needed to diagnose a failure.
    runs = [
        _assemble(out, i, grid, lambda i=i: _run_system(system, axes, i), info, arrays=False)
        for i in range(B)
    ]
    return _batch_result(out, runs, grid, info, out.final_state.q, out.final_state.qdot)


def _batch_inputs(robot, controller, reference, interaction, q0, qdot0):
    """A batch's inputs checked and stacked: ``(q0, qdot0, system, axes, first)``.

    ``q0``, ``qdot0`` of shape ``(B, n)``; ``system`` the :class:`ClosedLoop`
    of the stacked objects, ``axes`` its ``vmap`` axes (None where one object
    is shared); ``first`` the first run's robot, controller, reference and
    interaction (None if not given), to validate once with :func:`_prepare`.
    """
    q0 = v.np_array("q0", q0)
    if q0.ndim != 2 or q0.shape[0] < 1:
        raise ParameterError("q0", f"<array of shape {q0.shape}>", "an array of shape (B, n_joints), B >= 1")
    B = q0.shape[0]
    robot, ax_r = _stack("robot", robot, B)
    controller, ax_c = _stack("controller", controller, B)
    reference, ax_g = _stack("reference", reference, B)
    interaction, ax_i = _stack("interaction", interaction, B)
    first = [_first(x, a) for x, a in ((robot, ax_r), (controller, ax_c), (reference, ax_g))]
    first.append(_first(interaction, ax_i) if interaction is not None else None)
    check_start(robot, q0)
    qdot0 = np.zeros_like(q0) if qdot0 is None else v.np_array("qdot0", qdot0)
    if qdot0.shape != q0.shape:
        raise ParameterError("qdot0", f"<array of shape {qdot0.shape}>", f"shape {q0.shape} like q0")
    interaction = Interaction() if interaction is None else interaction
    system = ClosedLoop(robot, controller, reference, interaction)
    return q0, qdot0, system, ClosedLoop(ax_r, ax_c, ax_g, ax_i), first


def _no_operator(interaction) -> None:
    """Refuse a simulated operator in a digital loop or on the MuJoCo plant (continuous loop only)."""
    for item in interaction if isinstance(interaction, list | tuple) else [interaction]:
        if isinstance(item, Interaction) and item.operator is not None:
            raise ParameterError(
                "interaction.operator", type(item.operator).__name__,
                "None with digital= or plant= (a simulated operator runs in the continuous loop only; "
                "script the force with human_force there)",
            )


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _workers(workers) -> int:
    if workers is None:
        # Two per core: measured 10-20 % faster than one, as each fills the other's gaps between kernels.
        return 2 * usable_cores()
    if not isinstance(workers, int | np.integer) or isinstance(workers, bool) or workers < 1:
        raise ParameterError("workers", workers, "an integer >= 1, or None for two per CPU core")
    return int(workers)


def _batch_result(out, runs, grid, info, q_final, qdot_final) -> BatchResult:
    """The :class:`BatchResult` of a batch's output ``out`` and its runs' ``(status, message, n_valid)``."""
    status = np.array([r[0] for r in runs])
    series = {k: np.asarray(getattr(out.samples, k)) for k in CHANNELS}
    series.update({OUTER_PREFIX + k: val for k, val in outer_series(out.samples).items()})
    metrics = _batch_metrics(out, series, grid, status)
    info = {**info, "n_valid": np.array([r[2] for r in runs])}
    return BatchResult(
        _sample_times(grid), series, status, metrics, np.asarray(q_final), np.asarray(qdot_final),
        tuple(r[1] for r in runs), info,
    )


# --- compiled cores ----------------------------------------------------------------


def _sample_times(grid) -> np.ndarray:
    t0, dt, _, n_steps, save_every = grid
    return t0 + dt * save_every * np.arange(n_steps // save_every + 1)


def _block(grid) -> int:
    """Samples per failure check, for the compiled loop and for the replay of a failed block."""
    _, _, _, n_steps, save_every = grid
    return integrate.block_samples(n_steps // save_every, save_every)


def _core_grid(grid):
    """The grid as the compiled cores take it: times and ``save_every`` traced, so a new
    ``dt`` with the same number of samples reuses the program; only the sizes are static."""
    t0, dt, window_start, n_steps, save_every = grid
    # NumPy scalars: jit moves them in C++, where jnp.asarray would cost a Python device_put each.
    times = (np.float64(t0), np.float64(dt), np.float64(window_start))
    return (*times, n_steps // save_every, np.int64(save_every), _block(grid))


def _single(system, q0, qdot0, t0, dt, window_start, n_saved, save_every, block, unroll):
    X0 = system.init(t0, q0, qdot0)
    return integrate.run(system, X0, t0, dt, n_saved, save_every, window_start, block, unroll)


_single_arrays = jax.jit(_single, static_argnames=("n_saved", "block", "unroll"))
_single_filtered = eqx.filter_jit(_single)


def _run_single(system, q0, qdot0, t0, dt, window_start, n_saved, save_every, block, unroll):
    """:func:`_single` compiled: by ``jax.jit`` when every leaf of ``system`` is an array.

    That is every phrikit module; ``jax.jit`` dispatches in C++ in tens of
    microseconds where ``eqx.filter_jit`` spends about half a millisecond
    sorting the leaves first. A user's module with other leaves (a Python
    number or function as a field) takes ``filter_jit``, which holds them static.
    """
    core = _single_arrays if arrays_only(system) else _single_filtered
    return core(system, q0, qdot0, t0, dt, window_start, n_saved=n_saved, save_every=save_every, block=block,
                unroll=unroll)


def arrays_only(tree) -> bool:
    """Whether every leaf of ``tree`` is an array (then ``jax.jit`` can take it whole)."""
    return all(isinstance(x, jax.Array | np.ndarray) for x in jax.tree.leaves(tree))


@eqx.filter_jit
def _run_batch(system, q0, qdot0, t0, dt, window_start, n_saved, save_every, block, unroll, axes):
    def one(s, a, b):
        X0 = s.init(t0, a, b)
        return integrate.run(s, X0, t0, dt, n_saved, save_every, window_start, block, unroll, accumulate=True)

    return jax.vmap(one, in_axes=(axes, 0, 0))(system, q0, qdot0)


def _run_chunks(system, axes, q0, qdot0, grid, unroll: int, workers: int):
    """:func:`_run_batch` over ``workers`` equal chunks of the runs (:func:`in_chunks`); NumPy output."""
    core = _core_grid(grid)

    def chunk(rows):
        part = _run_system(system, axes, rows)
        return jax.device_get(_run_batch(part, jnp.asarray(q0[rows]), jnp.asarray(qdot0[rows]), *core, unroll, axes))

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


def _run_system(system: ClosedLoop, axes: ClosedLoop, i) -> ClosedLoop:
    """The system of run ``i`` (an integer: unbatched), or of the runs ``i`` (an index array)."""
    parts = [
        part if ax is None else jax.tree.map(lambda x: x[i], part)
        for part, ax in zip(
            (system.robot, system.controller, system.reference, system.interaction),
            (axes.robot, axes.controller, axes.reference, axes.interaction),
            strict=True,
        )
    ]
    return ClosedLoop(*parts)


# --- checks ------------------------------------------------------------------------


def _prepare(
    robot, controller, reference, interaction, q0, qdot0, t_final, dt, t0, save_every,
    metrics_window, on_failure, unroll, runs: int = 1,
):
    if not isinstance(robot, Robot):
        raise ParameterError("robot", robot, "a phrikit Robot (e.g. TwoLinkArm())")
    if not isinstance(controller, Controller):
        raise ParameterError("controller", controller, "a phrikit Controller (ARINNSE, RISE, SMC, PDGravity)")
    if not isinstance(reference, ReferenceGenerator):
        raise ParameterError(
            "reference", reference, "a ReferenceGenerator (JointReference, JointAdmittance, CartesianAdmittance)"
        )
    interaction = Interaction() if interaction is None else interaction
    if not isinstance(interaction, Interaction):
        raise ParameterError("interaction", interaction, "an Interaction or None")
    n, m = robot.n_joints, robot.task_dim
    if controller.n_joints != n:
        raise ParameterError(
            "controller", type(controller).__name__,
            f"a controller for the arm's {n} joints (this one is for {controller.n_joints}: build it with "
            f"n_joints={n}, or model=robot for SMC and PDGravity)",
        )
    reference.check(robot)
    if interaction.disturbance is not None and interaction.disturbance.dim != n:
        raise ParameterError(
            "interaction.disturbance", f"<signal of dimension {interaction.disturbance.dim}>", f"dimension {n}"
        )
    if interaction.human_force is not None and interaction.human_force.dim != m:
        raise ParameterError(
            "interaction.human_force", f"<signal of dimension {interaction.human_force.dim}>", f"dimension {m}"
        )
    q0 = v.np_vector("q0", q0, n)
    check_start(robot, q0)
    qdot0 = np.zeros(n) if qdot0 is None else v.np_vector("qdot0", qdot0, n)
    dt_v = v.number("dt", dt, positive=True)
    reference.check_start(v.number("t0", t0), q0, robot)
    if interaction.operator is not None:
        if interaction.operator.dim != m:
            raise ParameterError(
                "interaction.operator", f"<{type(interaction.operator).__name__} of dimension "
                f"{interaction.operator.dim}>", f"dimension {m} (the arm's task space)",
            )
        interaction.operator.check_step(dt_v, "interaction.operator")
    tf = v.number("t_final", t_final, positive=True)
    t0_v = v.number("t0", t0)
    n_steps = round(tf / dt_v)
    if n_steps < 1 or not math.isclose(n_steps * dt_v, tf, rel_tol=1e-9, abs_tol=1e-12):
        raise ParameterError("t_final", t_final, f"a whole number (>= 1) of steps dt = {dt_v} s")
    _check_steps(t_final, dt_v, n_steps)
    if not isinstance(save_every, int | np.integer) or save_every < 1 or n_steps % save_every:
        raise ParameterError("save_every", save_every, f"a positive integer dividing the {n_steps} steps")
    _check_memory(t_final, dt_v, int(n_steps), int(save_every), n, m, runs)
    window = v.number("metrics_window", metrics_window, positive=True)
    v.choice("on_failure", on_failure, ("raise", "warn", "ignore"))
    if not isinstance(unroll, int | np.integer) or unroll < 1:
        raise ParameterError("unroll", unroll, "an integer >= 1")
    system = ClosedLoop(robot, controller, reference, interaction)
    grid = (t0_v, dt_v, t0_v + tf - window, int(n_steps), int(save_every))
    return system, q0, qdot0, grid


def check_start(robot: Robot, q0, field: str = "q0") -> None:
    """Refuse a start ``q0`` (rad) outside the arm's joint range, with one line naming the joint and its range.

    ``q0`` may be ``(B, n)`` (a batch; ``robot`` one arm or B stacked ones):
    the first run outside is named.
    """
    lim = position_limits(robot)
    if lim is None:
        return
    q0 = np.asarray(q0, dtype=float)
    lim = np.broadcast_to(np.asarray(lim, dtype=float), (*q0.shape, 2))
    bad = np.any((q0 < lim[..., 0]) | (q0 > lim[..., 1]), axis=-1)
    if not np.any(bad):
        return
    if q0.ndim == 1:
        line = describe_limit_violation(robot, q0, field)
        raise ParameterError(field, np.round(q0, 6).tolist(), f"a start inside the arm's joint range: {line}")
    i = int(np.flatnonzero(bad)[0])
    line = describe_limit_violation(robot, q0[i], f"{field}[{i}]", limits=lim[i])
    raise ParameterError(
        field, f"<array of shape {q0.shape}>",
        f"starts inside the arm's joint range ({int(bad.sum())} of {q0.shape[0]} runs outside): {line}",
    )


def check_record(
    t_final: float, dt: float, *, n_joints: int, task_dim: int, save_every: int = 1, runs: int = 1
) -> None:
    """Refuse a run too long to simulate or to record, as :func:`simulate` does before compiling.

    Raises the :class:`ParameterError` (on ``t_final``) that :func:`simulate`
    would: more than :data:`MAX_STEPS` steps of ``dt`` (s), or recorded samples
    beyond :func:`memory_limit`. For callers (the CLI) that check a whole study
    before its first run.
    """
    n_steps = round(t_final / dt)
    _check_steps(t_final, dt, n_steps)
    _check_memory(t_final, dt, n_steps, save_every, n_joints, task_dim, runs)


def _check_steps(t_final, dt: float, n_steps: int) -> None:
    if n_steps > MAX_STEPS:
        raise ParameterError(
            "t_final", t_final,
            f"at most {MAX_STEPS:,} steps dt = {dt} s per run (t_final <= {MAX_STEPS * dt:.6g} s; this would be "
            f"{n_steps:,} steps, and at about 1 us per step {MAX_STEPS:,} already take over an hour)",
        )


def sample_bytes(n_joints: int, task_dim: int) -> int:
    """Bytes of one recorded :class:`~phrikit.simulation.system.Sample` (float64).

    Eight joint signals (``q, qdot, q_r, qdot_r, qddot_r, q_d, U, tau``), four
    task-space ones (``x, x_r, x_d, F_h``) and two scalars (``W_hat_norm, beta``).
    """
    return 8 * (8 * n_joints + 4 * task_dim + 2)


def memory_limit() -> int:
    """Bytes the recorded samples of one call may take: a quarter of physical memory.

    A run's memory peaks above its samples while the program assembles them
    (the per-block rows, then the full record): measured 1.3 times the samples
    for a 2000 s RISE run. A quarter leaves room for that and for the rest of
    the process. 4 GiB where the size of physical memory is unknown.
    """
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 4
    except (AttributeError, ValueError, OSError):
        return 4 << 30


def _check_memory(t_final, dt: float, n_steps: int, save_every: int, n: int, m: int, runs: int) -> None:
    """Refuse, before anything is compiled, a run whose recorded samples would not fit in memory."""
    row = sample_bytes(n, m) * runs
    need, limit = (n_steps // save_every + 1) * row, memory_limit()
    if need <= limit:
        return
    rows = limit // row - 1  # samples that fit, the final one excluded
    batch = f" for each of the {runs} runs" if runs > 1 else ""
    allowed = (
        f"a run whose recorded samples fit in memory: {n_steps // save_every + 1:,} samples of "
        f"{sample_bytes(n, m)} bytes{batch} need {need / 2**30:.3g} GiB, above the limit of {limit / 2**30:.3g} GiB "
        f"(a quarter of physical memory); "
    )
    if rows < 1:
        raise ParameterError("t_final", t_final, allowed + "use fewer runs per call")
    k = _smallest_divisor_at_least(n_steps, -(-n_steps // rows))
    allowed += (
        f"use t_final <= {rows * save_every * dt:.6g} s at save_every = {save_every}, or save_every = {k} "
        f"(a sample every {k} steps; it must divide the {n_steps:,} steps)"
    )
    raise ParameterError("t_final", t_final, allowed)


def _smallest_divisor_at_least(n: int, k_min: int) -> int:
    """The smallest divisor of ``n`` that is ``>= k_min`` (``n`` itself at worst); trial division to sqrt(n)."""
    best = n
    for d in range(1, math.isqrt(n) + 1):
        if n % d == 0:
            best = min([best, *(c for c in (d, n // d) if c >= k_min)])
    return best


def _check_initial_reference(system: ClosedLoop, t0: float, q0) -> None:
    """Raise if the reference is already unusable at ``t0``: then there is no run to keep.

    Run only after the compiled run has flagged its first step; one small compiled program.
    """
    if not float(_initial_margin(system, np.float64(t0), np.asarray(q0, dtype=float))) > 0:
        raise ReferenceSingularityError(
            f"the reference at t0 = {t0} s is unreachable or singular for q0 = "
            f"{np.round(np.asarray(q0), 6).tolist()} rad",
            time=t0,
        )


@eqx.filter_jit
def _initial_margin(system: ClosedLoop, t0, q0):
    # Jitted: op by op, each of the reference's operations would be compiled on its own.
    robot, reference = system.robot, system.reference
    force = system.interaction.force(t0, robot.task_dim)
    return reference(t0, reference.init(t0, q0, robot), robot, force)[2]


def _default_save_every(t_final, dt) -> int:
    try:
        n_steps = round(float(t_final) / float(dt))
        k = max(1, round(0.1 / float(dt)))
    except (TypeError, ValueError, ZeroDivisionError):
        return 1  # _prepare reports the bad value
    while k > 1 and n_steps % k:
        k -= 1
    return k


def _stack(name: str, obj, B: int):
    if obj is None or not isinstance(obj, list | tuple):
        return obj, None
    if len(obj) != B:
        raise ParameterError(name, f"<sequence of {len(obj)}>", f"one object, or a sequence of B = {B}")
    defs = {jax.tree.structure(o) for o in obj}
    shapes = {tuple(np.shape(x) for x in jax.tree.leaves(o)) for o in obj}
    if len(defs) != 1 or len(shapes) != 1:
        raise ParameterError(name, "<sequence of differing objects>", "objects of one kind and shape")
    return jax.tree.map(_stack_leaves, *obj), 0


def _stack_leaves(*xs):
    """One leaf of B objects stacked: in NumPy, then one transfer (``jnp.stack`` converts each of the B
    leaves on its own, about 0.1 ms each, more than a short run simulates); ``jnp.stack`` for traced
    values and for extended dtypes (PRNG keys), which NumPy cannot hold."""
    if all(isinstance(x, np.ndarray | np.generic | float | int) or (
            isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer)
            and not jnp.issubdtype(x.dtype, jax.dtypes.extended)) for x in xs):
        return jnp.asarray(np.stack([np.asarray(x) for x in xs]))
    return jnp.stack(xs)


def _first(obj, axis):
    if axis is None:
        return obj
    return jax.tree.map(lambda x: x[0], obj)


# --- results -----------------------------------------------------------------------


def _info(system, grid) -> dict:
    t0, dt, _, n_steps, save_every = grid
    return {
        "controller": type(system.controller).__name__,
        "reference": type(system.reference).__name__,
        "robot": type(system.robot).__name__,
        "dt": dt,
        "t0": t0,
        "t_final": t0 + n_steps * dt,
        "save_every": save_every,
    }


def _pick(tree, i):
    return jax.tree.map(lambda x: np.asarray(x) if i is None else np.asarray(x)[i], tree)


def _assemble(out, i, grid, get_system, info, arrays: bool = True):
    """Status, message and (unless ``arrays`` is False) the cut result of run ``i``.

    ``get_system()`` returns the run's closed loop; it is called only for a run that failed.
    """
    samples = out.samples
    t0, dt, _, n_steps, save_every = grid
    code = int(np.asarray(out.code if i is None else out.code[i]))
    status, message, n_valid = "completed", "completed", n_steps // save_every + 1
    if code != integrate.OK:
        k0 = int(np.asarray(out.fail_step if i is None else out.fail_step[i]))
        failure = integrate.locate_failure(
            get_system(), _pick(out.final_state, i), k0, t0, dt, save_every * _block(grid)
        )
        k, leaf, X = failure.step, failure.leaf, jax.tree.map(np.asarray, failure.state)
        t_a, t_b = t0 + k * dt, t0 + (k + 1) * dt
        n_valid = k // save_every + 1
        if failure.code == integrate.JOINT_LIMIT:
            status = "joint_limit"
            message = joint_limit_message(failure.leaf, t_a, t_b, X.q)
        elif failure.code == integrate.NONFINITE:
            n_valid = _finite_rows(_pick(samples, i), n_valid)
            status = "diverged"
            message = (
                f"{info['controller']}: state '{leaf}' became non-finite between "
                f"t = {t_a:.6g} s and t = {t_b:.6g} s; last finite state "
                f"q = {_fmt(X.q)} rad, qdot = {_fmt(X.qdot)} rad/s"
            )
        else:
            status = "singular_reference"
            last = _pick(samples, i)
            message = (
                f"the reference left the reachable workspace or reached a singularity between "
                f"t = {t_a:.6g} s and t = {t_b:.6g} s; last valid reference "
                f"x_r = {_fmt(last.x_r[n_valid - 1])} m, q_r = {_fmt(last.q_r[n_valid - 1])} rad, "
                f"arm at q = {_fmt(X.q)} rad"
            )
        message += kept(n_valid, t0, save_every * dt)
        info = {**info, "failure_time": t_a}
    if not arrays:
        return status, message, n_valid
    series = {k: np.asarray(getattr(samples, k))[:n_valid] for k in CHANNELS}
    return SimulationResult(
        t=_sample_times(grid)[:n_valid], **series, status=status, message=message, info=info,
        outer=outer_series(samples, n_valid),
    )


def joint_limit_message(violation: str, t_a: float, t_b: float, q_good) -> str:
    """The message of a run stopped at a joint limit (every simulator words it the same way)."""
    return (
        f"the arm left its joint range between t = {t_a:.6g} s and t = {t_b:.6g} s ({violation}); a real arm "
        f"stops there with a reflex; last state inside the range q = {_fmt(q_good)} rad"
    )


def kept(n_valid: int, t0: float, sample_period: float) -> str:
    """The end of a failed run's message: what its cut result keeps."""
    return f"; the result keeps the {n_valid} samples up to t = {t0 + (n_valid - 1) * sample_period:.6g} s"


def _finite_rows(samples: Sample, n_valid: int) -> int:
    """How many of the first ``n_valid`` samples to keep so that every kept signal is finite.

    The state at the last kept sample is finite, but a signal computed from it
    need not be: the torque of a huge but finite velocity can overflow.
    """
    while n_valid > 1 and not all(np.all(np.isfinite(np.asarray(x)[n_valid - 1])) for x in jax.tree.leaves(samples)):
        n_valid -= 1
    return n_valid


def _batch_metrics(out, series, grid, status):
    _, dt, _, n_steps, _ = grid
    acc = jax.tree.map(np.asarray, out.acc)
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


def _fmt(x) -> str:
    return str(np.round(np.asarray(x, dtype=float), 6).tolist())


#: The error a failed run raises, by its status.
ERRORS = {
    "diverged": DivergenceError, "singular_reference": ReferenceSingularityError, "packet_loss": PacketLossError,
    "joint_limit": JointLimitError,
}


def _report(result: SimulationResult, on_failure: str, stacklevel: int = 3) -> None:
    """Raise or warn about a failed run as ``on_failure`` says; ``stacklevel`` points the warning at the caller."""
    if on_failure == "ignore":
        return
    if on_failure == "raise":
        raise ERRORS[result.status](result.message, time=float(result.info["failure_time"]), result=result)
    warnings.warn(result.message, SimulationWarning, stacklevel=stacklevel)
