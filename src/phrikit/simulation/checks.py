"""Input checks of a run, once, in Python, before anything compiles: the compiled code never sees a bad value.

Shared by the entry points (:func:`phrikit.simulate`, :func:`phrikit.simulate_batch`)
and the MuJoCo host stepper: argument types and shapes, the start inside the
arm's joint range and the reference's limits, the step and run lengths, the
memory budget of the record, a digital loop's period, sub-steps and keys, and
the stacking of a batch's objects. Units: s, rad, rad/s.
"""

from __future__ import annotations

import math
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit.controllers.base import Controller
from phrikit.digital.loop import DigitalLoop, substeps, whole_periods
from phrikit.errors import ParameterError, ReferenceSingularityError
from phrikit.interaction.admittance import ReferenceGenerator
from phrikit.interaction.forces import Interaction
from phrikit.robots.base import Robot, describe_limit_violation, position_limits
from phrikit.simulation import harness
from phrikit.simulation.system import ClosedLoop

__all__ = [
    "MAX_STEPS", "batch_inputs", "check_initial_reference", "check_loop", "check_record", "check_start",
    "default_save_every", "digital_info", "first_of", "grid_block", "memory_limit", "prepare",
    "prepare_digital", "prng_key", "prng_keys", "run_info", "sample_bytes", "sample_times", "stack", "usable_cores",
    "workers",
]

#: Most steps one run may take: at about 1 us per RK4 step (benchmarks/README.md) that is over an hour,
#: so a larger count is a mistyped ``t_final`` or ``dt`` rather than a run anyone waits for.
MAX_STEPS = 2**32


def batch_inputs(robot, controller, reference, interaction, q0, qdot0):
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
    robot, ax_r = stack("robot", robot, B)
    controller, ax_c = stack("controller", controller, B)
    reference, ax_g = stack("reference", reference, B)
    interaction, ax_i = stack("interaction", interaction, B)
    first = [first_of(x, a) for x, a in ((robot, ax_r), (controller, ax_c), (reference, ax_g))]
    first.append(first_of(interaction, ax_i) if interaction is not None else None)
    check_start(robot, q0)
    qdot0 = np.zeros_like(q0) if qdot0 is None else v.np_array("qdot0", qdot0)
    if qdot0.shape != q0.shape:
        raise ParameterError("qdot0", f"<array of shape {qdot0.shape}>", f"shape {q0.shape} like q0")
    interaction = Interaction() if interaction is None else interaction
    system = ClosedLoop(robot, controller, reference, interaction)
    return q0, qdot0, system, ClosedLoop(ax_r, ax_c, ax_g, ax_i), first


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def workers(workers) -> int:
    if workers is None:
        # Two per core: measured 10-20 % faster than one, as each fills the other's gaps between kernels.
        return 2 * usable_cores()
    if not isinstance(workers, int | np.integer) or isinstance(workers, bool) or workers < 1:
        raise ParameterError("workers", workers, "an integer >= 1, or None for two per CPU core")
    return int(workers)


