"""Experiment files: the pydantic models, the YAML loader and its error messages.

An experiment file spells out one simulated study: the arm, the run length
and step, the initial state, the outer loop (reference), what acts on the
arm (interaction) and every controller to compare, each with all its gains.
:func:`load_experiment` reads and validates one; every problem becomes one
:class:`ExperimentFileError` whose message reads

    FILE: key.path = VALUE is invalid: WHAT IS ALLOWED

so a command line can print it as one line, with no traceback. Every
physical value is required (nothing is silently defaulted), because the
point of a file is to make a run reproducible from the file alone.

YAML detail: PyYAML follows YAML 1.1, where ``1e-3`` (no dot) is a string.
The loader here reads it as the float a person means, and rejects duplicate
keys instead of keeping the last one silently.
"""

import functools
import inspect
import math
import operator
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, get_args

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo

from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.interaction.admittance import CartesianAdmittance, JointAdmittance
from phrikit.interaction.forces import FORCE_PROFILES
from phrikit.robots.two_link import TwoLinkArm
from phrikit.trajectories.signals import SIGNALS
from phrikit.yamlfile import DuplicateKeyError, Loader, explain, field_problem, tagged_union

__all__ = [
    "ARINNSEConfig",
    "CartesianAdmittanceConfig",
    "ConstantConfig",
    "ConstantPulseConfig",
    "ContactPlaneConfig",
    "Experiment",
    "ExperimentFileError",
    "HalfSinePulseConfig",
    "ImpedanceOperatorConfig",
    "ImplementationConfig",
    "InitialState",
    "InteractionConfig",
    "JaxPlantConfig",
    "JointAdmittanceConfig",
    "JointReferenceConfig",
    "MJCFArmConfig",
    "MinimumJerkConfig",
    "MujocoPlantConfig",
    "PDConfig",
    "PolynomialConfig",
    "RBFConfig",
    "RISEConfig",
    "RobotConfig",
    "SMCConfig",
    "ShippedArmConfig",
    "SimulationConfig",
    "SinusoidConfig",
    "TwoLinkConfig",
    "load_experiment",
    "parse_experiment",
]

#: Joints and task-space coordinates of the paper's two-link arm.
N_JOINTS = 2


class ExperimentFileError(ParameterError):
    """An experiment file is missing, unreadable or invalid.

    ``str(err)`` is one line, ``"FILE: key.path = VALUE is invalid: WHAT IS ALLOWED"``
    (or ``"FILE: <what went wrong>"`` when the file cannot be read at all).

    Attributes
    ----------
    file : str
        The file as the user named it.
    field, value, allowed
        As in :class:`~phrikit.errors.ParameterError`; ``field`` is the dotted
        key path inside the file (list items as ``[i]``).
    """

    def __init__(self, file: str | Path, field: str, value: Any, allowed: str, *, message: str | None = None):
        super().__init__(field, value, allowed)
        self.file = str(file)
        self.args = (f"{self.file}: {message if message is not None else self.args[0]}",)


# --- value types -------------------------------------------------------------------
# Strict numbers: YAML's `true` or a quoted "20" is a mistake, not a number.


def _real(*, gt: float | None = None, ge: float | None = None, lt: float | None = None, description: str = ""):
    return Annotated[
        float, Field(strict=True, allow_inf_nan=False, gt=gt, ge=ge, lt=lt, description=description or None)
    ]


def _vec(n: int | None = None, *, gt: float | None = None, ge: float | None = None, lt: float | None = None,
         description: str = ""):
    """A list of ``n`` numbers; ``n=None``: one per joint or task coordinate, checked by ``Experiment._dims``."""
    item = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=gt, ge=ge, lt=lt)]
    return Annotated[list[item], Field(min_length=n or 1, max_length=n, description=description or None)]


Real = _real()


class _Strict(BaseModel):
    """Base of every section: unknown keys are errors, objects are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _declared_field(p: Parameter) -> Any:
    """The pydantic annotation of one declared parameter (strict numbers, its bounds, its unit in the description)."""
    desc = f"{p.description}, {p.unit}" if p.description and p.unit else (p.description or p.unit)
    if p.kind in ("per_joint", "per_axis", "vector", "per_pulse"):
        return _vec(gt=p.gt, ge=p.ge, lt=p.lt, description=desc)
    if p.kind == "vectors":
        return Annotated[list[_vec(gt=p.gt, ge=p.ge, lt=p.lt)], Field(min_length=1, description=desc or None)]
    if p.kind == "integer":
        return Annotated[int, Field(strict=True, gt=p.gt, ge=p.ge, lt=p.lt, description=desc or None)]
    return _real(gt=p.gt, ge=p.ge, lt=p.lt, description=desc)


# --- sections generated from a class's PARAMETERS -----------------------------------


class _Declared(_Strict):
    """A section generated from a class's ``PARAMETERS`` (:func:`_declared_model`); ``component`` builds it."""

    component: ClassVar[Callable[..., Any]]

    def arguments(self) -> dict[str, Any]:
        """The section's values as the class's keyword arguments."""
        return self.model_dump(exclude={"type"})

    def build(self) -> Any:
        """The object the section describes (a signal, the two-link arm), built by its class."""
        return self.component(**self.arguments())


