"""phrikit tune: gradients through the closed loop, a known optimum, constraints, resume, bad files
(docs/tuning.md).

Every test shares one tuning problem (PD on the paper's two-link arm, its damping tuned over 0.4 s, four
scenarios of the inertia b1, a scripted 5 N push from 0.1 s to 0.3 s, a torque limit, the ISO margin and the
stability oracle's margin as constraints that do not bind at these numbers), so the value and gradient
programs compile once for the file: the constraints' numbers are traced, so a file that makes them bind runs
the same programs.
"""

from __future__ import annotations

import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import assert_clean_failure, invoke
from phrikit._math import sign, sign_surrogate
from phrikit.errors import ParameterError
from phrikit.experiments.schema import ExperimentFileError
from phrikit.tuning import parse_tuning
from phrikit.tuning.objective import problem
from phrikit.tuning.runner import Interrupted, run_tuning

REGIONS = "hands_fingers, chest"  # the ISO margin's body regions
W_U = 0.01  # the objective: sum_j E2a[e]_j + W_U sum_j E2a[U]_j, mean over scenarios

FILE = f"""
name: tune_pd
base: paper_tracking
controllers: [{{type: PD, name: PD, kp: [100.0, 100.0], kd: [20.0, 20.0]}}]
set:
  simulation.t_final: 0.4
  simulation.metrics_window: 0.4
  interaction.human_force: {{type: half_sine_pulse, amplitude: [5.0, 0.0], t_start: 0.1, t_end: 0.3}}
parameters:
  controllers[PD].kd: {{bounds: [1.0, 400.0]}}
objective:
  terms: [{{metric: E2a_e}}, {{metric: E2a_U, weight: {W_U}}}]
scenarios:
  factors: {{robot.b1: {{relative: 20}}}}
  samples: 4
held_out: {{samples: 4, seed: 1}}
constraints:
  torque_limit: {{limit: 1000.0, margin: 0.0}}
  iso: {{margin: 0.0, regions: [{REGIONS}]}}
  stability: {{margin: -1000.0, weight: 1.0, settle: 0.0}}
learning_rate: 0.2
batch: 2
"""


@pytest.fixture(scope="module")
def tuning():
    return parse_tuning(FILE)


@pytest.fixture(scope="module")
def train(tuning):
    ks = tuning.parameters_of("PD")
    return problem(tuning, "PD", tuning.train, ks, np.array([tuning.start("PD", tuning.paths[k]) for k in ks]))


def test_gradient_agrees_with_central_differences(train):
    assert train.mode == "forward"  # one parameter: gradient auto takes jax.jacfwd
    for kd in (20.0, 90.0):
        f, g, failed = train.gradient(np.array([kd]))
        h = 1e-4 * kd
        fp, fm = train.values(np.array([[kd + h], [kd - h]]))[0]
        assert failed == 0
        assert f == pytest.approx(train.values(np.array([[kd]]))[0][0], rel=1e-13)  # forward is the true law
        assert g[0] == pytest.approx((fp - fm) / (2 * h), rel=1e-5)


def test_a_diverged_scenario_costs_the_penalty_never_nan(train):
    """kd = 1e9 N m s/rad makes RK4 at 1 ms unstable (outside the bounds: Problem takes any value)."""
    obj, costs, metrics = train.values(np.array([[1e9], [20.0]]))
    assert metrics["failed"][0].all() and not metrics["failed"][1].any()
    assert np.all(costs[0] == 1000.0) and obj[0] == 1000.0  # failure_penalty's default
    f, g, failed = train.gradient(np.array([1e9]))
    assert (f, failed) == (1000.0, 4)
    assert np.all(g == 0.0)


