"""simulate_batch over the MuJoCo plant: the runs in spawned worker processes, each the same as its single run."""

from __future__ import annotations

import equinox as eqx
import numpy as np
import pytest

import phrikit as pk
from phrikit.digital import DigitalLoop, MujocoPlant
from phrikit.simulation.result import CHANNELS
from test_mujoco_plant import Q0, TWO_LINK


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mjcf") / "two_link.xml"
    path.write_text(TWO_LINK)
    return path


def test_a_mujoco_batch_in_two_processes_is_its_single_runs_bit_for_bit(model_file):
    arm, tracking = pk.TwoLinkArm(), pk.JointReference(pk.paper_tracking_trajectory())
    # The second run's robust gain has the wrong sign: it diverges, and must be reported as its single run is.
    flipped = eqx.tree_at(lambda c: c.ks, pk.RISE(), -pk.RISE().ks - 2)
    controllers = [pk.RISE(), flipped]
    q0 = np.array([Q0, [0.1, 1.2]])
    kw = dict(t_final=0.5, digital=DigitalLoop(), save_every=1, plant=MujocoPlant(model_file))
    batch = pk.simulate_batch(arm, controllers, tracking, q0=q0, keys=[3, 4], workers=2, **kw)
    assert list(batch.status) == ["completed", "diverged"]
    for i, ctrl in enumerate(controllers):
        single = pk.simulate(arm, ctrl, tracking, q0=q0[i], key=3 + i, on_failure="ignore", **kw)
        run = batch.run(i)
        assert run.status == single.status and run.message == single.message
        for name in (*CHANNELS, "F_env"):
            assert np.array_equal(getattr(run, name), getattr(single, name)), name
    # The online metrics are the JAX batch's: every period's error, here over the recorded (every) sample.
    good = batch.run(0)
    assert np.all(np.isnan(batch.metrics["max_e"][1]))
    np.testing.assert_allclose(batch.metrics["max_e"][0], np.max(np.abs(good.error[:-1]), axis=0), rtol=1e-12)