class _SignalSection(_Declared):
    @property
    def dim(self) -> int:
        """Length of the signal's value."""
        return self.build().dim


def _declared_model(type_name: str, cls: Callable[..., Any], base: type[_Declared], optional: tuple = ()):
    """The section ``{type: type_name, ...}`` of ``cls``, generated from ``cls.PARAMETERS``.

    Every key is required but those in ``optional``, which take ``cls``'s
    default. The keys of kind ``"vector"`` are one list per coordinate of the
    signal, so a file gives them one length (the first one's); every other
    rule between keys is the class's own, checked by building it, and its
    :class:`~phrikit.errors.ParameterError` reported with the file's key.
    """
    name = "".join(part.title() for part in type_name.split("_")) + "Config"
    if name in globals():
        return globals()[name]
    defaults = {k: p.default for k, p in inspect.signature(cls).parameters.items()}
    fields: dict[str, Any] = {"type": (Literal[type_name], ...)}
    for p in cls.PARAMETERS:
        fields[p.name] = (_declared_field(p), defaults[p.name] if p.name in optional else ...)
    same_length = [p.name for p in cls.PARAMETERS if p.kind == "vector"]

    def _construct(self):
        for key in same_length[1:]:
            n = len(getattr(self, same_length[0]))
            if len(getattr(self, key)) != n:
                raise field_problem(key, getattr(self, key), f"a list of {n} numbers, like {same_length[0]}")
        try:
            self.build()
        except ParameterError as exc:
            raise field_problem(exc.field, exc.value, exc.allowed) from None
        return self

    doc = (inspect.getdoc(cls) or "").split("\n")[0]
    model = create_model(name, __base__=base, __module__=__name__,
                         __doc__=f"{doc} ({cls.__module__}.{cls.__qualname__})",
                         __validators__={"_construct": model_validator(mode="after")(_construct)}, **fields)
    model.component = staticmethod(cls)
    # Module-level, so a run's config pickles (the figure workers receive it).
    globals()[name] = model
    return model


# --- robot and run ------------------------------------------------------------------


class _TwoLinkSection(_Declared):
    def dims(self) -> tuple[int, int]:
        """``(n_joints, task_dim)``."""
        return N_JOINTS, N_JOINTS


#: The paper's planar two-link arm (docs/model.md section 2), generated from ``TwoLinkArm.PARAMETERS``.
TwoLinkConfig = _declared_model("two_link", TwoLinkArm, _TwoLinkSection, optional=("singularity_margin",))


class _ArmConfigBase(_Strict):
    torque_limit: _vec(gt=0, description="per-joint torque limit, N m; default: the model file's") | None = None
    velocity_limit: _vec(gt=0, description="per-joint velocity limit, rad/s; default: the model file's") | None = None
    joints: Annotated[list[Annotated[str, Field(strict=True, min_length=1)]], Field(min_length=1, description=(
        "the controlled joints, in the file's order; the others are locked (a hand's fingers: a rigid payload)"
    ))] | None = None
    lock: dict[str, Real] | None = Field(None, description="joints welded into their link at a value, rad or m")
    frictionloss: Literal["model", "ignore", "refuse"] = Field("model", description=(
        "the joints' dry friction: 'model' applies it in the plant (regularised Coulomb, unknown to the "
        "controllers), 'ignore' loads the arm frictionless, 'refuse' rejects a file that has it"))

    def dims(self) -> tuple[int, int]:
        arm = self.build()
        return arm.n_joints, arm.task_dim

    def _limits(self) -> dict[str, Any]:
        """The keyword arguments of ``from_mjcf`` this section sets."""
        keys = ("torque_limit", "velocity_limit", "joints", "lock")
        return {k: getattr(self, k) for k in keys if getattr(self, k) is not None} | {"frictionloss": self.frictionloss}

    @model_validator(mode="after")
    def _builds(self):
        try:
            self.build()
        except ParameterError as exc:
            # from_mjcf names its file argument "path"; here the key is "file".
            raise field_problem("file" if exc.field == "path" else exc.field, exc.value, exc.allowed) from None
        return self


class ShippedArmConfig(_ArmConfigBase):
    """One of the arms shipped with phrikit (``phrikit.robots.ARMS``: MJCF files from MuJoCo Menagerie)."""

    type: Literal["franka_panda", "franka_fr3", "ur5e", "kuka_iiwa14"]

    def build(self):
        from phrikit.robots import ARMS

        return ARMS[self.type](**self._limits())


class MJCFArmConfig(_ArmConfigBase):
    """Your own fixed-base arm from an MJCF file (``phrikit.robots.from_mjcf``)."""

    type: Literal["mjcf"]
    file: Annotated[str, Field(strict=True, min_length=1,
                               description="MJCF file, absolute or relative to the experiment file")]
    end_effector: Annotated[str, Field(strict=True, min_length=1, description="name of the end-effector site or body")]

    @field_validator("file")
    @classmethod
    def _relative_to_the_experiment(cls, value: str, info: ValidationInfo) -> str:
        base = (info.context or {}).get("base_dir")
        path = Path(value).expanduser()
        return str(path if path.is_absolute() or base is None else Path(base) / path)

    def build(self):
        from phrikit.robots import from_mjcf

        return from_mjcf(self.file, end_effector=self.end_effector, **self._limits())


