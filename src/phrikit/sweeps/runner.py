"""Run a sweep: chunks of samples through :func:`phrikit.simulate_batch`, on Dask or in-process.

A chunk is ``chunk`` consecutive sample indices of one controller (the last
one padded to the same size, so every chunk of a controller is one compiled
program). :func:`run_chunk` is pure: it rebuilds the runs' experiments from
the payload, validates each through the experiment schema (a bad sampled
value fails that run alone, status ``invalid``, its message naming the key)
and returns metrics only. Only the client writes to the store, one
transaction per chunk, so a retried task (a worker that died) writes once.

How a chunk's B runs become one batch: the phrikit objects (robot,
controller, reference, interaction) of the base experiment are built once
per worker process; each factor is probed at three of its values, and where
every leaf of those objects turns out to be an affine function of the
factors (the usual case: a gain, a mass, an amplitude is stored as given or
scaled), the B runs' leaves are computed from the factor values in NumPy,
without building B objects (building one costs about 2 ms, more than a run
simulates). Otherwise each run's objects are built from its experiment and
runs of one structure are batched together.

Results do not depend on where a chunk runs: the same chunk is the same
compiled program on the same inputs in-process, on a ``LocalCluster`` or
on a remote worker.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from phrikit.errors import ParameterError
from phrikit.simulation.checks import usable_cores
from phrikit.sweeps.spec import Sweep
from phrikit.sweeps.store import METRICS, STORE_NAME, Store, metric_columns

__all__ = ["ChunkPayload", "SweepProgress", "payload_of", "run_chunk", "run_seed", "run_sweep"]

#: Fractions of each distribution at which its factor is probed for the affine fast path.
PROBES = (0.3, 0.5, 0.7)


def run_seed(seed: int, index: int) -> int:
    """The seed of run ``index`` (a digital loop's random effects): depends on the sweep seed and index only."""
    return (seed * 1_000_003 + index) % (2**31 - 1)


@dataclasses.dataclass(frozen=True)
class ChunkPayload:
    """What a worker needs to run any chunk of one sweep (small, picklable)."""

    hash: str
    base: dict
    base_dir: str
    paths: tuple[str, ...]
    scaled: tuple[bool, ...]
    probes: tuple[tuple[float, ...], ...]
    chunk: int
    seed: int
    cache_dir: str | None = None

    def experiment(self, controller: str, row) -> dict:
        """The experiment dict of one run (shares unchanged sections with the cached base: do not modify)."""
        from phrikit.sweeps.spec import with_values

        key = (self.hash, controller)
        if key not in _BASES:
            _BASES[key] = _for_controller(self.base, controller)
        return with_values(_BASES[key], [(p, float(row[k]), self.scaled[k]) for k, p in enumerate(self.paths)])


#: The base experiment dict of each (sweep hash, controller), built once per process.
_BASES: dict[tuple[str, str], dict] = {}


def _for_controller(base: dict, controller: str) -> dict:
    import copy

    data = {k: (v if k == "controllers" else copy.deepcopy(v)) for k, v in base.items()}
    data["controllers"] = [copy.deepcopy(c) for c in base["controllers"]
                           if (c.get("name") or c.get("type")) == controller]
    return data


def payload_of(sweep: Sweep, cache_dir: str | None = None) -> ChunkPayload:
    """The :class:`ChunkPayload` of ``sweep``."""
    probes = []
    for k, fac in enumerate(sweep.factors):
        if fac.values is not None:
            distinct = sorted(set(fac.values))
            probes.append(tuple(distinct[:3]))
        else:
            base = None if sweep.is_scaled(k) or fac.relative is None else sweep.base_value(sweep.paths[k])
            probes.append(tuple(float(x) for x in fac.from_unit(np.asarray(PROBES), base)))
    return ChunkPayload(
        sweep.hash, sweep.base, sweep.base_dir, tuple(sweep.paths),
        tuple(sweep.is_scaled(k) for k in range(len(sweep.paths))), tuple(probes), sweep.file.chunk,
        sweep.file.seed, cache_dir,
    )


# --- worker side -------------------------------------------------------------------

_PLANS: dict[tuple[str, str], Any] = {}
_PLAN_LOCK = threading.Lock()


@dataclasses.dataclass
class _Plan:
    """The base runs' objects of one controller, and (fast path) each leaf as an affine function of the factors."""

    parts: tuple  # (robot, controller, reference, interaction, digital)
    treedefs: tuple
    leaves: list  # per part: list of base leaves (NumPy) at probe point p0
    slopes: list | None  # per part, per leaf: (n_factors, *leaf.shape) or None (slow path)
    identity: list | None  # per part, per leaf: (n_factors, *leaf.shape) bool: the leaf IS the factor value
    varies: tuple  # per part: whether any leaf varies
    p0: np.ndarray
    n_joints: int
    sim: dict
    recip: list | None = None  # per part, per leaf: (n_factors,) bool: affine in 1 / value


def _validate(payload: ChunkPayload, data: dict):
    from pydantic import ValidationError

    from phrikit.experiments.schema import Experiment
    from phrikit.yamlfile import explain

    try:
        return Experiment.model_validate(data, context={"base_dir": payload.base_dir})
    except ValidationError as exc:
        raise ParameterError(*explain(exc.errors()[0], Experiment)) from None


def _parts(payload: ChunkPayload, controller: str, row):
    from phrikit.experiments.runner import build

    exp = _validate(payload, payload.experiment(controller, row))
    b = build(exp)
    return exp, (b.robot, b.controllers[controller], b.reference, b.interaction, b.loop_for(controller))


def _flat(parts):
    import jax

    out = [jax.tree.flatten(p) for p in parts]
    return [[np.asarray(x) for x in leaves] for leaves, _ in out], tuple(d for _, d in out)


def _plan(payload: ChunkPayload, controller: str) -> _Plan:
    key = (payload.hash, controller)
    with _PLAN_LOCK:
        if key in _PLANS:
            return _PLANS[key]
        plan = _make_plan(payload, controller)
        _PLANS[key] = plan
        return plan


def _close(a, b) -> bool:
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= 1e-11 * (1 + np.abs(b))))


