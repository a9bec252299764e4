"""The functional environment: ``reset(key) -> (obs, state)``, ``step(state, action) -> (obs, state, reward,
terminated, truncated, info)``, pure JAX (jittable, vmappable), in the style of gymnax and brax.

An environment is an experiment's closed loop behind one of phrikit's steppers
(:class:`~phrikit.simulation.integrate.ContinuousStepper` or
:class:`~phrikit.digital.core.DigitalStepper`, through their
:class:`~phrikit.simulation.harness.Stepper` contract) plus an action mapping.
One environment step applies the action to the closed loop's pytree (the
variable admittance's damping ratio, a residual torque on the controller's
``U``, the controller's gains, or a request to the cooperation modes' takeover
latch), advances the stepper ``inner`` steps (``control_period / dt``) and
evaluates the loop once at the new state, without advancing it, for the
observation and the reward. Nothing here integrates or models anything: the
plant, the loops and the safety layer are the stepper's.

Episodes end (``terminated``) on phrikit's own failure codes
(:data:`~phrikit.simulation.harness.STATUS`: a bad reference margin, a
non-finite state, a joint outside its range, packet loss) and on :data:`FAULT`,
a non-finite action; the failed step is undone (the state stays at the last
good one) and its reward is ``-failure_penalty``. ``truncated`` is true at the
experiment's ``t_final``. Units: SI (s, rad, m, N, N m).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import ValidationError

from phrikit.controllers.base import Controller
from phrikit.digital.core import DigitalStepper, DigitalSystem
from phrikit.envs.spec import EnvFile, load_env_file
from phrikit.errors import ParameterError
from phrikit.experiments import build, load_experiment
from phrikit.interaction.modes import NO_REQUEST, CooperationModes
from phrikit.interaction.variable import VariableAdmittance
from phrikit.simulation import checks
from phrikit.simulation.harness import JOINT_LIMIT, NONFINITE, OK, SINGULAR, STATUS, Stepper, outside_limits
from phrikit.simulation.integrate import ContinuousStepper
from phrikit.simulation.system import ClosedLoop, Sample

__all__ = ["FAULT", "MODE_CODES", "STATUSES", "Env", "EnvState", "ResidualTorque", "make"]

#: The status of a step refused for a non-finite action (the harness's codes are below it).
FAULT = max(STATUS) + 1
#: Every status code an environment step reports in ``info["status"]``, by code.
STATUSES = {**STATUS, FAULT: "fault"}
#: A ``mode`` action's codes (phrikit.interaction.modes: the first three are the recorded ``mode`` signal's).
MODE_CODES = {0: "manual", 1: "assistive", 2: "autonomous", NO_REQUEST: "no request"}

#: Signals an observation or a reward may name besides the Sample's fields and the outer loop's recorded ones.
DERIVED = {
    "x": "end-effector position FK(q), m",
    "xdot": "end-effector velocity J(q) qdot, m/s",
    "e": "joint tracking error q - q_r, rad",
    "edot": "qdot - qdot_r, rad/s",
    "x_error": "x - x_d, m",
    "x_r_error": "x_r - x_d, m",
    "intent_error": "x - x_i(t), the simulated operator's intended position, m (an operator only)",
    "phase": "time into the episode over its length, 1",
}
SAMPLE = ("q", "qdot", "q_r", "qdot_r", "qddot_r", "q_d", "x_r", "x_d", "U", "tau", "F_h", "W_hat_norm", "beta")


class ResidualTorque(Controller):
    """A controller plus a residual torque: ``U = U_inner + residual`` (N m), the residual set per env step."""

    inner: Controller
    residual: jax.Array

    @property
    def n_joints(self) -> int:
        return self.inner.n_joints

    # The state is the inner law's, so the digital loop's anti-windup corrects the same fields.
    @property
    def windup_integral(self):
        return self.inner.windup_integral

    @property
    def windup_adaptation(self):
        return self.inner.windup_adaptation

    def init(self, t0, measurement, reference):
        return self.inner.init(t0, measurement, reference)

    def switching(self, t, state, measurement, reference):
        return self.inner.switching(t, state, measurement, reference)

    def __call__(self, t, state, measurement, reference, switching=None):
        if switching is None:
            U, d_state, info = self.inner(t, state, measurement, reference)
        else:
            U, d_state, info = self.inner(t, state, measurement, reference, switching=switching)
        return U + self.residual, d_state, info


class EnvState(NamedTuple):
    """One environment's state between steps (a pytree; batched by ``vmap``)."""

    carry: Any  # the stepper's carry (Stepper.pack)
    k: jax.Array  # loop steps since t0
    steps: jax.Array  # environment steps in this episode
    key: jax.Array  # the episode's key: the digital loop's random effects, and the next episode's draw
    factors: jax.Array  # this episode's randomization factors (one per EnvFile.randomize key)
    obs: jax.Array  # the last observation
    done: jax.Array  # whether the last step ended the episode (terminated or truncated)


