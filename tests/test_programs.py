"""The one compiled-program cache (phrikit.simulation.programs): once per structure, values where constant."""

import threading

import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from phrikit.simulation import programs


def _affine(x, p, c):
    """``(a x + b, count)``: a dynamic gain pair ``p`` and a constant ``c``."""
    return p["a"] * x + p["b"] + c, jnp.int32(x.shape[0])


@pytest.fixture(autouse=True)
def _fresh():
    programs.clear()
    yield
    programs.clear()


def test_same_structure_shares_one_program_and_other_values_give_other_results():
    x = jnp.arange(3.0)
    one = programs.program("affine", _affine, (x, {"a": jnp.array(2.0), "b": jnp.array(1.0)}), (jnp.array(0.5),))
    two = programs.program("affine", _affine, (x, {"a": jnp.array(-1.0), "b": jnp.array(4.0)}), (jnp.array(0.5),))
    assert one is two  # the gains are dynamic: one program for both
    p = {"a": jnp.array(-1.0), "b": jnp.array(4.0)}
    out = one(one.vector(x), one.vector(p))
    y, count = one.unpack(out)
    np.testing.assert_array_equal(y, -1.0 * np.arange(3.0) + 4.0 + 0.5)
    assert count.dtype == np.int32 and int(count) == 3


def test_a_constant_is_part_of_the_key_by_value_and_a_new_shape_or_name_is_a_new_program():
    x, p = jnp.arange(3.0), {"a": jnp.array(1.0), "b": jnp.array(0.0)}
    base = programs.program("affine", _affine, (x, p), (jnp.array(0.5),))
    assert programs.program("affine", _affine, (x, p), (jnp.array(0.5),)) is base
    other = programs.program("affine", _affine, (x, p), (jnp.array(0.25),))
    assert other is not base
    np.testing.assert_array_equal(other.unpack(other(other.vector(x), other.vector(p)))[0], np.arange(3.0) + 0.25)
    assert programs.program("affine", _affine, (jnp.arange(4.0), p), (jnp.array(0.5),)) is not base
    assert programs.program("another", _affine, (x, p), (jnp.array(0.5),)) is not base


