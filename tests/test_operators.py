"""Simulated operators (docs/model.md section 11): the impedance hand, its coupling and the stability map."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

import phrikit as pk
from conftest import DT, ZeroTorque
from phrikit.errors import ParameterError
from phrikit.experiments import load_experiment, parse_experiment, shipped_experiments
from phrikit.experiments.schema import ExperimentFileError
from phrikit.interaction import ImpedanceOperator, Interaction
from phrikit.interaction.operators import MAX_STEP_RATIO, effective_stiffness

X0 = jnp.array([0.3, 0.4])


def _operator(**kw):
    return ImpedanceOperator(pk.Constant(X0), **kw)


# --- the hand alone on a fixed end-effector ---------------------------------------------


def _hand_rk4(op, x_e, state, dt, n):
    """The operator's own equations, integrated by RK4 with the end-effector held at ``x_e``."""
    xdot_e = jnp.zeros_like(x_e)

    def f(s):
        F = op.force(0.0, s, x_e, xdot_e)
        return op.derivative(0.0, s, x_e, xdot_e, F)

    def step(s, _):
        k1 = f(s)
        k2 = f(jax.tree.map(lambda a, b: a + dt / 2 * b, s, k1))
        k3 = f(jax.tree.map(lambda a, b: a + dt / 2 * b, s, k2))
        k4 = f(jax.tree.map(lambda a, b: a + dt * b, s, k3))
        s = jax.tree.map(lambda a, b1, b2, b3, b4: a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4), s, k1, k2, k3, k4)
        return s, op.force(0.0, s, x_e, xdot_e)

    return jax.lax.scan(step, state, None, length=n)


def test_hand_on_a_fixed_end_effector_matches_the_closed_form_and_settles_at_the_series_spring():
    m, D, K, kg, dg = 1.2, 30.0, 800.0, 1.5e4, 120.0
    op = _operator(mass=m, damping=D, stiffness=K, grasp_stiffness=kg, grasp_damping=dg)
    x_e = jnp.array([0.32, 0.37])  # the end-effector, held 2 cm and 3 cm away from the intent
    s0 = op.init(0.0, x_e, jnp.zeros(2))
    n = 400
    _, F = _hand_rk4(op, x_e, s0, DT, n)
    # Independent: the linear ODE m y'' + (D + dg) y' + (K + kg) y = K x_i + kg x_e, solved by NumPy eigenvectors.
    A = np.array([[0.0, 1.0], [-(K + kg) / m, -(D + dg) / m]])
    lam, V = np.linalg.eig(A)
    t = DT * np.arange(1, n + 1)
    for axis in range(2):
        x_star = (K * float(X0[axis]) + kg * float(x_e[axis])) / (K + kg)
        c = np.linalg.solve(V, np.array([float(x_e[axis]) - x_star, 0.0]))
        y = np.real((V[0] * c) @ np.exp(np.outer(lam, t))) + x_star
        yd = np.real((V[1] * c) @ np.exp(np.outer(lam, t)))
        F_ref = kg * (y - float(x_e[axis])) + dg * yd
        np.testing.assert_allclose(np.asarray(F[:, axis]), F_ref, rtol=0, atol=1e-6 * np.max(np.abs(F_ref)))
    # Settled: the operator pushes with the two springs in series, K_eff (x_i - x).
    np.testing.assert_allclose(np.asarray(F[-1]), effective_stiffness(op) * np.asarray(X0 - x_e), rtol=1e-6)
    # The hand pulls the end-effector toward the intent (F_h is the human's force on the end-effector).
    assert np.all(np.sign(np.asarray(F[5])) == np.sign(np.asarray(X0 - x_e)))


# --- coupled to the arm ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def free_arm():
    return pk.TwoLinkArm(g=0.0)