@pytest.fixture(scope="module")
def batch_cost(tuning):
    """The objective at dampings by simulate_batch (4 runs each, one compiled program): ``J(kds) -> (cost, result)``,
    every step recorded."""
    import phrikit as pk
    from phrikit.experiments.runner import build
    from phrikit.experiments.schema import Experiment

    base = [build(Experiment.model_validate(tuning.train.experiment("PD", r))) for r in tuning.train.values()]

    def J(kds):
        ctrl = [pk.PDGravity(kp=100.0, kd=kd, model=b.robot) for kd in kds for b in base]
        res = pk.simulate_batch([b.robot for _ in kds for b in base], ctrl, base[0].reference,
                                q0=np.tile([0.0, 1.0], (len(ctrl), 1)), t_final=0.4, metrics_window=0.4, workers=1,
                                interaction=base[0].interaction, save_every=1)
        cost = res.metrics["E2a_e"].sum(1) + W_U * res.metrics["E2a_U"].sum(1)
        return cost.reshape(len(kds), len(base)).mean(1), res

    return J


@pytest.fixture(scope="module")
def recorded(train, batch_cost):
    """Nine dampings' runs by simulate_batch (every step recorded), and the objective of two of them:
    ``(kds, batch cost, batch result, objective, objective's metrics)``, ``kds[[2, 7]]`` the two."""
    kds = np.linspace(10.0, 170.0, 9)
    cost, res = batch_cost(kds)
    obj, _, ours = train.values(kds[[2, 7], None])
    return kds, cost, res, obj, ours


def test_objective_is_simulate_batchs_metrics(recorded):
    """The objective's metrics are those simulate_batch accumulates for the same runs (one harness)."""
    _, cost, res, obj, ours = recorded
    for i, k in enumerate((2, 7)):
        for name in ("E2a_e", "E2a_U"):
            np.testing.assert_allclose(ours[name][i], res.metrics[name][4 * k: 4 * k + 4], rtol=1e-10)
    np.testing.assert_allclose(obj, cost[[2, 7]], rtol=1e-10)


def test_human_force_metrics_are_those_of_the_record(recorded, tuning):
    """Interaction energy (J) and human effort (N) against the trapezoid rule on the recorded F_h, q, qdot."""
    from phrikit.experiments.runner import build
    from phrikit.experiments.schema import Experiment

    _, _, res, _, ours = recorded
    robots = [build(Experiment.model_validate(tuning.train.experiment("PD", r))).robot for r in tuning.train.values()]
    for i, k in enumerate((2, 7)):
        for j, robot in enumerate(robots):
            run = res.run(4 * k + j)
            xdot = np.einsum("tij,tj->ti", np.asarray(jax.vmap(robot.jacobian)(jnp.asarray(run.q))), run.qdot)
            power = np.abs(np.sum(run.F_h * xdot, axis=1))
            assert ours["interaction_energy"][i, j] == pytest.approx(np.trapezoid(power, run.t), rel=1e-10)
            effort = np.sqrt(np.trapezoid(np.sum(run.F_h**2, axis=1), run.t) / 0.4)
            assert ours["human_effort"][i, j] == pytest.approx(effort, rel=1e-10)
    assert ours["interaction_energy"].min() > 1e-4  # the push does work on the arm


def test_iso_margin_is_the_audits(recorded, tuning):
    """The ISO margin the penalty reads is phrikit.safety.audit's worst margin of the same run (every step)."""
    from phrikit.experiments.runner import build
    from phrikit.experiments.schema import Experiment
    from phrikit.safety import audit

    _, _, res, _, ours = recorded
    robots = [build(Experiment.model_validate(tuning.train.experiment("PD", r))).robot for r in tuning.train.values()]
    for i, k in enumerate((2, 7)):
        for j, robot in enumerate(robots):
            worst = audit(res.run(4 * k + j), robot, regions=REGIONS.split(", ")).worst_margin
            assert ours["iso_margin"][i, j] == pytest.approx(worst, rel=1e-12)
    assert not np.allclose(ours["iso_margin"][0], ours["iso_margin"][1], rtol=1e-3)  # it depends on kd


