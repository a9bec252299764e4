"""phrikit.envs: the Gymnasium environments and the functional JAX API over the one stepper (docs/envs.md).

Compilation is most of the time here: every Gymnasium environment of one file
shares one compiled program (reset and step are the same program), so the
fixtures below are module-scoped and the horizons short.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import phrikit.envs  # noqa: E402
from phrikit.envs import FAULT, PhriEnv, PhriVectorEnv, load_env_file, make  # noqa: E402
from phrikit.errors import ParameterError  # noqa: E402
from phrikit.simulation.harness import NONFINITE, OK  # noqa: E402

IDS = sorted(phrikit.envs.REGISTERED)


@pytest.fixture(scope="module")
def envs():
    """One Gymnasium environment per registered id (their programs compile on first reset)."""
    return {env_id: gymnasium.make(env_id).unwrapped for env_id in IDS}


def test_every_registered_id_makes_a_phrikit_env(envs):
    assert set(IDS) == {"phrikit/AdmittanceHRI-v0", "phrikit/ResidualTracking-v0", "phrikit/PandaAssist-v0",
                        "phrikit/TakeoverHRI-v0"}
    assert all(isinstance(e, PhriEnv) for e in envs.values())


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes(envs, env_id):
    with warnings.catch_warnings():
        # Gymnasium's advice (normalised action boxes, finite observation bounds) is not a failure.
        warnings.simplefilter("ignore", UserWarning)
        check_env(envs[env_id])


def _episode(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    rows = [(obs, 0.0, False, False)]
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        rows.append((obs, reward, terminated, truncated))
    return rows


def test_same_seed_same_episode_bit_for_bit_in_the_gymnasium_and_the_functional_form(envs):
    env = envs["phrikit/ResidualTracking-v0"]
    actions = [np.array([1.0, -2.0]), np.array([-4.0, 3.0]), np.array([0.5, 0.0])]
    gym_a, gym_b = _episode(env, 7, actions), _episode(env, 7, actions)
    functional = env.env  # the pure Env behind the Gymnasium one
    params, static = eqx.partition(functional, eqx.is_array)

    @jax.jit
    def rollout(params, key, acts):
        e = eqx.combine(params, static)
        obs0, state = e.reset(key)

        def body(state, a):
            obs, state, reward, terminated, truncated, _ = e.step(state, a)
            return state, (obs, reward, terminated, truncated)

        return obs0, jax.lax.scan(body, state, acts)[1]

    obs0, (obs, rewards, term, trunc) = rollout(params, jax.random.key(7), jnp.stack(actions))
    np.testing.assert_array_equal(gym_a[0][0], np.asarray(obs0))
    for i, (o, r, te, tr) in enumerate(gym_a[1:]):
        np.testing.assert_array_equal(o, np.asarray(obs[i]))
        assert r == float(rewards[i]) and te == bool(term[i]) and tr == bool(trunc[i])
    for (oa, ra, *_), (ob, rb, *_) in zip(gym_a, gym_b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb


def test_the_vector_env_equals_n_single_envs_and_resets_the_step_after_an_episode_ends(envs):
    horizon, n = 0.03, 3  # three control periods: the fourth step is the autoreset
    vec = PhriVectorEnv("residual_tracking", num_envs=n, horizon=horizon)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-5.0, 5.0, size=(4, n, 2))
    obs, _ = vec.reset(seed=20)
    rows = [obs]
    flags = []
    for a in actions:
        obs, reward, terminated, truncated, _ = vec.step(a)
        rows.append(obs)
        flags.append((reward, terminated, truncated))
    for i in range(n):
        single = PhriEnv("residual_tracking", horizon=horizon)
        ref = _episode(single, 20 + i, [actions[j, i] for j in range(3)])
        for j in range(4):
            np.testing.assert_allclose(rows[j][i], ref[j][0], rtol=1e-12, atol=1e-15)
        for j in range(3):
            np.testing.assert_allclose(flags[j][0][i], ref[j + 1][1], rtol=1e-12)
    assert flags[2][2].all() and not flags[2][1].any()  # truncated at the horizon
    reward, terminated, truncated = flags[3]
    assert (reward == 0).all() and not terminated.any() and not truncated.any()
    # The new episode's first observation is a reset's: phase 0, the policy has not acted yet.
    assert (rows[4][:, -1] == 0).all() and (rows[3][:, -1] > 0).all()


def test_bad_actions_follow_the_documented_contract(envs):
    env = envs["phrikit/AdmittanceHRI-v0"]
    env.reset(seed=3)
    with pytest.raises(ParameterError, match=r"^action = <array of shape \(2,\)> is invalid: an array of shape \(1,\)"):
        env.step(np.array([1.0, 1.0]))
    with pytest.raises(ParameterError, match=r"^action = .* is invalid: an array of numbers"):
        env.step("soft")
    obs, reward, terminated, truncated, info = env.step(np.array([99.0]))
    assert info["clipped"] and info["action"][0] == env.action_space.high[0] and info["status"] == OK
    assert not terminated
    obs_nan, reward, terminated, truncated, info = env.step(np.array([np.nan]))
    assert terminated and not truncated and info["status"] == FAULT and info["status_name"] == "fault"
    assert reward == -env.env.failure_penalty
    np.testing.assert_array_equal(obs_nan, obs)  # the step was not taken
    assert float(info["time"]) == pytest.approx(0.01)


def test_the_safety_layer_keeps_every_barrier_nonnegative_under_random_actions(envs):
    env = envs["phrikit/AdmittanceHRI-v0"]
    env.reset(seed=11)
    env.action_space.seed(11)
    h, active = [], 0.0
    for _ in range(150):  # 1.5 s: the operator's intent pushes x_r into the workspace box's wall
        _, _, terminated, _, info = env.step(env.action_space.sample())
        assert not terminated
        h.append(min(info["safety_h_box"], info["safety_h_speed"]))
        active += info["safety_active_box"] + info["safety_active_speed"]
    assert active > 0, "the layer never acted: the test would check nothing"
    assert min(h) >= 0.0


def test_an_environment_file_error_is_one_line(tmp_path):
    bad = tmp_path / "bad.env.yaml"
    bad.write_text("id: phrikit/Bad-v0\nexperiment: paper_tracking\ncontrol_period: 0.01\n"
                   "action: {type: stiffness, low: [0], high: [1]}\nobservation: [e]\nreward: {e: 1.0}\n")
    with pytest.raises(ParameterError, match=r"bad.env.yaml: action.type = 'stiffness' is invalid") as err:
        load_env_file(bad)
    assert "\n" not in str(err.value)
    bad.write_text(bad.read_text().replace("stiffness", "residual").replace("[0]", "[0, 0]").replace("[1]", "[1, 1]")
                   .replace("0.01", "0.0015"))
    with pytest.raises(ParameterError, match=r"^control_period = 0.0015 is invalid: a whole number"):
        make(bad)


def test_a_failure_status_of_the_harness_ends_the_episode(envs):
    """A state gone non-finite is the harness's ``diverged``: the episode terminates, the bad step undone."""
    env = envs["phrikit/ResidualTracking-v0"]
    env.reset(seed=1)
    env.step(np.zeros(2))
    good = env._state
    env._state = good._replace(carry=good.carry.at[0].set(np.nan))  # q_1 becomes NaN
    _, reward, terminated, truncated, info = env.step(np.zeros(2))
    assert terminated and not truncated and info["status"] == NONFINITE and info["status_name"] == "diverged"
    assert reward == -env.env.failure_penalty
    assert int(env._state.k) == int(good.k)  # the loop did not advance


