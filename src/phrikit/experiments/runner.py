"""Turn a validated experiment into phrikit objects and run every controller it lists.

:func:`build` makes the robot, reference, interaction and controllers of an
:class:`~phrikit.experiments.schema.Experiment`; :func:`run_experiment`
simulates each controller in turn (one ``simulate`` call each, so each is
one compiled program) and returns an :class:`ExperimentRun`. Step and run
length can be overridden without editing the file.

Timing: :class:`CompileTimer` adds up the durations JAX itself reports for
tracing, lowering and XLA compilation (``jax.monitoring`` events, including
the lookup in the persistent compilation cache when one is set). The
simulate time of a run is its wall time minus that compile time.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any

import jax
import numpy as np

from phrikit.controllers.base import Controller
from phrikit.errors import ParameterError
from phrikit.experiments import schema as s
from phrikit.interaction import (
    CartesianAdmittance,
    DifferentialIK,
    Interaction,
    JointAdmittance,
    JointReference,
)
from phrikit.interaction.admittance import ReferenceGenerator
from phrikit.robots.base import Robot
from phrikit.simulation import SimulationResult, simulate
from phrikit.trajectories.signals import Signal

__all__ = [
    "BuiltExperiment",
    "CompileTimer",
    "ExperimentRun",
    "build",
    "build_controller",
    "build_interaction",
    "build_reference",
    "build_robot",
    "build_signal",
    "digital_without",
    "run_experiment",
    "scaled_t_final",
]

#: JAX's own duration events for turning Python into an executable.
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)


# --- building ----------------------------------------------------------------------


def build_robot(cfg: s.RobotConfig) -> Robot:
    """The arm of ``robot:``."""
    return cfg.build()


def build_signal(cfg) -> Signal:
    """A :class:`~phrikit.trajectories.signals.Signal` from a signal or force-profile section (each section is
    generated from its signal's ``PARAMETERS``: :data:`phrikit.trajectories.SIGNALS`,
    :data:`phrikit.interaction.forces.FORCE_PROFILES`)."""
    return cfg.build()


def build_reference(cfg) -> ReferenceGenerator:
    """The outer loop of ``reference:``."""
    if isinstance(cfg, s.JointReferenceConfig):
        return JointReference(build_signal(cfg.trajectory))
    if isinstance(cfg, s.JointAdmittanceConfig):
        return JointAdmittance(build_signal(cfg.trajectory), cfg.Md, cfg.Cd, cfg.Gd, desired_torque=cfg.tau_d)
    if isinstance(cfg, s.CartesianAdmittanceConfig):
        ik = None if cfg.ik is None else DifferentialIK(**cfg.ik.model_dump())
        return CartesianAdmittance(build_signal(cfg.path), cfg.Md, cfg.Cd, cfg.Gd, desired_force=cfg.F_d, ik=ik,
                                   shapers=build_shapers(cfg))
    raise ParameterError("reference", cfg, "a reference section of an experiment file")


def build_shapers(cfg: s.CartesianAdmittanceConfig) -> list:
    """The shaper chain of a Cartesian admittance: modes, the variable admittance, the energy tank (which meters
    the injection of both), the passivity observer, the safety layer, the emergency stop (never faded by the tank)."""
    from phrikit.interaction.modes import CooperationModes
    from phrikit.interaction.passivity import EnergyTank, PassivityObserver
    from phrikit.interaction.variable import VariableAdmittance
    from phrikit.safety.estop import EmergencyStop
    from phrikit.safety.layer import SafetyLayer

    chain = []
    if cfg.modes is not None:
        chain.append(CooperationModes(**cfg.modes.model_dump()))
    if cfg.variable_admittance is not None:
        chain.append(VariableAdmittance(**cfg.variable_admittance.model_dump()))
    if cfg.tank is not None:
        chain.append(EnergyTank(**cfg.tank.model_dump()))
    if cfg.observer is not None:
        chain.append(PassivityObserver(**cfg.observer.model_dump()))
    if cfg.safety is not None:
        chain.append(SafetyLayer(**cfg.safety.model_dump()))
    if cfg.emergency_stop is not None:
        chain.append(EmergencyStop(**cfg.emergency_stop.model_dump()))
    return chain


def build_interaction(cfg: s.InteractionConfig, path: Signal | None = None) -> Interaction:
    """Disturbance, human force and simulated operator of ``interaction:``; ``path``: the reference's
    ``x_d(t)``, the operator's intent where ``intent`` is null."""
    return Interaction(
        disturbance=None if cfg.disturbance is None else build_signal(cfg.disturbance),
        human_force=None if cfg.human_force is None else build_signal(cfg.human_force),
        operator=None if cfg.operator is None else build_operator(cfg.operator, path),
    )


