"""Environment files: an experiment file plus an action mapping, a control period, observations and a reward.

An environment file (YAML, validated by pydantic, one-line errors as an
experiment file's) names the experiment it runs and how a learner acts on
it; docs/envs.md lists the keys and the shipped files (``data/*.env.yaml``).
Units: SI (s, m, N, N m).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from phrikit.experiments import ExperimentFileError, resolve_experiment
from phrikit.experiments.schema import read_file
from phrikit.yamlfile import Loader, explain

__all__ = ["ActionConfig", "EnvFile", "load_env_file", "shipped_envs"]

DATA = Path(__file__).resolve().parent / "data"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class ActionConfig(_Strict):
    """How the action vector enters the closed loop, and its bounds (clipped there)."""

    type: Literal["damping", "residual", "gains", "mode"] = Field(description=(
        "damping: the variable admittance's damping ratio (a fraction of Cd, one number); residual: a joint "
        "torque added to the controller's U, N m, one per joint; gains: the controller's gains named in "
        "`gains`, in their own units; mode: a request to the cooperation modes' takeover latch, a discrete "
        "code (0 manual, 1 assistive, 2 autonomous, 3 no request), no bounds"))
    gains: list[str] | None = Field(None, min_length=1, description=(
        "gains only: the controller's gain names the action sets, in order (a number each, or one per joint "
        "for a per-joint gain such as eta or kp)"))
    low: list[float] | None = Field(None, min_length=1, description=(
        "lower bound of each action entry (the action's unit); every type but mode"))
    high: list[float] | None = Field(None, min_length=1, description="upper bound of each action entry")


class EnvFile(_Strict):
    """One environment file."""

    id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_/]+-v[0-9]+$", description="the Gymnasium id, NAME-vN")]
    experiment: Annotated[str, Field(min_length=1, description=(
        "an experiment file, relative to this file, or a shipped experiment's name"))]
    controller: str | None = Field(None, description="one of the experiment's controller names (default: the first)")
    control_period: float = Field(gt=0, description=(
        "s, one environment step: a whole number of the loop's steps (simulation.dt, or the digital period)"))
    action: ActionConfig
    observation: list[str] = Field(min_length=1, description="signal names, concatenated (docs/envs.md)")
    reward: dict[str, float] = Field(min_length=1, description=(
        "signal name -> weight w: reward = -control_period * sum of w |signal|^2"))
    randomize: dict[str, list[float]] = Field(default_factory=dict, description=(
        "a closed-loop leaf (dotted path, e.g. interaction.operator.stiffness) -> [low, high]: the leaf "
        "times a factor drawn uniformly per episode"))
    failure_penalty: float = Field(10.0, ge=0, description="reward of the step on which the episode fails")
    compact: bool = Field(False, description=(
        "step the loop in its one-copy layout (Stepper.advance's compact): a third less compile time for a "
        "large loop (the Panda's), slower steps"))


def shipped_envs() -> dict[str, Path]:
    """Gymnasium id -> environment file shipped with phrikit."""
    out = {}
    for path in sorted(DATA.glob("*.env.yaml")):
        out[load_env_file(path).id] = path
    return out


def load_env_file(path: str | Path) -> tuple[EnvFile, Path]:
    """``(EnvFile, path of its experiment file)`` of an environment file; errors are one line.

    Raises
    ------
    ExperimentFileError
        ``FILE: key = VALUE is invalid: WHAT IS ALLOWED``.
    """
    path = Path(path)
    source = str(path)
    text = read_file(path, "an environment file")
    try:
        data = yaml.load(text, Loader=Loader)  # a SafeLoader
    except yaml.YAMLError as exc:
        raise ExperimentFileError(source, "yaml", None, "", message=f"not valid YAML: {exc}") from None
    try:
        env = EnvFile.model_validate(data)
    except ValidationError as exc:
        raise ExperimentFileError(source, *explain(exc.errors()[0], EnvFile)) from None
    action = env.action
    if action.type == "mode":
        for key in ("low", "high", "gains"):
            if getattr(action, key) is not None:
                raise ExperimentFileError(source, f"action.{key}", getattr(action, key),
                                          "absent: a mode action is a code 0-3 (0 manual, 1 assistive, 2 autonomous, "
                                          "3 no request), it has no bounds")
    elif action.low is None or action.high is None:
        key = "action.low" if action.low is None else "action.high"
        raise ExperimentFileError(source, key, None, f"a list of numbers: a {action.type} action's bounds")
    elif len(env.action.low) != len(env.action.high) or any(
            lo > hi for lo, hi in zip(env.action.low, env.action.high, strict=False)):
        raise ExperimentFileError(source, "action.high", env.action.high,
                                  f"as many numbers as action.low = {env.action.low}, each >= its low")
    for key, bounds in env.randomize.items():
        if len(bounds) != 2 or bounds[0] > bounds[1]:
            raise ExperimentFileError(source, f"randomize.{key}", bounds, "[low, high] with low <= high")
    local = path.parent / env.experiment
    experiment = local if local.exists() else resolve_experiment(env.experiment)
    return env, experiment
