"""docs/composition.md is true: each refused combination raises its stated line, each "runs" row names real tests.

The refusals are checked here (they raise before anything compiles); the
combinations that run are run by the test files the table names.
"""

import re
from pathlib import Path

import numpy as np
import pytest

import phrikit as pk
from phrikit.errors import ParameterError

ROOT = Path(__file__).resolve().parents[1]
TABLE = (ROOT / "docs" / "composition.md").read_text()


def _rows():
    return [line for line in TABLE.splitlines() if line.startswith("| ") and not line.startswith("| combination")
            and not line.startswith("|---")]


def test_every_row_that_runs_names_test_files_that_exist():
    runs = [r for r in _rows() if "| runs |" in r]
    assert len(runs) >= 7
    for row in runs:
        files = re.findall(r"`(test_\w+\.py)`", row)
        assert files, row
        for name in files:
            assert (ROOT / "tests" / name).exists(), name


def _quoted(fragment_of_row: str) -> str:
    row = next(r for r in _rows() if fragment_of_row in r)
    return re.search(r'refused: "([^"]+)"', row).group(1)


def _refusal(call) -> str:
    with pytest.raises(ParameterError) as err:
        call()
    return str(err.value)


PANDA_Q0 = [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]


@pytest.fixture(scope="module")
def panda():
    arm = pk.franka_panda()
    x0 = np.asarray(arm.forward_kinematics(np.asarray(PANDA_Q0)))
    return arm, pk.CartesianAdmittance(pk.Constant(x0), Md=5, Cd=60, Gd=200)


def test_the_mujoco_plant_on_the_continuous_loop_is_refused_as_stated(panda):
    arm, ref = panda
    msg = _refusal(lambda: pk.simulate(arm, pk.PDGravity(kp=100.0, kd=10.0, model=arm), ref, q0=PANDA_Q0,
                                       t_final=0.01, plant=pk.MujocoPlant()))
    assert _quoted("MuJoCo plant x continuous loop") in msg


def test_the_mujoco_plant_with_the_two_link_arm_is_refused_as_stated():
    msg = _refusal(lambda: pk.simulate(pk.TwoLinkArm(), pk.RISE(), pk.JointReference(pk.paper_tracking_trajectory()),
                                       q0=[0.0, 1.0], t_final=0.01, digital=pk.DigitalLoop(),
                                       plant=pk.MujocoPlant()))
    assert _quoted("MuJoCo plant x the two-link arm") in msg