def test_a_loop_that_rings_past_the_torque_limit_counts_as_failed(tuning, train):
    """fail_above: a scenario whose max|tau| passes fail_above x limit costs the failure penalty (the same
    compiled program: the limits are traced)."""
    P = np.array([[5.0], [400.0]])
    peak = train.values(P)[2]["max_tau"].max(axis=-1)  # (2 values, 4 scenarios), N m
    limit = float(np.median(peak)) / 2
    ring = parse_tuning(FILE.replace("limit: 1000.0, margin: 0.0", f"limit: {limit}, margin: 0.0, fail_above: 2.0"))
    ks = ring.parameters_of("PD")
    _, costs, m = problem(ring, "PD", ring.train, ks, np.array([20.0])).values(P)
    expected = peak > 2 * limit
    assert expected.any() and not expected.all()
    assert (m["failed"] == expected).all()
    assert (costs[expected] == ring.file.failure_penalty).all() and (costs[~expected] < 100).all()


@pytest.fixture(scope="module")
def lbfgs(tuning, tmp_path_factory):
    """The file tuned by L-BFGS-B (25 gradient evaluations): ``(report, out folder)``."""
    out = tmp_path_factory.mktemp("lbfgs")
    return run_tuning(tuning, out, method="lbfgs", budget=25), out


def test_a_binding_constraint_moves_the_optimum_onto_its_bound(lbfgs, train, tmp_path):
    """A torque limit the unconstrained optimum exceeds: the tuned damping keeps max|tau| at (1 - margin) limit."""
    free = lbfgs[0]["controllers"]["PD"]["tuned"][0]
    bound = parse_tuning(FILE.replace("limit: 1000.0, margin: 0.0", "limit: 100.0, margin: 0.1"))
    rep = run_tuning(bound, tmp_path / "bound", method="lbfgs", budget=15)["controllers"]["PD"]
    tuned = rep["tuned"][0]
    peak = [train.values(np.array([[kd]]))[2]["max_tau"][0].max() for kd in (free, tuned)]
    assert peak[0] > 100.0  # the free optimum needs more than the limit
    assert tuned < free
    assert 0.9 * 100.0 * 0.99 < peak[1] < 0.9 * 100.0 * 1.01  # on the bound, within the penalty's give


def _independent_optimum(batch_cost) -> float:
    """The best damping by simulate_batch on a grid, refined three times, then a parabola through the best three."""
    grid = np.geomspace(1.0, 400.0, 9)
    for _ in range(4):
        cost = batch_cost(grid)[0]
        i = int(np.clip(np.argmin(cost), 1, len(grid) - 2))
        grid, best = np.linspace(grid[i - 1], grid[i + 1], 9), (grid[i - 1:i + 2], cost[i - 1:i + 2])
    a, b, _ = np.polyfit(*best, 2)
    return -b / (2 * a)


def test_lbfgs_finds_the_known_optimum(lbfgs, batch_cost):
    report, tmp_path = lbfgs
    found = report["controllers"]["PD"]["tuned"][0]
    assert found == pytest.approx(_independent_optimum(batch_cost), rel=0.01)
    rep = report["controllers"]["PD"]
    assert rep["train"]["objective_after"] < rep["train"]["objective_before"]
    assert rep["held_out"]["objective_after"] < rep["held_out"]["objective_before"]
    # The tuned experiment file is a valid experiment holding the tuned value.
    from phrikit.experiments import load_experiment

    exp = load_experiment(tmp_path / "tuned_PD.yaml")
    assert exp.controllers[0].kd == [pytest.approx(found, rel=1e-12)] * 2
    assert (tmp_path / "convergence.png").stat().st_size > 0


def test_an_interrupted_run_resumes_exactly(tuning, tmp_path):
    """Adam from two starts (budget 6: both screened, then 2 and 2 more steps), cut inside the first start's
    run: the rerun continues exactly (its moments replayed from the stored gradients)."""
    whole = run_tuning(tuning, tmp_path / "whole", method="adam", budget=6, starts=2)

    def stop(controller, k):
        if k == 2:
            raise Interrupted

    with pytest.raises(Interrupted):
        run_tuning(tuning, tmp_path / "cut", method="adam", budget=6, starts=2, on_step=stop)
    resumed = run_tuning(tuning, tmp_path / "cut", method="adam", budget=6, starts=2)
    a, b = whole["controllers"]["PD"]["history"], resumed["controllers"]["PD"]["history"]
    assert [r["p"] for r in a] == [r["p"] for r in b]
    assert [r["cost"] for r in a] == [r["cost"] for r in b]
    assert len(a) == 6
    with pytest.raises(ParameterError, match=r"--starts.*began with 2 starts"):
        run_tuning(tuning, tmp_path / "cut", method="adam", budget=8, starts=3)


