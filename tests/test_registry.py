"""A controller is its module plus one registration line (issue #21 item 4).

The toy controller below is defined and registered here, nowhere else; the
test then runs it from an experiment file, in a sweep, in a sandbox session
and in ``RealtimeLoop``, and checks that its ``PARAMETERS`` declaration is
what the file schema, the sandbox's messages and the sweep factors check
against. Runs are 0.1 s long: the cost is the four compilations.
"""

from __future__ import annotations

import json
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.controllers import CONTROLLERS, ControlInfo, Controller, register
from phrikit.errors import ParameterError


class JointSpring(Controller):
    """A joint spring and damper, ``U = -kp e - kd edot`` (no model: the test's toy).

    Parameters
    ----------
    kp : array_like
        Stiffness ``diag(kp)``, > 0, N m/rad.
    kd : float
        Damping, >= 0, N m s/rad.
    n_joints : int
        Number of joints.
    """

    kp: jax.Array
    kd: jax.Array
    _n: int = eqx.field(static=True)
    PARAMETERS: ClassVar = (
        Parameter("kp", "N m/rad", description="stiffness diag(kp)", kind="per_joint", gt=0, ui_max=2000),
        Parameter("kd", "N m s/rad", description="damping", ge=0, ui_max=200),
    )

    def __init__(self, kp=300.0, kd=30.0, *, n_joints: int = 2):
        self.kp = v.vector("kp", kp, n_joints, positive=True)
        self.kd = v.scalar("kd", kd, nonnegative=True)
        self._n = n_joints

    @property
    def n_joints(self) -> int:
        return self._n

    def init(self, t0, measurement, reference):
        return ()

    def __call__(self, t, state, measurement, reference):
        e = measurement.q - reference.q_r
        U = -self.kp * e - self.kd * (measurement.qdot - reference.qdot_r)
        return U, (), ControlInfo(jnp.zeros(()), jnp.zeros(()))


register(JointSpring, "Spring")  # the one line

EXPERIMENT = """\
name: spring_hri
title: the toy controller on the admittance loop
robot: {type: two_link, b1: 3.473, b2: 0.196, b3: 0.242, g: 0.0, l1: 0.26, l2: 0.286}
simulation: {t_final: 0.1, dt: 1.0e-3, metrics_window: 0.1}
initial_state: {q0: [0.5, 0.9], qdot0: [0.0, 0.0]}
reference:
  type: cartesian_admittance
  Md: [10.0, 10.0]
  Cd: [10.0, 10.0]
  Gd: [1.0, 1.0]
  F_d: [0.0, 0.0]
  path: {type: constant, level: [0.2768, 0.4065]}
interaction:
  disturbance: null
  human_force: null
controllers:
  - {type: Spring, kp: KP, kd: 30.0}
"""


@pytest.fixture(scope="module")
def experiment_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("registry") / "spring_hri.yaml"
    path.write_text(EXPERIMENT.replace("KP", "[300.0, 300.0]"))
    return path


def test_registered_controller_runs_from_a_file(experiment_file):
    from phrikit.experiments import load_experiment, run_experiment

    run = run_experiment(load_experiment(experiment_file))
    result = run.results["Spring"]
    assert result.status == "completed"
    assert np.all(np.isfinite(result.U)) and np.any(result.U != 0)


def test_its_declaration_is_the_file_schema(tmp_path):
    from phrikit.experiments import ExperimentFileError, parse_experiment

    with pytest.raises(ExperimentFileError, match=r"controllers\[0\]\.kp\[1\] = -1\.0 is invalid: a number > 0 "
                       r"\(stiffness diag\(kp\), N m/rad\)"):
        parse_experiment(EXPERIMENT.replace("KP", "[300.0, -1.0]"))
    with pytest.raises(ExperimentFileError, match=r"controllers\[0\]\.kp = \[300\.0\] is invalid: a list of "
                       "exactly 2 items"):
        parse_experiment(EXPERIMENT.replace("KP", "[300.0]"))
    with pytest.raises(ExperimentFileError, match="did you mean 'kd'"):
        parse_experiment(EXPERIMENT.replace("KP", "[300.0, 300.0]").replace("kd:", "kdd:"))
    with pytest.raises(ExperimentFileError, match="'ARINNSE', 'PD', 'Spring'"):
        parse_experiment(EXPERIMENT.replace("KP", "[300.0, 300.0]").replace("Spring", "Sprung"))


def test_registered_controller_runs_in_a_sweep(experiment_file, tmp_path):
    from phrikit.experiments import ExperimentFileError
    from phrikit.sweeps import load_sweep, run_sweep

    sweep_file = tmp_path / "spring_sweep.yaml"
    text = f"""\
name: spring_sweep
base: {experiment_file}
factors:
  controllers[Spring].kd: RANGE
design: random
samples: 2
chunk: 2
"""
    sweep_file.write_text(text.replace("RANGE", "{uniform: [10.0, 40.0]}"))
    progress = run_sweep(load_sweep(sweep_file), tmp_path / "out", workers=0)
    assert progress.done == 2 and progress.failed == 0
    # The factor's range is checked against the declared bound when the file is read, before any run.
    sweep_file.write_text(text.replace("RANGE", "{uniform: [-5.0, 40.0]}"))
    with pytest.raises(ExperimentFileError, match=r"factors\.controllers\[Spring\]\.kd = .* is invalid: values "
                       r"within what Spring's kd allows, a number >= 0 \(this factor reaches -5\)"):
        load_sweep(sweep_file)