def _make_plan(payload: ChunkPayload, controller: str) -> _Plan:
    p0 = np.array([p[0] for p in payload.probes])
    exp, parts = _parts(payload, controller, p0)
    leaves0, defs = _flat(parts)
    d = len(p0)
    slopes = [[np.zeros((d, *x.shape)) for x in part] for part in leaves0]
    ident = [[np.zeros((d, *x.shape), dtype=bool) for x in part] for part in leaves0]
    recip = [[np.zeros(d, dtype=bool) for _ in part] for part in leaves0]
    ok = True
    try:
        for k, probe in enumerate(payload.probes):
            if len(probe) < 2:
                continue
            pts = []
            for p in probe[1:]:
                row = p0.copy()
                row[k] = p
                L, dd = _flat(_parts(payload, controller, row)[1])
                if dd != defs or any(len(a) != len(b) for a, b in zip(L, leaves0, strict=True)):
                    raise _NotAffine
                pts.append((p, L))
            for i, part in enumerate(leaves0):
                for j, x0 in enumerate(part):
                    # An infinite leaf (a joint without limits) has no slope: it must stay as it is.
                    if not np.issubdtype(x0.dtype, np.floating) or not np.all(np.isfinite(x0)):
                        if any(L[i][j].shape != x0.shape or not np.array_equal(L[i][j], x0) for _, L in pts):
                            raise _NotAffine
                        continue
                    fit = _fit(x0, probe[0], pts, i, j)
                    if fit is None:
                        raise _NotAffine
                    slopes[i][j][k], recip[i][j][k], is_id = fit
                    ident[i][j][k] = is_id
        # Factors acting together must add up (no product of two factors in one leaf).
        if d > 1 and all(len(p) >= 2 for p in payload.probes):
            row = np.array([p[-1] for p in payload.probes])
            try:
                L, _ = _flat(_parts(payload, controller, row)[1])
            except ParameterError:
                L = None
            if L is not None:
                for i, part in enumerate(leaves0):
                    for j, x0 in enumerate(part):
                        if np.issubdtype(x0.dtype, np.floating):
                            pred = _predict(x0, slopes[i][j], recip[i][j], p0, row[None])[0]
                            if not _close(pred, L[i][j]):
                                raise _NotAffine
    except (_NotAffine, ParameterError):
        ok = False
    varies = tuple(any(bool(np.any(s != 0)) for s in part) for part in slopes) if ok else (True,) * 5
    sim = {k: getattr(exp.simulation, k) for k in ("t_final", "dt", "metrics_window")}
    return _Plan(parts, defs, leaves0, slopes if ok else None, ident if ok else None, varies, p0,
                 exp.robot.dims()[0], sim, recip)