def _closed(stepper: Stepper) -> ClosedLoop:
    return stepper.system.closed if isinstance(stepper, DigitalStepper) else stepper.system


def _leaf_getter(path: str):
    parts = path.split(".")

    def get(closed):
        obj = closed
        for p in parts:
            obj = getattr(obj, p)
        return obj

    return get


class Env(eqx.Module):
    """One environment (a pytree: its arrays are traced, so environments of one structure share a compile).

    Build it with :func:`make`. ``reset`` and ``step`` are pure; jit and vmap
    them as any JAX function (``jax.jit(env.step)``, ``jax.vmap(env.step)``).
    """

    stepper: Stepper
    q0: jax.Array
    qdot0: jax.Array
    low: jax.Array
    high: jax.Array
    default_action: jax.Array
    rand_low: jax.Array
    rand_high: jax.Array
    failure_penalty: float
    control_period: float
    max_steps: jax.Array  # environment steps per episode (traced: every horizon shares a compile)
    inner: int = eqx.field(static=True)
    action_type: str = eqx.field(static=True)
    observation: tuple[str, ...] = eqx.field(static=True)
    reward_terms: tuple[tuple[str, float], ...] = eqx.field(static=True)
    randomize: tuple[str, ...] = eqx.field(static=True)
    shaper_index: int = eqx.field(static=True, default=-1)
    observation_dim: int = eqx.field(static=True, default=0)
    compact: bool = eqx.field(static=True, default=False)
    #: ``gains`` actions: each gain's name and shape in the controller, in the action's order.
    gains: tuple[tuple[str, tuple[int, ...]], ...] = eqx.field(static=True, default=())

    # --- the closed loop under an action ------------------------------------------------

    def _with(self, factors, action) -> Stepper:
        """The stepper with this episode's randomized leaves and ``action`` written into its closed loop."""
        closed = _closed(self.stepper)
        for i, path in enumerate(self.randomize):
            get = _leaf_getter(path)
            closed = eqx.tree_at(get, closed, get(closed) * factors[i])
        if self.action_type == "mode":
            # The request the takeover latch reads at every decision instant of the step (a traced leaf).
            i = self.shaper_index
            closed = eqx.tree_at(lambda c: c.reference.shapers[i], closed,
                                 closed.reference.shapers[i].with_request(action))
        elif self.action_type == "damping":
            # min_ratio = max_ratio: the law's clip collapses to the chosen ratio, lambda Cd (docs/passivity.md (V2)).
            i = self.shaper_index
            closed = eqx.tree_at(lambda c: (c.reference.shapers[i].min_ratio, c.reference.shapers[i].max_ratio),
                                 closed, (action[0], action[0]))
        elif self.action_type == "gains":
            sizes = np.cumsum([int(np.prod(shape)) for _, shape in self.gains])[:-1]
            values = [piece.reshape(shape) for piece, (_, shape) in zip(jnp.split(action, sizes), self.gains,
                                                                        strict=True)]
            closed = eqx.tree_at(lambda c: [getattr(c.controller, name) for name, _ in self.gains], closed, values)
        else:
            closed = eqx.tree_at(lambda c: c.controller.residual, closed, action)
        if isinstance(self.stepper, DigitalStepper):
            return eqx.tree_at(lambda s: s.system.closed, self.stepper, closed)
        return eqx.tree_at(lambda s: s.system, self.stepper, closed)

    def _sample_shapes(self, stepper: Stepper, key) -> Sample:
        """Zeros shaped as the stepper's recorded sample: one evaluation of the loop traced, none computed."""
        if isinstance(stepper, DigitalStepper):
            state = stepper.init(key, self.q0, self.qdot0)
            shapes = jax.eval_shape(lambda: stepper.system.period(key, state, stepper.n_sub)[1][0])
        else:
            closed = stepper.system
            shapes = jax.eval_shape(lambda: closed.evaluate(stepper.t0, closed.init(stepper.t0, self.q0,
                                                                                     self.qdot0))[1])
        return jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)

    def signal_shapes(self) -> dict[str, jax.ShapeDtypeStruct]:
        """The shape of every signal an observation or a reward may name (tracing only, nothing computed)."""
        stepper = self._with(jnp.ones(self.rand_low.shape), self.default_action)
        return jax.eval_shape(lambda: self.signals(stepper, self._sample_shapes(stepper, jax.random.key(0)), 0))

    def signals(self, stepper: Stepper, sample: Sample, k) -> dict[str, jax.Array]:
        """Every signal an observation or a reward may name, at the sample of loop step ``k``."""
        closed = _closed(stepper)
        # A joint reference records no Cartesian x_r, x_d (None): those signals are then absent.
        out = {name: jnp.atleast_1d(getattr(sample, name)) for name in SAMPLE if getattr(sample, name) is not None}
        if sample.outer is not None:
            out.update({name: jnp.atleast_1d(v) for name, v in sample.outer.split(sample.outer.flat).items()})
        x, xdot = closed.end_effector(sample.q, sample.qdot)
        t = self._t0() + k * self._dt()
        out.update(x=x, xdot=xdot, e=sample.q - sample.q_r, edot=sample.qdot - sample.qdot_r,
                   phase=jnp.atleast_1d(k / (self.inner * self.max_steps)))
        if sample.x_d is not None:
            out.update(x_error=x - sample.x_d, x_r_error=sample.x_r - sample.x_d)
        op = closed.interaction.operator
        if op is not None:
            out["intent_error"] = x - op.intended(t)[0]
        return out

    def _t0(self):
        return self.stepper.t0

    def _dt(self):
        if isinstance(self.stepper, DigitalStepper):
            return self.stepper.system.loop.period
        return self.stepper.dt

    def _template(self) -> EnvState:
        """A state of the right shapes (zeros): what :meth:`core` ignores when it starts a new episode."""
        stepper = self._with(jnp.ones(self.rand_low.shape), self.default_action)
        carry = jax.eval_shape(lambda: stepper.pack(stepper.init(jax.random.key(0), self.q0, self.qdot0))[0])
        zeros = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), carry)
        # Strong dtypes, as core returns them: a weakly typed leaf would compile reset and step apart.
        count = jnp.zeros((), jnp.int64)
        return EnvState(zeros, count, count, jax.random.key(0), jnp.ones(self.rand_low.shape),
                        jnp.zeros(self.observation_dim), jnp.zeros((), bool))

    def _classify(self, stepper: Stepper, unpack, carry, margin, code):
        """The failure code after a step, in the harness's order: reference, stepper's own, non-finite, joints."""
        now = jnp.where(code != OK, code, jnp.where(stepper.finite(carry), OK, NONFINITE))
        out = outside_limits(stepper.robot, stepper.joints(unpack(carry))[0])
        if out is not None:
            now = jnp.where((now == OK) & out, JOINT_LIMIT, now)
        return jnp.where(margin > 0, now, SINGULAR)

    # --- the functional API ------------------------------------------------------------

    def core(self, state: EnvState, action, key, new_episode):
        """The one program behind reset, step and autoreset: ``(obs, state, reward, terminated, truncated, info)``.

        With ``new_episode`` (a bool, may be traced) true, ``state`` and
        ``action`` are ignored: a new episode starts from ``key`` (its
        randomization factors drawn, the loop initialised) and takes no step.
        Else one control period under ``action`` from ``state``. Either way the
        loop is then evaluated once at the state reached, without advancing,
        for the observation, the reward and ``info``: one loop of single
        stepper steps whose last does not move, so reset and step share one
        compiled program (compile time is most of a short test's time).
        """
        new = jnp.asarray(new_episode)
        if self.action_type == "mode":
            action = self._mode_code(action)
            # A code outside 0-3 cannot be refused inside jit: like a non-finite number, it is a fault.
            finite = ((action >= 0) & (action <= NO_REQUEST)) | new
            applied = jnp.where(finite & ~new, action, self.default_action)
            clipped = jnp.asarray(False)
        else:
            action = jnp.asarray(action, dtype=jnp.float64)
            if action.shape != self.low.shape:
                raise ParameterError("action", f"<array of shape {action.shape}>",
                                     f"an array of shape {self.low.shape} ({self.action_type}: docs/envs.md)")
            finite = jnp.all(jnp.isfinite(action)) | new
            applied = jnp.clip(jnp.where(finite & ~new, action, self.default_action), self.low, self.high)
            clipped = jnp.any(applied != action) & finite & ~new

        def fresh():
            k_draw, k_loop = jax.random.split(key)
            factors = jax.random.uniform(k_draw, self.rand_low.shape, minval=self.rand_low, maxval=self.rand_high)
            start = self._with(factors, applied)
            carry = start.pack(start.init(k_loop, self.q0, self.qdot0))[0]
            return carry, factors, jax.random.key_data(k_loop)

        def kept():
            return state.carry, state.factors, jax.random.key_data(state.key)

        # A branch, not a select: a step from Python (new false at run time) does not pay the initialisation.
        carry0, factors, key_data = jax.lax.cond(new, fresh, kept)
        loop_key = jax.random.wrap_key_data(key_data)
        stepper = self._with(factors, applied)
        shapes = jax.eval_shape(stepper.init, loop_key, self.q0, self.qdot0)
        unpack = stepper.pack(jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes))[1]
        k0 = jnp.where(new, 0, state.k)
        moves = jnp.where(new | ~finite, 0, self.inner)

        def one(j, c):
            carry, margin_min, code_max, _ = c
            moving = j < moves
            carry, (sample, _), margin, code, _ = stepper.advance(loop_key, carry, unpack, k0 + j, 1, moving,
                                                                  None, None, compact=self.compact)
            margin_min = jnp.where(moving, jnp.minimum(margin_min, margin), margin_min)
            code_max = jnp.where(moving & (code_max == OK), code, code_max)
            return carry, margin_min, code_max, sample

        sample0 = self._sample_shapes(stepper, loop_key)
        carry, margin, code, sample = jax.lax.fori_loop(
            0, moves + 1, one, (carry0, jnp.asarray(jnp.inf), jnp.asarray(OK), sample0))
        status = jnp.where(finite, self._classify(stepper, unpack, carry, margin, code), FAULT)
        good = status == OK
        carry = jax.tree.map(lambda a, b: jnp.where(good, a, b), carry, carry0)
        k = k0 + jnp.where(good, moves, 0)
        s = self.signals(stepper, sample, k)
        obs = jnp.where(good, jnp.concatenate([s[name] for name in self.observation]), state.obs)
        cost = sum(w * jnp.sum(s[name] ** 2) for name, w in self.reward_terms)
        reward = jnp.where(new, 0.0, jnp.where(good, -self.control_period * cost, -self.failure_penalty))
        steps = jnp.where(new, 0, state.steps + 1)
        terminated = ~good & ~new
        truncated = good & ~new & (steps >= self.max_steps)
        info = {"status": status, "time": self._t0() + k * self._dt(), "action": applied, "clipped": clipped,
                **{name: v[0] for name, v in s.items() if name.startswith("safety_")}}
        nxt = EnvState(carry, k, steps, loop_key, factors, obs, terminated | truncated)
        return obs, nxt, reward, terminated, truncated, info

    @staticmethod
    def _mode_code(action) -> jax.Array:
        """A ``mode`` action as an int64 scalar; another shape, or a dtype that is not an integer, is one line."""
        action = jnp.asarray(action)
        if action.shape != () or not jnp.issubdtype(action.dtype, jnp.integer):
            raise ParameterError("action", f"<array of shape {action.shape}, {action.dtype}>",
                                 "an integer of shape () (mode: 0 manual, 1 assistive, 2 autonomous, 3 no request; "
                                 "docs/envs.md)")
        return action.astype(jnp.int64)

    def reset(self, key) -> tuple[jax.Array, EnvState]:
        """``(obs, state)`` of a new episode; ``key`` a typed PRNG key (``jax.random.key(seed)``)."""
        obs, state, *_ = self.core(self._template(), self.default_action, key, True)
        return obs, state

    def step(self, state: EnvState, action):
        """``(obs, state, reward, terminated, truncated, info)`` after one control period under ``action``.

        The action contract (docs/envs.md): shape ``(action_dim,)`` (else one
        ParameterError, at trace time); each entry clipped to ``[low, high]``
        (``info["clipped"]``); a non-finite entry makes the step a fault (not
        taken, ``terminated``, status :data:`FAULT`). A ``mode`` action is an
        integer scalar (:data:`MODE_CODES`; another shape or a float dtype is one
        ParameterError at trace time), a code outside 0-3 a fault. ``info["status"]`` is the
        step's code (:data:`STATUSES`), ``info["time"]`` the loop's time (s),
        ``info["action"]`` what was applied, and the safety layer's signals
        (``safety_h_<group>``, ``safety_active_<group>``, ``safety_rows``,
        ``safety_fallback``) are in it where the layer is on.
        """
        return self.core(state, action, state.key, False)

    def step_autoreset(self, state: EnvState, action):
        """:meth:`step`, or a new episode where the last step ended one (Gymnasium's next-step autoreset).

        The step after a terminated or truncated one starts a new episode (its
        key split from the ended one's) and returns its first observation,
        reward 0 and neither flag, as :class:`gymnasium.vector.VectorEnv` does by default.
        """
        return self.core(state, action, jax.random.split(state.key)[1], state.done)

    @property
    def closed_loop(self) -> ClosedLoop:
        """The experiment's closed loop behind the stepper (the digital loop's plant side where digital)."""
        return _closed(self.stepper)

    @property
    def action_dim(self) -> int:
        """Entries of the action: 1 for a ``mode`` action (one integer code, shape ``()``)."""
        return int(self.low.shape[0]) if self.low.ndim else 1