RobotConfig = Annotated[TwoLinkConfig | ShippedArmConfig | MJCFArmConfig, Field(discriminator="type")]


class SimulationConfig(_Strict):
    """Run length, fixed RK4 step and the final window of ``Ema``."""

    t_final: _real(gt=0, description="run length Tf, s")
    dt: _real(gt=0, description="fixed RK4 step, s")
    metrics_window: _real(gt=0, description="final window of Ema, s")
    save_every: Annotated[int, Field(strict=True, ge=1, description=(
        "record every save_every-th step (period, on a digital loop); 1 records every one"))] = 1

    @model_validator(mode="after")
    def _whole_steps(self):
        n = round(self.t_final / self.dt)
        if n < 1 or not math.isclose(n * self.dt, self.t_final, rel_tol=1e-9, abs_tol=1e-12):
            raise field_problem("dt", self.dt, f"a step that divides t_final = {self.t_final} s into whole steps")
        if n % self.save_every:
            raise field_problem("save_every", self.save_every,
                                 f"a positive integer dividing the {n:,} steps of t_final / dt")
        if self.metrics_window > self.t_final:
            raise field_problem(
                "metrics_window", self.metrics_window, f"a window no longer than t_final = {self.t_final} s"
            )
        return self


class InitialState(_Strict):
    """``q(0)`` and ``qdot(0)``."""

    q0: _vec(description="initial joint positions, rad")
    qdot0: _vec(description="initial joint velocities, rad/s")


# --- signals -----------------------------------------------------------------------


def _signal_union(table: Mapping[str, Callable[..., Any]]) -> Any:
    """The tagged union of the sections of ``table``'s signals (``phrikit.trajectories.SIGNALS`` and the like)."""
    models = [_declared_model(kind, cls, _SignalSection) for kind, cls in table.items()]
    return Annotated[functools.reduce(operator.or_, models), Field(discriminator="type")]


SignalConfig = _signal_union(SIGNALS)
ForceConfig = _signal_union(FORCE_PROFILES)
# The generated sections by the names code imports (each also is ``globals()[f"{Type}Config"]``).
SinusoidConfig, PolynomialConfig, MinimumJerkConfig, ConstantConfig = (
    globals()[n] for n in ("SinusoidConfig", "PolynomialConfig", "MinimumJerkConfig", "ConstantConfig"))
HalfSinePulseConfig, ConstantPulseConfig, HalfSinePulsesConfig = (
    globals()[n] for n in ("HalfSinePulseConfig", "ConstantPulseConfig", "HalfSinePulsesConfig"))


def _check_dim(key: str, signal, n: int, what: str) -> None:
    if signal is not None and signal.dim != n:
        raise field_problem(key, f"<{signal.type} of dimension {signal.dim}>", f"a signal of dimension {n} ({what})")


# --- outer loop --------------------------------------------------------------------


def _component_model(cls: type, section: str) -> type[BaseModel]:
    """A strict pydantic model with the constructor's keys and defaults, validated by ``cls(**values)``."""
    units = {p.name: p.unit for p in cls.PARAMETERS}
    allowed = {p.name: p.allowed for p in cls.PARAMETERS}
    fields: dict[str, Any] = {}
    for name, par in inspect.signature(cls.__init__).parameters.items():
        if name == "self" or name not in units:
            continue
        unit = f", {units[name]}" if units[name] else ""
        desc = f"{allowed[name]}{unit}; default {par.default!r}"
        if isinstance(par.default, str):
            ann: Any = Annotated[str, Field(strict=True, description=desc)]
        elif isinstance(par.default, bool):
            ann = Annotated[bool, Field(strict=True, description=desc)]
        else:
            ann = Annotated[Any, Field(description=desc)]
        fields[name] = (ann, par.default)

    def _construct(self):
        values = {k: getattr(self, k) for k in type(self).model_fields}
        for k, val in values.items():
            # YAML's `true` or a quoted "20" is a mistake where the class wants a number.
            if isinstance(fields[k][1], str | bool):
                continue
            items = val if isinstance(val, list) else [val]
            if any(isinstance(x, bool | str) or isinstance(x, list) for x in items):
                raise field_problem(k, val, f"{allowed[k]}{', ' + units[k] if units[k] else ''}")
        try:
            cls(**values)
        except ParameterError as exc:
            raise field_problem(exc.field, exc.value, exc.allowed) from None
        return self

    home = cls.__module__.rsplit(".", 1)[0]  # phrikit.digital, phrikit.interaction
    model = create_model(
        f"{cls.__name__}Config", __base__=_Strict, __module__=__name__,
        __doc__=f"``{section}:``, the arguments of {home}.{cls.__name__}.",
        __validators__={"_construct": model_validator(mode="after")(_construct)}, **fields,
    )
    model.component = cls
    # Module-level, so a run's config pickles (the figure workers receive it).
    globals()[model.__name__] = model
    return model