def _fit(x0, p0, pts, i, j):
    """``(slope, reciprocal, identity)`` of one leaf against one factor, or None if neither affine form fits.

    The leaf is ``x0 + slope (v - p0)`` or, ``reciprocal``, ``x0 + slope (1/v - 1/p0)`` (a mass stored as
    its inverse); ``identity`` marks the elements that are the factor's value itself (copied exactly).
    """
    (p1, L1), rest = pts[0], pts[1:]
    x1 = L1[i][j]
    if x1.shape != x0.shape:
        return None
    for rec in (False, True):
        if rec and (p0 == 0 or p1 == 0 or any(p == 0 for p, _ in rest)):
            continue
        t = (lambda v: 1.0 / v) if rec else (lambda v: v)
        s = (x1 - x0) / (t(p1) - t(p0))
        if all(L[i][j].shape == x0.shape and _close(x0 + s * (t(p) - t(p0)), L[i][j]) for p, L in rest):
            is_id = (x0 == p0) & (x1 == p1) & (s != 0) & (not rec)
            for p, L in rest:
                is_id &= L[i][j] == p
            return s, rec, is_id
    return None


def _predict(x0, slopes, recip, p0, values):
    """The leaf for each row of ``values`` from its affine (or reciprocal-affine) fit."""
    x = np.broadcast_to(x0, (len(values), *x0.shape)).copy()
    for k in range(len(p0)):
        s = slopes[k]
        if not np.any(s != 0):
            continue
        dv = 1.0 / values[:, k] - 1.0 / p0[k] if recip[k] else values[:, k] - p0[k]
        x += dv.reshape((-1,) + (1,) * x0.ndim) * s[None]
    return x


class _NotAffine(Exception):
    pass


def _enable_worker_cache(cache_dir: str | None) -> None:
    if cache_dir is None:
        return
    import jax

    from phrikit._xla import enable_compilation_cache

    if jax.config.jax_compilation_cache_dir:
        return
    enable_compilation_cache(cache_dir)


def run_chunk(payload: ChunkPayload, controller: str, indices, values) -> dict:
    """Simulate the runs ``indices`` (factor values ``values``, one row each) of one controller.

    Pure and idempotent (a retried task returns the same). Returns
    ``{"run", "status", "message", "metrics"}``: metrics of shape
    ``(len(indices), len(metric_columns))``, NaN for a run that did not complete.
    """
    import jax

    import phrikit as pk

    _enable_worker_cache(payload.cache_dir)
    indices = np.asarray(indices, dtype=np.int64)
    values = np.asarray(values, dtype=float).reshape(len(indices), len(payload.paths))
    plan = _plan(payload, controller)
    B, C = len(indices), payload.chunk
    status = np.array(["completed"] * B, dtype=object)
    message: list[str | None] = [None] * B
    q0 = np.empty((B, plan.n_joints))
    qdot0 = np.empty((B, plan.n_joints))
    exps = []
    for r in range(B):
        try:
            exp = _validate(payload, payload.experiment(controller, values[r]))
        except ParameterError as exc:
            status[r], message[r] = "invalid", str(exc)
            exp = None
        exps.append(exp)
        if exp is not None:
            q0[r], qdot0[r] = exp.initial_state.q0, exp.initial_state.qdot0
    good = [r for r in range(B) if exps[r] is not None]
    metrics = np.full((B, len(METRICS) * plan.n_joints), np.nan)
    if not good:
        return _chunk_out(indices, status, message, metrics)
    # Invalid runs simulate the first good one in their place (keeps the chunk's shape), then are dropped.
    fill = np.array([r if exps[r] is not None else good[0] for r in range(B)] + [good[-1]] * (C - B)
                    if B <= C else [r if exps[r] is not None else good[0] for r in range(B)])
    sim = plan.sim
    n_steps = round(sim["t_final"] / sim["dt"])
    seeds = np.array([run_seed(payload.seed, int(indices[r])) for r in fill])
    groups: list[tuple[np.ndarray, list]] = []
    if plan.slopes is not None:
        objs = []
        for i, part in enumerate(plan.parts):
            if part is None or not plan.varies[i]:
                objs.append(part)
                continue
            leaves = []
            for j, x0 in enumerate(plan.leaves[i]):
                s = plan.slopes[i][j]
                if not np.issubdtype(x0.dtype, np.floating) or not np.any(s != 0):
                    leaves.append(np.broadcast_to(x0, (len(fill), *x0.shape)))
                    continue
                x = _predict(x0, s, plan.recip[i][j], plan.p0, values[fill])
                for k in range(len(payload.paths)):
                    mask = plan.identity[i][j][k]
                    if np.any(mask):
                        x = np.where(mask[None], values[fill][:, k].reshape((-1,) + (1,) * x0.ndim), x)
                leaves.append(x)
            objs.append([jax.tree.unflatten(plan.treedefs[i], [x[b] for x in leaves]) for b in range(len(fill))])
        groups.append((np.arange(len(fill)), objs))
    else:
        built = [_parts(payload, controller, values[r])[1] for r in fill]
        keyed: dict[Any, list[int]] = {}
        for b, parts in enumerate(built):
            sig = tuple((jax.tree.structure(p), tuple(np.shape(x) for x in jax.tree.leaves(p))) for p in parts)
            keyed.setdefault(sig, []).append(b)
        for rows in keyed.values():
            objs = [[built[b][i] for b in rows] if built[0][i] is not None else None for i in range(5)]
            groups.append((np.asarray(rows), objs))
    for rows, (robot, ctrl, ref, inter, digital) in groups:
        kw = {}
        if digital is not None:
            period = float(np.asarray((digital[0] if isinstance(digital, list) else digital).period))
            kw = {"digital": digital, "keys": seeds[rows].tolist(), "save_every": round(sim["t_final"] / period)}
        else:
            kw = {"save_every": n_steps}
        if exps[good[0]].plant is not None and exps[good[0]].plant.type == "mujoco":
            # Each run's own MuJoCo plant (a factor may move a contact plane): built from its experiment.
            kw["plant"] = [exps[r].plant.build() for r in fill[rows]]
        res = pk.simulate_batch(
            robot, ctrl, ref, q0=q0[fill[rows]], qdot0=qdot0[fill[rows]], t_final=sim["t_final"], dt=sim["dt"],
            interaction=inter, metrics_window=sim["metrics_window"], workers=1, **kw,
        )
        m = np.concatenate([np.asarray(res.metrics[name]) for name in METRICS], axis=1)
        for b, row in enumerate(rows):
            if row >= B or exps[row] is None:
                continue
            metrics[row] = m[b]
            st = str(res.status[b])
            if st != "completed":
                status[row], message[row] = st, res.messages[b]
    return _chunk_out(indices, status, message, metrics)


