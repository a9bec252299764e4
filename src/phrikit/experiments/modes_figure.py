"""The cooperation-mode figure: ``|F_h|`` against the thresholds, the active mode and stop, ``x_r`` against ``x_d``.

Drawn by ``phrikit run`` for an experiment whose Cartesian admittance has
``reference.modes`` or ``reference.emergency_stop`` (the ``"modes"`` figure kind of
:mod:`phrikit.experiments.figure_plan`); docs/model.md section 13.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from phrikit.analysis.plots import ROLE_COLORS, plot_series

if TYPE_CHECKING:
    from phrikit.simulation import SimulationResult

__all__ = ["MODE_NAMES", "draw_modes"]

#: The recorded ``mode`` signal's coding (phrikit.interaction.modes).
MODE_NAMES = ("manual", "assistive", "autonomous")


def draw_modes(fig: Figure, r: SimulationResult, modes: dict | None, stop: dict | None):
    """Three panels on ``fig``: ``|F_h|`` (N) with the thresholds, mode / stop / blend, ``x_r`` and ``x_d`` (m).

    ``modes`` and ``stop`` are the parameters of the
    :class:`~phrikit.interaction.CooperationModes` and
    :class:`~phrikit.safety.estop.EmergencyStop` (None where absent); returns the top axes.
    """
    force_ax, mode_ax, path_ax = fig.subplots(3, 1, sharex=True, height_ratios=(1, 1, 1.3))
    plot_series(force_ax, r.t, np.linalg.norm(r.F_h, axis=1), color=ROLE_COLORS["actual"], lw=1.3,
                label=r"$|F_h|$")
    lines = []
    if modes is not None:
        lines += [(modes["F_assist"], "assist", "tab:green"), (modes["F_manual"], "manual (takeover)", "tab:orange"),
                  (modes["F_release"], "mode release", "tab:gray")]
    if stop is not None:
        lines += [(stop["F_stop"], "stop", "tab:red"), (stop["F_release"], "stop release", "tab:pink")]
    for level, name, color in lines:
        force_ax.axhline(level, color=color, lw=0.9, ls=(0, (4, 2)), label=f"{name} {level:g} N")
    force_ax.set_ylabel(r"$|F_h|$ (N)")
    force_ax.legend(loc="upper right", ncol=2, fontsize="small")

    if "mode" in r.outer:
        mode_ax.step(r.t, r.outer["mode"], where="post", color="tab:blue", lw=1.4, label="mode")
        if "blend" in r.outer:
            plot_series(mode_ax, r.t, 2.0 * r.outer["blend"], color="tab:cyan", lw=0.9, ls=(0, (1.5, 1.5)),
                        label="blend weight w (x2)")
    if "estop" in r.outer:
        # Only where the stop is engaged: filled everywhere, the zero-height band between engagements still
        # draws its edge along "manual" for the whole run. A recorded sample holds until the next one
        # (step "post"), so each engagement's band runs to the sample after its last.
        engaged = np.asarray(r.outer["estop"]) > 0.5
        mode_ax.fill_between(r.t, 0.0, 2.0, where=engaged | np.r_[False, engaged[:-1]], step="post",
                             color="tab:red", alpha=0.2, lw=0, label="emergency stop")
    mode_ax.set_yticks(range(3), MODE_NAMES)
    mode_ax.set_ylim(-0.3, 2.3)
    mode_ax.legend(loc="upper right", fontsize="small")

    for k, ls in zip(range(r.x_r.shape[1]), ("-", (0, (4, 2)), (0, (1, 1))), strict=False):
        plot_series(path_ax, r.t, r.x_d[:, k], color=ROLE_COLORS["desired"], lw=1.2, ls=ls,
                    label=f"desired $x_{{d,{k + 1}}}$")
        plot_series(path_ax, r.t, r.x_r[:, k], color=ROLE_COLORS["reference"], lw=1.2, ls=ls,
                    label=f"reference $x_{{r,{k + 1}}}$")
    path_ax.set_ylabel("position (m)")
    path_ax.set_xlabel("time t (s)")
    path_ax.legend(loc="best", ncol=2, fontsize="small")
    for ax in (force_ax, mode_ax, path_ax):
        ax.set_xlim(r.t[0], r.t[-1])
    return force_ax
