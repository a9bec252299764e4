"""The ``mode`` action: a policy's request to the cooperation modes' takeover latch (docs/envs.md, docs/model.md 13).

The rule under test (``CooperationModes``): ``mode = min(h, r)``, ``h`` the takeover
latch's own mode and ``r`` the request (3: none), so the human keeps priority. A small
experiment (a PD arm, the modes alone, two scripted pushes within 1 s) keeps the
compiles short; ``phrikit/TakeoverHRI-v0`` itself is checked by ``check_env`` in
tests/test_envs.py.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from phrikit.envs import FAULT, PhriEnv, PhriVectorEnv, load_env_file, make  # noqa: E402
from phrikit.errors import ParameterError  # noqa: E402
from phrikit.interaction.latch import Hysteresis  # noqa: E402
from phrikit.interaction.modes import ASSISTIVE, AUTONOMOUS, MANUAL, NO_REQUEST, CooperationModes, ModesState  # noqa: E402
from phrikit.interaction.shaping import ShapingContext  # noqa: E402
from phrikit.simulation.harness import OK  # noqa: E402

MODES = dict(F_assist=0.5, F_manual=2.0, F_release=0.2, T_dwell=0.1, T_blend=0.1, omega=20.0)

EXPERIMENT = """\
name: modes_env_test
title: the cooperation modes on a PD arm, two pushes
robot: {{type: two_link, b1: 3.473, b2: 0.196, b3: 0.242, g: 9.8, l1: 0.26, l2: 0.286, singularity_margin: 0.01}}
simulation: {{t_final: 1.0, dt: 1.0e-3, metrics_window: 0.5}}
initial_state: {{q0: [0.5, 0.9], qdot0: [0.0, 0.0]}}
reference:
  type: cartesian_admittance
  Md: [1.0, 1.0]
  Cd: [10.0, 10.0]
  Gd: [20.0, 20.0]
  F_d: [0.0, 0.0]
  path: {{type: constant, level: [0.2768, 0.4065]}}
  modes: {modes}
interaction:
  disturbance: null
  human_force:            # 1 N: assistive; 3 N: above F_manual (x0.8-1.2 per episode)
    type: half_sine_pulses
    amplitudes: [[-1.0, 0.0], [-3.0, 0.0]]
    t_starts: [0.3, 0.7]
    t_ends: [0.6, 0.95]
controllers:
  - {{type: PD, name: PD, kp: [400.0, 400.0], kd: [40.0, 40.0]}}