def test_a_residual_on_a_digital_loop_keeps_its_anti_windup(tmp_path):
    """The residual wrapper forwards the law's integral, so a digital loop's anti-windup still fits it."""
    from phrikit.digital.core import DigitalStepper

    path = tmp_path / "digital.env.yaml"
    path.write_text("id: phrikit/DigitalTracking-v0\nexperiment: digital_loop\ncontroller: ARINNSE\n"
                    "control_period: 0.01\naction: {type: residual, low: [-5.0, -5.0], high: [5.0, 5.0]}\n"
                    "observation: [e, edot, phase]\nreward: {e: 100.0}\n")
    env, _ = make(path)
    assert isinstance(env.stepper, DigitalStepper) and env.inner == 10  # 10 periods of 1 ms per step
    assert env.stepper.system.loop.anti_windup is not None
    wrapped = env.stepper.system.closed.controller
    assert wrapped.windup_integral == wrapped.inner.windup_integral is not None


GAINS_ENV = """\
id: phrikit/GainsTest-v0
experiment: {experiment}
controller: ARINNSE
control_period: 0.01
action: {{type: gains, gains: [ks, eta], low: [5.0, 0.5, 0.5], high: [40.0, 4.0, 4.0]}}
observation: [q, qdot]
reward: {{e: 100.0}}
"""


