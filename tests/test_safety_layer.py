"""The safety layer (phrikit.safety.layer, docs/model.md section 12).

A batch of random pushes toward the workspace box and the joint limits must
keep every barrier ``h >= 0`` at every recorded sample and the speed, power
and kinetic-energy limits to within the stated integration bound; the
reference must stay continuous when a limit engages or releases; the exact
active-set QP must agree with an independent solver and with the closed-form
projection; bad values give one line naming the key.
"""

from __future__ import annotations

import re

import jax
import numpy as np
import pytest
from scipy.optimize import minimize

import phrikit as pk
from phrikit.errors import ParameterError
from phrikit.experiments import ExperimentFileError, build, parse_experiment, resolve_experiment
from phrikit.safety import SafetyLayer, constraint_time, safety_indices
from phrikit.safety.layer import project

Q0 = np.array([0.5, 0.9])
SAVE = 4
N_PUSHES = 1000
T = 0.4
#: Limits: a box of +-1 cm and joints of +-0.03 rad around the start, 0.05 m/s, 0.5 W, 10 mJ (the
#: arm's effective mass is 2.5-44 kg here, so each of the three binds in some direction); pushes of
#: 5-20 N on a 1 kg virtual mass would leave every one of them within 0.1 s.
BOX, JOINT = 0.01, 0.03
SPEED, POWER, ENERGY = 0.05, 0.5, 0.01
ALPHA_V = 20.0
#: The stated integration bound of a velocity-type limit (docs/model.md section 12.2): the barrier
#: decays as exp(-alpha_v t) between changes of the active set, which RK4 at dt = 1e-3 follows to
#: about 1e-9 of the limit; a change of active set costs O(dt^2) of it once. The pushes are
#: constant (dF_h/dt = 0 inside; they start from rest and end at F_h = 0), so the power needs no
#: allowance for a changing force (docs/model.md section 12.2).
REL_BOUND = 1e-6
#: Barrier bound of the position-type limits: h >= -H_TOL (m or rad), integration error only.
H_TOL = 1e-9
GROUPS = ("speed", "power", "energy", "joint_position", "box")


def _x0(robot):
    return np.asarray(robot.forward_kinematics(Q0))


def _layer(robot):
    x0 = _x0(robot)
    return SafetyLayer(
        speed_limit=SPEED, power_limit=POWER, energy_limit=ENERGY, box_lower=x0 - BOX, box_upper=x0 + BOX,
        joint_position_lower=Q0 - JOINT, joint_position_upper=Q0 + JOINT, alpha_velocity=ALPHA_V,
    )


def _jacobian(q, l1=0.26, l2=0.286):
    """The two-link arm's Jacobian written out, (..., 2, 2)."""
    s1, c1 = np.sin(q[..., 0]), np.cos(q[..., 0])
    s12, c12 = np.sin(q[..., 0] + q[..., 1]), np.cos(q[..., 0] + q[..., 1])
    return np.stack([np.stack([-l1 * s1 - l2 * s12, -l2 * s12], -1),
                     np.stack([l1 * c1 + l2 * c12, l2 * c12], -1)], -2)


@pytest.fixture(scope="module")
def batch(robot):
    """Constant pushes of random direction, size (5-20 N), start and length into every limit, and their release."""
    rng = np.random.default_rng(12)
    angle = rng.uniform(0, 2 * np.pi, N_PUSHES)
    amp = rng.uniform(5.0, 20.0, N_PUSHES)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
    start = rng.uniform(0.0, 0.1, N_PUSHES)
    end = start + rng.uniform(0.15, 0.3, N_PUSHES)
    inter = [pk.Interaction(human_force=pk.ConstantPulse(a, s, e)) for a, s, e in zip(amp, start, end, strict=True)]
    adm = pk.CartesianAdmittance(pk.Constant(_x0(robot)), 1.0, 2.0, 1.0, shapers=[_layer(robot)])
    return pk.simulate_batch(robot, pk.SMC(boundary_layer=0.05), adm, q0=np.tile(Q0, (N_PUSHES, 1)), t_final=T,
                             interaction=inter, save_every=SAVE)


def _outer(b, name):
    return b.series["outer." + name]


def _xdot_r(b):
    return np.einsum("btij,btj->bti", _jacobian(b.series["q_r"]), b.series["qdot_r"])


