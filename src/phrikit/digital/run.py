""":func:`simulate` and :func:`simulate_batch` with a :class:`~phrikit.digital.DigitalLoop`.

Called by :func:`phrikit.simulate` and :func:`phrikit.simulate_batch` when
they are given ``digital=``; the checks, the batch stacking and the metrics
are theirs (``phrikit.simulation.simulate``), the compiled core is
:func:`phrikit.digital.core.run`.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit.digital import core
from phrikit.digital.loop import DigitalLoop, substeps, whole_periods
from phrikit.errors import ParameterError
from phrikit.simulation import integrate
from phrikit.simulation.result import CHANNELS, BatchResult, SimulationResult, outer_series

__all__ = ["DigitalResult", "simulate_batch_digital", "simulate_digital"]

# The module, not the function of the same name that phrikit.simulation exports.
S = importlib.import_module("phrikit.simulation.simulate")


@dataclasses.dataclass(frozen=True)
class DigitalResult(SimulationResult):
    """A :class:`SimulationResult` of a digital run, with what the controller saw and sent.

    ``t`` is the controller's clock; ``q``, ``qdot`` and ``F_h`` are the true
    plant signals at the start of each period, ``U`` the law's output, ``tau``
    the torque the plant received during the period. ``signals`` holds the
    :class:`~phrikit.digital.core.DigitalSignals` channels (units in
    :data:`phrikit.digital.core.SIGNALS`): ``t_true``, ``q_meas``,
    ``qdot_meas``, ``F_meas``, ``tau_request``, ``tau_command``, ``excess``, ``lost``
    (the time the command was limited is ``T_s`` times the number of
    samples where ``excess`` is not 0).
    """

    signals: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        arrays = self._arrays()
        arrays.update({f"digital_{k}": val for k, val in self.signals.items()})
        np.savez_compressed(path, **arrays, _meta=np.array(json.dumps(self._meta())))
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load(cls, path: str | Path) -> DigitalResult:
        base = SimulationResult.load(path)
        with np.load(Path(path), allow_pickle=False) as data:
            signals = {k[len("digital_"):]: data[k] for k in data.files if k.startswith("digital_")}
        return cls(**{f.name: getattr(base, f.name) for f in dataclasses.fields(SimulationResult)}, signals=signals)


def _check_loop(digital, robot, controller) -> DigitalLoop:
    if not isinstance(digital, DigitalLoop):
        raise ParameterError("digital", digital, "a phrikit.digital.DigitalLoop or None")
    if isinstance(robot, list | tuple) or isinstance(controller, list | tuple):
        robot, controller = robot[0], controller[0]
    digital.check(robot, controller)
    return digital


def _key(field: str, key, needed: bool):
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


def _keys(keys, B: int, needed: bool):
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
    return jnp.stack([_key(f"keys[{i}]", k, True) for i, k in enumerate(keys)])


def _info(closed, loop, grid, dt, n_sub, key_data) -> dict:
    info = S._info(closed, grid)
    T = float(loop.period)
    info.update({
        "dt": dt, "mode": "digital", "period": T, "substeps": n_sub, "discretization": loop.discretization,
        "digital": loop.describe(), "key": key_data,
    })
    return info


def _single(system, key, q0, qdot0, t0, window_start, n_sub, save_every, n_saved, block, unroll):
    S0 = system.init(key, t0, q0, qdot0)
    return core.run(system, S0, key, n_sub, n_saved, save_every, window_start, block, unroll)


_single_arrays = jax.jit(_single, static_argnames=("n_sub", "n_saved", "block", "unroll"))
_single_filtered = eqx.filter_jit(_single)


def _core_args(grid, n_sub):
    t0, _, window_start, n_periods, save_every = grid
    return (np.float64(t0), np.float64(window_start), int(n_sub), np.int64(save_every),
            n_periods // save_every, S._block(grid))


def prepare_single(
    robot, controller, reference, *, q0, qdot0, t_final, dt, interaction, t0, save_every, metrics_window,
    on_failure, unroll, digital,
):
    """The checks of one digital run, for either plant: ``(loop, dt, sub-steps, closed loop, q0, qdot0, grid)``.

    The grid counts periods (``grid[3]`` is their number).
    """
    loop = _check_loop(digital, robot, controller)
    n_periods = whole_periods(loop, t_final)
    dt_v = v.number("dt", dt, positive=True)
    n_sub = substeps(loop, dt_v)
    closed, q0, qdot0, grid = S._prepare(
        robot, controller, reference, interaction, q0, qdot0, t_final, float(loop.period), t0, save_every,
        metrics_window, on_failure, unroll,
    )
    assert grid[3] == n_periods
    return loop, dt_v, n_sub, closed, q0, qdot0, grid


def simulate_digital(
    robot, controller, reference, *, q0, qdot0, t_final, dt, interaction, t0, save_every, metrics_window,
    on_failure, unroll, digital, key,
) -> DigitalResult:
    """:func:`phrikit.simulate` on a digital loop (see its docstring)."""
    loop, dt_v, n_sub, closed, q0, qdot0, grid = prepare_single(
        robot, controller, reference, q0=q0, qdot0=qdot0, t_final=t_final, dt=dt, interaction=interaction, t0=t0,
        save_every=save_every, metrics_window=metrics_window, on_failure=on_failure, unroll=unroll, digital=digital,
    )
    key = _key("key", key, loop.random)
    system = core.DigitalSystem(closed, loop)
    fn = _single_arrays if S.arrays_only(system) else _single_filtered
    c = _core_args(grid, n_sub)
    out = jax.device_get(
        fn(system, key, q0, qdot0, c[0], c[1], n_sub=c[2], save_every=c[3], n_saved=c[4], block=c[5], unroll=unroll)
    )
    if int(out.code) == integrate.SINGULAR and int(out.fail_step) == 0:
        S._check_initial_reference(closed, grid[0], q0)
    info = _info(closed, loop, grid, dt_v, n_sub, np.asarray(jax.random.key_data(key)).tolist())
    result = _assemble(out, None, grid, n_sub, lambda: (system, key), info)
    if not result.completed:
        S._report(result, on_failure, stacklevel=4)
    return result


@eqx.filter_jit
def _run_batch(system, keys, q0, qdot0, t0, window_start, n_sub, save_every, n_saved, block, unroll, axes):
    def one(s, key, a, b):
        S0 = s.init(key, t0, a, b)
        return core.run(s, S0, key, n_sub, n_saved, save_every, window_start, block, unroll, accumulate=True)

    return jax.vmap(one, in_axes=(axes, 0, 0, 0))(system, keys, q0, qdot0)


def _slice(system: core.DigitalSystem, axes: core.DigitalSystem, i) -> core.DigitalSystem:
    closed = S._run_system(system.closed, axes.closed, i)
    loop = system.loop if axes.loop is None else jax.tree.map(lambda x: x[i], system.loop)
    return core.DigitalSystem(closed, loop)


def simulate_batch_digital(
    robot, controller, reference, *, q0, qdot0, t_final, dt, interaction, t0, save_every, metrics_window, unroll,
    workers, digital, keys,
) -> BatchResult:
    """:func:`phrikit.simulate_batch` on a digital loop (see its docstring); ``digital`` may be one per run."""
    q0, qdot0, closed, ax_closed, first = S._batch_inputs(robot, controller, reference, interaction, q0, qdot0)
    B = q0.shape[0]
    loop0 = digital[0] if isinstance(digital, list | tuple) and digital else digital
    loop0 = _check_loop(loop0, *first[:2])
    loops, ax_d = S._stack("digital", digital, B)
    n_periods = whole_periods(loop0, t_final)
    dt_v = v.number("dt", dt, positive=True)
    n_sub = substeps(loop0, dt_v)
    T = float(loop0.period)
    if ax_d is not None and not np.allclose(np.asarray(loops.period), T, rtol=0, atol=0):
        raise ParameterError("digital", "<loops of differing periods>", "digital loops of one period")
    if save_every is None:
        save_every = S._default_save_every(t_final, T)
    closed0, _, _, grid = S._prepare(
        *first, q0[0], qdot0[0], t_final, T, t0, save_every, metrics_window, "ignore", unroll, runs=B
    )
    assert grid[3] == n_periods
    random = loop0.random if ax_d is None else any(d.random for d in digital)
    keys = _keys(keys, B, random)
    workers = S._workers(workers)
    system = core.DigitalSystem(closed, loops)
    axes = core.DigitalSystem(ax_closed, ax_d)
    out = _run_chunks(system, axes, keys, q0, qdot0, grid, n_sub, unroll, workers)
    key_data = np.asarray(jax.random.key_data(keys)).tolist()
    info = _info(closed0, loop0, grid, dt_v, n_sub, key_data)
    runs = [
        _assemble(out, i, grid, n_sub, lambda i=i: (_slice(system, axes, i), keys[i]), info, arrays=False)
        for i in range(B)
    ]
    n = closed0.robot.n_joints
    return S._batch_result(out, runs, grid, info, out.final_state.x[:, :n], out.final_state.x[:, n:])


def _run_chunks(system, axes, keys, q0, qdot0, grid, n_sub, unroll: int, workers: int):
    """:func:`_run_batch` over ``workers`` equal chunks (:func:`phrikit.simulation.simulate.in_chunks`)."""
    c = _core_args(grid, n_sub)

    def chunk(rows):
        part = _slice(system, axes, rows)
        return jax.device_get(_run_batch(
            part, keys[rows], jnp.asarray(q0[rows]), jnp.asarray(qdot0[rows]), *c, unroll, axes
        ))

    return S.in_chunks(chunk, q0.shape[0], workers)


# --- results -----------------------------------------------------------------------


def _assemble(out, i, grid, n_sub, get_system, info, arrays: bool = True):
    """Status, message and (unless ``arrays`` is False) the cut :class:`DigitalResult` of run ``i``."""
    t0, T, _, n_periods, save_every = grid
    pick = (lambda x: np.asarray(x)) if i is None else (lambda x: np.asarray(x)[i])
    code = int(pick(out.code))
    status, message, n_valid = "completed", "completed", n_periods // save_every + 1
    if code != integrate.OK:
        system, key = get_system()
        S0 = jax.tree.map(pick, out.final_state)
        failure = core.locate_failure(system, key, S0, n_sub, save_every * S._block(grid))
        k, X = failure.step, failure.state
        t_a, t_b = t0 + k * T, t0 + (k + 1) * T
        n_valid = k // save_every + 1
        nj = system.closed.robot.n_joints
        q, qdot = np.asarray(X.x[:nj]), np.asarray(X.x[nj:])
        if failure.code == integrate.JOINT_LIMIT:
            status = "joint_limit"
            message = S.joint_limit_message(failure.leaf, t_a, t_b, q)
        elif failure.code == integrate.NONFINITE:
            status = "diverged"
            message = (
                f"{info['controller']}: state '{failure.leaf}' became non-finite in period {k} "
                f"(t = {t_a:.6g} s to {t_b:.6g} s); last finite state q = {S._fmt(q)} rad, qdot = {S._fmt(qdot)} rad/s"
            )
        elif failure.code == integrate.SINGULAR:
            status = "singular_reference"
            last = jax.tree.map(pick, out.samples)
            message = (
                f"the reference left the reachable workspace or reached a singularity in period {k} "
                f"(t = {t_a:.6g} s); last valid reference x_r = {S._fmt(last.x_r[n_valid - 1])} m, "
                f"q_r = {S._fmt(last.q_r[n_valid - 1])} rad, arm at q = {S._fmt(q)} rad"
            )
        else:
            status = "packet_loss"
            limit = int(np.asarray(system.loop.packet_loss.max_consecutive))
            message = (
                f"{limit} consecutive command packets lost, the last in period {k} (t = {t_a:.6g} s): "
                f"the arm stops (as the Franka FCI does); arm at q = {S._fmt(q)} rad"
            )
        message += S.kept(n_valid, t0, save_every * T)
        info = {**info, "failure_time": t_a, "failure_period": k}
    if not arrays:
        return status, message, n_valid
    series = {k_: pick(getattr(out.samples, k_))[:n_valid] for k_ in CHANNELS}
    signals = {k_: pick(v_)[:n_valid] for k_, v_ in out.signals._asdict().items()}
    return DigitalResult(
        t=S._sample_times(grid)[:n_valid], **series, status=status, message=message, info=info, signals=signals,
        outer=outer_series(out.samples, n_valid, pick),
    )
