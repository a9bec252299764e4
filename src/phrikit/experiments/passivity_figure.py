"""The passivity figure: the energy tank's level and the observer's energy, the tank's gain and the damping ratio.

Drawn by ``phrikit run`` for an experiment whose Cartesian admittance has
``reference.tank``, ``reference.observer`` or ``reference.variable_admittance`` (the
``"passivity"`` figure kind of :mod:`phrikit.experiments.figure_plan`); docs/passivity.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from phrikit.analysis.plots import plot_series

if TYPE_CHECKING:
    from phrikit.simulation import SimulationResult

__all__ = ["draw_passivity"]

#: (recorded signal, label, colour) of each panel: energies (J), then factors (dimensionless).
ENERGIES = (("tank_level", "tank level $T$", "tab:blue"),
            ("observer_energy", r"observed energy $E_{obs}$", "tab:purple"))
FACTORS = (("tank_gain", r"tank gain $\gamma$", "tab:green"),
           ("damping_ratio", r"damping ratio $\lambda$ (variable admittance)", "tab:orange"))


def draw_passivity(fig: Figure, r: SimulationResult, tank: dict | None):
    """Two panels on ``fig``: the energies (J) with the tank's bounds, the tank's gain and the damping ratio.

    ``tank`` is the :class:`~phrikit.interaction.passivity.EnergyTank`'s parameters (None
    where the chain has none): its ``lower`` and ``upper`` bounds are drawn, and a level
    below 0 is the overdraft docs/passivity.md explains. Returns the top axes.
    """
    energy_ax, factor_ax = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    for ax, rows in ((energy_ax, ENERGIES), (factor_ax, FACTORS)):
        for key, label, color in rows:
            if key in r.outer:
                plot_series(ax, r.t, np.asarray(r.outer[key]), color=color, lw=1.3, label=label)
    if tank is not None:
        for level, name in ((tank["lower"], "lower"), (tank["upper"], "upper")):
            energy_ax.axhline(level, color="0.4", lw=0.9, ls=(0, (4, 2)), label=f"tank {name} bound {level:g} J")
    energy_ax.axhline(0.0, color="0.6", lw=0.8, zorder=0)
    energy_ax.set_ylabel("energy (J)")
    factor_ax.set_ylabel("factor (1)")
    factor_ax.set_xlabel("time t (s)")
    for ax in (energy_ax, factor_ax):
        ax.set_xlim(r.t[0], r.t[-1])
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize="small")
    return energy_ax