def test_barrier_keeps_box_and_joint_limits_over_random_pushes(robot, batch):
    assert all(s == "completed" for s in batch.status)
    x0 = _x0(robot)
    x_r, q_r = batch.series["x_r"], batch.series["q_r"]
    h_box = np.minimum(x_r - (x0 - BOX), (x0 + BOX) - x_r)
    h_joint = np.minimum(q_r - (Q0 - JOINT), (Q0 + JOINT) - q_r)
    assert h_box.min() >= -H_TOL, f"x_r leaves the box by {-h_box.min():.3g} m"
    assert h_joint.min() >= -H_TOL, f"q_r leaves its range by {-h_joint.min():.3g} rad"
    # The pushes are adversarial: in most runs a barrier row acts, and no row had to be given up.
    acted = np.maximum(_outer(batch, "safety_active_box"), _outer(batch, "safety_active_joint_position"))
    assert np.mean(acted.max(axis=1)) > 0.9, f"a barrier acts in only {np.mean(acted.max(axis=1)):.0%} of the runs"
    assert np.all(_outer(batch, "safety_fallback") == 0)


def test_velocity_limits_hold_to_the_integration_bound(batch):
    xdot_r = _xdot_r(batch)
    speed = np.linalg.norm(xdot_r, axis=-1)
    assert speed.max() <= SPEED * (1 + REL_BOUND), f"speed {speed.max():.9g} m/s > {SPEED}"
    power = np.abs(np.einsum("bti,bti->bt", batch.series["F_h"], xdot_r))
    assert power.max() <= POWER * (1 + REL_BOUND), f"power {power.max():.9g} W > {POWER}"
    # Kinetic energy with the effective mass along the motion: the layer's own barrier value.
    assert _outer(batch, "safety_h_energy").min() >= -ENERGY * REL_BOUND
    for group in GROUPS:
        assert _outer(batch, f"safety_active_{group}").max() == 1, f"{group} never engages"
    assert _outer(batch, "safety_factor").min() < 0.5  # OpenPHRI would have scaled the velocity down


def test_no_jump_in_the_reference_when_limits_engage_and_release(batch):
    dt = float(batch.t[1] - batch.t[0])
    active = np.stack([_outer(batch, f"safety_active_{g}") for g in GROUPS])
    switches = np.diff(active, axis=-1)
    assert np.any(switches > 0) and np.any(switches < 0), "no limit engages and releases"
    # Between samples dt apart x_r moves at most |xdot_r| dt and xdot_r at most a_max dt, a_max the
    # largest acceleration the law (20 N / 1 kg + 2 N s/m * 0.05 m/s + 1 N/m * 0.02 m) and the barriers
    # (20/s * 0.05 m/s + 100/s^2 * 0.02 m) ask for: below 24 m/s^2. A velocity clipped onto a limit
    # would jump by about 0.1 m/s between two samples.
    step_x = np.linalg.norm(np.diff(batch.series["x_r"], axis=1), axis=-1)
    assert step_x.max() <= SPEED * dt * (1 + 1e-6)
    step_v = np.linalg.norm(np.diff(_xdot_r(batch), axis=1), axis=-1)
    assert step_v.max() <= 24.0 * dt, f"xdot_r jumps by {step_v.max():.3g} m/s in {dt:g} s"


def test_time_on_each_constraint_is_in_the_indices(robot, batch):
    run = batch.run(0)
    times = constraint_time(run)
    dt = float(run.t[1] - run.t[0])
    assert times["box"] == pytest.approx(dt * np.sum(run.outer["safety_active_box"][:-1]), rel=1e-12, abs=1e-15)
    assert set(times) == set(GROUPS)
    assert safety_indices(run, robot).time_on_constraint == times
    assert 0 < max(times.values()) < T


# --- the QP ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def solve():
    return jax.jit(project)



def _independent(a0, G, b):
    res = minimize(lambda a: np.sum((a - a0) ** 2), a0, jac=lambda a: 2 * (a - a0), method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda a: b - G @ a, "jac": lambda a: -G}],
                   options={"ftol": 1e-14, "maxiter": 200})
    return res.x


@pytest.mark.parametrize("m", [2, 3])
def test_active_set_qp_equals_an_independent_solver(solve, m):
    rng = np.random.default_rng(m)
    worst = 0.0
    several = 0
    for _ in range(40):
        G = rng.normal(size=(6, m))
        b = rng.uniform(0.0, 1.0, 6)  # a = 0 is feasible, so the rows never conflict
        a0 = rng.normal(size=m) * 3
        a, active, flag = solve(a0, G, b)
        worst = max(worst, float(np.max(np.abs(np.asarray(a) - _independent(a0, G, b)))))
        assert flag == 0
        several += int(np.sum(active) >= 2)
    assert worst < 1e-6, f"differs from SLSQP by {worst:.3g}"
    assert several > 5