def test_a_passive_operator_on_a_locked_arm_dissipates_and_the_arm_feels_only_the_reference(free_arm):
    """Intent at rest 3 cm away, no actuator torque, no gravity, the arm at rest.

    docs/model.md section 2.1: the actuators cancel the measured force (``tau = U + tau_f``), so the arm stays
    exactly where it is, and the hand's energy (its kinetic energy and both springs') only falls, through
    ``D_h`` and ``d_g``, to the minimum of the two springs in series. A wrong sign in the hand's equations,
    or a force that reached the plant, breaks one of the two.
    """
    q0 = np.array([0.5, 0.9])
    x_e = free_arm.forward_kinematics(jnp.asarray(q0))
    x_i = x_e + jnp.array([0.03, -0.01])
    op = ImpedanceOperator(pk.Constant(x_i), mass=1.0, damping=5.0, stiffness=400.0, grasp_stiffness=1e4,
                           grasp_damping=20.0)
    from phrikit.simulation.integrate import rk4_step
    from phrikit.simulation.system import ClosedLoop

    loop = ClosedLoop(free_arm, ZeroTorque(), pk.JointReference(pk.Constant(q0)), Interaction(operator=op))

    def energy(X):
        x, _ = loop.end_effector(X.q, X.qdot)
        h = X.operator
        return 0.5 * jnp.sum(op.mass * h.xdot_h**2 + op.stiffness * (x_i - h.x_h) ** 2
                             + op.grasp_stiffness * (h.x_h - x) ** 2)

    @jax.jit
    def run():
        X = loop.init(0.0, jnp.asarray(q0), jnp.zeros(2))
        x0, unravel = jax.flatten_util.ravel_pytree(X)

        def step(x, _):
            x_next = rk4_step(loop, unravel, 0.0, x, DT)[0]
            return x_next, (energy(unravel(x_next)), unravel(x_next).q)

        return energy(X), jax.lax.scan(step, x0, None, length=1500)[1]

    E0, (E, q) = run()
    E = np.concatenate([[float(E0)], np.asarray(E)])
    assert np.all(np.asarray(q) == q0)
    K_eff = effective_stiffness(op)
    E_min = 0.5 * float(np.sum(K_eff * np.asarray(x_i - x_e) ** 2))
    assert E[0] == pytest.approx(0.5 * 400.0 * float(jnp.sum((x_i - x_e) ** 2)))
    assert np.all(np.diff(E) <= 1e-12 * E[0])  # non-increasing, to rounding
    assert E[-1] == pytest.approx(E_min, rel=1e-6)


def test_the_result_records_the_operators_force_and_the_arm_follows_the_intent():
    cfg = load_experiment(shipped_experiments()["hri_operator"])
    assert cfg.interaction.operator is not None and cfg.interaction.human_force is None
    # The intent leaves x_d at t = 0.1 s here (the file's offset moved earlier and turned to -x, away from
    # the safety layer's box face 1.2 mm beyond x_d(0) in +x; the run cut to 1.5 s).
    raw = yaml.safe_load(shipped_experiments()["hri_operator"].read_text())
    raw["interaction"]["operator"]["intent_offset"].update(t_start=0.1, t_end=1.1, amplitude=[-0.025, 0.0])
    raw["simulation"].update(t_final=1.5, metrics_window=1.0)
    from phrikit.experiments.runner import build

    b = build(parse_experiment(yaml.safe_dump(raw), "hri_operator_short"))
    c = b.controllers["ARINNSE"]
    # A batch of two like the gain study's below (same structure and grid), so the two share one program.
    batch = pk.simulate_batch(b.robot, [c, c], b.reference, q0=np.tile([0.5, 0.9], (2, 1)), t_final=1.5,
                              interaction=b.interaction, save_every=5, workers=1)
    r = batch.run(0)
    assert r.status == "completed"
    assert np.all(r.F_h[0] == 0.0)  # the hand starts on the end-effector, at its velocity
    k = int(np.argmin(np.abs(r.t - 0.6)))  # the offset's peak, 2.5 cm along -x
    # The admittance yields toward the intent (2.5 cm, plus the start-up dip of about 1.5 mm in -x and the
    # virtual mass's lag behind the hand).
    assert 0.005 < r.x_d[k, 0] - r.x_r[k, 0] < 0.03
    assert np.min(r.F_h[:k, 0]) < -0.1 and np.max(np.abs(r.F_h)) < 10.0  # it pulls toward -x, gently


