"""Tuning files: a base experiment, the controllers to tune, bounded parameters, an objective, scenarios.

A tuning file (YAML, ``docs/tuning.md``)::

    name: tune_rise
    base: paper_tracking            # a shipped experiment, or a path (relative to this file)
    controllers: [RISE]             # each tuned on its own; labels of the base, or controller sections
    set: {simulation.t_final: 2.0}  # fixed changes, key path -> value (the sweep files' syntax)
    parameters:                     # key path -> bounds and the transform the optimiser works in
      controllers[RISE].ks: {bounds: [1.0, 200.0], transform: log}
      controllers[RISE].eta: {bounds: [0.5, 10.0], transform: affine}
    objective:
      terms: [{metric: E2a_e, weight: 1.0}, {metric: E2a_U, weight: 0.01}]
      aggregate: mean               # or cvar (the mean of the worst 1 - alpha of the scenarios)
    scenarios:                      # the training set, in the sweep files' syntax
      factors: {robot.b1: {relative: 20}}
      design: lhs
      samples: 8
      seed: 0
    held_out: {samples: 8, seed: 1} # the same factors drawn with another seed
    constraints:                    # penalties weight * max(0, required - achieved margin)^2
      torque_limit: {limit: 50.0, margin: 0.1, weight: 100.0}
      iso: {margin: 0.3, regions: [hands_fingers], weight: 100.0}   # ISO/TS 15066 audit margin
      safety: {margin: {box: 0.002}, weight: 1.0e4}                # the safety layer's barrier h, per group
      stability: {margin: 5.0, weight: 10.0, settle: 2.0}          # the stability oracle's decay, 1/s

Scenario sets and parameter paths are checked by the sweep files' own loader
(:func:`phrikit.sweeps.spec.parse_sweep`): the same key-path syntax, the same
"did you mean", the same controller bounds; every problem is one line naming
the tuning file's key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

from phrikit.errors import ParameterError
from phrikit.experiments.schema import ExperimentFileError, read_file
from phrikit.safety.iso15066 import select_regions
from phrikit.safety.layer import GROUPS
from phrikit.sweeps.spec import Factor, Sweep, SweepFile, parse_sweep, split_path, validate_yaml

__all__ = ["FORCE_METRICS", "GRADIENT_BLOCKERS", "JOINT_METRICS", "METHODS", "METRICS", "OPERATOR_METRICS",
           "Tuning", "TuningFile", "check_gradient", "load_tuning", "parse_tuning"]

#: Per-joint metrics (docs/model.md section 6): a term takes one joint or their sum.
JOINT_METRICS = ("E2a_e", "E2a_U", "Ema", "max_e", "max_U")
#: Metrics of the human force (scripted, or a simulated operator's): the energy exchanged, J, and the
#: human effort (RMS |F_h|), N.
FORCE_METRICS = ("interaction_energy", "human_effort")
#: Metrics that need a simulated operator (``interaction.operator``): how well its intent is followed, m.
OPERATOR_METRICS = ("intent_error",)
#: Per-scenario metrics an objective term may name: the per-joint ones, the human force's peak (N) and the
#: human force's and the operator's.
METRICS = (*JOINT_METRICS, "peak_F_h", *FORCE_METRICS, *OPERATOR_METRICS)
METHODS = ("adam", "lbfgs", "optuna", "cmaes")

_Num = Annotated[float, Field(strict=False, allow_inf_nan=False)]
_Pos = Annotated[float, Field(strict=False, allow_inf_nan=False, gt=0)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ParameterSpec(_Model):
    """One tuned value: its bounds and the coordinate the optimiser moves in (log needs low > 0)."""

    bounds: Annotated[list[_Num], Field(min_length=2, max_length=2, description="[low, high], high > low")]
    transform: Literal["log", "affine"] = "log"

    @model_validator(mode="after")
    def _order(self):
        lo, hi = self.bounds
        if not hi > lo:
            raise ValueError(f"bounds: [low, high] with high > low (given {self.bounds})")
        if self.transform == "log" and not lo > 0:
            raise ValueError(f"bounds: low > 0 with transform log (given {self.bounds}; use transform: affine)")
        return self


class Term(_Model):
    """``weight * metric``, of one joint (1-based) or summed over the joints."""

    metric: Literal[METRICS]
    weight: _Pos = 1.0
    joint: Annotated[int, Field(strict=True, ge=1, description="1-based joint; left out: the sum over joints")] | None \
        = None


class Objective(_Model):
    terms: Annotated[list[Term], Field(min_length=1, description="weighted metrics, summed")]
    aggregate: Literal["mean", "cvar"] = "mean"
    alpha: Annotated[float, Field(strict=False, gt=0, lt=1, description="CVaR level: the worst 1 - alpha")] = 0.8


class Scenarios(_Model):
    factors: Annotated[dict[str, Factor], Field(min_length=1, description="key path -> how it varies")]
    design: Literal["grid", "random", "sobol", "lhs"] = "lhs"
    samples: Annotated[int, Field(strict=True, ge=1, description="training scenarios")] | None = None
    seed: Annotated[int, Field(strict=True, ge=0)] = 0


class HeldOut(_Model):
    samples: Annotated[int, Field(strict=True, ge=1, description="held-out scenarios")]
    seed: Annotated[int, Field(strict=True, ge=0, description="a seed other than the training set's")]


class TorqueLimit(_Model):
    """Penalty ``weight * sum_j max(0, max|tau_j| / limit_j - (1 - margin))^2``; a scenario whose
    ``max|tau_j|`` passes ``fail_above * limit_j`` has failed (a loop that rings without diverging)."""

    limit: _Pos | Annotated[list[_Pos], Field(min_length=1)]
    margin: Annotated[float, Field(strict=False, ge=0, lt=1, description="fraction of the limit kept free")] = 0.1
    weight: _Pos = 100.0
    fail_above: Annotated[float, Field(strict=False, gt=1, allow_inf_nan=False,
                                       description="multiple of the limit past which a scenario fails")] | None = 10.0


class IsoMargin(_Model):
    """Penalty ``weight * max(0, margin - m)^2``, ``m`` the ISO/TS 15066 audit's worst margin ``1 - v / v_max``
    over the run and the chosen regions (:func:`phrikit.safety.audit`)."""

    margin: Annotated[float, Field(strict=False, ge=0, lt=1, description="required worst margin 1 - v/v_max")] = 0.2
    regions: Annotated[list[str], Field(min_length=1)] | None = None
    contact: Literal["transient", "quasi_static"] = "transient"
    payload: Annotated[float, Field(strict=False, ge=0, allow_inf_nan=False, description="kg")] = 0.0
    weight: _Pos = 100.0


class SafetyMargin(_Model):
    """Penalty ``weight * sum_g max(0, margin_g - min_t h_g)^2`` on the safety layer's barrier values ``h_g``
    (``safety_h_<group>``, in the group's unit: m/s, W, J, rad/s, rad, m)."""

    margin: Annotated[dict[Literal[GROUPS], Annotated[float, Field(strict=False, ge=0, allow_inf_nan=False)]],
                      Field(min_length=1, description="group -> required smallest h")]
    weight: _Pos = 100.0


class StabilityMargin(_Model):
    """Penalty ``weight * max(0, margin - d)^2``, ``d`` the analytic oracle's decay at the tuned parameters
    (:func:`phrikit.stability.traced_margin`): ``-max Re(lambda)`` (1/s) of the continuous loop, or ``1 -``
    the spectral radius of the digital loop's period map, linearized at the rest point the loop settles to in
    ``settle`` s with time frozen at ``t`` s (:func:`phrikit.stability.operating_point`)."""

    margin: Annotated[float, Field(strict=False, allow_inf_nan=False,
                                   description="required decay: 1/s (continuous) or 1 - spectral radius")] = 0.0
    weight: _Pos = 100.0
    t: Annotated[float, Field(strict=False, ge=0, allow_inf_nan=False, description="frozen time, s")] = 0.0
    settle: Annotated[float, Field(strict=False, ge=0, allow_inf_nan=False, description="settling time, s")] = 8.0
    smoothing: Annotated[_Pos, Field(description="softmax width of the max, in the margin's unit")] = 1e-3


class Constraints(_Model):
    torque_limit: TorqueLimit | None = None
    iso: IsoMargin | None = None
    safety: SafetyMargin | None = None
    stability: StabilityMargin | None = None


class _TuningOwn(_Model):
    """The keys a tuning file has beyond the sweep file's ``name``, ``title``, ``description``, ``base``,
    ``controllers`` and ``set`` (the same fields: see :data:`TuningFile`)."""

    parameters: Annotated[dict[str, ParameterSpec], Field(min_length=1, description="key path -> bounds")]
    objective: Objective
    scenarios: Scenarios
    held_out: HeldOut
    constraints: Constraints = Field(default_factory=Constraints)
    failure_penalty: Annotated[_Pos, Field(description="cost of a failed scenario")] = 1000.0
    sign_width: Annotated[_Pos, Field(description="tanh width of the sign surrogate's gradient")] = 0.01
    gradient: Literal["auto", "forward", "reverse"] = "auto"
    method: Literal["adam", "lbfgs", "optuna", "cmaes"] = "adam"
    budget: Annotated[int, Field(strict=True, ge=1, description="gradient steps or trials")] = 50
    starts: Annotated[int, Field(strict=True, ge=1, description="starts of the gradient methods (adam, lbfgs): "
                                 "the base values, then a Latin hypercube in the unit box")] = 1
    learning_rate: Annotated[_Pos, Field(description="Adam step in the unit coordinate")] = 0.05
    batch: Annotated[int, Field(strict=True, ge=1, description="trials evaluated together (optuna, cmaes)")] = 8
    seed: Annotated[int, Field(strict=True, ge=0)] = 0


#: One tuning file, as written: the sweep file's first six keys (their very fields) and :class:`_TuningOwn`'s.
TuningFile = create_model(
    "TuningFile", __base__=_TuningOwn, __doc__="One tuning file, as written.",
    **{k: (SweepFile.model_fields[k].annotation, SweepFile.model_fields[k])
       for k in ("name", "title", "description", "base", "controllers", "set")},
)


class Tuning:
    """A validated tuning file: the file, its training and held-out scenario sets (as sweeps), the parameters.

    Attributes
    ----------
    file : TuningFile
    source : str
    train, held_out : Sweep
        The scenario sets: the base experiment (``set:`` applied, the tuned controllers only) and the
        factor values of each scenario (``Sweep.values()``), drawn with the two seeds.
    controllers : list of str
        Labels of the tuned controllers.
    paths : list of str
        Parameter key paths, in file order.
    """

    def __init__(self, file: _TuningOwn, source: str, train: Sweep, held_out: Sweep, base_dir: str):
        self.file, self.source, self.train, self.held_out, self.base_dir = file, source, train, held_out, base_dir
        self.controllers = list(train.controllers)
        self.paths = list(file.parameters)
        self.specs = [file.parameters[p] for p in self.paths]

    @property
    def name(self) -> str:
        return self.file.name

    def applies(self, controller: str, path: str) -> bool:
        """Whether parameter ``path`` names a value of ``controller`` (a key outside ``controllers`` always)."""
        parts = split_path(path)
        if parts[0] != "controllers":
            return True
        if parts[1] == "*":
            return parts[2] in self.train.for_controller(controller)["controllers"][0]
        return parts[1] == controller

    @staticmethod
    def path_for(controller: str, path: str) -> str:
        """``path`` with ``controllers[*]`` naming ``controller`` (``controllers[RISE].ks``)."""
        return path.replace("controllers[*]", f"controllers[{controller}]")

    def start(self, controller: str, path: str) -> float:
        """The base value of parameter ``path`` for ``controller`` (a list's first item): the starting point."""
        value = self.train.base_value(self.path_for(controller, path))
        return float(value[0] if isinstance(value, list) else value)

    def parameters_of(self, controller: str) -> list[int]:
        """Indices of the parameters tuned for ``controller``."""
        return [k for k, p in enumerate(self.paths) if self.applies(controller, p)]


#: Digital-loop components that block the gradient methods (adam, lbfgs), and why.
GRADIENT_BLOCKERS = {
    "encoder": "it rounds q to whole counts (round() has derivative 0 almost everywhere, so every gradient "
               "through the sensed q would be cut)",
}


def check_gradient(tuning: Tuning, method: str) -> None:
    """Refuse, in one line, a gradient method on a base whose digital loop has a component in
    :data:`GRADIENT_BLOCKERS` (Optuna and CMA-ES need no derivative and run it)."""
    if method not in ("adam", "lbfgs"):
        return
    impl = tuning.train.base.get("implementation") or {}
    if impl.get("mode", "continuous") != "digital":
        return
    for name, why in GRADIENT_BLOCKERS.items():
        if impl.get(name) is not None:
            raise ExperimentFileError(
                tuning.source, f"base: implementation.{name}", impl[name],
                f"null for --method {method}: {why}; tune this loop with optuna or cmaes, or without the {name}")


def load_tuning(path: str | Path) -> Tuning:
    """Read and validate a tuning file; every problem is one :class:`ExperimentFileError` line."""
    path = Path(path)
    return parse_tuning(read_file(path, "a tuning file"), source=str(path), base_dir=path.resolve().parent)


def parse_tuning(text: str, source: str = "<string>", *, base_dir: str | Path | None = None) -> Tuning:
    """Validate tuning YAML given as text (see :func:`load_tuning`); ``base_dir``: where ``base:`` paths start."""
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    file = validate_yaml(text, source, TuningFile)
    sc = file.scenarios
    common = {"name": file.name, "base": file.base, "set": file.set, "design": sc.design,
              **({"controllers": file.controllers} if file.controllers is not None else {})}
    train = _sweep(source, base_dir, {**common, "factors": _factors(sc.factors), "samples": sc.samples,
                                      "seed": sc.seed}, "scenarios.")
    if file.held_out.seed == sc.seed and sc.design != "grid":
        raise ExperimentFileError(source, "held_out.seed", file.held_out.seed,
                                  f"a seed other than scenarios.seed = {sc.seed} (the held-out set is drawn apart)")
    held = _sweep(source, base_dir, {**common, "factors": _factors(sc.factors), "samples": file.held_out.samples,
                                     "seed": file.held_out.seed, "design": "random" if sc.design == "grid"
                                     else sc.design}, "held_out.")
    # The parameters as uniform factors: the sweep loader checks each path, that it is a number, that it is
    # outside simulation:, and that the bounds stay within what the controller declares.
    _sweep(source, base_dir, {**common, "factors": {p: {"uniform": s.bounds} for p, s in file.parameters.items()},
                              "samples": 1, "design": "random"}, "parameters.")
    for path, spec in file.parameters.items():
        if path in sc.factors:
            raise ExperimentFileError(source, f"parameters.{path}", spec.bounds,
                                      "a key path that is not also a scenario factor")
    tuning = Tuning(file, source, train, held, train.base_dir)
    for c in tuning.controllers:
        if not tuning.parameters_of(c):
            raise ExperimentFileError(source, "parameters", ", ".join(tuning.paths),
                                      f"at least one key path of controller {c!r}")
        for k in tuning.parameters_of(c):
            first = tuning.start(c, tuning.paths[k])
            lo, hi = tuning.specs[k].bounds
            if not lo <= first <= hi:
                raise ExperimentFileError(source, f"parameters.{tuning.paths[k]}", tuning.specs[k].bounds,
                                          f"bounds around {c}'s base value {first:g} (the starting point)")
    base = train.base
    if (base.get("plant") or {}).get("type", "jax") != "jax":
        raise ExperimentFileError(source, "base", file.base, "an experiment on the JAX plant (MuJoCo's C plant "
                                  "steps outside JAX, so neither a gradient nor a vectorised trial runs through it)")
    tl = file.constraints.torque_limit
    n = len(base["initial_state"]["q0"])
    if tl is not None and isinstance(tl.limit, list) and len(tl.limit) != n:
        raise ExperimentFileError(source, "constraints.torque_limit.limit", tl.limit,
                                  f"one number, or {n} (one per joint)")
    operator = (base.get("interaction") or {}).get("operator") is not None
    force = operator or (base.get("interaction") or {}).get("human_force") is not None
    for i, term in enumerate(file.objective.terms):
        if term.joint is not None and term.metric not in JOINT_METRICS:
            raise ExperimentFileError(source, f"objective.terms[{i}].joint", term.joint,
                                      f"no joint for {term.metric} (a per-joint metric: {', '.join(JOINT_METRICS)})")
        if term.joint is not None and term.joint > n:
            raise ExperimentFileError(source, f"objective.terms[{i}].joint", term.joint, f"a joint 1 to {n}")
        if term.metric in FORCE_METRICS and not force:
            raise ExperimentFileError(source, f"objective.terms[{i}].metric", term.metric,
                                      "a metric of this base (it has no human force: interaction.human_force "
                                      "and interaction.operator are null)")
        if term.metric in OPERATOR_METRICS and not operator:
            raise ExperimentFileError(source, f"objective.terms[{i}].metric", term.metric,
                                      "a metric of this base (intent_error needs a simulated operator, "
                                      "interaction.operator)")
    iso = file.constraints.iso
    if iso is not None:
        try:
            regions = select_regions(iso.regions)
        except ParameterError as exc:
            raise ExperimentFileError(source, "constraints.iso.regions", iso.regions, exc.allowed) from None
        if not any(r.max_force(iso.contact) > 0 for r in regions):
            raise ExperimentFileError(source, "constraints.iso.regions", iso.regions,
                                      f"at least one region that allows {iso.contact} contact")
    impl = base.get("implementation") or {}
    if file.constraints.stability is not None and impl.get("mode", "continuous") == "digital" \
            and impl.get("encoder") is not None:
        raise ExperimentFileError(source, "constraints.stability", "<digital loop with an encoder>",
                                  "a base the stability oracle linearizes: the encoder's rounding has slope 0, so "
                                  "the oracle's loop would be open in q (implementation.encoder: null, or drop the "
                                  "constraint)")
    if file.constraints.safety is not None and not (base.get("reference") or {}).get("safety"):
        raise ExperimentFileError(source, "constraints.safety", "<no safety layer>",
                                  "a base whose reference has a safety: section (the barriers h are its)")
    return tuning


def _factors(factors: dict[str, Factor]) -> dict:
    return {p: f.model_dump(exclude_none=True) for p, f in factors.items()}


def _sweep(source: str, base_dir: Path, data: dict, prefix: str) -> Sweep:
    """The sweep of ``data`` (a sweep file's dict), its errors renamed to the tuning file's keys."""
    if data.get("samples") is None:
        data = {k: val for k, val in data.items() if k != "samples"}
    try:
        return parse_sweep(yaml.safe_dump(data, sort_keys=False), source, base_dir=base_dir)
    except ExperimentFileError as exc:
        field = exc.field
        if field.startswith("factors."):
            field = prefix + field.removeprefix("factors.")
        elif field in ("samples", "design", "seed", "factors"):
            field = prefix + field
        message = str(exc).split(": ", 1)[1]
        if message.startswith(exc.field):
            message = field + message[len(exc.field):]
        raise ExperimentFileError(source, field, exc.value, exc.allowed, message=message) from None