def make(env_file, *, horizon: float | None = None) -> tuple[Env, EnvFile]:
    """``(Env, EnvFile)`` of an environment file (a path, or a shipped file's stem: ``admittance_hri``).

    ``horizon`` (s) overrides the experiment's ``t_final`` as the episode's length (a whole number of
    control periods).

    Raises
    ------
    ParameterError
        One line (an :class:`~phrikit.experiments.ExperimentFileError` for a file's key).
    """
    from phrikit.envs.spec import DATA

    path = env_file
    if not str(env_file).endswith(".yaml"):
        path = DATA / f"{env_file}.env.yaml"
    spec, experiment_path = load_env_file(path)
    config = load_experiment(experiment_path)
    built = build(config)
    names = list(built.controllers)
    name = spec.controller or names[0]
    if name not in built.controllers:
        raise ParameterError("controller", name, f"one of the experiment's controllers: {', '.join(names)}")
    controller = built.controllers[name]
    n = built.robot.n_joints
    low, high = (np.asarray([] if b is None else b, float) for b in (spec.action.low, spec.action.high))
    shaper_index, gains = -1, ()
    if spec.action.type == "mode":
        shaper_index = _shaper_index(built.reference, CooperationModes, "mode", (
            "an experiment with reference.modes (the cooperation modes whose takeover latch a mode request acts "
            "on), or damping, residual or gains"))
        # Integer codes: the bounds of Gymnasium's Discrete(4), not clipped (a code outside them is a fault).
        low, high, default = np.asarray(0), np.asarray(NO_REQUEST), np.asarray(NO_REQUEST)
    elif spec.action.type == "gains":
        gains, default = _gains_action(config, name, controller, spec.action, low, high)
    elif spec.action.type == "residual":
        if low.shape != (n,):
            raise ParameterError("action.low", spec.action.low, f"{n} numbers (one residual torque per joint, N m)")
        controller = ResidualTorque(controller, jnp.zeros(n))
        default = np.clip(np.zeros(n), low, high)
    else:
        shaper_index = _shaper_index(built.reference, VariableAdmittance, "damping",
                                     "residual, or an experiment with reference.variable_admittance (damping)")
        if low.shape != (1,):
            raise ParameterError("action.low", spec.action.low, "one number (the damping ratio)")
        default = np.clip(np.ones(1), low, high)
    sim = config.simulation
    t_final = sim.t_final if horizon is None else horizon
    if built.digital is None:
        system, q0, qdot0, grid = checks.prepare(
            built.robot, controller, built.reference, built.interaction, config.initial_state.q0,
            config.initial_state.qdot0, t_final, sim.dt, 0.0, 1, min(sim.metrics_window, t_final), "ignore", 1)
        stepper: Stepper = ContinuousStepper(system, np.asarray(grid[0]), np.asarray(grid[1]))
        dt = sim.dt
    else:
        loop, _, n_sub, system, q0, qdot0, grid = checks.prepare_digital(
            built.robot, controller, built.reference, q0=config.initial_state.q0, qdot0=config.initial_state.qdot0,
            t_final=t_final, dt=sim.dt, interaction=built.interaction, t0=0.0, save_every=1,
            metrics_window=min(sim.metrics_window, t_final), on_failure="ignore", unroll=1,
            digital=built.loop_for(name))
        stepper = DigitalStepper(DigitalSystem(system, loop), np.asarray(grid[0]), n_sub)
        dt = float(loop.period)
    inner = round(spec.control_period / dt)
    if inner < 1 or not np.isclose(inner * dt, spec.control_period, rtol=1e-9):
        raise ParameterError("control_period", spec.control_period,
                             f"a whole number (>= 1) of the loop's step {dt:g} s")
    max_steps = round(t_final / spec.control_period)
    if not np.isclose(max_steps * spec.control_period, t_final, rtol=1e-9):
        raise ParameterError("horizon", t_final, f"a whole number of control periods {spec.control_period:g} s")
    rand = tuple(spec.randomize)
    for path in rand:
        try:
            leaf = _leaf_getter(path)(system)
        except AttributeError:
            leaf = None
        if not isinstance(leaf, jax.Array | np.ndarray):
            raise ParameterError(f"randomize.{path}", path, "a dotted path to an array leaf of the closed loop "
                                 "(e.g. interaction.operator.stiffness)")
    env = Env(
        stepper, jnp.asarray(q0), jnp.asarray(qdot0), jnp.asarray(low), jnp.asarray(high), jnp.asarray(default),
        jnp.asarray([spec.randomize[p][0] for p in rand], float), jnp.asarray([spec.randomize[p][1] for p in rand],
                                                                              float),
        float(spec.failure_penalty), float(spec.control_period), jnp.asarray(max_steps), inner, spec.action.type,
        tuple(spec.observation), tuple(spec.reward.items()), rand, shaper_index, compact=spec.compact, gains=gains,
    )
    shapes = env.signal_shapes()
    for field, given in (("observation", spec.observation), ("reward", list(spec.reward))):
        for name in given:
            if name not in shapes:
                raise ParameterError(field, name, f"a signal of this loop: {', '.join(sorted(shapes))}")
    n_obs = sum(int(np.prod(shapes[name].shape)) for name in spec.observation)
    return dataclasses.replace(env, observation_dim=n_obs), spec