def _differential_ik_section() -> type[BaseModel]:
    from phrikit.interaction.diffik import DifferentialIK

    return _component_model(DifferentialIK, "reference.ik")


_DifferentialIKSection = _differential_ik_section()


def _modes_sections() -> tuple[type[BaseModel], type[BaseModel]]:
    from phrikit.interaction.modes import CooperationModes
    from phrikit.safety.estop import EmergencyStop

    return (_component_model(CooperationModes, "reference.modes"),
            _component_model(EmergencyStop, "reference.emergency_stop"))


_ModesSection, _EmergencyStopSection = _modes_sections()


def _safety_section() -> type[BaseModel]:
    from phrikit.safety.layer import SafetyLayer

    return _component_model(SafetyLayer, "reference.safety")


_SafetySection = _safety_section()


def _passivity_sections() -> tuple[type[BaseModel], type[BaseModel], type[BaseModel]]:
    from phrikit.interaction.passivity import EnergyTank, PassivityObserver
    from phrikit.interaction.variable import VariableAdmittance

    return (_component_model(VariableAdmittance, "reference.variable_admittance"),
            _component_model(EnergyTank, "reference.tank"),
            _component_model(PassivityObserver, "reference.observer"))


_VariableSection, _TankSection, _ObserverSection = _passivity_sections()


class JointReferenceConfig(_Strict):
    """No admittance: ``q_r = q_d`` (Section 4.1)."""

    type: Literal["joint"]
    trajectory: SignalConfig


class _JointAdmittanceSection(_Strict):
    type: Literal["joint_admittance"]
    trajectory: SignalConfig
    tau_d: _vec(description="desired joint torque, N m")


def _admittance_model(name: str, base: type[BaseModel], cls: type, doc: str) -> type[BaseModel]:
    """``base`` with the admittance's ``Md``, ``Cd``, ``Gd``, generated from ``cls.PARAMETERS``."""
    model = create_model(name, __base__=base, __module__=__name__, __doc__=doc,
                         **{p.name: (_declared_field(p), ...) for p in cls.PARAMETERS})
    model.component = cls
    globals()[name] = model
    return model


JointAdmittanceConfig = _admittance_model("JointAdmittanceConfig", _JointAdmittanceSection, JointAdmittance,
                                          "Joint-space admittance, the paper's (1) read literally.")


class _CartesianAdmittanceSection(_Strict):
    type: Literal["cartesian_admittance"]
    path: SignalConfig
    F_d: _vec(description="desired contact force, N")
    ik: _DifferentialIKSection | None = Field(
        None, description="phrikit.interaction.DifferentialIK; leave out for the arm's default (closed form on "
        "the two-link arm, differential IK with its defaults on the others)"
    )
    modes: _ModesSection | None = Field(
        None, description="phrikit.interaction.CooperationModes (manual / assistive / autonomous with takeover on "
        "|F_h|, docs/model.md section 13); leave out for the paper's admittance alone"
    )
    emergency_stop: _EmergencyStopSection | None = Field(
        None, description="phrikit.safety.EmergencyStop (brake the reference to rest on |F_h| >= F_stop, "
        "docs/model.md section 13); leave out for none"
    )
    safety: _SafetySection | None = Field(
        None, description="phrikit.safety.SafetyLayer: speed, power, kinetic-energy, joint and workspace-box limits "
        "on the reference (docs/model.md section 12); leave out for none"
    )
    variable_admittance: _VariableSection | None = Field(
        None, description="phrikit.interaction.variable.VariableAdmittance (law: acceleration, Lecours et al. "
        "2012; law: force_derivative, Duchaine and Gosselin 2007): the damping lowered while the human speeds the "
        "motion up, raised while it brakes it; after modes, before the tank, "
        "which meters it (docs/passivity.md); leave out for none"
    )
    tank: _TankSection | None = Field(
        None, description="phrikit.interaction.passivity.EnergyTank (Ferraguti et al. 2013) on the port "
        "(F_h, J qdot), after modes, before safety (docs/passivity.md); leave out for none"
    )
    observer: _ObserverSection | None = Field(
        None, description="phrikit.interaction.passivity.PassivityObserver, the time-domain passivity observer "
        "and controller (Hannaford and Ryu 2002; docs/passivity.md); leave out for none"
    )


CartesianAdmittanceConfig = _admittance_model(
    "CartesianAdmittanceConfig", _CartesianAdmittanceSection, CartesianAdmittance,
    "Cartesian admittance plus inverse kinematics (Section 4.2, docs/model.md eqs. (1) and (4)).")


ReferenceConfig = Annotated[
    JointReferenceConfig | JointAdmittanceConfig | CartesianAdmittanceConfig, Field(discriminator="type")
]


