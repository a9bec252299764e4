"""Long horizons: refused before compiling when the record would not fit, bounded in memory when decimated.

- A step count past phrikit's bound, or a record larger than the memory
  limit, is one ParameterError naming ``t_final``, raised before anything is
  compiled; it states the memory needed, the limit, and a ``t_final`` and a
  ``save_every`` that fit (which then run).
- The compiled program's output grows with the recorded samples, not the steps.
"""

from __future__ import annotations

import importlib
import re

import jax
import numpy as np
import pytest

import phrikit as pk
from conftest import T_SHORT
from phrikit.simulation import CHANNELS

sim = importlib.import_module("phrikit.simulation.checks")
entry = importlib.import_module("phrikit.simulation.entry")

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
_compiles: list[float] = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, duration, **kw: _compiles.append(duration) if event == COMPILE_EVENT else None
)

Q0 = [0.0, 1.0]


def _refused(fn) -> pk.ParameterError:
    """The ParameterError ``fn()`` raises, checking that nothing was compiled first."""
    before = len(_compiles)
    with pytest.raises(pk.ParameterError) as info:
        fn()
    assert len(_compiles) == before, "compiled before refusing"
    return info.value


def test_an_absurd_step_count_is_refused_before_compiling(robot, tracking_reference):
    err = _refused(lambda: pk.simulate(robot, pk.RISE(), tracking_reference, q0=Q0, t_final=1e9))
    assert err.field == "t_final" and err.value == 1e9
    assert f"at most {sim.MAX_STEPS:,} steps" in str(err) and "1,000,000,000,000 steps" in str(err)
    err = _refused(lambda: pk.simulate_batch(robot, pk.RISE(), tracking_reference, q0=[Q0], t_final=1e9))
    assert err.field == "t_final"


@pytest.mark.parametrize("t_final", [1e5, 1e6])
def test_a_record_larger_than_memory_is_refused_before_compiling(robot, tracking_reference, t_final):
    """At 208 bytes a sample, 1e8 samples are 19 GiB: over a quarter of any machine this suite runs on."""
    err = _refused(lambda: pk.simulate(robot, pk.RISE(), tracking_reference, q0=Q0, t_final=t_final))
    assert err.field == "t_final" and err.value == t_final
    msg = str(err)
    need = (round(t_final / 1e-3) + 1) * sim.sample_bytes(2, 2) / 2**30
    assert f"need {need:.3g} GiB" in msg
    assert f"limit of {sim.memory_limit() / 2**30:.3g} GiB" in msg
    assert re.search(r"use t_final <= \S+ s at save_every = 1, or save_every = \d+", msg), msg


def test_a_batch_counts_every_run(robot, tracking_reference, monkeypatch):
    """B runs of 2 s at save_every = 100 (21 samples each) against a limit of 100 samples."""
    monkeypatch.setattr(sim, "memory_limit", lambda: 100 * sim.sample_bytes(2, 2))
    kw = dict(t_final=T_SHORT, save_every=100)
    err = _refused(lambda: pk.simulate_batch(robot, pk.RISE(), tracking_reference, q0=np.tile(Q0, (5, 1)), **kw))
    assert err.field == "t_final" and "for each of the 5 runs" in str(err)
    # 4 runs x 21 samples fit: only the check is exercised here, nothing is run.
    sim._check_memory(T_SHORT, 1e-3, 2000, 100, 2, 2, runs=4)


def test_the_suggested_save_every_fits_and_runs(robot, tracking_reference, monkeypatch):
    """With a limit of 500 samples, a 2 s run must record every 5th step or less often (2000 steps)."""
    monkeypatch.setattr(sim, "memory_limit", lambda: 500 * sim.sample_bytes(2, 2))
    err = _refused(lambda: pk.simulate(robot, pk.RISE(), tracking_reference, q0=Q0, t_final=T_SHORT))
    m = re.search(r"use t_final <= (\S+) s at save_every = 1, or save_every = (\d+) ", str(err))
    assert m, str(err)
    assert float(m.group(1)) == pytest.approx(0.499)  # 499 steps + the final sample = 500 samples
    k = int(m.group(2))
    assert k == 5 and 2000 % k == 0  # 401 samples; save_every = 4 would give 501
    res = pk.simulate(robot, pk.RISE(), tracking_reference, q0=Q0, t_final=T_SHORT, save_every=k)
    assert res.completed and res.t.shape == (2000 // k + 1,)


def test_sample_bytes_is_the_size_of_a_recorded_row(robot, tracking_reference):
    res = pk.simulate(robot, pk.RISE(), tracking_reference, q0=Q0, t_final=T_SHORT, save_every=100)
    row = sum(getattr(res, name).nbytes for name in CHANNELS) // res.t.shape[0]
    assert row == sim.sample_bytes(robot.n_joints, robot.task_dim)


def test_the_program_output_scales_with_the_samples_not_the_steps(robot, tracking_reference):
    """A 1e6 s run (1e9 steps) recorded every 1e6 steps: 1001 samples, traced, not run."""
    system, q0, qdot0, grid = sim.prepare(
        robot, pk.RISE(), tracking_reference, None, Q0, None, 1e6, 1e-3, 0.0, 10**6, 2.0, "raise", 1
    )
    stepper, core = entry.continuous_stepper(system, grid), entry._core_grid(grid)
    out = jax.eval_shape(lambda s, a, b: entry._single(s, None, a, b, *core, 1), stepper, q0, qdot0)
    total = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(out))
    samples = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(out.samples))
    assert samples == 1001 * sim.sample_bytes(2, 2)
    assert total < samples + 10_000  # the final state and flags: a few hundred bytes