def test_multistart_screens_a_latin_hypercube_then_polishes_the_best_first(tuning, tmp_path):
    """lbfgs from 3 starts: steps 0-2 are the base value and 2 Latin-hypercube points; L-BFGS-B then runs
    from the lowest of them first, each start given its share of the budget."""
    from phrikit.tuning.runner import start_points

    rep = run_tuning(tuning, tmp_path / "ms", method="lbfgs", budget=12, starts=3)
    h = rep["controllers"]["PD"]["history"]
    pts = start_points([np.log(20.0) / np.log(400.0)], 3, 0)  # kd 20 in [1, 400], log transform
    assert [r["p"][0] for r in h[:3]] == pytest.approx(list(400.0 ** pts[:, 0]), rel=1e-9)
    assert len(h) <= 12 and rep["starts"] == 3
    assert min(r["cost"] for r in h) < min(r["cost"] for r in h[:3])
    assert [r["start"] for r in h[:3]] == [0, 1, 2]
    assert h[3]["start"] == int(np.argmin([r["cost"] for r in h[:3]]))  # the lowest start is polished first
    assert len({r["start"] for r in h[3:]}) >= 2  # and the budget reaches another


def test_gradient_free_methods_share_the_objective(tuning, tmp_path):
    for method in ("cmaes", "optuna"):
        rep = run_tuning(tuning, tmp_path / method, method=method, budget=8)["controllers"]["PD"]
        assert len(rep["history"]) >= 1
        assert rep["train"]["objective_after"] <= rep["train"]["objective_before"]
    # Optuna resumes from its own storage: a larger budget adds trials to the same study.
    rep = run_tuning(tuning, tmp_path / "optuna", method="optuna", budget=12)["controllers"]["PD"]
    assert len(rep["history"]) == 12


#: The file with the stability oracle's margin as a constraint: a decay of at least 2 1/s (max Re(lambda) <= -2),
#: which the unconstrained optimum (kd about 80 N m s/rad, past critical damping: its slowest pole near
#: -1.3 1/s) does not keep.
STABLE = FILE.replace("stability: {margin: -1000.0,", "stability: {margin: 2.0,")


@pytest.fixture(scope="module")
def stable():
    tuning = parse_tuning(STABLE)
    return tuning, problem(tuning, "PD", tuning.train, [0], np.array([20.0]))


def _oracle_decay(tuning, kd: float) -> np.ndarray:
    """``-max Re(lambda)`` (1/s) of each training scenario at damping ``kd``, by phrikit.stability.analyse."""
    from phrikit.stability import analyse
    from phrikit.sweeps.spec import set_path
    from phrikit.tuning.objective import _parts

    out = []
    for row in tuning.train.values():
        data = tuning.train.experiment("PD", row)
        set_path(data, "controllers[PD].kd", kd)
        part = _parts(tuning, data)
        s = part.system
        out.append(-analyse(s.robot, s.controller, s.reference, q0=part.q0, interaction=s.interaction, settle=0.0,
                            dt=1e-3).margin())
    return np.array(out)