def _gains_file(tmp_path, action=None):
    from phrikit.envs.spec import DATA

    text = GAINS_ENV.format(experiment=DATA / "residual_tracking.yaml")
    if action is not None:
        text = text.replace("{type: gains, gains: [ks, eta], low: [5.0, 0.5, 0.5], high: [40.0, 4.0, 4.0]}", action)
    path = tmp_path / "gains.env.yaml"
    path.write_text(text)
    return path


def test_a_gains_action_runs_the_loop_the_experiment_runs_with_those_gains(tmp_path):
    """Gains held at (ks, eta) = (40, [3, 0.75]) for 0.1 s: the state `simulate` reaches with the file so changed."""
    from phrikit.envs.spec import DATA
    from phrikit.experiments import load_experiment, run_experiment

    env, _ = make(_gains_file(tmp_path), horizon=0.1)
    assert env.action_dim == 3
    np.testing.assert_array_equal(env.default_action, [20.0, 1.5, 1.5])  # the file's gains
    action = jnp.array([40.0, 3.0, 0.75])

    def rollout(key):
        obs, state = env.reset(key)
        for _ in range(10):
            obs, state, *_ = env.step(state, action)
        return obs

    obs = np.asarray(jax.jit(rollout)(jax.random.key(0)))
    config = load_experiment(DATA / "residual_tracking.yaml")
    changed = [c.model_copy(update={"ks": 40.0, "eta": [3.0, 0.75]}) if c.label == "ARINNSE" else c
               for c in config.controllers]
    result = run_experiment(config.model_copy(update={"controllers": changed}), t_final=0.1,
                            controllers=["ARINNSE"]).results["ARINNSE"]
    # Same RK4 steps from the same state; two programs, so agreement to rounding, not bits.
    np.testing.assert_allclose(obs, np.concatenate([result.q[-1], result.qdot[-1]]), rtol=0, atol=1e-9)
    assert np.abs(obs[:2] - np.asarray(jax.jit(lambda k: env.reset(k)[0])(jax.random.key(0)))[:2]).max() > 1e-4


@pytest.mark.parametrize(("action", "said"), [
    ("{type: gains, gains: [ks, nope], low: [1, 1], high: [2, 2]}", "action.gains"),
    ("{type: gains, gains: [ks, eta], low: [5.0, 0.5], high: [40.0, 4.0]}",
     "3 numbers, one per entry of ks (1), eta (2)"),
    ("{type: gains, gains: [ks], low: [-1.0], high: [40.0]}", "action.low = [-1.0] is invalid: values ARINNSE's gains "
     "accept (ks: "),
])
def test_a_bad_gains_action_is_one_line(tmp_path, action, said):
    with pytest.raises(ParameterError) as err:
        make(_gains_file(tmp_path, action), horizon=0.1)
    assert said in str(err.value) and "\n" not in str(err.value), str(err.value)