def build_operator(cfg, path: Signal | None = None):
    """The :class:`~phrikit.interaction.ImpedanceOperator` of ``interaction.operator:``."""
    from phrikit.interaction.operators import ImpedanceOperator

    intent = path if cfg.intent is None else build_signal(cfg.intent)
    if intent is None:
        raise ParameterError("intent", None, "an intended path (null means reference.path, which is missing)")
    gains = {p.name: getattr(cfg, p.name) for p in ImpedanceOperator.PARAMETERS}
    offset = None if cfg.intent_offset is None else build_signal(cfg.intent_offset)
    return ImpedanceOperator(intent, **gains, intent_offset=offset)


def build_controller(cfg, robot: Robot) -> Controller:
    """One controller, by its registered class's ``for_robot`` (model-based ones, SMC and PD, get the exact arm
    as their model)."""
    component = getattr(cfg, "component", None)
    if component is None:
        raise ParameterError("controller", cfg, "a controller section of an experiment file")
    return component.for_robot(robot, **cfg.parameters())


@dataclasses.dataclass(frozen=True)
class BuiltExperiment:
    """The phrikit objects of one experiment, ready for :func:`phrikit.simulate`."""

    robot: Robot
    reference: ReferenceGenerator
    interaction: Interaction
    controllers: dict[str, Controller]
    #: The digital loop of ``implementation:`` (mode digital), else None.
    digital: Any = None
    #: ``jax.random.key(implementation.seed)`` for a digital loop, else None.
    key: Any = None
    #: The :class:`phrikit.digital.MujocoPlant` of ``plant: {type: mujoco}``, else None (the JAX plant).
    plant: Any = None

    def loop_for(self, name: str):
        """The digital loop for controller ``name``: without anti-windup when it has no integral (SMC, PD)."""
        if self.digital is None or self.digital.anti_windup is None:
            return self.digital
        if getattr(self.controllers[name], "windup_integral", None) is None:
            return digital_without(self.digital, "anti_windup")
        return self.digital


def digital_without(loop, *names: str):
    """``loop`` with the effects ``names`` left out (a delay set to 0)."""
    from phrikit.digital import DigitalLoop
    from phrikit.digital.loop import COMPONENTS

    args = {k: getattr(loop, k) for k in ("period", "sensing_delay", "actuation_delay", "discretization")}
    args.update({k: getattr(loop, k) for k in COMPONENTS})
    for n in names:
        args[n] = 0 if n.endswith("_delay") else None
    return DigitalLoop(**args)