def test_stability_margin_is_the_oracles_and_its_gradient_agrees(stable, train):
    """The penalty's margin is the oracle's (analyse; settle 0, the initial state, which keeps the shared
    programs small: the settling is the oracle's own RK4 step, _settling_step) per scenario; the objective's
    forward-mode gradient with the penalty active, and jax.grad of the smoothed margin itself, agree with
    central differences to 1e-5."""
    from phrikit.stability.oracle import traced_margin
    from phrikit.tuning.objective import _parts, inject

    tuning, pr = stable
    obj, _, m = pr.values(np.array([[20.0], [90.0]]))
    for i, kd in enumerate((20.0, 90.0)):
        np.testing.assert_allclose(m["stability_margin"][i], _oracle_decay(tuning, kd), rtol=1e-9)
    assert m["stability_margin"][0].min() > 2.0 > m["stability_margin"][1].max()  # kd 90 is past the bound
    free = train.values(np.array([[20.0], [90.0]]))[0]
    assert obj[0] == pytest.approx(free[0], rel=1e-12)  # no penalty while the margin holds
    # weight 1 * (2 - decay)^2, the mean over the scenarios (the softmax's 1e-3 1/s is below rel 1e-3 here)
    assert obj[1] - free[1] == pytest.approx(np.mean((2.0 - m["stability_margin"][1]) ** 2), rel=1e-3)
    kd = 90.0
    _, g, failed = pr.gradient(np.array([kd]))
    h = 1e-4 * kd
    fp, fm = pr.values(np.array([[kd + h], [kd - h]]))[0]
    assert failed == 0 and g[0] == pytest.approx((fp - fm) / (2 * h), rel=1e-5)
    # jax.grad (reverse mode) through jax.jacfwd and the eigenvalues, on one scenario.
    part = _parts(tuning, tuning.train.experiment("PD", tuning.train.values()[0]))

    def smooth(kd):
        system = inject(part.system, jnp.reshape(kd, (1,)), pr.inj)
        return traced_margin(system, jnp.asarray(part.q0), jnp.asarray(part.qdot0), pr.cfg.stability_keep, t=0.0,
                             n=pr.cfg.stability_steps, dt=1e-3, smoothing=1e-3)[1]

    value_and_grad = jax.jit(jax.value_and_grad(smooth))  # one program: the values below are its own
    d = float(value_and_grad(jnp.float64(kd))[1])
    up, down = (float(value_and_grad(jnp.float64(kd + x))[0]) for x in (h, -h))
    assert d == pytest.approx((up - down) / (2 * h), rel=1e-5)
    assert d < 0  # past critical damping more damping slows the slowest pole


def test_the_stability_constraint_keeps_the_margin(stable, lbfgs, tmp_path):
    """The free optimum's slowest pole is slower than -2 1/s; tuned with the constraint, the damping moves down
    to the boundary damping kd_b where the scenarios' mean oracle decay is 2 1/s (found on a grid of the
    objective's margin metric, which is the oracle's: the test above), within 1 %, keeping the margin."""
    tuning, pr = stable
    free = lbfgs[0]["controllers"]["PD"]["tuned"][0]
    assert _oracle_decay(tuning, free).max() < 1.9
    grid = np.linspace(44.0, 56.0, 13)
    decay = pr.values(grid[:, None])[2]["stability_margin"].mean(axis=1)  # falls with kd here
    kd_b = float(np.interp(-2.0, -decay, grid))
    tuned = run_tuning(tuning, tmp_path / "stable", method="lbfgs", budget=40)["controllers"]["PD"]["tuned"][0]
    assert tuned == pytest.approx(kd_b, rel=0.01) and tuned < free
    assert _oracle_decay(tuning, tuned).mean() >= 2.0 * 0.99  # weight 1: the penalty's give is below 1 %


DIGITAL = """
name: tune_pd_digital
base: digital_base.yaml
controllers: [{type: PD, name: PD, kp: [100.0, 100.0], kd: [20.0, 20.0]}]
set: {simulation.t_final: 0.4, simulation.metrics_window: 0.4}
parameters:
  controllers[PD].kd: {bounds: [1.0, 400.0]}
objective:
  terms: [{metric: E2a_e}, {metric: E2a_U, weight: 0.01}]
scenarios:
  factors: {robot.b1: {relative: 20}}
  samples: 4
held_out: {samples: 4, seed: 1}
"""