def _operator_model() -> type[BaseModel]:
    """``interaction.operator:``, generated from :attr:`ImpedanceOperator.PARAMETERS` (name, unit, bound and
    default stated there once), validated by building the operator."""
    from phrikit.interaction.operators import ImpedanceOperator
    from phrikit.trajectories.signals import Constant

    cls = ImpedanceOperator
    defaults = {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items()}
    gain = Annotated[float, Field(strict=True, allow_inf_nan=False)]
    fields: dict[str, Any] = {
        "type": (Literal["impedance"], ...),
        "intent": (SignalConfig | None, Field(
            description="the operator's intended path x_i(t), m; null: the reference path x_d(t)")),
        "intent_offset": (ForceConfig | None, Field(
            description="added to the intent, x_i(t) = intent(t) + intent_offset(t), m; null: none")),
    }
    for p in cls.PARAMETERS:
        desc = f"{p.allowed}, {p.unit}; typical {defaults[p.name]!r} (docs/model.md section 11)"
        fields[p.name] = (gain | Annotated[list[gain], Field(min_length=1)], Field(description=desc))

    def _construct(self):
        gains = {p.name: getattr(self, p.name) for p in cls.PARAMETERS}
        sizes = {len(g) for g in gains.values() if isinstance(g, list)}
        dim = self.intent.dim if self.intent is not None else max(sizes, default=1)
        for name, g in gains.items():
            if isinstance(g, list) and len(g) != dim:
                raise field_problem(name, g, f"a number, or a list of {dim} numbers (one per task axis)")
        try:
            cls(Constant([0.0] * dim), **gains)
        except ParameterError as exc:
            raise field_problem(exc.field, exc.value, exc.allowed) from None
        return self

    model = create_model(
        "ImpedanceOperatorConfig", __base__=_Strict, __module__=__name__,
        __doc__="``interaction.operator:``, the arguments of phrikit.interaction.ImpedanceOperator.",
        __validators__={"_construct": model_validator(mode="after")(_construct)}, **fields,
    )
    model.component = cls
    globals()[model.__name__] = model
    return model


ImpedanceOperatorConfig = _operator_model()
_OPERATOR_GAINS = tuple(p.name for p in ImpedanceOperatorConfig.component.PARAMETERS)


class InteractionConfig(_Strict):
    """What acts on the arm besides its actuators (``null`` for nothing)."""

    disturbance: ForceConfig | None = Field(description="joint disturbance f_d(t), N m")
    human_force: ForceConfig | None = Field(description="human force on the end-effector F_h(t), N")
    operator: ImpedanceOperatorConfig | None = Field(
        None, description="a simulated operator whose force comes out of the coupled state (instead of "
        "human_force); leave out for none"
    )

    @model_validator(mode="after")
    def _one_human(self):
        if self.operator is not None and self.human_force is not None:
            raise field_problem(
                "operator", f"<{self.operator.type} operator>",
                "null when human_force is given (the operator's force replaces the scripted one: give one)",
            )
        return self


# --- inner loop --------------------------------------------------------------------
# One section per registered controller (phrikit.controllers.CONTROLLERS), generated from the
# class's PARAMETERS: the names, units, bounds and kinds are stated there once. The values are
# checked here with pydantic constraints made from those bounds (one message per bad key, all
# at once) and then by the class's own constructor when the file is built.


class _ControllerBase(_Strict):
    name: Annotated[
        str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]*$", description="label in tables and figures")
    ] | None = None

    @property
    def label(self) -> str:
        return self.name or self.type  # type: ignore[attr-defined]

    def parameters(self) -> dict[str, Any]:
        """The controller's values as keyword arguments of its ``for_robot`` (nested sections as dicts)."""
        return self.model_dump(exclude={"name", "type"})


def _section_model(p: Parameter, owner: str) -> type[BaseModel]:
    """The model of a nested section (ARINNSE's ``rbf:``): its keys and bounds; rules between its keys are
    the class's, checked when the file is built (``controllers[i].rbf.high``)."""
    fields = {q.name: (_declared_field(q), ...) for q in p.section}
    name = f"{p.name.upper()}Config"
    if name in globals() and getattr(globals()[name], "owner", owner) != owner:
        name = f"{owner}{p.name.title().replace('_', '')}Config"
    model = create_model(name, __base__=_Strict, __module__=__name__, __doc__=f"``{p.name}:``, {p.description}.",
                         **fields)
    model.owner = owner
    globals()[name] = model
    return model


def _controller_model(name: str, cls: type) -> type[BaseModel]:
    """The section ``{type: name, ...}`` of the controller class ``cls`` registered as ``name``."""
    fields: dict[str, Any] = {"type": (Literal[name], ...)}
    for p in cls.PARAMETERS:
        fields[p.name] = (_section_model(p, name) if p.kind == "section" else _declared_field(p), ...)
    doc = (inspect.getdoc(cls) or "").split("\n")[0]
    model = create_model(f"{name}Config", __base__=_ControllerBase, __module__=__name__,
                         __doc__=f"{doc} ({cls.__module__}.{cls.__qualname__})", **fields)
    model.component = cls
    #: The keys that hold one number per joint (their length is checked against the arm).
    model.per_joint = tuple(p.name for p in cls.PARAMETERS if p.kind == "per_joint")
    # Module-level, so a run's config pickles (the figure workers receive it).
    globals()[model.__name__] = model
    return model


_CONTROLLER_MODELS: dict[str, type[BaseModel]] = {}


def _controller_union() -> Any:
    from phrikit.controllers import CONTROLLERS

    return tagged_union(CONTROLLERS, _CONTROLLER_MODELS, lambda name: _controller_model(name, CONTROLLERS[name]),
                        "type")