# --- stability ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stiff_map():
    """The map on a 2 x 2 grid: Md in {1, 10} kg, K_h in {300, 1e4} N/m, 3 s."""
    from phrikit.experiments.operator_study import PAPER_MD, TYPICAL_STIFFNESS, stability_map

    return stability_map([1.0, PAPER_MD], [TYPICAL_STIFFNESS, 1.0e4], t_final=3.0, workers=1)


def test_a_stiff_operator_with_a_small_virtual_mass_is_unstable_and_the_papers_setting_is_stable(stiff_map):
    from phrikit.experiments.operator_study import PAPER_MD, TYPICAL_STIFFNESS

    smap = stiff_map
    # The stiff operator (10 kN/m, a co-contracted arm) on Md = 1 kg throws the arm out.
    assert smap.status[0, 1] != "completed"
    assert smap.is_unstable(1.0, 1.0e4)
    assert not smap.is_unstable(PAPER_MD, TYPICAL_STIFFNESS)
    assert smap.status[1, 0] == "completed" and smap.peak_late[1, 0] < 1.0
    assert "| 10 | s |" in smap.table_markdown()


# --- bad values -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "value"),
    [("mass", 0.0), ("mass", -1.0), ("damping", -1.0), ("stiffness", float("nan")), ("grasp_stiffness", 0.0),
     ("grasp_damping", -5.0), ("stiffness", "300"), ("mass", [1.0, 2.0, 3.0])],
)
def test_bad_operator_values_name_the_parameter(key, value):
    with pytest.raises(ParameterError) as err:
        _operator(**{key: value})
    assert err.value.field == key
    assert len(str(err.value).splitlines()) == 1


def test_bad_intent_and_offset_and_a_scripted_force_beside_an_operator_are_refused():
    with pytest.raises(ParameterError, match=r"^intent"):
        ImpedanceOperator([0.3, 0.4])
    with pytest.raises(ParameterError, match=r"^intent_offset"):
        ImpedanceOperator(pk.Constant(X0), intent_offset=pk.Constant([0.0, 0.0, 0.0]))
    with pytest.raises(ParameterError, match=r"^operator"):
        Interaction(human_force=pk.ConstantPulse([1.0, 0.0], 0.0, 1.0), operator=_operator())
    with pytest.raises(ParameterError, match=r"^operator"):
        Interaction(operator=pk.Constant(X0))


def test_a_grasp_too_stiff_for_the_step_and_the_mujoco_plant_are_refused(robot):
    ref = pk.CartesianAdmittance(pk.paper_hri_path(), 10.0, 10.0, 1.0)
    stiff = Interaction(operator=ImpedanceOperator(pk.paper_hri_path(), grasp_stiffness=2e5))
    assert stiff.operator.step_ratio(DT) > MAX_STEP_RATIO
    with pytest.raises(ParameterError, match=r"^interaction\.operator\.grasp_stiffness = 200000"):
        pk.simulate(robot, pk.ARINNSE(), ref, q0=[0.5, 0.9], t_final=0.01, interaction=stiff)
    # On the digital loop the hand is integrated with the plant, so the plant's sub-step (dt) is checked.
    with pytest.raises(ParameterError, match=r"^interaction\.operator\.grasp_stiffness = 200000"):
        pk.simulate(robot, pk.ARINNSE(), ref, q0=[0.5, 0.9], t_final=0.01, interaction=stiff,
                    digital=pk.DigitalLoop(period=1e-3))
    ok = Interaction(operator=ImpedanceOperator(pk.paper_hri_path()))
    # The MuJoCo plant takes an operator now (tests/test_mujoco_operator.py); the paper's arm has no model file.
    with pytest.raises(ParameterError, match=r"^plant\.model = None.*TwoLinkArm has none"):
        pk.simulate(robot, pk.ARINNSE(), ref, q0=[0.5, 0.9], t_final=0.01, interaction=ok,
                    digital=pk.DigitalLoop(period=1e-3), plant=pk.MujocoPlant())
    wrong_dim = Interaction(operator=ImpedanceOperator(pk.Constant([0.0, 0.0, 0.0])))
    with pytest.raises(ParameterError, match=r"^interaction\.operator"):
        pk.simulate(robot, pk.ARINNSE(), ref, q0=[0.5, 0.9], t_final=0.01, interaction=wrong_dim)