def test_two_threads_compile_a_program_once():
    prog = programs.program("affine", _affine, (jnp.arange(3.0), {"a": jnp.array(1.0), "b": jnp.array(0.0)}),
                            (jnp.array(0.0),))
    seen = []
    threads = [threading.Thread(target=lambda: seen.append(prog.compile().compiled)) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(seen) == 4 and all(c is seen[0] for c in seen)


def test_the_cache_keeps_at_most_its_size():
    p = {"a": jnp.array(1.0), "b": jnp.array(0.0)}
    for n in range(programs.CACHE_SIZE + 3):
        programs.program("affine", _affine, (jnp.zeros(n + 1), p), (jnp.array(0.0),))
    assert len(programs._cache) == programs.CACHE_SIZE


def test_equal_realtime_loops_share_their_compiled_tick():
    """RealtimeLoop.compile goes through the cache: a second equal loop compiles nothing new."""
    arm, ref = pk.TwoLinkArm(), pk.JointReference(pk.paper_tracking_trajectory())
    q, qd = np.array([0.0, 1.0]), np.zeros(2)
    pk.RealtimeLoop(arm, pk.ARINNSE(), ref).compile(q, qd)
    size = len(programs._cache)
    pk.RealtimeLoop(arm, pk.ARINNSE(), ref).compile(q, qd)
    assert len(programs._cache) == size
    pk.RealtimeLoop(arm, pk.ARINNSE(ks=3.0), ref).compile(q, qd)  # another gain is another tick
    assert len(programs._cache) == size + 2


# --- programs kept across processes (stored_call, through phrikit.simulate) ------------------------------------


@pytest.fixture
def store(tmp_path, monkeypatch):
    """The stored-program folder, as if JAX's persistent compilation cache were on in ``tmp_path``."""
    folder = tmp_path / programs.STORE_FOLDER
    monkeypatch.setattr(programs, "_store", lambda: folder)
    return folder


def _digital_run(t_final=0.2):
    """A short digital-loop run with random effects (a PRNG key among the program's arguments)."""
    loop = pk.digital.DigitalLoop(jitter=pk.digital.Jitter(0.1), packet_loss=pk.digital.PacketLoss(1e-2))
    return pk.simulate(pk.TwoLinkArm(), pk.RISE(), pk.JointReference(pk.paper_tracking_trajectory()),
                       q0=[0.0, 1.0], t_final=t_final, digital=loop, key=7)


def _same_bits(a, b):
    for name in ("t", "q", "qdot", "U", "x"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_a_stored_program_gives_the_traced_programs_bits_and_a_new_process_does_not_trace(store, monkeypatch):
    traced = _digital_run()  # no store yet: the plain jax.jit path
    monkeypatch.setattr(programs, "_store", lambda: store)
    first = _digital_run()  # traced once more, exported, written
    files = sorted(store.glob("*.exported"))
    assert len(files) == 1
    _same_bits(first, traced)

    programs.clear()  # as a new process: nothing loaded in memory

    def no_trace(*args, **kwargs):
        raise AssertionError("the simulator was traced although its program is stored")

    from phrikit.simulation import entry

    monkeypatch.setattr(entry, "_single", no_trace)
    again = _digital_run()
    _same_bits(again, traced)
    assert sorted(store.glob("*.exported")) == files


def test_a_cut_file_is_made_again_and_other_structures_get_their_own(store):
    first = _digital_run()
    (path,) = store.glob("*.exported")
    path.write_bytes(path.read_bytes()[:100])  # a file cut short (or another version's)
    programs.clear()
    _same_bits(_digital_run(), first)
    assert len(path.read_bytes()) > 100  # written again, whole
    _digital_run(t_final=0.3)  # another number of samples: another program
    assert len(list(store.glob("*.exported"))) == 2


class _UserPD(pk.PDGravity):
    """A user's controller class (outside phrikit): its code is not in the store's key."""


def test_a_users_class_is_never_stored(store):
    result = pk.simulate(pk.TwoLinkArm(), _UserPD(), pk.JointReference(pk.paper_tracking_trajectory()),
                         q0=[0.0, 1.0], t_final=0.1)
    assert result.completed
    assert not store.exists() or not list(store.glob("*.exported"))


def test_the_key_names_module_class_and_static_fields():
    import jax

    arm = pk.TwoLinkArm()
    text = programs._node_text(jax.tree.structure((arm, pk.PDGravity(), None)))
    assert "phrikit.robots.two_link.TwoLinkArm" in text and "phrikit.controllers" in text
    assert programs._node_text(jax.tree.structure(_UserPD())) is None


def _solve(a, b):
    return jnp.linalg.solve(a, b)  # LAPACK's getrf/getrs on CPU


def _scaled(a, b):
    return a @ b + 1.0  # no LAPACK


_LOADER = """
import json, sys
import jax, numpy as np
jax.config.update("jax_enable_compilation_cache", True)
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
from phrikit.simulation import programs

def traced(*args):
    raise AssertionError("traced although stored")

a, b = np.eye(3) * 2.0 + 0.5, np.arange(3.0)
out = programs.stored_call("scaled", traced, (a, b), {})
print("scaled", json.dumps([np.asarray(out).tolist(), "scipy.linalg" in sys.modules]))
out = programs.stored_call("solve", traced, (a, b), {})
print("solve", json.dumps([np.asarray(out).tolist(), "scipy.linalg" in sys.modules]))
"""


def test_a_stored_program_without_lapack_skips_its_initialization_and_one_with_lapack_gets_it(tmp_path, monkeypatch):
    """jax.export's call initializes LAPACK (importing scipy.linalg, 0.3 s) for any program: only one that calls
    LAPACK needs it. In a new process the plain program runs without scipy.linalg, the solve with it, both right."""
    import subprocess
    import sys

    folder = tmp_path / programs.STORE_FOLDER
    monkeypatch.setattr(programs, "_store", lambda: folder)
    a, b = np.eye(3) * 2.0 + 0.5, np.arange(3.0)
    programs.stored_call("scaled", _scaled, (a, b), {})
    programs.stored_call("solve", _solve, (a, b), {})
    assert len(list(folder.glob("*.exported"))) == 2
    proc = subprocess.run([sys.executable, "-c", _LOADER, str(tmp_path)], capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json

    (scaled, scipy_after_scaled), (solved, scipy_after_solve) = (
        json.loads(line.split(" ", 1)[1]) for line in proc.stdout.splitlines())
    assert not scipy_after_scaled  # no LAPACK, no scipy.linalg
    assert scipy_after_solve
    np.testing.assert_allclose(scaled, a @ b + 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(solved, np.linalg.solve(a, b), rtol=1e-12)