def _chunk_out(indices, status, message, metrics) -> dict:
    return {"run": indices, "status": list(status), "message": message, "metrics": metrics}


# --- client side -------------------------------------------------------------------


@dataclasses.dataclass
class SweepProgress:
    """What a progress display shows: runs done (this session and before), failures, rate."""

    total: int
    done: int
    failed: int = 0
    new: int = 0
    started: float = dataclasses.field(default_factory=time.perf_counter)

    @property
    def rate(self) -> float:
        dt = time.perf_counter() - self.started
        return self.new / dt if dt > 0 else 0.0


def store_path(out: str | Path) -> Path:
    return Path(out) / STORE_NAME


def open_store(sweep: Sweep, out: str | Path) -> Store:
    """Open (or create) the store of ``sweep`` in ``out``, checking it belongs to this sweep."""
    path = store_path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    store = Store(path)
    try:
        n = len(sweep.paths)
        store.claim(
            sweep.hash,
            {"name": sweep.name, "source": sweep.source, "sweep": sweep.file.model_dump_json(),
             "base": json.dumps(sweep.base), "base_dir": sweep.base_dir,
             "controllers": json.dumps(sweep.controllers), "n_samples": sweep.n_samples,
             "scaled": json.dumps([sweep.is_scaled(k) for k in range(n)])},
            list(sweep.paths), metric_columns(_n_joints(sweep)),
        )
    except BaseException:
        store.close()
        raise
    return store


def _n_joints(sweep: Sweep) -> int:
    from phrikit.experiments.schema import Experiment

    return Experiment.model_validate(sweep.base, context={"base_dir": sweep.base_dir}).robot.dims()[0]