def test_closed_form_where_one_row_is_active(solve):
    rng = np.random.default_rng(0)
    for _ in range(20):
        G = rng.normal(size=(6, 2))
        b = np.array([-1.0, 50.0, 50.0, 50.0, 50.0, 50.0])  # only the first row can be active
        a0 = rng.normal(size=2)
        a, active, _ = solve(a0, G, b)
        g = G[0]
        closed = a0 - max(0.0, g @ a0 - b[0]) * g / (g @ g)
        np.testing.assert_allclose(a, closed, atol=1e-12)
        assert list(np.asarray(active)) == [g @ a0 > b[0]] + [False] * 5


def test_conflicting_rows_fall_back_and_say_so(solve):
    G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
    b = np.array([-1.0, -1.0, 5.0, 5.0, 5.0, 5.0])
    # Rows 0 and 1 ask a_x <= -1 and a_x >= 1: the soft row 0 is dropped, the hard rows kept.
    soft_first = np.array([False] + [True] * 5)
    a, active, flag = solve(np.zeros(2), G, b, soft_first, np.zeros(2))
    np.testing.assert_allclose(a, [1.0, 0.0], atol=1e-12)
    assert flag == 1 and not active[0]
    a, _, flag = solve(np.zeros(2), G, b, np.ones(6, dtype=bool), -np.ones(2))
    assert flag == 2
    np.testing.assert_allclose(a, [-1.0, -1.0])


# --- parameters ----------------------------------------------------------------------


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"speed_limit": -1.0}, "speed_limit"),
    ({"power_limit": 0.0}, "power_limit"),
    ({"energy_limit": "1"}, "energy_limit"),
    ({"payload": -0.5}, "payload"),
    ({"joint_velocity_limit": [1.0, -1.0]}, "joint_velocity_limit"),
    ({"box_lower": [0.0, 0.0], "box_upper": [1.0, -1.0]}, "box_upper"),
    ({"joint_position_lower": [0.0, 0.0], "joint_position_upper": [1.0]}, "joint_position_upper"),
    ({"use_arm_limits": 1}, "use_arm_limits"),
    ({"alpha_velocity": 0.0}, "alpha_velocity"),
    ({"alpha1": float("nan")}, "alpha1"),
    ({"alpha2": -3.0}, "alpha2"),
])
def test_bad_values_name_the_parameter(kwargs, field):
    with pytest.raises(ParameterError, match="^" + re.escape(field) + " "):
        SafetyLayer(**kwargs)


def test_box_of_the_wrong_length_is_refused(robot):
    adm = pk.CartesianAdmittance(pk.Constant(_x0(robot)), 1.0, 2.0, 1.0, shapers=[SafetyLayer(box_lower=[0, 0, 0])])
    with pytest.raises(ParameterError, match=r"^safety\.box_lower "):
        adm.check(robot)


HRI_TEXT = resolve_experiment("paper_hri").read_text()
SAFETY = "  path:  "


@pytest.mark.parametrize(("section", "expected"), [
    ("    speed_limit: -0.1\n", ["reference.safety.speed_limit = -0.1", "> 0"]),
    ("    speedlimit: 0.1\n", ["reference.safety.speedlimit", "did you mean 'speed_limit'?"]),
    ("    use_arm_limits: 1\n", ["reference.safety.use_arm_limits"]),
])
def test_bad_file_values_name_the_key(section, expected):
    text = HRI_TEXT.replace(SAFETY, "  safety:\n" + section + SAFETY, 1)
    with pytest.raises(ExperimentFileError) as info:
        parse_experiment(text, "safe.yaml")
    message = str(info.value)
    assert "\n" not in message
    for part in expected:
        assert part in message, message


def test_file_section_builds_the_layer():
    text = HRI_TEXT.replace(SAFETY, "  safety:\n    speed_limit: 0.01\n    box_upper: [0.3, 0.5]\n" + SAFETY, 1)
    built = build(parse_experiment(text, "safe.yaml"))
    (layer,) = built.reference.shapers
    assert isinstance(layer, SafetyLayer) and float(layer.speed_limit) == 0.01
    assert layer.box_lower is None and np.asarray(layer.box_upper).tolist() == [0.3, 0.5]


def test_the_digital_loop_runs_the_layer(robot):
    from phrikit.digital import DigitalLoop

    x0 = _x0(robot)
    adm = pk.CartesianAdmittance(pk.Constant(x0), 1.0, 2.0, 1.0,
                                 shapers=[SafetyLayer(speed_limit=SPEED, box_upper=x0 + BOX)])
    inter = pk.Interaction(human_force=pk.ConstantPulse([10.0, 0.0], 0.05, 0.3))
    res = pk.simulate(robot, pk.SMC(boundary_layer=0.05), adm, q0=Q0, t_final=0.4, interaction=inter,
                      digital=DigitalLoop(period=1e-3))
    assert res.outer["safety_active_box"].max() == 1
    assert np.max(res.x_r[:, 0] - (x0[0] + BOX)) <= H_TOL
