"""simulate_batch(): a vmap batch equals the same runs done one by one.

Batches over initial states, over controllers with different gains and over
plants; the online (full-resolution) metrics equal performance_indices of the
single run; a diverging member does not stop the batch; decimated series
match the single run's samples.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np
import pytest

import phrikit as pk
from conftest import DT, T_SHORT, assert_results_close
from phrikit.errors import ParameterError
from phrikit.simulation import CHANNELS

Q0S = np.array([[0.0, 1.0], [0.1, 0.9], [-0.2, 1.2], [0.3, 0.5]])
METRIC_KEYS = ("E2a_e", "Ema", "E2a_U", "max_e", "max_U")


@pytest.fixture(scope="module")
def q0_batch(robot, tracking_reference):
    batch = pk.simulate_batch(robot, pk.ARINNSE(), tracking_reference, q0=Q0S, t_final=T_SHORT, save_every=1)
    singles = [pk.simulate(robot, pk.ARINNSE(), tracking_reference, q0=q, t_final=T_SHORT) for q in Q0S]
    return batch, singles


def test_batch_over_initial_states_equals_single_runs(q0_batch):
    batch, singles = q0_batch
    assert len(batch) == len(Q0S) and batch.n_completed == len(Q0S)
    np.testing.assert_allclose(batch.t, singles[0].t, rtol=1e-15, atol=1e-15)
    for i, single in enumerate(singles):
        assert batch.status[i] == "completed"
        for name in CHANNELS:
            assert batch.series[name][i].shape == getattr(single, name).shape, name
        # vmap and a single run fuse differently in XLA: equal to the last few bits.
        assert_results_close(batch.run(i), single, rtol=1e-12)
        np.testing.assert_allclose(batch.final_q[i], single.q[-1], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(batch.final_qdot[i], single.qdot[-1], rtol=1e-12, atol=1e-14)
    # The runs really differ from each other.
    assert not np.allclose(singles[0].q, singles[1].q)


def test_batch_online_metrics_equal_performance_indices(q0_batch):
    """Online accumulators (trapezoid on the full grid) vs performance_indices on the saved run."""
    batch, singles = q0_batch
    for i, single in enumerate(singles):
        idx = pk.performance_indices(single)
        for j in range(2):
            for key in METRIC_KEYS:
                np.testing.assert_allclose(
                    batch.metrics[key][i, j], idx[f"joint{j + 1}"][key], rtol=1e-10, err_msg=f"run {i} {key} joint {j}"
                )


def test_batch_over_controller_gains_and_plants_equals_single_runs(robot, tracking_reference):
    """Lists of controllers (different gains) and of plants (different b1) are stacked run by run."""
    gains = [(20.0, 20.0), (10.0, 30.0), (40.0, 10.0), (5.0, 5.0)]
    ctrls = [pk.ARINNSE(ks=ks, xi=xi) for ks, xi in gains]
    plants = [pk.TwoLinkArm(b1=b1) for b1 in (3.473, 3.473, 4.0, 5.0)]
    q0 = np.tile([0.0, 1.0], (len(ctrls), 1))
    batch = pk.simulate_batch(plants, ctrls, tracking_reference, q0=q0, t_final=T_SHORT, save_every=1)
    singles = [
        pk.simulate(plant, c, tracking_reference, q0=[0.0, 1.0], t_final=T_SHORT)
        for plant, c in zip(plants, ctrls, strict=True)
    ]
    for i, single in enumerate(singles):
        assert_results_close(batch.run(i), single, rtol=1e-12)
    # Runs 0 and 1 share the plant and differ in gains only.
    assert not np.allclose(singles[0].U, singles[1].U)


def test_diverging_member_does_not_stop_the_batch(robot, tracking_reference):
    good = pk.ARINNSE()
    bad = eqx.tree_at(lambda c: c.ks, good, -good.ks - 2)
    ctrls = [good, bad, good, good]
    q0 = np.tile([0.0, 1.0], (4, 1))
    # A list of (equal) plants, so this reuses the compilation of the test above.
    batch = pk.simulate_batch([robot] * 4, ctrls, tracking_reference, q0=q0, t_final=T_SHORT, save_every=1)
    assert list(batch.status) == ["completed", "diverged", "completed", "completed"]
    assert batch.n_completed == 3
    assert "non-finite" in batch.messages[1] and batch.messages[0] == "completed"
    for key in METRIC_KEYS:
        assert np.all(np.isnan(batch.metrics[key][1])), key
        assert np.all(np.isfinite(batch.metrics[key][[0, 2, 3]])), key
    cut = batch.run(1)
    assert cut.status == "diverged" and cut.t[-1] < T_SHORT
    for name in ("t", *CHANNELS):
        assert np.all(np.isfinite(getattr(cut, name))), name
    single = pk.simulate(robot, bad, tracking_reference, q0=[0.0, 1.0], t_final=T_SHORT, on_failure="ignore")
    assert cut.t.shape == single.t.shape and cut.message == single.message
    assert_results_close(batch.run(0), batch.run(2), rtol=0.0)


def test_default_decimation_saves_every_tenth_of_a_second(robot, tracking_reference, q0_batch):
    batch_full, singles = q0_batch
    batch = pk.simulate_batch(robot, pk.ARINNSE(), tracking_reference, q0=Q0S, t_final=T_SHORT)
    np.testing.assert_allclose(np.diff(batch.t), 0.1, rtol=1e-9)
    np.testing.assert_allclose(batch.t[-1], T_SHORT)
    step = round(0.1 / DT)
    for i, single in enumerate(singles):
        for name in CHANNELS:
            x, y = batch.series[name][i], getattr(single, name)[::step]
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * max(np.max(np.abs(y)), 1e-300), err_msg=name)
    # Metrics stay at full resolution whatever is saved.
    for key in METRIC_KEYS:
        np.testing.assert_allclose(batch.metrics[key], batch_full.metrics[key], rtol=1e-12)


def test_batch_rejects_bad_input(robot, tracking_reference):
    with pytest.raises(ParameterError, match=r"^q0 = .*shape \(2,\)"):
        pk.simulate_batch(robot, pk.ARINNSE(), tracking_reference, q0=[0.0, 1.0], t_final=T_SHORT)
    with pytest.raises(ParameterError, match=r"^controller = <sequence of 2> is invalid: .* sequence of B = 4"):
        pk.simulate_batch(robot, [pk.ARINNSE()] * 2, tracking_reference, q0=Q0S, t_final=T_SHORT)
    with pytest.raises(ParameterError, match=r"^q0 = <array of shape \(4, 2\) with NaN or inf> is invalid"):
        pk.simulate_batch(robot, pk.ARINNSE(), tracking_reference, q0=np.where(Q0S == 0.5, np.nan, Q0S),
                          t_final=T_SHORT)
    with pytest.raises(ParameterError, match=r"^q0 = .* is invalid: .*not a string or a boolean"):
        pk.simulate_batch(robot, pk.ARINNSE(), tracking_reference, q0=[[True, False]] * 4, t_final=T_SHORT)
    with pytest.raises(ParameterError, match=r"^qdot0 = .* is invalid: .*not a string or a boolean"):
        pk.simulate_batch(robot, pk.ARINNSE(), tracking_reference, q0=Q0S, qdot0=[["0", "0"]] * 4, t_final=T_SHORT)
    # The default grid network stores its centres as (9, 1), a general one as (9, 12): not stackable.
    general = pk.RBFNetwork(np.random.default_rng(0).normal(size=(9, 12)), 3.0, np.ones(12))
    mixed = [pk.ARINNSE(), pk.ARINNSE(network=general)] * 2
    with pytest.raises(ParameterError, match=r"^controller = <sequence of differing objects> .* one kind and shape"):
        pk.simulate_batch(robot, mixed, tracking_reference, q0=Q0S, t_final=T_SHORT)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ParameterError, match=rf"^workers = {bad} is invalid: an integer >= 1"):
            pk.simulate_batch(robot, pk.ARINNSE(), tracking_reference, q0=Q0S, t_final=T_SHORT, workers=bad)


def test_chunking_does_not_change_the_batch(robot, tracking_reference):
    """workers=3 runs 4 runs as 3 chunks of 2 (two padded slots); results match a single chunk."""
    gains = [pk.ARINNSE(ks=k) for k in (15.0, 20.0, 25.0, 30.0)]  # a batched controller is sliced per chunk too
    one = pk.simulate_batch(robot, gains, tracking_reference, q0=Q0S, t_final=T_SHORT, save_every=1, workers=1)
    three = pk.simulate_batch(robot, gains, tracking_reference, q0=Q0S, t_final=T_SHORT, save_every=1, workers=3)
    assert list(three.status) == ["completed"] * 4
    for name in CHANNELS:
        np.testing.assert_allclose(three.series[name], one.series[name], rtol=1e-12, atol=1e-14, err_msg=name)
    for key in METRIC_KEYS:
        np.testing.assert_allclose(three.metrics[key], one.metrics[key], rtol=1e-12, atol=1e-14, err_msg=key)
    # Each run kept its own gain: run 0 (ks = 15) is not run 3 (ks = 30).
    assert not np.allclose(three.series["U"][0], three.series["U"][3])


def test_batch_run_index_out_of_range(q0_batch):
    batch, _ = q0_batch
    with pytest.raises(ParameterError, match=r"^i = 4 is invalid"):
        batch.run(len(batch))
