"""What the figures of an experiment draw, as plain NumPy arrays and numbers: no JAX, no schema.

:func:`figure_run` turns an :class:`~phrikit.experiments.runner.ExperimentRun`
into a :class:`FigureRun` in the process that simulated it, and computes
there the little that needs JAX: the simulated operator's intent
``x_i(t)`` (the ``"operator"`` figure) and a real arm's joint frames at the
pose instants (``arm_poses``), with the calls the figures made before, compiled.
The figure workers of ``phrikit run`` and ``reproduce`` receive a
:class:`FigureRun`: unpickling it imports NumPy and this module only, so a
worker imports matplotlib and phrikit's drawing code, never JAX, the
experiment schema or the runner (its forkserver starts in a fraction of a
second and leaves the other core to the main process; benchmarks/README.md,
#26 third stage). The drawing functions of
:mod:`~phrikit.experiments.figures` take either; an ``ExperimentRun`` is
converted on entry.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from phrikit.experiments import schema as s
    from phrikit.experiments.figure_plan import FigureGroup
    from phrikit.experiments.runner import ExperimentRun

__all__ = ["ArmData", "FigureRun", "FigureSeries", "as_figure_run", "figure_run", "push_window"]

#: The recorded channels the figures draw (:class:`~phrikit.simulation.SimulationResult`'s names and units).
DRAWN = ("t", "q", "q_d", "q_r", "U", "tau", "x", "x_r", "x_d", "F_h", "W_hat_norm", "beta")

#: Instants of the arm's pose drawing, as fractions of the run (``arm_poses``).
POSE_FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)


@dataclasses.dataclass(frozen=True)
class FigureSeries:
    """One controller's run as drawn: the arrays of :data:`DRAWN` (SI units, as recorded), its status and its
    outer loop's recorded signals."""

    t: np.ndarray
    q: np.ndarray
    q_d: np.ndarray
    q_r: np.ndarray
    U: np.ndarray
    tau: np.ndarray
    x: np.ndarray
    x_r: np.ndarray
    x_d: np.ndarray
    F_h: np.ndarray
    W_hat_norm: np.ndarray
    beta: np.ndarray
    status: str = "completed"
    outer: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    #: The simulated operator's intended end-effector position ``x_i(t)`` at ``t``, m (None without one).
    intent: np.ndarray | None = None

    @classmethod
    def of(cls, result: Any, intent: np.ndarray | None = None) -> FigureSeries:
        """The drawn part of a :class:`~phrikit.simulation.SimulationResult`."""
        return cls(
            **{k: np.asarray(getattr(result, k)) for k in DRAWN},
            status=result.status,
            outer={k: np.asarray(v) for k, v in result.outer.items()},
            intent=intent,
        )


@dataclasses.dataclass(frozen=True)
class ArmData:
    """What the real-arm figures need of the arm: its joint count, its torque limits (N m; None where the arm
    states none) and, for ``arm_poses``, the sample indices drawn and the joint frames' positions there,
    ``(len(pose_index), n_frames, 3)``, m, of the first controller's run."""

    n_joints: int
    torque_limit: np.ndarray | None
    pose_index: tuple[int, ...]
    frames: np.ndarray


@dataclasses.dataclass(frozen=True)
class FigureRun:
    """An experiment's runs and the settings the figures read (see the module docstring).

    ``name`` is the file's ``name``; ``dt`` and ``metrics_window`` are
    ``simulation.dt`` and ``simulation.metrics_window``, s; ``push`` the
    human-force pulse ``(t_start, t_end)``, s (None without one); ``plan``
    the figure groups of :func:`~phrikit.experiments.figure_plan.figure_plan`;
    ``modes``, ``stop`` and ``tank`` the parameters of the cooperation modes,
    the emergency stop and the energy tank (None where absent);
    ``box_lower`` and ``box_upper`` the safety layer's workspace box, m;
    ``has_modes``, ``has_passivity`` and ``has_operator`` the figure kinds
    the file adds; ``arm`` the real arm's :class:`ArmData` (None on the
    two-link arm).
    """

    name: str
    dt: float
    metrics_window: float
    results: dict[str, FigureSeries]
    plan: tuple[FigureGroup, ...]
    push: tuple[float, float] | None = None
    modes: dict | None = None
    stop: dict | None = None
    tank: dict | None = None
    box_lower: tuple[float, ...] | None = None
    box_upper: tuple[float, ...] | None = None
    has_modes: bool = False
    has_passivity: bool = False
    has_operator: bool = False
    arm: ArmData | None = None