def _file(**operator):
    raw = yaml.safe_load(shipped_experiments()["hri_operator"].read_text())
    raw["interaction"]["operator"].update(operator)
    return raw


@pytest.mark.parametrize(
    ("change", "key"),
    [({"mass": 0.0}, "interaction.operator.mass"), ({"damping": -1.0}, "interaction.operator.damping"),
     ({"stiffness": "stiff"}, "interaction.operator.stiffness"),
     ({"grasp_stiffness": [1e4, 1e4, 1e4]}, "interaction.operator.grasp_stiffness"),
     ({"grasp_damping": True}, "interaction.operator.grasp_damping"),
     ({"type": "spring"}, "interaction.operator.type"), ({"hand": 1.0}, "interaction.operator"),
     ({"intent_offset": {"type": "constant", "level": [0.0, 0.0, 0.0]}}, "interaction.operator.intent_offset")],
)
def test_bad_operator_keys_in_a_file_give_the_one_line_error_naming_the_key(change, key):
    with pytest.raises(ExperimentFileError) as err:
        parse_experiment(yaml.safe_dump(_file(**change)), "bad.yaml")
    message = str(err.value)
    assert len(message.splitlines()) == 1
    assert message.startswith(f"bad.yaml: {key}"), message


def test_a_file_with_both_an_operator_and_a_scripted_force_is_refused():
    raw = _file()
    raw["interaction"]["human_force"] = {"type": "constant_pulse", "amplitude": [0.05, 0.0], "t_start": 1.0,
                                         "t_end": 2.0}
    with pytest.raises(ExperimentFileError, match=r"^bad.yaml: interaction.operator = .*null when human_force"):
        parse_experiment(yaml.safe_dump(raw), "bad.yaml")


def test_operator_study_writes_the_map_and_the_command_refuses_bad_flags(stiff_map, tmp_path):
    from conftest import invoke
    from phrikit.experiments.operator_study import write_stability_map

    png, md = write_stability_map(stiff_map, tmp_path)
    assert png.stat().st_size > 10_000
    assert "| 1 | s | U |" in md.read_text()
    res = invoke("operator-study", "--out", tmp_path, "--grid", 1)
    assert res.exit_code == 2 and "--grid" in res.output
    res = invoke("operator-study", "--out", tmp_path, "--t-final", 1.0)
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == ["error: t_final = 1.0 is invalid: a run at least twice as long as the "
                                               "push's end, >= 2.4 s"]


def test_gain_study_gives_the_safety_indices_of_each_run_and_refuses_bad_gains():
    from phrikit.experiments.operator_study import gain_study

    study = gain_study([1.0], [50.0, 200.0], t_final=1.5, workers=1)
    assert np.all(study.status == "completed")
    # The operator holds the arm: the hand's reaction to the start-up transient falls as ks stiffens tracking.
    assert study.peak_force[0, 1] < study.peak_force[0, 0]
    assert np.all((study.torque_margin > 0) & (study.torque_margin < 1))
    assert np.all(study.t_peak_force < 0.1)
    with pytest.raises(ParameterError, match=r"^kn = "):
        gain_study([0.0], [100.0])
    with pytest.raises(ParameterError, match=r"^torque_limit = "):
        gain_study([1.0], [100.0], torque_limit=[60.0, -1.0])