@pytest.fixture(scope="module")
def digital_folder(tmp_path_factory):
    """A folder with ``digital_base.yaml``: the shipped digital_loop (1 kHz, one period of actuation delay, the
    velocity and actuator low-passes, the force sensor's noise, jitter, packet loss 1 %) without its encoder,
    torque and rate limits (a smooth loop; its random effects drawn from fixed keys)."""
    import yaml

    from phrikit.experiments import shipped_experiments

    base = yaml.safe_load(open(shipped_experiments()["digital_loop"]).read())
    impl = base["implementation"]
    impl["encoder"] = None
    impl["actuator"].update(torque_limit=None, rate_limit=None)
    impl["packet_loss"]["probability"] = 0.01
    folder = tmp_path_factory.mktemp("digital")
    (folder / "digital_base.yaml").write_text(yaml.safe_dump(base))
    return folder


def test_digital_loop_gradient_agrees_with_central_differences(digital_folder):
    """jax.jacfwd through the digital stepper (random effects with fixed keys) against central differences of
    the same program's values (forward mode's value is the true law's)."""
    tuning = parse_tuning(DIGITAL, base_dir=digital_folder)
    pr = problem(tuning, "PD", tuning.train, [0], np.array([20.0]))
    assert pr.cfg.n_sub == 1 and pr.keys is not None  # one RK4 sub-step per 1 ms period; random effects on
    for kd in (15.0, 30.0):
        _, g, failed = pr.gradient(np.array([kd]))
        h = 1e-4 * kd
        fp, fm = (pr.gradient(np.array([kd + d]))[0] for d in (h, -h))
        assert failed == 0
        assert g[0] == pytest.approx((fp - fm) / (2 * h), rel=1e-5)


def test_an_encoder_refuses_the_gradient_methods_in_one_line(digital_folder, tmp_path):
    """The encoder rounds q to counts (derivative 0 almost everywhere): adam and lbfgs refuse it, one line."""
    tuning = parse_tuning(DIGITAL.replace("digital_base.yaml", "digital_loop"), base_dir=digital_folder)
    for method in ("adam", "lbfgs"):
        with pytest.raises(ExperimentFileError) as err:
            run_tuning(tuning, tmp_path, method=method, budget=1)
        assert "implementation.encoder" in str(err.value) and method in str(err.value)
        assert "\n" not in str(err.value)


def test_the_stability_oracle_refuses_an_encoder_in_one_line(digital_folder):
    """The oracle linearizes the encoder's rounding to slope 0 (the loop open in q): the stability constraint is
    refused on such a base in one line, whatever the method."""
    text = DIGITAL.replace("digital_base.yaml", "digital_loop") + "constraints: {stability: {margin: 1.0}}\n"
    with pytest.raises(ExperimentFileError) as err:
        parse_tuning(text, base_dir=digital_folder)
    assert "constraints.stability" in str(err.value) and "encoder" in str(err.value)
    assert "\n" not in str(err.value)


def test_sign_surrogate_is_opt_in_and_exact_forward():
    x = jnp.array([-0.3, -1e-9, 0.0, 2e-3, 4.0])
    assert jnp.array_equal(sign(x), jnp.sign(x))
    assert jnp.all(jax.vmap(jax.grad(sign))(x) == 0)  # the true law: no derivative
    with sign_surrogate(0.01):
        assert jnp.array_equal(jax.jit(sign)(x), jnp.sign(x))
        g = jax.vmap(jax.grad(sign))(x)
    np.testing.assert_allclose(g, (1 - np.tanh(np.asarray(x) / 0.01) ** 2) / 0.01, rtol=1e-12)
    assert jnp.all(jax.vmap(jax.grad(sign))(x) == 0)  # off again outside the context


