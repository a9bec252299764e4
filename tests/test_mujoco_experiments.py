"""The ``plant:`` section of experiment files: the MuJoCo plant (contact planes) for run, sweep and audit."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from conftest import invoke
from phrikit.experiments import load_experiment, run_experiment
from phrikit.experiments.schema import ExperimentFileError
from phrikit.simulation.result import DigitalResult, SimulationResult
from test_mujoco_plant import TWO_LINK

#: The two-link file's arm pressed onto a table 0.6 m up: its tip (1.54, 0.84) at q0 would go to z = 0.35 m.
EXPERIMENT = """\
name: table
title: "the two-link arm file pressed onto a table"
robot: {type: mjcf, file: two_link.xml, end_effector: tcp, torque_limit: [200.0, 200.0], velocity_limit: [5.0, 5.0]}
simulation: {t_final: 0.2, dt: 1.0e-3, metrics_window: 0.2}
initial_state: {q0: [0.0, 1.0], qdot0: [0.0, 0.0]}
reference: {type: joint, trajectory: {type: constant, level: [-0.3, 1.0]}}
interaction: {disturbance: null, human_force: null}
controllers: [{type: PD, name: PD, kp: [400.0, 400.0], kd: [40.0, 40.0]}]
implementation: {mode: digital, seed: 0, period: 1.0e-3}
plant:
  type: mujoco
  contact_radius: 0.01
  contact: [{point: [0.0, 0.0, 0.6], normal: [0.0, 0.0, 1.0], stiffness: 1.0e4, damping: 100.0}]
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("mujoco-experiment")
    (path / "two_link.xml").write_text(TWO_LINK)
    (path / "table.yaml").write_text(EXPERIMENT)
    return path


def _variant(folder, old: str, new: str):
    path = folder / "variant.yaml"
    path.write_text(EXPERIMENT.replace(old, new))
    return path


def test_a_table_in_the_file_stops_the_arm_and_the_result_carries_its_force(folder, tmp_path):
    run = run_experiment(load_experiment(folder / "table.yaml"))
    res = run.results["PD"]
    assert res.completed and res.info["plant"]["kind"] == "mujoco"
    assert res.x[-1, 2] > 0.6 and res.F_env[-1, 2] > 1.0  # held above the table, which pushes up
    assert np.all(res.F_env[0] == 0.0)
    loaded = SimulationResult.load(res.save(tmp_path / "table"))
    assert isinstance(loaded, DigitalResult) and np.array_equal(loaded.F_env, res.F_env)
    # The JAX plant has no environment: its results carry a zero contact force.
    plain = SimulationResult(**{f.name: getattr(res, f.name) for f in dataclasses.fields(SimulationResult)})
    assert plain.F_env.shape == (len(res.t), 3) and not np.any(plain.F_env)


@pytest.mark.parametrize(("old", "new", "field"), [
    ("type: mujoco", "type: bullet", "plant.type"),
    ("contact_radius: 0.01", "contact_radius: 0.0", "plant.contact_radius"),
    ("normal: [0.0, 0.0, 1.0]", "normal: [0.0, 0.0, 0.0]", "plant.contact[0].normal"),
    ("stiffness: 1.0e4", "stiffness: -1.0", "plant.contact[0].stiffness"),
    ("damping: 100.0}", "damping: 100.0, friction: 1.0}", "plant.contact[0].friction"),
    ("contact_radius: 0.01", "contact_radius: 0.01\n  model: missing.xml", "plant.model"),
    ("contact_radius: 0.01", "contact_radius: 0.01\n  end_effector: hand", "plant.end_effector"),
    ("implementation: {mode: digital, seed: 0, period: 1.0e-3}\n", "", "plant.type"),
])
def test_a_bad_plant_section_is_one_line_naming_its_key(folder, old, new, field):
    with pytest.raises(ExperimentFileError) as info:
        load_experiment(_variant(folder, old, new))
    message = str(info.value)
    assert "\n" not in message and f": {field} = " in message, message


def test_the_mujoco_plant_without_a_digital_loop_says_why(folder):
    with pytest.raises(ExperimentFileError) as info:
        load_experiment(_variant(folder, "implementation: {mode: digital, seed: 0, period: 1.0e-3}\n", ""))
    assert "runs the controller as a digital loop" in str(info.value)


def test_a_shipped_arms_name_is_its_file(folder):
    from phrikit.experiments.schema import MujocoPlantConfig
    from phrikit.robots import model_path

    assert MujocoPlantConfig(type="mujoco", model="ur5e").model == str(model_path("ur5e"))


SWEEP = """\
name: table_sweep
base: table.yaml
controllers: [PD]
factors:
  plant.contact[0].stiffness: {relative: 50}
design: random
samples: 2
chunk: 2
seed: 1
"""


@pytest.mark.parametrize("command", ["run", "sweep", "audit"])
def test_run_sweep_and_audit_use_the_contact(folder, tmp_path, command):
    if command == "sweep":
        (folder / "sweep.yaml").write_text(SWEEP)
        result = invoke("sweep", folder / "sweep.yaml", "--out", tmp_path, "--workers", "0")
    else:
        result = invoke(command, folder / "table.yaml", "--out", tmp_path, *(["--no-figures"] * (command == "run")))
    assert result.exit_code == 0, result.output
    if command == "run":
        status = json.loads((tmp_path / "results.json").read_text())["status"]["PD"]
        assert status["status"] == "completed"
    elif command == "audit":
        assert json.loads((tmp_path / "audit.json").read_text())["runs"]["PD"]["status"] == "completed"