ControllerConfig = _controller_union()
# The shipped controllers' sections, by the names code imports (each also is ``globals()[f"{type}Config"]``).
SMCConfig, RISEConfig, ARINNSEConfig, PDConfig = (_CONTROLLER_MODELS[k] for k in ("SMC", "RISE", "ARINNSE", "PD"))
RBFConfig = ARINNSEConfig.model_fields["rbf"].annotation


def _controllers_field() -> Any:
    return Annotated[list[ControllerConfig], Field(min_length=1, description="controllers to compare")]


# --- implementation (the digital loop) ---------------------------------------------
# One home for each parameter: the names, units, bounds and defaults of these sections are
# those of the phrikit.digital component classes (their PARAMETERS tables and __init__
# defaults). The models below are generated from the classes, so a key the class does not
# have is rejected here with a "did you mean"; each value is then checked by calling the
# class's own constructor, whose ParameterError is reported with the file's key path.
# Writing the bounds a second time as pydantic constraints would let the two drift apart.


def _implementation_model() -> type[BaseModel]:
    from phrikit.digital import loop as digital_loop

    sections = {name: _component_model(cls, name) for name, cls in digital_loop.COMPONENTS.items()}
    top = _component_model(digital_loop.DigitalLoop, "implementation")
    fields: dict[str, Any] = {
        "mode": (Annotated[Literal["continuous", "digital"], Field(
            description="continuous: the file's ODE as today; digital: the controller on the sampled loop below"
        )], ...),
        "seed": (Annotated[int, Field(strict=True, ge=0, description="seed of jax.random.key for the random effects")],
                 0),
    }
    for name, info in top.model_fields.items():
        fields[name] = (Annotated[info.annotation, *info.metadata, Field(description=info.description)],
                        info.default)
    for name, model in sections.items():
        fields[name] = (model | None, Field(None, description=f"phrikit.digital.{model.component.__name__}; "
                                            "leave out for none"))

    def _construct(self):
        for k in ("sensing_delay", "actuation_delay"):
            value = getattr(self, k)
            if isinstance(value, bool) or not isinstance(value, int):
                raise field_problem(k, value, top.model_fields[k].description)
        if isinstance(self.period, bool | str | list):
            raise field_problem("period", self.period, top.model_fields["period"].description)
        try:
            self.loop()
        except ParameterError as exc:
            raise field_problem(exc.field, exc.value, exc.allowed) from None
        return self

    return create_model(
        "ImplementationConfig", __base__=_ImplementationBase, __module__=__name__,
        __doc__="How the controller runs: continuous (the ODE) or on a digital loop (phrikit.digital.DigitalLoop).",
        __validators__={"_construct": model_validator(mode="after")(_construct)}, **fields,
    )


class _ImplementationBase(_Strict):
    def loop(self, **changes: Any):
        """The :class:`phrikit.digital.DigitalLoop` of this section (``changes`` replace its arguments)."""
        from phrikit.digital import DigitalLoop
        from phrikit.digital import loop as digital_loop

        args: dict[str, Any] = {k: getattr(self, k) for k in ("period", "sensing_delay", "actuation_delay",
                                                               "discretization")}
        for name, cls in digital_loop.COMPONENTS.items():
            section = getattr(self, name)
            args[name] = None if section is None else cls(**section.model_dump())
        args.update(changes)
        return DigitalLoop(**args)


ImplementationConfig = _implementation_model()


# --- plant: the JAX equations or MuJoCo -------------------------------------------


class ContactPlaneConfig(_Strict):
    """A flat, frictionless surface the end-effector touches (``phrikit.digital.ContactPlane``)."""

    point: _vec(3, description="a point of the plane, m, world frame")
    normal: _vec(3, description="its normal, toward the free side (where the arm is); any non-zero length")
    stiffness: _real(gt=0, description="normal force per metre of penetration, N/m")
    damping: _real(ge=0, description="normal force per m/s of penetration rate, N s/m")

    @model_validator(mode="after")
    def _nonzero_normal(self):
        if not any(x != 0 for x in self.normal):
            raise field_problem("normal", self.normal, "a non-zero vector of length 3 (the side the arm is on)")
        return self


class JaxPlantConfig(_Strict):
    """The arm's equations integrated by phrikit's RK4 (the default)."""

    type: Literal["jax"]

    def build(self):
        return None


class MujocoPlantConfig(_Strict):
    """The arm stepped by MuJoCo, with contact planes (``phrikit.digital.MujocoPlant``); needs a digital loop."""

    type: Literal["mujoco"]
    model: Annotated[str, Field(strict=True, min_length=1, description=(
        "a shipped arm's name (its MJCF file) or an MJCF file, absolute or relative to the experiment file; "
        "default: the robot's own file"))] | None = None
    end_effector: Annotated[str, Field(strict=True, min_length=1, description=(
        "the site or body that takes the human force and carries the contact sphere; default: the robot's"
    ))] | None = None
    contact_radius: _real(gt=0, description="radius of the end-effector's contact sphere, m") = 0.01
    contact: list[ContactPlaneConfig] = Field(default_factory=list, description="the planes; empty for free space")

    @field_validator("model")
    @classmethod
    def _shipped_or_relative(cls, value: str | None, info: ValidationInfo) -> str | None:
        from phrikit.robots import ARMS, model_path

        if value is None or value in ARMS:
            return None if value is None else str(model_path(value))
        base = (info.context or {}).get("base_dir")
        path = Path(value).expanduser()
        return str(path if path.is_absolute() or base is None else Path(base) / path)

    def build(self):
        """The :class:`phrikit.digital.MujocoPlant` of this section."""
        from phrikit.simulation.mujoco_plant import ContactPlane, MujocoPlant

        planes = [ContactPlane(**c.model_dump()) for c in self.contact]
        return MujocoPlant(self.model, environment=planes or None, end_effector=self.end_effector,
                           contact_radius=self.contact_radius)