BAD = [
    ("terms: [{metric: E2a_e}", "terms: [{metric: E2a_x}", "objective.terms[0].metric"),
    ("controllers[PD].kd: {bounds: [1.0, 400.0]}", "controllers[PD].kd: {bounds: [400.0, 1.0]}",
     "parameters.controllers[PD].kd"),
    ("controllers[PD].kd: {bounds: [1.0, 400.0]}", "controllers[PD].kdd: {bounds: [1.0, 400.0]}",
     "did you mean"),
    ("controllers[PD].kd: {bounds: [1.0, 400.0]}", "controllers[PD].kd: {bounds: [30.0, 400.0]}",
     "the starting point"),
    ("robot.b1: {relative: 20}", "robot.b9: {relative: 20}", "scenarios.robot.b9"),
    ("held_out: {samples: 4, seed: 1}", "held_out: {samples: 4, seed: 0}", "held_out.seed"),
    ("learning_rate: 0.2", "learning_rat: 0.2", "did you mean 'learning_rate'"),
    ("base: paper_tracking", "base: no_such_experiment", "base"),
    ("set:\n", "set:\n  simulation.dtt: 1.0\n", "set.simulation.dtt"),
    ("name: tune_pd", "name: tune_pd\nname: again", "not valid YAML"),
    ("{metric: E2a_e}", "{metric: E2a_e, joint: 3}", "objective.terms[0].joint"),
]

#: Bad files of the metrics and constraints: the same one-line errors (parse only; the CLI path is BAD's).
BAD_PARSE = [
    ("{metric: E2a_e}", "{metric: peak_F_h, joint: 1}", "objective.terms[0].joint"),
    ("{metric: E2a_e}", "{metric: intent_error}", "objective.terms[0].metric"),
    ("  interaction.human_force: {type", "  interaction.human_forc: {type", "set.interaction.human_forc"),
    (f"regions: [{REGIONS}]", "regions: [elbows]", "constraints.iso.regions"),
    (f"regions: [{REGIONS}]", "regions: [face]", "constraints.iso.regions"),
    ("iso: {margin: 0.0,", "iso: {margin: 1.0,", "constraints.iso.margin"),
    ("  iso: {", "  safety: {margin: {box: 0.01}}\n  iso: {", "constraints.safety"),
    ("  iso: {", "  safety: {margin: {boxx: 0.01}}\n  iso: {", "constraints.safety.margin"),
    ("weight: 1.0, settle: 0.0}", "wieght: 1.0, settle: 0.0}", "constraints.stability.wieght"),
    ("settle: 0.0}", "settle: -0.1}", "constraints.stability.settle"),
    ("stability: {margin: -1000.0,", "stability: {margin: .inf,", "constraints.stability.margin"),
]


@pytest.mark.parametrize(("old", "new", "named"), BAD_PARSE)
def test_bad_metric_and_constraint_files_get_one_line(old, new, named):
    assert old in FILE
    with pytest.raises(ExperimentFileError) as err:
        parse_tuning(FILE.replace(old, new, 1))
    assert named in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(("old", "new", "named"), BAD)
def test_bad_files_get_one_line(old, new, named, tmp_path):
    assert old in FILE
    path = tmp_path / "bad.yaml"
    path.write_text(FILE.replace(old, new, 1))
    with pytest.raises(ExperimentFileError) as err:
        parse_tuning(path.read_text(), str(path))
    assert named in str(err.value) and "\n" not in str(err.value)
    assert_clean_failure(invoke("tune", path, "--out", tmp_path / "o"), named)


def test_bad_cli_flags_get_one_line(tmp_path):
    path = tmp_path / "t.yaml"
    path.write_text(textwrap.dedent(FILE))
    assert_clean_failure(invoke("tune", path, "--method", "newton"), "--method", "adam, lbfgs, optuna, cmaes")
    assert_clean_failure(invoke("tune", path, "--budget", "0"), "--budget")
    assert_clean_failure(invoke("tune", path, "--starts", "0"), "--starts")


@pytest.mark.parametrize("name", ["section42", "operator_admittance"])
def test_shipped_study_files_load(name):
    """The two studies' files (docs/tuning.md, "Studies") load as shipped, with the starts they state."""
    from pathlib import Path

    import phrikit
    from phrikit.tuning import load_tuning

    tuning = load_tuning(Path(phrikit.__file__).parent / "experiments" / "data" / "tuning" / f"{name}.yaml")
    assert (tuning.file.method, tuning.file.starts) == ("lbfgs", {"section42": 4, "operator_admittance": 3}[name])
    assert tuning.controllers == {"section42": ["ARINNSE", "RISE"], "operator_admittance": ["ARINNSE"]}[name]
