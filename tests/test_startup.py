"""Start-up and exit: ``phrikit --help`` imports no JAX, every public name still resolves, float64 is still on,
the figure workers' forkserver ends without the interpreter's teardown, and the figure workers import no JAX.

``phrikit/__init__`` imports its parts on first use (PEP 562); these run in
fresh interpreters, since the test process has long imported everything.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("jax", "jaxlib", "equinox", "matplotlib", "mujoco", "dask", "optuna", "scipy", "pydantic")


def _fresh(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_help_imports_no_jax_nor_other_heavy_library():
    got = _fresh(f"""
import contextlib, io, json, sys
from phrikit.cli.main import app
with contextlib.redirect_stdout(io.StringIO()) as text:
    try:
        app(["--help"])
    except SystemExit as exc:
        code = exc.code
print(json.dumps({{"code": code, "run_listed": " run " in text.getvalue(),
                  "heavy": sorted(m for m in {HEAVY!r} if m in sys.modules)}}))
""")
    assert got == {"code": 0, "run_listed": True, "heavy": []}


def test_public_names_resolve_and_jax_is_float64_whoever_imports_it_first():
    # phrikit first, then JAX imported by the user's own code: the switch must still be on.
    got = _fresh("""
import json, sys
import phrikit
before = "jax" in sys.modules
import jax.numpy as jnp
missing = [n for n in phrikit.__all__ if getattr(phrikit, n, None) is None]
print(json.dumps({"before": before, "dtype": str(jnp.ones(1).dtype), "missing": missing,
                  "digital": phrikit.digital.DigitalLoop.__name__, "dir": "simulate" in dir(phrikit)}))
""")
    assert got == {"before": False, "dtype": "float64", "missing": [], "digital": "DigitalLoop", "dir": True}
    # JAX imported before phrikit: switched on at phrikit's import, as before.
    assert (
        _fresh("""
import json
import jax, jax.numpy as jnp
import phrikit
print(json.dumps(str(jnp.ones(1).dtype)))
""")
        == "float64"
    )


def test_unknown_attribute_is_a_plain_attribute_error():
    got = _fresh("""
import json, phrikit
try:
    phrikit.no_such_name
except AttributeError as exc:
    print(json.dumps(str(exc)))
""")
    assert got == "module 'phrikit' has no attribute 'no_such_name'"


@pytest.mark.parametrize("fast_exit", [True, False])
def test_the_figure_forkserver_ends_without_the_interpreters_teardown(tmp_path, fast_exit):
    """Its last preload ends it with ``os._exit`` (it would otherwise tear down JAX and matplotlib while
    holding the command's stdout open): a teardown handler registered before it never runs; without it, it does."""
    (tmp_path / "teardown_marker.py").write_text(
        "import atexit, os\natexit.register(lambda: open(os.environ['MARKER'], 'w').write('torn down'))\n"
    )
    marker = tmp_path / "torn_down"
    code = f"""
import phrikit.cli.figure_pool as fp
fp.PRELOAD = ["teardown_marker", *[m for m in fp.PRELOAD if {fast_exit!r} or not m.endswith("_forkserver_exit")]]
with fp.FigurePool(1) as pool:
    pool.submit("builtins:list")
    print(pool.collect())
"""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path]), "MARKER": str(marker)}
    # capture_output: returns once every holder of the pipes, the forkserver included, has ended.
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stderr
    assert marker.exists() is not fast_exit


def test_the_figure_workers_import_no_jax_and_draw_the_same_files(tmp_path):
    """The CLI hands its workers a FigureRun (plain arrays): unpickling it and drawing from it imports neither
    JAX nor the schema, in the worker or in the process that unpickles it, and the PNG files are byte for byte
    those drawn in this process from the ExperimentRun itself. A Deferred argument is computed once for the
    groups that share it."""
    import pickle

    from phrikit.experiments import figures, load_experiment, run_experiment, shipped_experiments
    from phrikit.experiments.figure_data import figure_run

    run = run_experiment(load_experiment(shipped_experiments()["paper_hri"]).with_overrides(t_final=0.2))
    for folder in ("here", "worker"):
        (tmp_path / folder).mkdir()
    here = figures.hri_figures(run, tmp_path / "here", only=(0, 6))  # Figures 11 and 17: a joint, the weights
    (tmp_path / "run.pkl").write_bytes(pickle.dumps(figure_run(run)))
    watched = ["jax", "jaxlib", "equinox", "pydantic", "phrikit.experiments.schema", "phrikit.simulation"]
    got = _fresh(f"""
import json, pickle, sys
import phrikit.cli.figure_pool as fp
calls = []
def load(path):
    calls.append(path)
    return pickle.loads(open(path, "rb").read())
run = fp.Deferred(load, {str(tmp_path / "run.pkl")!r})
with fp.FigurePool(1) as pool:  # one worker: the one that drew is the one asked what it imported
    for only in ((0,), (6,)):
        pool.submit("phrikit.experiments.figures:hri_figures", run, {str(tmp_path / "worker")!r}, only=only)
    pool.submit("phrikit.cli.figure_pool:loaded_modules", {watched!r})
    got = [str(p) for p in pool.collect()]
print(json.dumps({{"pngs": [p for p in got if p.endswith(".png")], "worker": [p for p in got if not p.endswith(".png")],
                  "here": fp.loaded_modules({watched!r}), "calls": len(calls)}}))
""")
    assert (got["worker"], got["here"], got["calls"]) == ([], [], 1)
    assert [Path(p).name for p in got["pngs"]] == [p.name for p in here] == [
        "figure11_hri_joint1.png", "figure17_hri_nn_weights.png"]
    for drawn, own in zip(got["pngs"], here, strict=True):
        assert Path(drawn).read_bytes() == own.read_bytes()