def sample_times(grid) -> np.ndarray:
    t0, dt, _, n_steps, save_every = grid
    return t0 + dt * save_every * np.arange(n_steps // save_every + 1)


def grid_block(grid) -> int:
    """Samples per failure check, for the compiled loop and for the replay of a failed block."""
    _, _, _, n_steps, save_every = grid
    return harness.block_samples(n_steps // save_every, save_every)


def prepare(
    robot, controller, reference, interaction, q0, qdot0, t_final, dt, t0, save_every,
    metrics_window, on_failure, unroll, runs: int = 1, plant_dt: float | None = None,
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
        # The hand is integrated with the plant: at the digital loop's sub-step, not its period.
        interaction.operator.check_step(dt_v if plant_dt is None else plant_dt, "interaction.operator")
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


def check_initial_reference(system: ClosedLoop, t0: float, q0) -> None:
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


def default_save_every(t_final, dt) -> int:
    try:
        n_steps = round(float(t_final) / float(dt))
        k = max(1, round(0.1 / float(dt)))
    except (TypeError, ValueError, ZeroDivisionError):
        return 1  # _prepare reports the bad value
    while k > 1 and n_steps % k:
        k -= 1
    return k


def stack(name: str, obj, B: int):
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


def first_of(obj, axis):
    if axis is None:
        return obj
    return jax.tree.map(lambda x: x[0], obj)


def run_info(system, grid) -> dict:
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


def check_loop(digital, robot, controller) -> DigitalLoop:
    """``digital`` if it is a :class:`DigitalLoop` that fits ``robot`` and ``controller``; else one error."""
    if not isinstance(digital, DigitalLoop):
        raise ParameterError("digital", digital, "a phrikit.digital.DigitalLoop or None")
    if isinstance(robot, list | tuple) or isinstance(controller, list | tuple):
        robot, controller = robot[0], controller[0]
    digital.check(robot, controller)
    return digital


def prepare_digital(
    robot, controller, reference, *, q0, qdot0, t_final, dt, interaction, t0, save_every, metrics_window,
    on_failure, unroll, digital,
):
    """The checks of one digital run, for either plant: ``(loop, dt, sub-steps, closed loop, q0, qdot0, grid)``.

    The grid counts periods (``grid[3]`` is their number, ``grid[1]`` the period ``T_s``, s).
    """
    loop = check_loop(digital, robot, controller)
    n_periods = whole_periods(loop, t_final)
    dt_v = v.number("dt", dt, positive=True)
    n_sub = substeps(loop, dt_v)
    closed, q0, qdot0, grid = prepare(
        robot, controller, reference, interaction, q0, qdot0, t_final, float(loop.period), t0, save_every,
        metrics_window, on_failure, unroll, plant_dt=dt_v,
    )
    assert grid[3] == n_periods
    return loop, dt_v, n_sub, closed, q0, qdot0, grid


def digital_info(closed, loop, grid, dt, n_sub, key_data) -> dict:
    """:func:`run_info` of a digital run: its mode, period (s), sub-steps, discretization, loop and key."""
    info = run_info(closed, grid)
    info.update({
        "dt": dt, "mode": "digital", "period": float(loop.period), "substeps": n_sub,
        "discretization": loop.discretization, "digital": loop.describe(), "key": key_data,
    })
    return info


def prng_key(field: str, key, needed: bool):
    """A typed PRNG key from ``key`` (a key, legacy raw key data or an int seed); None allowed if not needed."""
    if key is None:
        if needed:
            raise ParameterError(field, None, "a jax.random.key(seed) (the digital loop has random effects)")
        return jax.random.key(0)
    if isinstance(key, int | np.integer) and not isinstance(key, bool):
        return jax.random.key(int(key))
    if isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key) and key.shape == ():
        return key
    if isinstance(key, jax.Array | np.ndarray) and key.dtype == np.uint32 and key.shape == (2,):
        return jax.random.wrap_key_data(jnp.asarray(key))
    raise ParameterError(field, key, "a jax.random.key(seed), raw key data (2 uint32) or an integer seed")


def prng_keys(keys, B: int, needed: bool):
    """``B`` typed PRNG keys, one per run of a digital batch, from a key array or a list of keys or seeds."""
    if keys is None:
        if needed:
            raise ParameterError("keys", None, f"B = {B} keys, one per run (the digital loop has random effects)")
        return jax.random.split(jax.random.key(0), B)
    if isinstance(keys, jax.Array) and jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
        if keys.shape != (B,):
            raise ParameterError("keys", f"<key array of shape {keys.shape}>", f"one key per run, shape ({B},)")
        return keys
    if not isinstance(keys, list | tuple) or len(keys) != B:
        raise ParameterError("keys", keys, f"B = {B} keys (jax.random.split(key, {B})), or a list of {B} seeds")
    return jnp.stack([prng_key(f"keys[{i}]", k, True) for i, k in enumerate(keys)])