def push_window(config: s.Experiment) -> tuple[float, float] | None:
    """``(t_start, t_end)`` of the human-force pulse of an experiment, s, if it has one."""
    from phrikit.experiments import schema as s

    force = config.interaction.human_force
    if isinstance(force, s.HalfSinePulseConfig | s.ConstantPulseConfig):
        return (force.t_start, force.t_end)
    return None


def _dump(section: Any) -> dict | None:
    return None if section is None else section.model_dump()


def _box(bound: Any) -> tuple[float, ...] | None:
    return None if bound is None else tuple(float(b) for b in bound)


def figure_run(run: ExperimentRun) -> FigureRun:
    """The :class:`FigureRun` of ``run`` (imports JAX for an operator's intent and an arm's poses only)."""
    from phrikit.experiments import schema as s
    from phrikit.experiments.figure_plan import figure_plan, has_modes, has_operator, has_passivity

    config = run.config
    ref = config.reference
    arm = None
    intent: Mapping[str, np.ndarray | None] = {}
    two_link = isinstance(config.robot, s.TwoLinkConfig)
    if not two_link:
        arm = _arm_data(run)
    elif has_operator(config):
        intent = _intents(run)
    safety = getattr(ref, "safety", None)
    return FigureRun(
        name=config.name,
        dt=run.dt,
        metrics_window=config.simulation.metrics_window,
        results={name: FigureSeries.of(r, intent.get(name)) for name, r in run.results.items()},
        plan=tuple(figure_plan(config)),
        push=push_window(config),
        modes=_dump(getattr(ref, "modes", None)),
        stop=_dump(getattr(ref, "emergency_stop", None)),
        tank=_dump(getattr(ref, "tank", None)),
        box_lower=_box(getattr(safety, "box_lower", None)),
        box_upper=_box(getattr(safety, "box_upper", None)),
        has_modes=has_modes(config),
        has_passivity=has_passivity(config),
        has_operator=has_operator(config),
        arm=arm,
    )


def as_figure_run(run: FigureRun | ExperimentRun) -> FigureRun:
    """``run`` itself if it is a :class:`FigureRun`, else :func:`figure_run` of it."""
    return run if isinstance(run, FigureRun) else figure_run(run)


def _intents(run: ExperimentRun) -> dict[str, np.ndarray]:
    """The operator's intent ``x_i(t)`` at each controller's samples, m."""
    import jax

    from phrikit.experiments.runner import build_operator, build_reference

    cfg = run.config
    reference = build_reference(cfg.reference)
    op = build_operator(cfg.interaction.operator, getattr(reference, "path", None))
    intended = jax.jit(jax.vmap(lambda t: op.intended(t)[0]))  # one program (eagerly, one per operation)
    return {name: np.asarray(intended(r.t)) for name, r in run.results.items()}


def _arm_data(run: ExperimentRun) -> ArmData:
    import jax

    from phrikit.experiments.runner import build_robot

    robot = build_robot(run.config.robot)
    r = next(iter(run.results.values()))
    idx = sorted({min(len(r.t) - 1, round(f * (len(r.t) - 1))) for f in POSE_FRACTIONS})
    # One compiled program (0.9 s cold for the Panda, read from the persistent cache when warm), where the
    # same vmap run eagerly compiles each operation on its own (7 s cold).
    frames = np.asarray(jax.jit(jax.vmap(robot.frame_positions))(np.asarray(r.q[idx])))
    limit = getattr(robot, "torque_limit", None)
    return ArmData(robot.n_joints, None if limit is None else np.asarray(limit, dtype=float), tuple(idx), frames)
