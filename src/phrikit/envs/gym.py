"""Gymnasium's interfaces over the functional environment: :class:`PhriEnv` (one) and :class:`PhriVectorEnv`
(``vmap``, next-step autoreset).

Both call one compiled program per environment structure (:meth:`Env.core`,
shared by every instance of that structure in the process: reset and step are
the same program), so a second environment of one file costs no compile.
Observations and actions are float64 arrays; units per environment in docs/envs.md.
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import equinox as eqx
import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from phrikit.envs.core import MODE_CODES, STATUSES, Env, make
from phrikit.errors import ParameterError

__all__ = ["PhriEnv", "PhriVectorEnv"]


@functools.lru_cache(maxsize=32)
def _program(static: Env, batched: bool):
    """The jitted :meth:`Env.core` of one environment structure (``static``: its non-array part)."""
    def core(params, state, action, key, new):
        return eqx.combine(params, static).core(state, action, key, new)

    return jax.jit(jax.vmap(core, in_axes=(None, 0, 0, 0, 0)) if batched else core)


@jax.jit
def _next_keys(keys):
    """The key each environment's next episode starts from (:meth:`Env.step_autoreset`'s)."""
    return jax.vmap(lambda k: jax.random.split(k)[1])(keys)


def _action(action, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as a float64 array; anything that is not numbers is one ParameterError."""
    try:
        return np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError("action", action, f"an array of numbers of shape {shape}") from None


def _mode_actions(action, shape: tuple[int, ...]) -> np.ndarray:
    """``mode`` actions as int64 (shape ``shape``); a float, a bool, a code outside 0-3 or another shape is one line."""
    a = np.asarray(action) if not isinstance(action, str) else None
    if (a is None or a.shape != shape or not np.issubdtype(a.dtype, np.integer)
            or not ((a >= 0) & (a < len(MODE_CODES))).all()):
        codes = ", ".join(f"{k} {name}" for k, name in MODE_CODES.items())
        what = "an integer" if shape == () else f"integers, shape {shape}"
        raise ParameterError("action", action, f"{what}: a mode code ({codes}; docs/envs.md)")
    return a.astype(np.int64)


def _host_info(info: dict) -> dict[str, Any]:
    out = {name: np.asarray(v) for name, v in info.items()}
    out["status_name"] = np.vectorize(STATUSES.get, otypes=[object])(out["status"]) if out["status"].ndim else \
        STATUSES[int(out["status"])]
    return out


class _Base:
    """What the single and the vector environment share: their spaces, the reset call, the action check."""

    env: Env

    def _begin(self, template, actions, keys, new):
        out = self._fn(self._params, template, actions, keys, new)
        obs, self._state = out[0], out[1]
        return np.asarray(obs), _host_info(out[5])

    def _checked(self, action) -> np.ndarray:
        if self._state is None:
            raise ParameterError("step", "before reset", "call reset() first")
        if self.env.action_type == "mode":
            return _mode_actions(action, self.action_space.shape)
        return _action(action, self.action_space.shape)

    def _spaces(self):
        obs = spaces.Box(-np.inf, np.inf, (self.env.observation_dim,), np.float64)
        if self.env.action_type == "mode":
            return obs, spaces.Discrete(len(MODE_CODES))  # MODE_CODES: 0 manual ... 3 no request
        act = spaces.Box(np.asarray(self.env.low), np.asarray(self.env.high), dtype=np.float64)
        return obs, act


class PhriEnv(_Base, gymnasium.Env):
    """One phrikit environment as a :class:`gymnasium.Env` (``gymnasium.make("phrikit/AdmittanceHRI-v0")``).

    ``env_file``: a shipped environment's stem (``admittance_hri``) or a path;
    ``horizon``: the episode's length, s (default the experiment's ``t_final``).
    ``info`` carries ``status`` (code), ``status_name``, ``time`` (s), ``action``
    (applied, after clipping), ``clipped`` and the safety layer's signals.
    A ``mode`` environment's action space is ``Discrete(4)`` (:data:`~phrikit.envs.MODE_CODES`:
    0 manual, 1 assistive, 2 autonomous, 3 no request); anything else is one ParameterError line.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, env_file: str = "admittance_hri", horizon: float | None = None):
        self.env, self.file = make(env_file, horizon=horizon)
        self._params, static = eqx.partition(self.env, eqx.is_array)
        self._fn = _program(static, False)
        self._template = self.env._template()
        self.observation_space, self.action_space = self._spaces()
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        seed = int(self.np_random.integers(2**31)) if seed is None else seed
        return self._begin(self._template, self.env.default_action, jax.random.key(seed), jnp.asarray(True))

    def step(self, action):
        a = self._checked(action)
        obs, self._state, reward, terminated, truncated, info = self._fn(
            self._params, self._state, a, self._state.key, jnp.asarray(False))
        return np.asarray(obs), float(reward), bool(terminated), bool(truncated), _host_info(info)


class PhriVectorEnv(_Base, VectorEnv):
    """``num_envs`` copies of one environment stepped together by ``jax.vmap``, with next-step autoreset.

    The step after an episode ends starts a new one in that slot (reward 0,
    neither flag), Gymnasium's default :class:`~gymnasium.vector.AutoresetMode`.
    ``reset(seed=s)`` seeds slot ``i`` with ``s + i``, so slot ``i`` follows
    ``PhriEnv().reset(seed=s + i)`` step for step.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, env_file: str = "admittance_hri", num_envs: int = 1, horizon: float | None = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ParameterError("num_envs", num_envs, "an integer >= 1")
        self.env, self.file = make(env_file, horizon=horizon)
        self._params, static = eqx.partition(self.env, eqx.is_array)
        self._fn = _program(static, True)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = self._spaces()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._state = None

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is None:
            seeds = [int(s) for s in np.random.default_rng().integers(2**31, size=self.num_envs)]
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ParameterError("seed", seed, f"an integer, or a list of {self.num_envs} integers")
        keys = jnp.stack([jax.random.key(s) for s in seeds])
        template = jax.tree.map(lambda a: jnp.broadcast_to(a, (self.num_envs, *a.shape)), self.env._template())
        actions = jnp.broadcast_to(self.env.default_action, (self.num_envs, *self.env.default_action.shape))
        return self._begin(template, actions, keys, jnp.ones(self.num_envs, bool))

    def step(self, actions):
        a = self._checked(actions)
        if a.shape != self.action_space.shape:
            raise ParameterError("actions", f"<array of shape {a.shape}>",
                                 f"an array of shape {self.action_space.shape}")
        obs, self._state, reward, terminated, truncated, info = self._fn(
            self._params, self._state, a, _next_keys(self._state.key), self._state.done)
        return np.asarray(obs), np.asarray(reward), np.asarray(terminated), np.asarray(truncated), _host_info(info)