PlantConfig = Annotated[JaxPlantConfig | MujocoPlantConfig, Field(discriminator="type")]


# --- the file ----------------------------------------------------------------------


class Experiment(_Strict):
    """One experiment file."""

    name: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]*$", description="identifier: lowercase, digits, _")]
    title: Annotated[str, Field(min_length=1, description="one-line title")]
    description: str = ""
    robot: RobotConfig
    simulation: SimulationConfig
    initial_state: InitialState
    reference: ReferenceConfig
    interaction: InteractionConfig
    controllers: _controllers_field()
    implementation: ImplementationConfig | None = Field(
        None, description="continuous or digital loop; leave out for the continuous loop"
    )
    plant: PlantConfig | None = Field(None, description="jax (the default) or mujoco (contact; needs a digital loop)")

    @model_validator(mode="after")
    def _mujoco_needs_a_digital_loop(self):
        digital = self.implementation is not None and self.implementation.mode == "digital"
        if isinstance(self.plant, MujocoPlantConfig) and not digital:
            raise field_problem(
                "plant.type", "mujoco",
                "jax without implementation: {mode: digital, ...}: the MuJoCo plant runs the controller as a "
                "digital loop (period: simulation.dt is an ideal zero-order hold)",
            )
        return self

    @model_validator(mode="after")
    def _dims(self):
        n, m = self.robot.dims()
        arm = f"the {self.robot.type} arm"
        joint, task = f"one per joint of {arm}", f"one per end-effector coordinate of {arm}"
        vectors = [("initial_state.q0", self.initial_state.q0, n, joint),
                   ("initial_state.qdot0", self.initial_state.qdot0, n, joint)]
        signals = []
        ref = self.reference
        if isinstance(ref, JointReferenceConfig | JointAdmittanceConfig):
            signals.append(("reference.trajectory", ref.trajectory, n, f"{joint}, rad"))
        if isinstance(ref, JointAdmittanceConfig):
            vectors += [(f"reference.{k}", getattr(ref, k), n, joint) for k in ("Md", "Cd", "Gd", "tau_d")]
        if isinstance(ref, CartesianAdmittanceConfig):
            signals.append(("reference.path", ref.path, m, f"{task}, m"))
            vectors += [(f"reference.{k}", getattr(ref, k), m, task) for k in ("Md", "Cd", "Gd", "F_d")]
        signals += [("interaction.disturbance", self.interaction.disturbance, n, f"{joint}, N m"),
                    ("interaction.human_force", self.interaction.human_force, m, f"{task}, N")]
        op = self.interaction.operator
        if op is not None:
            signals += [("interaction.operator.intent", op.intent, m, f"{task}, m"),
                        ("interaction.operator.intent_offset", op.intent_offset, m, f"{task}, m")]
            vectors += [(f"interaction.operator.{p}", getattr(op, p), m, task) for p in _OPERATOR_GAINS
                        if isinstance(getattr(op, p), list)]
            if op.intent is None and not isinstance(ref, CartesianAdmittanceConfig):
                raise field_problem("interaction.operator.intent", None,
                                     "an intended path (null means reference.path, which a joint reference lacks)")
        for i, c in enumerate(self.controllers):
            vectors += [(f"controllers[{i}].{k}", getattr(c, k), n, joint) for k in type(c).per_joint]
        if isinstance(self.robot, _ArmConfigBase):
            vectors += [(f"robot.{k}", getattr(self.robot, k), n, joint) for k in ("torque_limit", "velocity_limit")
                        if getattr(self.robot, k) is not None]
        for key, value, size, what in vectors:
            if len(value) != size:
                raise field_problem(key, value, f"a list of exactly {size} items ({what})")
        for key, signal, size, what in signals:
            _check_dim(key, signal, size, what)
        return self

    @model_validator(mode="after")
    def _unique_labels(self):
        seen: set[str] = set()
        for i, c in enumerate(self.controllers):
            if c.label in seen:
                raise field_problem(
                    f"controllers[{i}].name", c.label, "a label not used by another controller (set name:)"
                )
            seen.add(c.label)
        return self

    def with_overrides(
        self, *, dt: float | None = None, t_final: float | None = None, save_every: int | None = None
    ) -> "Experiment":
        """A copy with another step (s), run length (s) and/or recording interval (steps), validated like the file.

        Raises
        ------
        ParameterError
            When the pair no longer gives a whole number of steps, or ``save_every`` does not divide them.
        """
        sim = self.simulation.model_dump()
        if save_every is not None:
            sim["save_every"] = save_every
        if dt is not None:
            sim["dt"] = dt
        if t_final is not None:
            sim["t_final"] = t_final
            sim["metrics_window"] = min(sim["metrics_window"], t_final)
        try:
            new_sim = SimulationConfig.model_validate(sim)
        except ValidationError as exc:
            field, value, allowed = explain(exc.errors()[0], SimulationConfig)
            raise ParameterError(field, value, f"{allowed} (experiment {self.name})") from None
        return self.model_copy(update={"simulation": new_sim})