def test_registered_controller_runs_in_the_sandbox(experiment_file):
    from phrikit.sandbox import messages as msg
    from phrikit.sandbox.server import Recordings, apply
    from phrikit.sandbox.session import SandboxConfig, Session

    config = SandboxConfig.from_experiment(experiment_file)
    assert config.controller == "Spring" and config.gains["Spring"] == {"kp": [300.0, 300.0], "kd": 30.0}
    # A controller the file does not list is offered with its class's defaults.
    assert config.gains["PD"] == {"kp": [400.0, 400.0], "kd": [40.0, 40.0]}
    clock = iter(np.arange(0.0, 10.0, 0.05))
    session = Session(config, clock=lambda: next(clock))
    described = session.config.describe()
    assert "Spring" in described["controllers"] and described["gain_units"]["Spring"]["kp"] == "N m/rad"
    state = session.frame()
    assert state["fault"] == 0 and state["ticks"] == 50
    reply = apply(session, msg.parse(json.dumps({"type": "controller", "name": "Spring",
                                                 "gains": {"kp": [200.0, 250.0], "kd": 20.0}})),
                  Recordings(folder=experiment_file.parent))
    assert reply["config"]["gains"]["Spring"] == {"kp": [200.0, 250.0], "kd": 20.0}
    state = session.frame()
    assert state["fault"] == 0 and np.all(np.isfinite(state["U"]))
    # The page's upper bound is the declared ui_max.
    with pytest.raises(ValueError, match=r"controller\.Spring\.gains\.kd"):
        msg.parse(json.dumps({"type": "controller", "name": "Spring", "gains": {"kp": [1.0, 1.0], "kd": 500.0}}))


def test_registered_controller_runs_in_realtime_loop():
    from phrikit.interaction import JointReference
    from phrikit.robots import TwoLinkArm
    from phrikit.simulation import RealtimeLoop
    from phrikit.trajectories import Constant

    arm = TwoLinkArm(g=0.0)
    loop = RealtimeLoop(arm, CONTROLLERS["Spring"].for_robot(arm, kp=[300.0, 300.0], kd=30.0),
                        JointReference(Constant([0.6, 1.0])), 1e-3)
    q, qd = np.array([0.5, 0.9]), np.zeros(2)
    reset, step = loop.compile(q, qd, np.zeros(2))
    state = reset(0.0, q, qd, np.zeros(2))
    for _ in range(5):
        tau, state, margin, fault = step(state, q, qd, np.zeros(2))
    # Pulled towards the reference: e = -0.1 rad on both joints, kp = 300 N m/rad.
    np.testing.assert_allclose(np.asarray(tau), [30.0, 30.0], rtol=1e-12)
    assert fault == 0 and float(margin) > 0


def test_register_refuses_what_it_cannot_generate_from():
    with pytest.raises(ParameterError, match=r"a subclass of phrikit\.controllers\.Controller"):
        register(dict)
    with pytest.raises(ParameterError, match="a name not taken"):
        register(JointSpring, "PD")
    assert register(JointSpring, "Spring") is JointSpring  # the same class again: nothing changes

    class Misdeclared(JointSpring):
        PARAMETERS: ClassVar = (Parameter("stiffness", "N m/rad", gt=0),)

    with pytest.raises(ParameterError, match=r"names of Misdeclared\.__init__ arguments"):
        register(Misdeclared)
    assert "Misdeclared" not in CONTROLLERS


def test_digital_study_reads_the_integral_from_the_class():
    """The study runs the anti-windup comparison for a controller with ``windup_integral``, whatever its name."""
    from phrikit.experiments import load_experiment, resolve_experiment
    from phrikit.experiments.digital_study import planned_runs
    from phrikit.experiments.schema import Experiment

    class IntegralSpring(JointSpring):
        windup_integral: ClassVar[str] = "integral"  # only the declaration matters to the study's plan

    register(IntegralSpring)
    data = load_experiment(resolve_experiment("digital_loop")).model_dump(mode="json")
    counts = {}
    for kind in ("Spring", "IntegralSpring", "RISE", "SMC"):
        gains = {k: data["controllers"][1][k] for k in ("ks", "beta", "xi", "eta")} if kind == "RISE" else (
            {k: data["controllers"][0][k] for k in ("lam", "beta", "boundary_layer")} if kind == "SMC"
            else {"kp": [300.0, 300.0], "kd": 30.0})
        config = Experiment.model_validate({**data, "controllers": [{"type": kind, **gains}]})
        counts[kind] = planned_runs([config], rates=[100.0], delays=[0])
    assert counts["IntegralSpring"] == counts["RISE"] == counts["Spring"] + 1 == counts["SMC"] + 1
