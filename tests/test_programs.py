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