"""

ENV = """\
id: phrikit/ModesTest-v0
experiment: modes.yaml
control_period: 0.01
action: {{type: mode}}
observation: [mode, blend, F_h, x_r_error, q_r, qdot_r, phase]
reward: {{x_error: 1.0e4}}
randomize: {{interaction.human_force.amplitudes: [0.8, 1.2]}}
"""

#: The requests of the scripted episode, by the time (s) each starts: none; manual (granted, the human released);
#: autonomous; manual again while the first push engages the human (granted); autonomous (refused while engaged).
SCRIPT = [(0.0, NO_REQUEST), (0.05, MANUAL), (0.20, AUTONOMOUS), (0.40, MANUAL), (0.50, AUTONOMOUS)]
STEPS = 100  # 1 s at 100 Hz


def _requests():
    t = np.arange(STEPS) * 0.01
    codes = np.full(STEPS, NO_REQUEST)
    for start, code in SCRIPT:
        codes[t >= start - 1e-9] = code
    return codes


@pytest.fixture(scope="module")
def env_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("modes_env")
    (folder / "modes.yaml").write_text(
        EXPERIMENT.format(modes="{" + ", ".join(f"{k}: {v}" for k, v in MODES.items()) + "}")
    )
    path = folder / "modes.env.yaml"
    path.write_text(ENV.format())
    return path


@pytest.fixture(scope="module")
def gym_env(env_file):
    return PhriEnv(str(env_file))


@pytest.fixture(scope="module")
def episode(gym_env):
    """The scripted episode in the Gymnasium form: observations (101 rows) and infos."""
    obs, info = gym_env.reset(seed=4)
    rows, infos, rewards = [obs], [info], []
    for code in _requests():
        obs, reward, terminated, truncated, info = gym_env.step(int(code))
        assert info["status"] == OK and not terminated
        rows.append(obs)
        infos.append(info)
        rewards.append(reward)
    assert truncated
    return np.array(rows), infos, np.array(rewards)


def _split(obs):
    """mode, blend, F_h (N), x_r - x_d (m), xdot_r = J(q_r) qdot_r (m/s), phase of the observation rows."""
    l1, l2 = 0.26, 0.286  # the two-link arm's (m)
    q1, q12 = obs[:, 6], obs[:, 6] + obs[:, 7]
    w1, w2 = obs[:, 8], obs[:, 9]
    xdot_r = np.stack(
        [-(l1 * np.sin(q1) * w1 + l2 * np.sin(q12) * (w1 + w2)), l1 * np.cos(q1) * w1 + l2 * np.cos(q12) * (w1 + w2)],
        axis=1,
    )
    return obs[:, 0], obs[:, 1], obs[:, 2:4], obs[:, 4:6], xdot_r, obs[:, 10]


# --- the rule, on the latch alone -----------------------------------------------------------


def _decide(modes, state, force):
    z = jnp.zeros(2)
    ctx = ShapingContext(jnp.asarray(0.3), z, z, z, z, z, z, z, jnp.array([force, 0.0]), z, None, None)
    return modes.decide(ctx, state)


@pytest.mark.parametrize("request_code", [MANUAL, ASSISTIVE, AUTONOMOUS, NO_REQUEST])
def test_the_mode_is_the_more_human_led_of_the_latch_and_the_request(request_code):
    """Released, engaged (assistive) and taken over (a push >= F_manual): mode = min(latch, request)."""
    plain = CooperationModes(**MODES)
    asked = plain.with_request(request_code)
    t0 = jnp.asarray(0.0)
    start = plain.init(t0, None, None)
    for force, latch_mode in ((0.0, AUTONOMOUS), (1.0, ASSISTIVE), (2.5, MANUAL)):
        free = _decide(plain, start, force)
        got = _decide(asked, start, force)
        assert float(free.mode) == latch_mode
        assert float(got.mode) == min(latch_mode, request_code)
        # The latch itself (engaged, taken over) runs as without a request; only the active mode differs.
        np.testing.assert_array_equal(np.asarray(got.engaged), np.asarray(free.engaged))
        assert float(got.manual) == float(free.manual)
    # Taken over, a request for autonomous keeps manual while the force falls between the thresholds.
    held = _decide(asked, _decide(asked, start, 2.5), 1.0)
    assert float(held.mode) == MANUAL


def test_no_request_field_and_code_3_decide_alike():
    plain, none = CooperationModes(**MODES), CooperationModes(**MODES).with_request(NO_REQUEST)
    assert plain.request is None and float(none.request) == NO_REQUEST
    a = b = plain.init(jnp.asarray(0.0), None, None)
    for force in (0.0, 0.7, 2.4, 1.0, 0.1, 0.1, 0.6):
        a, b = _decide(plain, a, force), _decide(none, b, force)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert isinstance(a, ModesState) and isinstance(a.engaged, Hysteresis)


# --- the environment ------------------------------------------------------------------------


def test_a_requested_switch_happens_at_once_and_blends_over_T_blend(episode):
    obs, *_ = episode
    mode, blend, _, _, _, phase = _split(obs)
    t = phase * 1.0  # the episode is 1 s
    # Requested manual at 0.05 s (the human released): manual from that step's first decision on.
    assert mode[5] == AUTONOMOUS and (mode[6:21] == MANUAL).all() and mode[21] == AUTONOMOUS
    # The blend is the smoothstep of (t - t_s) / T_blend from the request's instant, as for any switch.
    for t_s, rows in ((0.05, range(6, 16)), (0.20, range(21, 30))):
        u = np.clip((t[list(rows)] - t_s) / MODES["T_blend"], 0.0, 1.0)
        np.testing.assert_allclose(blend[list(rows)], u * u * (3 - 2 * u), rtol=0, atol=1e-9)
    assert blend[5] == 1.0 and 0.0 < blend[6] < 0.05


def test_the_reference_stays_continuous_through_requested_switches(episode):
    """x_r is the integral of xdot_r (no jump), and xdot_r changes no faster at a switch than beside it."""
    obs, *_ = episode
    mode, _, _, dx, xdot_r, _ = _split(obs)
    trapezoid = np.diff(dx, axis=0) - 0.005 * (xdot_r[1:] + xdot_r[:-1])
    scale = np.abs(np.diff(dx, axis=0)).max()
    assert scale > 1e-4  # the pushes move the reference
    assert np.abs(trapezoid).max() < 0.05 * scale
    step = np.linalg.norm(np.diff(xdot_r, axis=0), axis=1)
    switches = np.flatnonzero(np.diff(mode) != 0)
    assert len(switches) >= 6
    for k in switches:
        beside = np.r_[step[max(k - 2, 0) : k], step[k + 1 : k + 3]]
        assert step[k] <= 2.0 * beside.max() + 1e-6, (k, step[k], beside)


def test_the_human_keeps_priority_over_a_request_for_autonomous(episode):
    obs, infos, _ = episode
    mode, _, F_h, _, _, _ = _split(obs)
    force = np.linalg.norm(F_h, axis=1)
    asked = np.r_[NO_REQUEST, _requests()]  # the request in force at each observation
    assert (np.array([int(i["action"]) for i in infos[1:]]) == _requests()).all()
    auto = asked == AUTONOMOUS
    # Requested manual while the first push engages the human: granted.
    assert (mode[41:51] == MANUAL).all()
    # Engaged and asked for autonomous: assistive, never autonomous; a push >= F_manual: manual.
    engaged = auto & (force >= MODES["F_assist"]) & (force < MODES["F_manual"]) & (np.arange(len(mode)) < 70)
    assert engaged.sum() >= 3 and (mode[engaged] == ASSISTIVE).all()
    takeover = auto & (force >= MODES["F_manual"])
    assert takeover.sum() >= 3 and (mode[takeover] == MANUAL).all()
    # Released, the autonomous request is the latch's own mode again.
    assert mode[-1] != AUTONOMOUS or force[-1] <= MODES["F_release"]
    assert (mode[auto & (force <= MODES["F_release"]) & (np.arange(len(mode)) < 30)] == AUTONOMOUS).all()


def test_without_a_request_the_episode_is_the_experiment_run(gym_env, env_file):
    """Code 3 every step, the pushes' factor set to 1: the state run_experiment reaches, to 1e-12."""
    from phrikit.experiments import load_experiment, run_experiment

    gym_env.reset(seed=0)
    gym_env._state = gym_env._state._replace(factors=jnp.ones(1))  # the file's pushes (F_h(0) = 0 either way)
    for _ in range(STEPS):
        obs, *_ = gym_env.step(NO_REQUEST)
    result = run_experiment(load_experiment(env_file.parent / "modes.yaml")).results["PD"]
    assert set(np.unique(result.outer["mode"])) == {MANUAL, ASSISTIVE, AUTONOMOUS}  # every mode visited
    q, qdot = _joints(gym_env.env, gym_env._state.carry)
    np.testing.assert_allclose(q, result.q[-1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(qdot, result.qdot[-1], rtol=0, atol=1e-12)
    assert obs[0] == result.outer["mode"][-1]
    np.testing.assert_allclose(obs[4:6], result.x_r[-1] - result.x_d[-1], rtol=0, atol=1e-12)


def _joints(env, carry):
    shapes = jax.eval_shape(env.stepper.init, jax.random.key(0), env.q0, env.qdot0)
    unpack = env.stepper.pack(jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes))[1]
    q, qdot = env.stepper.joints(unpack(carry))[:2]
    return np.asarray(q), np.asarray(qdot)


@pytest.fixture(scope="module")
def rollout(gym_env):
    """The functional form's episode, jitted: ``(obs0, obs, reward, terminated, truncated, status)``."""
    params, static = eqx.partition(gym_env.env, eqx.is_array)

    @jax.jit
    def run(params, key, codes):
        env = eqx.combine(params, static)
        obs0, state = env.reset(key)

        def body(state, code):
            obs, state, reward, terminated, truncated, info = env.step(state, code)
            return state, (obs, reward, terminated, truncated, info["status"])

        return obs0, *jax.lax.scan(body, state, codes)[1]

    return lambda seed, codes: run(params, jax.random.key(seed), jnp.asarray(codes, jnp.int64))


def test_the_functional_form_is_the_gymnasium_form_bit_for_bit(episode, rollout):
    obs, _, rewards = episode
    obs0, f_obs, f_reward, terminated, truncated, status = rollout(4, _requests())
    np.testing.assert_array_equal(np.asarray(obs0), obs[0])
    np.testing.assert_array_equal(np.asarray(f_obs), obs[1:])
    np.testing.assert_array_equal(np.asarray(f_reward), rewards)
    assert (np.asarray(status) == OK).all() and not np.asarray(terminated).any() and np.asarray(truncated)[-1]


def test_the_vector_env_equals_single_envs(env_file, gym_env):
    n, steps = 3, 40  # 0.4 s: the first push engages each slot's human (its own factor) from about 0.35 s
    codes = np.random.default_rng(1).integers(0, 4, size=(steps, n))
    vec = PhriVectorEnv(str(env_file), num_envs=n)
    rows = [vec.reset(seed=30)[0]]
    rows += [vec.step(c)[0] for c in codes]
    modes = set()
    for i in range(n):
        obs = gym_env.reset(seed=30 + i)[0]
        np.testing.assert_allclose(rows[0][i], obs, rtol=1e-12, atol=1e-15)
        for j in range(steps):
            obs = gym_env.step(int(codes[j, i]))[0]
            np.testing.assert_allclose(rows[j + 1][i], obs, rtol=1e-12, atol=1e-15)
            modes.add(obs[0])
    assert modes == {MANUAL, ASSISTIVE, AUTONOMOUS}
    forces = np.array([row[:, 2] for row in rows[-5:]])
    assert np.ptp(forces[-1]) > 1e-3  # the slots' pushes differ: their factors are their own


@pytest.mark.parametrize("action", [7, -1, 1.0, True, "manual", np.array([1]), None])
def test_a_bad_mode_action_in_the_gymnasium_form_is_one_line(gym_env, action):
    gym_env.reset(seed=0)
    with pytest.raises(
        ParameterError,
        match=r"^action = .* is invalid: an integer: a mode code \(0 manual, "
        r"1 assistive, 2 autonomous, 3 no request; docs/envs.md\)$",
    ) as err:
        gym_env.step(action)
    assert "\n" not in str(err.value)


def test_a_bad_mode_action_in_the_functional_form(gym_env, rollout):
    """A code outside 0-3 is a fault there (a jitted step cannot refuse a value); a float dtype is one line."""
    codes = np.full(STEPS, NO_REQUEST)  # the length the rollout compiled for
    codes[2] = 7
    _, obs, reward, terminated, _, status = rollout(0, codes)
    assert int(status[2]) == FAULT and bool(terminated[2]) and float(reward[2]) == -gym_env.env.failure_penalty
    np.testing.assert_array_equal(np.asarray(obs[2]), np.asarray(obs[1]))  # the step was not taken
    assert (np.asarray(status[:2]) == OK).all()
    env, state = gym_env.env, gym_env._state  # traced only: the refusal is at trace time
    with pytest.raises(ParameterError, match=r"^action = <array of shape \(\), float64> is invalid: an integer"):
        jax.eval_shape(env.step, state, 1.0)
    with pytest.raises(ParameterError, match=r"^action = <array of shape \(1,\), int64> is invalid"):
        jax.eval_shape(env.step, state, jnp.array([1]))


def test_a_mode_action_needs_the_modes_and_no_bounds(env_file, tmp_path):
    from phrikit.envs.spec import DATA

    path = tmp_path / "nomodes.env.yaml"
    path.write_text(
        ENV.format()
        .replace("modes.yaml", str(DATA / "residual_tracking.yaml"))
        .replace("randomize: {interaction.human_force.amplitudes: [0.8, 1.2]}\n", "")
        .replace("[mode, blend, F_h, x_r_error, q_r, qdot_r, phase]", "[e]")
        .replace("x_error", "e")
    )
    with pytest.raises(ParameterError, match=r"^action.type = 'mode' is invalid: an experiment with reference.modes"):
        make(path)
    path.write_text(ENV.format().replace("{type: mode}", "{type: mode, low: [0], high: [3]}"))
    with pytest.raises(ParameterError, match=r"nomodes.env.yaml: action.low = \[0.0\] is invalid: absent"):
        load_env_file(path)