def _tasks(sweep: Sweep, done: set) -> list[tuple[str, np.ndarray]]:
    n, C = sweep.n_samples, sweep.file.chunk
    out = []
    for start in range(0, n, C):
        idx = np.arange(start, min(start + C, n))
        for c in sweep.controllers:
            todo = np.array([i for i in idx if (int(i), c) not in done], dtype=np.int64)
            if len(todo):
                out.append((c, todo))
    return out


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    cache_dir: str | None = None,
    on_progress: Callable[[SweepProgress], None] | None = None,
) -> SweepProgress:
    """Run every unfinished (sample, controller) of ``sweep``, committing each chunk to ``out/sweep.sqlite``.

    Parameters
    ----------
    sweep : Sweep
    out : path
        The output folder (the store is ``out/sweep.sqlite``).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a running Dask scheduler; its workers run the chunks.
    workers : int, optional
        Without ``scheduler``: 0 runs in this process (threads); ``N >= 1`` starts a Dask
        ``LocalCluster`` of N worker processes; None (default) one per CPU core.
    cache_dir : str, optional
        JAX's persistent compilation cache for the workers (each process compiles once per controller).
    on_progress : callable, optional
        Called with a :class:`SweepProgress` after each chunk.
    """
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 0):
        raise ParameterError("--workers", workers, "0 (in this process) or a number of Dask worker processes")
    values = sweep.values()
    payload = payload_of(sweep, cache_dir)
    with open_store(sweep, out) as store:
        done = store.done()
        total = sweep.n_samples * len(sweep.controllers)
        prog = SweepProgress(total, len(done))
        prog.failed = int(store.db.execute("SELECT count(*) FROM runs WHERE status != 'completed'").fetchone()[0])
        tasks = _tasks(sweep, done)

        def commit(result: dict, controller: str) -> None:
            rows = []
            for r, i in enumerate(result["run"]):
                i = int(i)
                rows.append((i, controller, run_seed(sweep.file.seed, i), result["status"][r], result["message"][r],
                             *map(float, values[i]), *(None if np.isnan(x) else float(x)
                                                        for x in result["metrics"][r])))
            store.write_chunk(rows)
            prog.done += len(rows)
            prog.new += len(rows)
            prog.failed += sum(1 for s in result["status"] if s != "completed")
            if on_progress is not None:
                on_progress(prog)

        if on_progress is not None:
            on_progress(prog)
        if not tasks:
            return prog
        if scheduler is None and workers == 0:
            _run_local(payload, tasks, values, commit)
        else:
            _run_dask(payload, tasks, values, commit, scheduler, workers)
    return prog




def _run_local(payload, tasks, values, commit) -> None:
    # Two threads per core, as simulate_batch does: JAX releases the GIL while a chunk runs.
    threads = 2 * usable_cores()
    pending = {}
    it = iter(tasks)
    with ThreadPoolExecutor(threads) as pool:
        def submit_next() -> bool:
            task = next(it, None)
            if task is None:
                return False
            c, idx = task
            pending[pool.submit(run_chunk, payload, c, idx, values[idx])] = c
            return True

        for _ in range(2 * threads):
            if not submit_next():
                break
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                c = pending.pop(f)
                commit(f.result(), c)
                submit_next()


def _run_dask(payload, tasks, values, commit, scheduler, workers) -> None:
    import logging

    from distributed import Client, LocalCluster, as_completed

    log = logging.getLogger("distributed")
    log.setLevel(logging.ERROR)
    cluster = None
    if scheduler is None:
        n = workers if workers else usable_cores()
        # Workers ignore SIGINT (phrikit.sweeps._preload): a Ctrl-C stops the client, which stops them.
        cluster = LocalCluster(n_workers=n, threads_per_worker=2, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR, preload=["phrikit.sweeps._preload"])
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise ParameterError("--scheduler", scheduler, f"the address of a running Dask scheduler ({exc})") from None
    try:
        threads = max(1, sum(client.nthreads().values()))
        pay = client.scatter(payload, broadcast=True)
        it = iter(tasks)
        names = {}

        def submit():
            task = next(it, None)
            if task is None:
                return None
            c, idx = task
            key = f"phrikit-sweep-{payload.hash[:12]}-{c}-{int(idx[0])}-{len(idx)}"
            f = client.submit(run_chunk, pay, c, idx, values[idx], key=key, pure=False, retries=3)
            names[f.key] = c
            return f

        first = [f for f in (submit() for _ in range(2 * threads)) if f is not None]
        queue = as_completed(first)
        for f in queue:
            c = names.pop(f.key)
            commit(f.result(), c)
            f.release()
            nxt = submit()
            if nxt is not None:
                queue.add(nxt)
    except KeyboardInterrupt:
        # Closing drops the chunks in flight, which the scheduler logs as errors ("Couldn't gather
        # keys", "lose scattered data"): expected after a Ctrl-C, so only the interrupt is reported.
        log.setLevel(logging.CRITICAL)
        raise
    finally:
        try:
            client.close()
            if cluster is not None:
                cluster.close()
        finally:
            log.setLevel(logging.ERROR)
