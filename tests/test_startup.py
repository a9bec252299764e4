"""Start-up and exit: ``phrikit --help`` imports no JAX, every public name still resolves, float64 is still on,
and the figure workers' forkserver ends without the interpreter's teardown.

``phrikit/__init__`` imports its parts on first use (PEP 562); these run in
fresh interpreters, since the test process has long imported everything.
"""

import json
import os
import subprocess
import sys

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
