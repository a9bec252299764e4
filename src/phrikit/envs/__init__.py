"""Learning in the loop: phrikit's experiments as reinforcement-learning environments (docs/envs.md).

- :mod:`~phrikit.envs.core`: the functional API (``reset(key)``,
  ``step(state, action)``, pure JAX, jittable and vmappable) on the stepper
  every simulation runs through; :func:`make` builds it from an environment file.
- :mod:`~phrikit.envs.spec`: environment files (an experiment file plus an
  action mapping, a control period, observations and a reward).
- :mod:`~phrikit.envs.gym`: :class:`PhriEnv` and :class:`PhriVectorEnv`, the
  Gymnasium interfaces (``[envs]`` extra), registered on import as
  ``phrikit/AdmittanceHRI-v0``, ``phrikit/ResidualTracking-v0``,
  ``phrikit/PandaAssist-v0`` and ``phrikit/TakeoverHRI-v0`` when Gymnasium is installed.
"""

from __future__ import annotations

from phrikit.envs.core import FAULT, MODE_CODES, STATUSES, Env, EnvState, ResidualTorque, make
from phrikit.envs.spec import EnvFile, load_env_file, shipped_envs

__all__ = [
    "FAULT",
    "MODE_CODES",
    "STATUSES",
    "Env",
    "EnvFile",
    "EnvState",
    "PhriEnv",
    "PhriVectorEnv",
    "ResidualTorque",
    "load_env_file",
    "make",
    "shipped_envs",
]

#: Gymnasium id -> the shipped environment file's stem.
REGISTERED = {
    "phrikit/AdmittanceHRI-v0": "admittance_hri",
    "phrikit/ResidualTracking-v0": "residual_tracking",
    "phrikit/PandaAssist-v0": "panda_assist",
    "phrikit/TakeoverHRI-v0": "takeover_hri",
}


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # the functional API needs no Gymnasium; PhriEnv says how to install it
        return
    for env_id, stem in REGISTERED.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point="phrikit.envs.gym:PhriEnv", kwargs={"env_file": stem},
                               vector_entry_point="phrikit.envs.gym:PhriVectorEnv")


def __getattr__(name: str):
    if name in ("PhriEnv", "PhriVectorEnv"):
        try:
            from phrikit.envs import gym
        except ImportError as exc:
            raise ImportError(f"phrikit.envs.{name} needs Gymnasium: pip install 'phrikit[envs]' ({exc})") from None
        return getattr(gym, name)
    raise AttributeError(f"module 'phrikit.envs' has no attribute {name!r}")


_register()
