"""``phrikit warmup`` fills the persistent cache for another process, and long compilations say what they are."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time

import jax
import pytest
import yaml
from rich.console import Console

from conftest import assert_clean_failure, invoke
from phrikit.cli import common
from phrikit.cli.warmup import cache_entries
from phrikit.experiments import shipped_experiments


def _phrikit(*args) -> subprocess.CompletedProcess:
    """The command in a fresh process: its JAX starts with an empty in-memory cache."""
    return subprocess.run([sys.executable, "-c", "from phrikit.cli.main import main; main()", *map(str, args)],
                          capture_output=True, text=True, timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})


@pytest.fixture(scope="module")
def small_file(tmp_path_factory):
    """The paper's two-link tracking file with its first controller only."""
    doc = yaml.safe_load(shipped_experiments()["paper_tracking"].read_text())
    doc["controllers"] = doc["controllers"][:1]
    path = tmp_path_factory.mktemp("warmup") / "small.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_a_second_process_reads_what_warmup_compiled(tmp_path, small_file):
    cache = tmp_path / "cache"
    warm = _phrikit("warmup", small_file, "--t-final", "0.5", "--cache-dir", cache)
    assert warm.returncode == 0, warm.stderr
    simulators = {name for name in cache_entries(cache) if name.startswith("jit_stored_simulate")}
    assert simulators, sorted(cache_entries(cache))
    stored = sorted((cache / "phrikit-programs").glob("*.exported"))  # the traced programs, for a trace-free run
    assert len(stored) == 1
    assert "new programs" in warm.stdout
    assert not list(tmp_path.glob("*.png")) and not (tmp_path / "results.json").exists()  # nothing but the cache

    before = cache_entries(cache)
    run = _phrikit("run", small_file, "--t-final", "0.5", "--no-figures", "--out", tmp_path / "out",
                   "--cache-dir", cache)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "out" / "results.json").exists()
    # Every simulator the run needed was in the cache: a miss would have written a new entry.
    new = {name for name in cache_entries(cache) - before if name.startswith("jit_stored_simulate")}
    assert not new, new
    assert sorted((cache / "phrikit-programs").glob("*.exported")) == stored


def test_warmup_of_a_missing_file_is_one_line(tmp_path):
    assert_clean_failure(invoke("warmup", tmp_path / "nope.yaml", "--cache-dir", tmp_path), "nope.yaml")


def _notices(*events, after_s=0.05):
    """What CompileNotices prints for a sequence of jax.monitoring events (name, duration or None, pause s)."""
    buffer = io.StringIO()
    with common.CompileNotices(Console(file=buffer, width=200), "paper_tracking: SMC", after_s=after_s):
        for name, duration, pause in events:
            if duration is None:
                jax.monitoring.record_event(name)
            else:
                jax.monitoring.record_event_duration_secs(name, duration)
            time.sleep(pause)
    return buffer.getvalue()


def test_a_long_compile_says_what_it_compiles_and_that_the_cache_missed():
    text = _notices((common._LOWERED, 0.1, 0), (common._REQUEST, None, 0.2), (common._COMPILED, 2.5, 0))
    assert "compiling paper_tracking: SMC [not in the compilation cache]" in text
    assert "compiled paper_tracking: SMC in 2.5 s" in text


def test_a_cache_read_says_so_and_a_short_compile_says_nothing():
    text = _notices((common._LOWERED, 0.1, 0), (common._HIT, None, 0), (common._SAVED, 3.0, 0),
                    (common._COMPILED, 0.01, 0), after_s=1.0)
    assert text.strip() == "paper_tracking: SMC: read from the compilation cache (saved 3.0 s of compiling)"
    assert _notices((common._LOWERED, 0.1, 0), (common._REQUEST, None, 0), (common._COMPILED, 0.02, 0.1),
                    after_s=1.0) == ""


def test_a_lowering_never_compiled_says_nothing():
    """jax.export lowers a stored program without compiling it; the program compiled next is the one announced."""
    text = _notices((common._LOWERED, 0.1, 0), (common._LOWERED, 0.1, 0), (common._REQUEST, None, 0.1),
                    (common._COMPILED, 0.5, 0))
    assert text.count("compiling paper_tracking: SMC") == 1, text
