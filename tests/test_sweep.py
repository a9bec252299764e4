"""Robustness sweeps (``phrikit sweep``): determinism across executors, crash safety, errors, statistics.

Every sweep here is tiny (two controllers, 0.5 s runs, chunks of 4) and
uses one shape per controller, so the test process compiles two programs
and the worker processes read them from a shared persistent JAX cache.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_clean_failure, invoke

SWEEP = """\
name: tiny
base: paper_hri
controllers: [ARINNSE, {{type: RISE, name: RISE, ks: 100.0, beta: 5.8, xi: 100.0, eta: [1.5, 1.5]}}]
set:
  simulation.t_final: 0.5
  simulation.metrics_window: 0.5
factors:
  robot.b1: {{relative: 20}}
  interaction.disturbance.amplitude: {{uniform: [0.0, 20.0]}}
  controllers[*].ks: {{relative: 50}}
  reference.Md: {{relative: 50}}
  initial_state.q0[0]: {{normal: [0.5, 0.01]}}
design: {design}
samples: {samples}
chunk: 4
seed: 1
"""


def _rows(store: Path) -> list[tuple]:
    db = sqlite3.connect(store)
    try:
        return db.execute("SELECT * FROM runs ORDER BY controller, run").fetchall()
    finally:
        db.close()


def _write(folder: Path, samples: int = 8, design: str = "sobol", name: str = "tiny.yaml") -> Path:
    path = folder / name
    path.write_text(SWEEP.format(samples=samples, design=design))
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("sweep-jax-cache"))


@pytest.fixture(scope="module")
def env(cache) -> dict:
    src = str(Path(__file__).resolve().parents[1] / "src")
    return {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", ""),
            "PHRIKIT_CACHE_DIR": cache, "MPLBACKEND": "Agg"}


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("sweeps")


@pytest.fixture(scope="module")
def in_process(folder, cache) -> Path:
    """The reference store: the small sweep, in this process, through the command."""
    spec = _write(folder)
    out = folder / "inproc"
    result = invoke("sweep", spec, "--out", out, "--workers", "0", "--cache-dir", cache)
    assert result.exit_code == 0, result.output
    return out / "sweep.sqlite"


@pytest.fixture(scope="module")
def big_reference(folder, cache) -> tuple[Path, Path]:
    """A longer sweep (120 samples), uninterrupted, in this process: what a crashed sweep must end up equal to."""
    from phrikit.sweeps import load_sweep, run_sweep

    spec = _write(folder, samples=120, design="random", name="big.yaml")
    out = folder / "big_ref"
    run_sweep(load_sweep(spec), out, workers=0, cache_dir=cache)
    return spec, out / "sweep.sqlite"


def test_store_has_every_run_once_with_factor_values_and_metrics(in_process):
    from phrikit.sweeps import load_sweep

    rows = _rows(in_process)
    assert len(rows) == 16 and len({(r[0], r[1]) for r in rows}) == 16
    sweep = load_sweep(in_process.parent.parent / "tiny.yaml")
    values = sweep.values()
    by = {(r[0], r[1]): r for r in rows}
    for i in range(8):
        # Paired: both controllers ran sample i with the same factor values.
        assert by[(i, "ARINNSE")][6:11] == by[(i, "RISE")][6:11] == tuple(values[i])
        assert by[(i, "RISE")][4] == "completed" and np.isfinite(by[(i, "RISE")][11])


def test_chunked_runs_equal_runs_built_one_by_one(in_process):
    """The fast path (leaves computed from the factors) gives the runs that building each experiment gives."""
    import phrikit as pk
    from phrikit.experiments.runner import build
    from phrikit.experiments.schema import Experiment
    from phrikit.sweeps import load_sweep

    sweep = load_sweep(in_process.parent.parent / "tiny.yaml")
    stored = {(r[0], r[1]): r for r in _rows(in_process)}
    for c in ("ARINNSE", "RISE"):
        # Four runs, the chunk's size: the sweep's compiled program is reused.
        exps = [Experiment.model_validate(sweep.experiment(c, sweep.values()[i])) for i in (1, 6, 1, 6)]
        built = [build(e) for e in exps]
        res = pk.simulate_batch(
            [b.robot for b in built], [b.controllers[c] for b in built], [b.reference for b in built],
            interaction=[b.interaction for b in built], q0=np.array([e.initial_state.q0 for e in exps]),
            t_final=0.5, metrics_window=0.5, save_every=500, workers=1,
        )
        for k, i in enumerate((1, 6)):
            np.testing.assert_allclose(stored[(i, c)][11:13], res.metrics["E2a_e"][k], rtol=1e-9)


def test_dask_localcluster_with_a_worker_killed_gives_the_same_store(folder, cache, env, in_process, big_reference):
    """A LocalCluster gives the in-process store bit for bit; a worker killed mid-sweep loses and doubles nothing."""
    from distributed import Client, LocalCluster

    from phrikit.sweeps import load_sweep, run_sweep

    old = dict(os.environ)
    os.environ.update({k: env[k] for k in ("PYTHONPATH", "PHRIKIT_CACHE_DIR")})
    try:
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    finally:
        os.environ.clear()
        os.environ.update(old)
    try:
        small = folder / "local"
        run_sweep(load_sweep(folder / "tiny.yaml"), small, scheduler=cluster.scheduler_address, cache_dir=cache)
        assert _rows(small / "sweep.sqlite") == _rows(in_process)

        spec, reference = big_reference
        out = folder / "local_killed"
        errors = []

        def go():
            try:
                run_sweep(load_sweep(spec), out, scheduler=cluster.scheduler_address, cache_dir=cache)
            except Exception as exc:  # pragma: no cover - reported below
                errors.append(exc)

        thread = threading.Thread(target=go)
        thread.start()
        with Client(cluster.scheduler_address) as client:
            pids = client.run(os.getpid)
            store = out / "sweep.sqlite"
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and (not store.exists() or _count(store) < 8):
                time.sleep(0.01)
            assert _count(store) < 240, "the sweep ended before a worker could be killed"
            os.kill(next(iter(pids.values())), signal.SIGKILL)
        thread.join(300)
        assert not errors, errors
        assert _rows(store) == _rows(reference)
    finally:
        cluster.close()


def _count(store: Path) -> int:
    try:
        db = sqlite3.connect(store, timeout=5)
        try:
            return db.execute("SELECT count(*) FROM runs").fetchone()[0]
        finally:
            db.close()
    except sqlite3.OperationalError:
        return 0


def _controllers_done(store: Path) -> int:
    """How many controllers have a row in ``store`` (0 while it does not exist)."""
    if not store.exists():  # (connecting would create it)
        return 0
    try:
        db = sqlite3.connect(store, timeout=5)
        try:
            return db.execute("SELECT count(DISTINCT controller) FROM runs").fetchone()[0]
        finally:
            db.close()
    except sqlite3.OperationalError:
        return 0


def test_external_scheduler_and_worker_give_the_same_store(folder, cache, env, in_process, tmp_path):
    """``dask scheduler`` and ``dask worker`` started here on 127.0.0.1: ``--scheduler ADDRESS``, no other change."""
    dask = str(Path(sys.executable).with_name("dask"))
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(sched_file)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        import json

        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "1", "--nthreads", "2",
                                       "--no-dashboard"], env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        out = folder / "external"
        result = invoke("sweep", folder / "tiny.yaml", "--out", out, "--scheduler", address, "--cache-dir", cache)
        assert result.exit_code == 0, result.output
        assert _rows(out / "sweep.sqlite") == _rows(in_process)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            p.wait(30)


def test_kill_9_then_rerun_resumes_without_loss_or_double(folder, env, big_reference):
    spec, reference = big_reference
    out = folder / "killed"
    store = out / "sweep.sqlite"
    cmd = [str(Path(sys.executable).with_name("phrikit")), "sweep", str(spec), "--out", str(out), "--workers", "0"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (not store.exists() or _count(store) < 8):
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(30)
    first = _count(store)
    assert 8 <= first < 240, first
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = _rows(store)
    assert len(rows) == 240 and len({(r[0], r[1]) for r in rows}) == 240
    assert rows == _rows(reference)


def test_sweep_and_report_subcommands_both_work(in_process, tmp_path):
    result = invoke("sweep", "report", in_process, "--out", tmp_path)
    assert result.exit_code == 0, result.output
    assert {"report.md", "report.json", "sweep_distributions.png", "sweep_sensitivity.png"} <= {
        p.name for p in tmp_path.iterdir()}
    assert "phrikit sweep rerun" in (tmp_path / "report.md").read_text()
    for fmt in ("csv", "parquet"):
        result = invoke("sweep", "export", in_process, "--format", fmt, "--out", tmp_path / f"runs.{fmt}")
        assert result.exit_code == 0, result.output
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "runs.parquet").num_rows == 16
    assert len((tmp_path / "runs.csv").read_text().splitlines()) == 17


def test_rerun_writes_the_runs_experiment_file(in_process, tmp_path):
    from phrikit.experiments import load_experiment
    from phrikit.sweeps.report import rerun_file

    path, _ = rerun_file(in_process, "3:RISE", tmp_path)
    exp = load_experiment(path)
    row = next(r for r in _rows(in_process) if r[:2] == (3, "RISE"))
    assert [c.label for c in exp.controllers] == ["RISE"]
    assert exp.robot.b1 == row[6] and exp.interaction.disturbance.amplitude == [row[7]] * 2
    assert exp.controllers[0].ks == pytest.approx(100.0 * row[8], rel=1e-15)


# --- errors: one line, exit 2, nothing overwritten -----------------------------------------


def _bad(tmp_path: Path, old: str, new: str) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(SWEEP.format(samples=8, design="sobol").replace(old, new))
    return path


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("robot.b1:", "robot.bb1:", ["factors.robot.bb1", "did you mean 'robot.b1'"]),
        ("{uniform: [0.0, 20.0]}", "{uniform: [20.0, 0.0]}", ["high > low"]),
        ("{normal: [0.5, 0.01]}", "{normal: [0.5, -1.0]}", ["std > 0"]),
        ("{relative: 20}", "{relative: 20, uniform: [1, 2]}", ["exactly one of"]),
        ("design: sobol", "design: sobel", ["design", "grid"]),
        # Bounds declared beside the controllers' too: the arm's, the admittance's, a signal's PARAMETERS.
        ("robot.b1: {relative: 20}", "robot.b1: {uniform: [-1.0, 4.0]}",
         ["factors.robot.b1", "within what TwoLinkArm's b1 allows, a number > 0 (this factor reaches -1)"]),
        ("reference.Md: {relative: 50}", "reference.Md: {uniform: [-2.0, 10.0]}",
         ["factors.reference.Md", "CartesianAdmittance's Md allows, numbers, one per task coordinate, each > 0"]),
        ("interaction.disturbance.amplitude: {uniform: [0.0, 20.0]}",
         "interaction.disturbance.omega: {uniform: [-1.0, 2.0]}",
         ["factors.interaction.disturbance.omega", "Sinusoid's omega allows, a list of numbers, each >= 0"]),
    ],
)
def test_bad_sweep_file_is_one_line_exit_2(tmp_path, old, new, expected):
    result = invoke("sweep", _bad(tmp_path, old, new), "--out", tmp_path / "o", "--workers", "0")
    assert_clean_failure(result, "bad.yaml", *expected)
    assert not (tmp_path / "o" / "sweep.sqlite").exists()


def test_store_of_another_sweep_is_refused_and_untouched(in_process, tmp_path):
    other = _bad(tmp_path, "seed: 1", "seed: 2")
    before = _rows(in_process)
    result = invoke("sweep", other, "--out", in_process.parent, "--workers", "0")
    assert_clean_failure(result, "made by another sweep")
    assert _rows(in_process) == before


def test_corrupt_store_is_refused_and_untouched(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    junk = b"this is not a database" * 100
    (out / "sweep.sqlite").write_bytes(junk)
    result = invoke("sweep", _bad(tmp_path, "", ""), "--out", out, "--workers", "0")
    assert_clean_failure(result, "not a usable sweep store")
    assert (out / "sweep.sqlite").read_bytes() == junk
    result = invoke("sweep", "report", out / "sweep.sqlite")
    assert_clean_failure(result, "sweep store")


def test_locked_store_is_refused(in_process, tmp_path):
    import shutil

    out = tmp_path / "o"
    out.mkdir()
    shutil.copy(in_process, out / "sweep.sqlite")
    spec = in_process.parent.parent / "tiny.yaml"
    holder = sqlite3.connect(out / "sweep.sqlite", isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        result = invoke("sweep", spec, "--out", out, "--workers", "0")
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert_clean_failure(result, "locked by another process")
    assert _rows(out / "sweep.sqlite") == _rows(in_process)


def test_sweep_too_large_for_memory_is_refused_before_anything_is_allocated(tmp_path):
    result = invoke("sweep", _bad(tmp_path, "samples: 8", "samples: 1000000000000"), "--out", tmp_path / "o",
                    "--workers", "0")
    assert_clean_failure(result, "bad.yaml", "samples = 1000000000000", "TiB", "quarter of physical memory",
                         "use samples <=")
    assert not (tmp_path / "o").exists()


def test_largest_sample_count_offered_fits_and_one_more_does_not(tmp_path, monkeypatch):
    import importlib
    import re

    from phrikit.experiments.schema import ExperimentFileError
    from phrikit.sweeps import load_sweep

    checks = importlib.import_module("phrikit.simulation.checks")
    monkeypatch.setattr(checks, "memory_limit", lambda: 1 << 20)
    with pytest.raises(ExperimentFileError, match="samples = 100000 is invalid") as err:
        load_sweep(_bad(tmp_path, "samples: 8", "samples: 100000"))
    fits = int(re.search(r"use samples <= ([\d,]+)", str(err.value)).group(1).replace(",", ""))
    assert 1 <= fits < 100_000
    assert load_sweep(_bad(tmp_path, "samples: 8", f"samples: {fits}")).n_samples == fits
    with pytest.raises(ExperimentFileError, match="samples"):
        load_sweep(_bad(tmp_path, "samples: 8", f"samples: {fits + 1}"))


def test_second_sweep_on_a_store_in_use_is_refused_at_start(tmp_path, env):
    """Another process holding the store open for writing: refused before any work; its kill -9 frees it."""
    from phrikit.sweeps import Store, StoreError, load_sweep
    from phrikit.sweeps.runner import open_store

    spec = _bad(tmp_path, "", "")
    out = tmp_path / "o"
    open_store(load_sweep(spec), out).close()
    store = out / "sweep.sqlite"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from phrikit.sweeps.store import Store; "
         "s = Store(sys.argv[1]); print('open', flush=True); time.sleep(120)", str(store)],
        env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        result = invoke("sweep", spec, "--out", out, "--workers", "0")
        assert_clean_failure(result, str(store), "locked by another process")
        assert _count(store) == 0
    finally:
        holder.kill()
        holder.wait(30)
    with Store(store) as first:  # the OS released the killed process's lock
        with pytest.raises(StoreError, match="locked by another process"):
            Store(store)
        assert first.initialised
    Store(store).close()  # and closing releases it


def test_ctrl_c_during_a_localcluster_sweep_prints_one_line(tmp_path, env):
    """SIGINT to the whole process group, as a terminal's Ctrl-C: the workers get it too."""
    import psutil  # (a dependency of distributed)

    spec = _write(tmp_path, samples=2000, design="random")
    out = tmp_path / "o"
    store = out / "sweep.sqlite"
    cmd = [str(Path(sys.executable).with_name("phrikit")), "sweep", str(spec), "--out", str(out), "--workers", "1"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        # Once both controllers have rows, the worker has compiled both programs and spends its time in
        # them (GIL released): its main thread takes the SIGINT at once, as a user's Ctrl-C mid-sweep.
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and _controllers_done(store) < 2:
            time.sleep(0.05)
        assert _controllers_done(store) == 2 and _count(store) < 4000, "no chunks before the deadline, or all"
        # Whether a worker that takes the SIGINT prints its traceback before it is stopped is a race:
        # that the workers ignore it is what makes the one line certain.
        for child in psutil.Process(proc.pid).children(recursive=True):
            ignored = next(line for line in Path(f"/proc/{child.pid}/status").read_text().splitlines()
                           if line.startswith("SigIgn:"))
            assert int(ignored.split()[1], 16) >> (signal.SIGINT - 1) & 1, child.cmdline()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err and "ERROR" not in err, err
    assert [line.strip() for line in err.splitlines()].count("interrupted") == 1, err


def test_report_of_a_store_without_runs_is_refused_and_writes_nothing(tmp_path):
    from phrikit.sweeps import load_sweep
    from phrikit.sweeps.runner import open_store

    out = tmp_path / "o"
    open_store(load_sweep(_bad(tmp_path, "", "")), out).close()
    result = invoke("sweep", "report", out / "sweep.sqlite", "--out", tmp_path / "report")
    assert_clean_failure(result, "holds no runs", "phrikit sweep")
    assert not (tmp_path / "report").exists()
    result = invoke("sweep", "report", out / "sweep.sqlite")
    assert_clean_failure(result, "holds no runs")
    # (SQLite's reader adds sweep.sqlite-wal and -shm beside the store)
    assert [p.name for p in out.iterdir() if not p.name.startswith("sweep.sqlite")] == []


# --- statistics ------------------------------------------------------------------------------


def test_paired_bootstrap_interval_covers_a_known_difference():
    from phrikit.sweeps.report import paired_bootstrap

    rng = np.random.default_rng(3)
    common = rng.lognormal(0.0, 1.0, 4000)  # shared by both: pairing removes it
    a = common + 0.05 + 0.02 * rng.standard_normal(4000)
    b = common + 0.02 * rng.standard_normal(4000)
    est, lo, hi = paired_bootstrap(a, b)
    assert lo < 0.05 < hi and hi - lo < 0.01
    assert abs(est - 0.05) < 0.005
    _, lo0, hi0 = paired_bootstrap(b, b + 0.0)
    assert lo0 == hi0 == 0.0


def test_rank_correlation_finds_the_planted_factor():
    from phrikit.sweeps.report import spearman

    rng = np.random.default_rng(4)
    X = rng.random((2000, 4))
    # Monotone but far from linear: a rank correlation sees it whole (a linear one about 0.6).
    y = np.exp(12 * X[:, 2]) * (1 + 1e-3 * rng.standard_normal(2000))
    rho = [spearman(X[:, k], y) for k in range(4)]
    assert int(np.argmax(np.abs(rho))) == 2 and rho[2] > 0.99
    assert max(abs(r) for k, r in enumerate(rho) if k != 2) < 0.1


def test_designs_are_reproducible_and_in_range(tmp_path):
    from phrikit.sweeps import load_sweep

    for design in ("random", "sobol", "lhs"):
        a = load_sweep(_write(tmp_path, 64, design)).values()
        b = load_sweep(_write(tmp_path, 64, design)).values()
        assert np.array_equal(a, b)
        assert np.all((a[:, 0] >= 3.473 * 0.8) & (a[:, 0] <= 3.473 * 1.2))
        assert np.all((a[:, 1] >= 0) & (a[:, 1] <= 20))
        assert np.all((a[:, 2] >= 0.5) & (a[:, 2] <= 1.5))  # controllers[*].ks: a scale
    grid = tmp_path / "grid.yaml"
    grid.write_text(SWEEP.format(samples=4, design="grid").replace("samples: 4\n", "").replace(
        "{relative: 20}", "{values: [3.0, 3.5]}").replace("{uniform: [0.0, 20.0]}", "{values: [0, 10, 20]}").replace(
        "{relative: 50}", "{values: [1.0]}").replace("{normal: [0.5, 0.01]}", "{values: [0.5]}"))
    g = load_sweep(grid)
    assert g.n_samples == 6 and g.values()[:, 1].tolist() == [0, 10, 20, 0, 10, 20]


def test_shipped_robustness_study_loads():
    from phrikit.sweeps import load_sweep

    sweep = load_sweep(Path(__file__).resolve().parents[1] / "experiments" / "sweeps" / "robustness.yaml")
    assert sweep.controllers == ["ARINNSE", "RISE", "SMC"] and sweep.n_samples >= 10_000
    values = sweep.values()
    k = sweep.paths.index("interaction.disturbance.amplitude")
    assert values[:, k].min() >= 0 and values[:, k].max() <= 20