def build(config: s.Experiment) -> BuiltExperiment:
    """Every object of ``config``.

    Raises
    ------
    ParameterError
        With the key path of the section whose object refused its values
        (a validated file should not get here; the core's checks are the
        last word).
    """
    with _section("robot"):
        robot = build_robot(config.robot)
    with _section("reference"):
        reference = build_reference(config.reference)
        reference.check(robot)
    with _section("interaction"):
        interaction = build_interaction(config.interaction, getattr(reference, "path", None))
    controllers = {}
    for i, c in enumerate(config.controllers):
        with _section(f"controllers[{i}]"):
            controllers[c.label] = build_controller(c, robot)
    digital = key = None
    impl = config.implementation
    if impl is not None and impl.mode == "digital":
        with _section("implementation"):
            digital = impl.loop()
            n_sub = round(float(digital.period) / config.simulation.dt)
            if n_sub < 1 or not math.isclose(n_sub * config.simulation.dt, float(digital.period), rel_tol=1e-9):
                raise ParameterError(
                    "period", float(digital.period),
                    f"a whole number (>= 1) of simulation.dt = {config.simulation.dt:g} s (the plant's RK4 sub-step)",
                )
            periods = config.simulation.t_final / float(digital.period)
            if not math.isclose(periods, round(periods), rel_tol=1e-9):
                raise ParameterError(
                    "period", float(digital.period),
                    f"a period that divides simulation.t_final = {config.simulation.t_final:g} s into whole periods",
                )
        if round(periods) % config.simulation.save_every:
            # On a digital loop the recording counts periods, not plant steps.
            raise ParameterError("simulation.save_every", config.simulation.save_every,
                                 f"a positive integer dividing the {round(periods):,} periods of the digital loop")
        key = jax.random.key(impl.seed)
    plant = None
    if config.plant is not None:
        try:
            plant = config.plant.build()
            if plant is not None:
                plant.build(robot, config.simulation.dt)  # the file fits the arm (joints, end-effector)
        except ParameterError as exc:
            # MujocoPlant names its own keys plant.model and plant.end_effector; the planes are contact here.
            field = exc.field if exc.field.startswith("plant.") else f"plant.{exc.field}"
            raise ParameterError(field.replace("environment", "contact"), exc.value, exc.allowed) from None
    built = BuiltExperiment(robot, reference, interaction, controllers, digital, key, plant)
    if digital is not None:
        for name, c in controllers.items():
            with _section("implementation"):
                built.loop_for(name).check(robot, c)
    return built


@contextmanager
def _section(prefix: str) -> Iterator[None]:
    try:
        yield
    except ParameterError as exc:
        if isinstance(exc, s.ExperimentFileError):
            raise
        raise ParameterError(f"{prefix}.{exc.field}", exc.value, exc.allowed) from None


# --- running -----------------------------------------------------------------------


#: Controllers of one experiment run at once (threads): two, for the two cores a laptop or CI runner has at least.
RUN_THREADS = 2


class CompileTimer:
    """Adds up JAX's compile-time events while active (use as a context manager).

    ``seconds`` is the sum of tracing, lowering and XLA compilation (or
    persistent-cache lookup) reported by ``jax.monitoring`` during the
    ``with`` block, in s, in the thread that entered it.
    """

    def __init__(self) -> None:
        self.seconds = 0.0
        self._thread = threading.get_ident()

    def _listen(self, event: str, duration: float, **_: Any) -> None:
        # JAX reports an event in the thread that compiles: runs compiling at once each count their own.
        if event in COMPILE_EVENTS and threading.get_ident() == self._thread:
            self.seconds += duration

    def __enter__(self) -> CompileTimer:
        self._thread = threading.get_ident()
        jax.monitoring.register_event_duration_secs_listener(self._listen)
        return self

    def __exit__(self, *exc) -> None:
        jax.monitoring.unregister_event_duration_listener(self._listen)


@dataclasses.dataclass(frozen=True)
class ExperimentRun:
    """The results of one experiment: one :class:`SimulationResult` per controller.

    Attributes
    ----------
    config : Experiment
        The experiment as run (with any overrides applied).
    results : dict
        Controller label -> result, in the file's order.
    compile_s, simulate_s : float
        Compile time (JAX's events) and the rest of the simulate wall time, s, summed over the runs
        (which may overlap).
    """

    config: s.Experiment
    results: dict[str, SimulationResult]
    compile_s: float
    simulate_s: float

    @property
    def dt(self) -> float:
        return self.config.simulation.dt

    @property
    def t_final(self) -> float:
        return self.config.simulation.t_final

    @property
    def failed(self) -> dict[str, SimulationResult]:
        """The runs that stopped early (status other than ``"completed"``), by label."""
        return {name: r for name, r in self.results.items() if r.status != "completed"}

    def metrics(self) -> dict[str, dict[str, dict[str, float]]]:
        """Controller -> joint -> ``{E2a_e, Ema, E2a_U, max_e, max_U}``.

        A run cut short has them over the samples it has (``Ema`` over the
        last ``metrics_window`` of those).
        """
        window = self.config.simulation.metrics_window
        return {name: r.metrics(window) for name, r in self.results.items()}


