"""The figures of an experiment on a real arm (Panda, UR5e, iiwa 14 or your MJCF file), as PNG files.

Four figures, each with every controller of the file (``phrikit run``):

- ``arm_path``: the end-effector path in 3-D, desired ``x_d`` (black), the
  admittance reference ``x_r`` (red) and each controller's actual ``x``,
  with the three coordinates against time beside it, m;
- ``arm_joint_errors``: the tracking error ``q - q_r`` of every joint, rad;
- ``arm_torques``: the actuator torque ``tau`` of every joint against the
  arm's torque limits (dashed; the title says where the arm states none),
  N m; a limit that is crossed is what a real arm's firmware would refuse;
- ``arm_poses``: the arm drawn as lines through its joint frames at five
  instants of the first controller's run, with the path, m (matplotlib 3-D;
  no meshes: the shipped models are inertial-only).

The two-link arm keeps the paper's figures (:mod:`phrikit.experiments.figures`).
Like those, these read a :class:`~phrikit.experiments.figure_data.FigureRun`,
whose :class:`~phrikit.experiments.figure_data.ArmData` holds the joint frames
of the poses (computed with JAX where the run was simulated), so drawing them
imports no JAX.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib as mpl
import numpy as np

from phrikit.analysis.plots import ROLE_COLORS, STYLE, controller_color, new_figure, plot_series, save_png, shade_window
from phrikit.experiments.figure_data import ArmData, FigureRun, as_figure_run

if TYPE_CHECKING:
    from phrikit.experiments.runner import ExperimentRun

__all__ = ["ARM_FIGURES", "arm_figures"]

#: File stems of :func:`arm_figures`, in drawing order.
ARM_FIGURES = ("arm_path", "arm_joint_errors", "arm_torques", "arm_poses")

def _save(fig, out_dir: Path, name: str) -> Path:
    path = out_dir / f"{name}.png"
    save_png(fig, path)  # laid out once (the same pixels as savefig, 3-D panels included: tests/test_plots.py)
    return path


def _grid(n: int) -> tuple[int, int]:
    cols = 2 if n <= 4 else 3 if n <= 9 else 4
    return -(-n // cols), cols


def arm_figures(run: FigureRun | ExperimentRun, out_dir: Path) -> list[Path]:
    """Draw :data:`ARM_FIGURES` for ``run`` into ``out_dir``; returns the paths written."""
    run = as_figure_run(run)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = run.arm
    results = run.results
    colors = {name: controller_color(name, i) for i, name in enumerate(results)}
    window = run.push
    title = run.name  # the file's title is a sentence: too long above a 3-D axes
    paths = []
    with mpl.rc_context(STYLE):
        paths.append(_path_figure(results, colors, window, title, out_dir))
        paths.append(_joint_figure(results, colors, window, title, out_dir, robot, "errors"))
        paths.append(_joint_figure(results, colors, window, title, out_dir, robot, "torques"))
        paths.append(_pose_figure(results, title, out_dir, robot))
    return paths


def _path_figure(results, colors, window, title, out_dir):
    first = next(iter(results.values()))
    fig = new_figure((12, 5.5))
    spec = fig.add_gridspec(3, 2, width_ratios=(1.1, 1))
    ax3 = fig.add_subplot(spec[:, 0], projection="3d")
    ax3.plot(*first.x_d.T, color=ROLE_COLORS["desired"], lw=1.6, label="desired $x_d$")
    ax3.plot(*first.x_r.T, color=ROLE_COLORS["reference"], lw=1.2, ls="--", label="reference $x_r$")
    for name, r in results.items():
        ax3.plot(*r.x.T, color=colors[name], lw=1.0, label=f"{name}: actual $x$")
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title(f"{title}: end-effector path")
    ax3.legend(loc="upper left", fontsize=8)
    for k, axis in enumerate("xyz"):
        ax = fig.add_subplot(spec[k, 1])
        plot_series(ax, first.t, first.x_d[:, k], color=ROLE_COLORS["desired"], lw=1.4, label="desired")
        plot_series(ax, first.t, first.x_r[:, k], color=ROLE_COLORS["reference"], lw=1.0, ls="--",
                    label="reference")
        for name, r in results.items():
            plot_series(ax, r.t, r.x[:, k], color=colors[name], lw=0.9, label=name)
        shade_window(ax, window)
        ax.set_ylabel(f"{axis} (m)")
        if k == 2:
            ax.set_xlabel("t (s)")
    return _save(fig, out_dir, "arm_path")


def _joint_figure(results, colors, window, title, out_dir, robot, kind):
    """``robot``: an :class:`ArmData` or an arm (anything with ``n_joints`` and, if it has limits,
    ``torque_limit``)."""
    n = robot.n_joints
    rows, cols = _grid(n)
    fig = new_figure((4.2 * cols, 2.3 * rows + 0.6))
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True).ravel()
    stated = getattr(robot, "torque_limit", None)
    limit = np.full(n, np.inf) if stated is None else np.asarray(stated, dtype=float)
    for j in range(n):
        ax = axes[j]
        for name, r in results.items():
            y = r.q[:, j] - r.q_r[:, j] if kind == "errors" else r.tau[:, j]
            plot_series(ax, r.t, y, color=colors[name], lw=0.9, label=name)
        if kind == "torques" and np.isfinite(limit[j]):
            for sign in (1, -1):
                ax.axhline(sign * limit[j], color="0.3", ls="--", lw=0.9,
                           label="torque limit" if sign == 1 else None)
        shade_window(ax, window)
        ax.set_title(f"joint {j + 1}")
        ax.set_ylabel("$q - q_r$ (rad)" if kind == "errors" else r"$\tau$ (N m)")
    for ax in axes[n:]:
        ax.set_visible(False)
    # The lowest visible panel of each column: sharex hides the tick labels of all but the bottom row,
    # and a panel above a hidden one (joint 2 of a 3-joint arm) would have none.
    for ax in axes[max(0, n - cols):n]:
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.set_xlabel("t (s)")
    handles, labels = axes[0].get_legend_handles_labels()
    seen = dict(zip(labels, handles, strict=True))
    fig.legend(list(seen.values()), list(seen), loc="outside lower center", ncol=len(seen), frameon=False)
    if kind == "errors":
        what = "tracking error per joint"
    elif np.isfinite(limit).any():
        what = "actuator torque against the torque limits"
    else:
        what = "actuator torque per joint (the arm states no torque limits)"
    fig.suptitle(f"{title}: {what}")
    return _save(fig, out_dir, "arm_joint_errors" if kind == "errors" else "arm_torques")


def _pose_figure(results, title, out_dir, arm: ArmData):
    name, r = next(iter(results.items()))
    idx, frames = list(arm.pose_index), arm.frames
    fig = new_figure((7, 6))
    ax = fig.add_subplot(projection="3d")
    shades = np.linspace(0.75, 0.1, len(idx))
    for k, (i, pts) in enumerate(zip(idx, frames, strict=True)):
        ax.plot(*pts.T, "-o", color=str(shades[k]), lw=2.5, ms=3.5, label=f"t = {r.t[i]:.1f} s")
    ax.plot(*r.x.T, color=controller_color(name, 0), lw=1.0, label=f"{name}: end-effector path")
    ax.plot(*r.x_d.T, color=ROLE_COLORS["desired"], lw=1.0, ls=":", label="desired $x_d$")
    ax.scatter([0], [0], [0], color="black", marker="s", s=30, label="base")
    everything = np.concatenate([frames.reshape(-1, 3), r.x, np.zeros((1, 3))])
    centre, half = everything.mean(axis=0), 0.55 * np.ptp(everything, axis=0).max()
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))  # equal ranges and aspect: drawn to scale
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{title}: {name}, the arm at {len(idx)} instants")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, out_dir, "arm_poses")