def _shaper_index(reference, cls: type, action: str, allowed: str) -> int:
    """Where the first ``cls`` stage is in the reference's shaper chain; none: one line on ``action.type``."""
    found = [i for i, s in enumerate(getattr(reference, "shapers", ())) if isinstance(s, cls)]
    if not found:
        raise ParameterError("action.type", action, allowed)
    return found[0]


def _gains_action(config, name: str, controller, action, low: np.ndarray, high: np.ndarray):
    """``(gains, default)`` of a ``gains`` action: each named gain's shape, and the file's values clipped.

    The bounds are checked by the controller's own class: the experiment is built with every gain at its
    ``low``, then at its ``high`` (a gain the class refuses at either end is one line naming it).
    """
    declared = [p.name for p in type(controller).PARAMETERS if p.kind in ("real", "per_joint")]
    names = action.gains or []
    if not names or len(set(names)) != len(names) or any(g not in declared for g in names):
        raise ParameterError("action.gains", action.gains, f"distinct gain names of {name}: {', '.join(declared)}")
    shapes = tuple((g, tuple(np.shape(getattr(controller, g)))) for g in names)
    sizes = [int(np.prod(shape)) for _, shape in shapes]
    if low.shape != (sum(sizes),):
        said = ", ".join(f"{g} ({k})" for g, k in zip(names, sizes, strict=True))
        raise ParameterError("action.low", action.low, f"{sum(sizes)} numbers, one per entry of {said}")
    index = next(i for i, c in enumerate(config.controllers) if c.label == name)
    section = config.controllers[index]
    for field, ends in (("action.low", low), ("action.high", high)):
        pieces = np.split(ends, np.cumsum(sizes)[:-1])
        values = {g: (float(x[0]) if shape == () else x.tolist()) for (g, shape), x in zip(shapes, pieces, strict=True)}
        try:
            changed = type(section).model_validate({**section.model_dump(), **values})
            build(config.model_copy(update={"controllers": [*config.controllers[:index], changed,
                                                            *config.controllers[index + 1:]]}))
        except (ValidationError, ParameterError) as exc:
            if isinstance(exc, ParameterError):
                why = exc.args[0]
            else:
                first = exc.errors()[0]
                why = f"{'.'.join(map(str, first['loc']))}: {first['msg']}"
            raise ParameterError(field, ends.tolist(), f"values {name}'s gains accept ({why})") from None
    default = np.clip(np.concatenate([np.ravel(getattr(controller, g)) for g in names]), low, high)
    return shapes, default