def scaled_t_final(config: s.Experiment, scale: float, dt: float | None = None) -> float:
    """``scale * t_final`` rounded to a whole number (>= 1) of steps ``dt`` (default: the file's)."""
    if not (isinstance(scale, int | float) and 0 < scale <= 1 and math.isfinite(scale)):
        raise ParameterError("--t-final-scale", scale, "a number in (0, 1]")
    step = config.simulation.dt if dt is None else dt
    n = max(1, round(config.simulation.t_final * scale / step))
    return n * step


def run_experiment(
    config: s.Experiment,
    *,
    dt: float | None = None,
    t_final: float | None = None,
    controllers: list[str] | None = None,
    save_every: int | None = None,
    on_start: Callable[[str], None] | None = None,
    on_done: Callable[[str, SimulationResult], None] | None = None,
) -> ExperimentRun:
    """Simulate every controller of ``config`` (or those named in ``controllers``).

    Parameters
    ----------
    config : Experiment
        A validated experiment.
    dt, t_final : float, optional
        Override the file's step and run length, s (``t_final`` must be a
        whole number of steps).
    controllers : list of str, optional
        Labels to run (default: all, in the file's order).
    save_every : int, optional
        Record every ``save_every``-th step (default: the file's ``simulation.save_every``, 1 unless set). A run
        at ``dt / k`` recorded every ``k`` steps has the samples of the run
        at ``dt`` and reuses its compiled simulator.
    on_start, on_done : callable, optional
        Called with the label before, and with the label and result after,
        each run (for progress displays), from the thread that runs it: up to
        :data:`RUN_THREADS` controllers run at once (their compilations overlap;
        each result is its sequential run's).

    Returns
    -------
    ExperimentRun

    Raises
    ------
    ParameterError
        A bad override or controller label.

    Notes
    -----
    A run that diverges or whose reference becomes unreachable does not stop
    the others: its result is cut at its last valid sample, with ``status``
    and ``message`` saying when and why (see :attr:`ExperimentRun.failed`).
    """
    if dt is not None or t_final is not None:
        config = config.with_overrides(dt=dt, t_final=t_final)
    built = build(config)
    names = list(built.controllers)
    if controllers is not None:
        unknown = [c for c in controllers if c not in built.controllers]
        if unknown:
            raise ParameterError("controllers", unknown, f"labels of this experiment: {', '.join(names)}")
        names = list(controllers)
    sim, init = config.simulation, config.initial_state
    save_every = sim.save_every if save_every is None else save_every

    def one(name: str) -> tuple[SimulationResult, float, float]:
        if on_start is not None:
            on_start(name)
        start = time.perf_counter()
        with CompileTimer() as timer:
            result = simulate(
                built.robot, built.controllers[name], built.reference, q0=np.asarray(init.q0),
                qdot0=np.asarray(init.qdot0), t_final=sim.t_final, dt=sim.dt, interaction=built.interaction,
                metrics_window=sim.metrics_window, save_every=save_every,
                **({} if built.digital is None else {"digital": built.loop_for(name), "key": built.key}),
                plant=built.plant,
                # An experiment run is a few seconds of compilation (or cache reading) and well under a
                # second of simulation: the unrolled loop halves neither, while it doubles the code.
                unroll=1,
                # Keep going: the runs already finished, and the cut one, are all worth writing.
                on_failure="ignore",
            )
        if on_done is not None:
            on_done(name, result)
        return result, time.perf_counter() - start, timer.seconds

    # A cold run is mostly XLA compiling, one core per program: RUN_THREADS controllers compile at once
    # (benchmarks/README.md, panda_first_result). Each result is its sequential run's, bit for bit: a program
    # and its inputs do not depend on the thread. A MuJoCo plant's host loop is one model: sequential.
    threads = min(RUN_THREADS, len(names)) if built.plant is None else 1
    if threads > 1:
        pool = ThreadPoolExecutor(threads, thread_name_prefix="phrikit-run")
        try:
            done = list(pool.map(one, names))
        finally:  # Ctrl-C or an error: the runs not yet started are dropped, as one after the other would be
            pool.shutdown(wait=False, cancel_futures=True)
    else:
        done = [one(name) for name in names]
    results = {name: result for name, (result, _, _) in zip(names, done, strict=True)}
    wall_s, compile_s = sum(d[1] for d in done), sum(d[2] for d in done)
    return ExperimentRun(config, results, compile_s, max(wall_s - compile_s, 0.0))