def _controllers_registered() -> None:
    """A controller was registered (:func:`phrikit.controllers.register`): its section joins ``controllers:``.

    ``Experiment`` is updated in place, so every module that imported it sees the new section.
    """
    global ControllerConfig
    ControllerConfig = _controller_union()
    Experiment.model_fields["controllers"] = FieldInfo.from_annotation(_controllers_field())
    Experiment.model_rebuild(force=True)


def _subscribe() -> None:
    from phrikit.controllers.registry import subscribe

    subscribe(_controllers_registered)


_subscribe()


# --- loading -----------------------------------------------------------------------

def load_experiment(path: str | Path, *, check_build: bool = True) -> Experiment:
    """Read, validate and return one experiment file.

    Parameters
    ----------
    path : str or Path
        A YAML experiment file.
    check_build : bool
        Also build every phrikit object once (milliseconds), so a file that
        loads is a file that runs; the core's own checks then also report
        with the file and key path.

    Returns
    -------
    Experiment

    Raises
    ------
    ExperimentFileError
        One-line message naming the file, the key path, the value and what
        is allowed (or why the file could not be read).
    """
    path = Path(path)
    text = read_file(path, "an experiment file")
    return parse_experiment(text, source=str(path), check_build=check_build, base_dir=path.resolve().parent)


def read_file(path: Path, what: str) -> str:
    """The text of ``path``; a missing, unreadable or non-file path is one :class:`ExperimentFileError`
    (``what`` names the kind of file expected, e.g. "an experiment file")."""
    shown = str(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ExperimentFileError(shown, "file", shown, "", message="no such file") from None
    except IsADirectoryError:
        raise ExperimentFileError(shown, "file", shown, "", message=f"is a directory, not {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ExperimentFileError(shown, "file", shown, "", message=f"cannot be read ({exc})") from None


def parse_experiment(
    text: str, source: str = "<string>", *, check_build: bool = True, base_dir: str | Path | None = None
) -> Experiment:
    """Validate experiment YAML given as text; ``source`` names it in messages (see :func:`load_experiment`).

    ``base_dir``: where relative paths in the file (``robot.file``) start; default the working directory.
    """
    try:
        data = yaml.load(text, Loader=Loader)  # a SafeLoader
    except DuplicateKeyError as exc:
        raise ExperimentFileError(
            source, str(exc.key), exc.key, "", message=f"key {exc.key!r} appears twice in one mapping (line {exc.line})"
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ExperimentFileError(source, "yaml", None, "", message=f"not valid YAML{where}: {problem}") from None
    if not isinstance(data, Mapping):
        keys = ", ".join(Experiment.model_fields)
        raise ExperimentFileError(source, "(top level)", data, f"a mapping with the keys {keys}")
    try:
        experiment = Experiment.model_validate(data, context={"base_dir": base_dir})
    except ValidationError as exc:
        # An unknown key usually is a typo of a missing one: name the typo, it carries the hint.
        errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
        problems = [explain(e, Experiment) for e in errors]
        field, value, allowed = problems[0]
        # Every problem in one line, so one edit fixes the file instead of one per attempt.
        text = "; ".join(str(ParameterError(*p)) for p in problems)
        raise ExperimentFileError(source, field, value, allowed, message=text) from None
    if check_build:
        from phrikit.experiments.runner import build  # the runner imports this module

        try:
            build(experiment)
        except ParameterError as exc:
            raise ExperimentFileError(source, exc.field, exc.value, exc.allowed) from None
    return experiment


def _section_models(annotation: Any) -> list[type[BaseModel]]:
    """The section models an annotation allows (through ``Annotated``, unions and ``None``)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in get_args(annotation) for m in _section_models(arg)]


def section_component(path: list[str], kind: Any) -> Any:
    """The class whose ``PARAMETERS`` declare the keys of the file's section at ``path``, or None.

    ``path`` is the section's keys from the file's top (``["interaction", "disturbance"]``), ``kind`` its
    ``type`` (None for a section without one, such as ``reference.safety``). Read from :class:`Experiment`'s
    own fields, so a section added to the schema is found here with no second table (the sweeps' bound
    checks use it).
    """
    models: list[type[BaseModel]] = [Experiment]
    for part in path:
        models = [m for model in models if (f := model.model_fields.get(part)) is not None
                  for m in _section_models(f.annotation)]
    for model in models:
        declared = model.model_fields.get("type")
        if (kind in get_args(declared.annotation)) if declared is not None else kind is None:
            return getattr(model, "component", None)
    return None
