"""Which figures ``phrikit run`` draws for an experiment: they follow what the experiment contains.

Kept apart from :mod:`phrikit.experiments.figures` so the CLI can count the
figures (for its progress display) without importing matplotlib; and the
schema is imported only where a plan is made, so the figure workers, which
unpickle a :class:`FigureGroup`, never import it (nor JAX, which it imports).

- Every controller of the file appears in the comparison figures (joint
  tracking, error and control input per joint), drawn for every file with
  a fixed joint reference, and for every file with several controllers.
- An admittance reference adds, per controller, the joint figures with the
  reference ``q_r`` beside ``q_d`` (the admittance yield ``q_r - q_d``); a
  Cartesian admittance also the task-space ones. With one controller, its
  error and control figures replace the comparison figures.
- Controllers that adapt (ARINNSE: network weights and gain ``beta``) add
  the figures of ``||W_hat||_F`` and ``beta``; RISE's ``beta`` is a
  constant and SMC has neither.
- A real arm (any ``robot:`` but the two-link arm) replaces the per-joint
  figures by the four of :mod:`phrikit.experiments.arm_figures` (3-D path,
  joint errors, torques against limits, poses), every controller in each.
- Cooperation modes or an emergency stop (two-link arm) add, per controller,
  the ``"modes"`` figure (:mod:`phrikit.experiments.modes_figure`).
- An energy tank, a passivity observer or a variable admittance (two-link arm) add,
  per controller, the ``"passivity"`` figure (:mod:`phrikit.experiments.passivity_figure`).
- A simulated operator (two-link arm) adds, per controller, the ``"operator"``
  figure: its intent against the reference and the arm, the safety layer's
  workspace box where there is one, and the force the operator exerts.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from phrikit.experiments import schema as s

__all__ = ["FigureGroup", "figure_plan", "has_modes", "has_operator", "has_passivity"]

#: Per-controller figure kinds, in drawing order.
PARTS = ("joint", "cartesian", "errors", "control", "nn_weights", "beta", "modes", "passivity", "operator")


@dataclasses.dataclass(frozen=True)
class FigureGroup:
    """One call of :mod:`phrikit.experiments.figures`.

    ``controller`` is None for the comparison figures of every controller
    (``parts`` empty), else the label of the controller whose ``parts`` are
    drawn; ``prefixed`` says whether its file names carry the label.
    ``count`` is the number of PNG files the group writes.
    """

    controller: str | None
    parts: tuple[str, ...]
    count: int
    prefixed: bool = True


def has_modes(config: s.Experiment) -> bool:
    """True where the reference has cooperation modes or an emergency stop (the ``"modes"`` figure)."""
    from phrikit.experiments import schema as s

    ref = config.reference
    return isinstance(ref, s.CartesianAdmittanceConfig) and (ref.modes is not None or ref.emergency_stop is not None)


def has_passivity(config: s.Experiment) -> bool:
    """True where the reference has an energy tank, a passivity observer or a variable admittance."""
    from phrikit.experiments import schema as s

    ref = config.reference
    return isinstance(ref, s.CartesianAdmittanceConfig) and any(
        x is not None for x in (ref.tank, ref.observer, ref.variable_admittance))


def has_operator(config: s.Experiment) -> bool:
    """True where a simulated operator holds the end-effector (the ``"operator"`` figure)."""
    return config.interaction.operator is not None


def figure_plan(config: s.Experiment) -> list[FigureGroup]:
    """The figure groups of ``config``, in drawing order (see the module docstring)."""
    from phrikit.experiments import schema as s

    n_joints = len(config.initial_state.q0)
    if not isinstance(config.robot, s.TwoLinkConfig):
        groups = [FigureGroup(None, ("arm",), 4)]
        for c in config.controllers:
            if isinstance(c, s.ARINNSEConfig):
                groups.append(FigureGroup(c.label, ("nn_weights", "beta"), 2, len(config.controllers) > 1))
        return groups
    admittance = not isinstance(config.reference, s.JointReferenceConfig)
    cartesian = isinstance(config.reference, s.CartesianAdmittanceConfig)
    single = len(config.controllers) == 1
    groups = []
    if not admittance or not single:
        groups.append(FigureGroup(None, (), 3 * n_joints))
    sizes = {"joint": n_joints, "cartesian": config.robot.dims()[1]}
    for c in config.controllers:
        parts = []
        if admittance:
            parts += ["joint", *(["cartesian"] if cartesian else []), *(["errors", "control"] if single else [])]
        if isinstance(c, s.ARINNSEConfig):
            parts += ["nn_weights", "beta"]
        if has_modes(config):
            parts.append("modes")
        if has_passivity(config):
            parts.append("passivity")
        if has_operator(config):
            parts.append("operator")
        if parts:
            groups.append(FigureGroup(c.label, tuple(parts), sum(sizes.get(p, 1) for p in parts), not single))
    return groups
