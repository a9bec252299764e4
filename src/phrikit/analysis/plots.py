"""Plots of simulation results, and the drawing helpers the paper figures share.

:func:`plot_result` draws one run (``SimulationResult.plot`` calls it). The
helpers (colours, min/max decimation, the shaded human-force window, a
zoom panel) are used by :mod:`phrikit.experiments.figures` to redraw the
paper's Figures 5-18. Everything works on plain NumPy arrays and
matplotlib objects; nothing here runs a simulation.

Figures made here without an ``ax`` come from ``matplotlib.pyplot`` (so
``plt.show()`` shows them); the figure-file writers use
:func:`new_figure` with ``pyplot=False`` so a long batch of figures never
accumulates in pyplot's registry.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from phrikit.errors import ParameterError

__all__ = [
    "CONTROLLER_COLORS",
    "ROLE_COLORS",
    "STYLE",
    "controller_color",
    "decimate",
    "new_figure",
    "plot_result",
    "plot_series",
    "shade_window",
]

#: The paper's colours (Section 4.1: SMC yellow, RISE blue, ARINNSE red); the
#: yellow is darkened to gold so it reads on white.
CONTROLLER_COLORS: dict[str, str] = {"SMC": "#d4a000", "RISE": "#1f5fbf", "ARINNSE": "#d62728", "PD": "#2ca02c"}
#: Section 4.2: actual blue, reference red, desired black.
ROLE_COLORS: dict[str, str] = {"actual": "#1f5fbf", "reference": "#d62728", "desired": "black"}
_FALLBACK = ("#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f")

#: rcParams applied (locally, through ``matplotlib.rc_context``) to every figure.
STYLE: dict[str, Any] = {
    "font.size": 10,
    "axes.titlesize": 10,
    "axes.labelsize": 10,
    "legend.fontsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.formatter.limits": (-3, 4),
    "figure.dpi": 100,
    "savefig.dpi": 150,
}

KINDS = ("overview", "joints", "errors", "control", "cartesian", "adaptation")


def controller_color(name: str, index: int = 0) -> str:
    """The paper's colour of a controller, or a distinct fallback for others."""
    for key, color in CONTROLLER_COLORS.items():
        if name.upper().startswith(key):
            return color
    return _FALLBACK[index % len(_FALLBACK)]


def new_figure(figsize: tuple[float, float], *, pyplot: bool = False) -> Figure:
    """A figure with a constrained layout, from pyplot (interactive) or standalone (files)."""
    if pyplot:
        import matplotlib.pyplot as plt

        return plt.figure(figsize=figsize, layout="constrained")
    return Figure(figsize=figsize, layout="constrained")


def decimate(t: np.ndarray, y: np.ndarray, max_points: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Thin a 1-D series to about ``max_points`` points, keeping each bucket's min and max.

    Plain striding would alias a chattering signal into a smooth-looking
    line; keeping both extremes of every bucket (the first index of each,
    as ``np.argmin``) draws its true envelope. The ends are always kept.
    """
    t, y = np.asarray(t), np.asarray(y)
    n = t.shape[0]
    buckets = max_points // 2
    if n <= max_points or buckets < 1:
        return t, y
    starts = np.linspace(0, n, buckets + 1).astype(int)[:-1]  # n > 2 * buckets: no bucket is empty
    bucket = np.repeat(np.arange(buckets), np.diff(np.append(starts, n)))
    keep = [np.array([0, n - 1])]
    for extreme in (np.minimum, np.maximum):
        hit = np.flatnonzero(y == extreme.reduceat(y, starts)[bucket])
        # The first hit of each bucket; a bucket with a NaN has none, and keeps its first point.
        first = np.full(buckets, -1)
        first[bucket[hit][::-1]] = hit[::-1]
        keep.append(np.where(first >= 0, first, starts))
    idx = np.unique(np.concatenate(keep))
    return t[idx], y[idx]


def plot_series(ax: Axes, t, y, *, t_range: tuple[float, float] | None = None, **kwargs) -> None:
    """``ax.plot`` of one series, cut to ``t_range`` and decimated (see :func:`decimate`)."""
    t, y = np.asarray(t), np.asarray(y)
    if t_range is not None:
        keep = (t >= t_range[0] - 1e-12) & (t <= t_range[1] + 1e-12)
        t, y = t[keep], y[keep]
    td, yd = decimate(t, y)
    ax.plot(td, yd, **kwargs)


def shade_window(
    ax: Axes, window: tuple[float, float] | None, *, label: str | None = "human force $F_h$ acting"
) -> None:
    """Shade ``[t_start, t_end]`` (s), if it overlaps the axes' data range."""
    if window is None:
        return
    lo, hi = ax.dataLim.x0, ax.dataLim.x1
    a, b = max(window[0], lo), min(window[1], hi)
    if b > a:
        ax.axvspan(a, b, color="0.85", alpha=0.6, lw=0, zorder=0, label=label)


def _joint_count(result) -> int:
    return np.asarray(result.q).shape[1]


def plot_result(result, kind: str = "overview", ax: Axes | None = None) -> Figure:
    """Plot one simulation result.

    Parameters
    ----------
    result : SimulationResult
        The run to draw.
    kind : {"overview", "joints", "errors", "control", "cartesian", "adaptation"}
        ``joints``: ``q``, ``q_r`` and ``q_d`` per joint (rad); ``errors``:
        ``e = q - q_r`` (rad); ``control``: ``U`` (N m); ``cartesian``: ``x``,
        ``x_r`` and ``x_d`` (m); ``adaptation``: the network-weight norm and
        the robust gain ``beta``; ``overview``: all of these on one figure.
    ax : matplotlib Axes, optional
        Draw into this axes (every joint or coordinate on it) instead of a
        new figure. Not allowed for ``overview``, which needs its own grid.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn on (``ax.figure`` when ``ax`` is given).
    """
    if kind not in KINDS:
        raise ParameterError("kind", kind, "one of " + ", ".join(repr(k) for k in KINDS))
    if kind == "overview" and ax is not None:
        raise ParameterError("ax", ax, "None for kind='overview' (it draws its own grid of panels)")
    with mpl.rc_context(STYLE):
        if kind == "overview":
            fig = new_figure((13, 7.5), pyplot=True)
            grid = fig.subplots(2, 3)
            for a, k in zip(grid.flat, ("joints", "errors", "control", "cartesian", "adaptation"), strict=False):
                _draw(result, k, [a])
            _draw_beta(result, grid.flat[5])
            grid.flat[4].set_title("Network weights")
            fig.suptitle(_caption(result))
            return fig
        if ax is not None:
            _draw(result, kind, [ax])
            return ax.figure
        panels = 1 if kind == "adaptation" else (_joint_count(result) if kind != "cartesian" else result.x.shape[1])
        if kind == "adaptation":
            fig = new_figure((9, 5.5), pyplot=True)
            axes = fig.subplots(2, 1, sharex=True)
            _draw(result, kind, [axes[0]])
            _draw_beta(result, axes[1])
            axes[0].set_xlabel("")
        else:
            fig = new_figure((9, 2.6 * panels + 0.6), pyplot=True)
            axes = np.atleast_1d(fig.subplots(panels, 1, sharex=True))
            _draw(result, kind, list(axes))
            for a in axes[:-1]:
                a.set_xlabel("")
        fig.suptitle(_caption(result))
        return fig


def _caption(result) -> str:
    info = getattr(result, "info", {}) or {}
    parts = [str(info.get("controller", "")), str(info.get("reference", ""))]
    if "dt" in info:
        parts.append(f"dt = {info['dt']:g} s")
    return ", ".join(p for p in parts if p) + ("" if result.completed else f" ({result.status})")


def _draw(result, kind: str, axes: Sequence[Axes]) -> None:
    """Draw ``kind`` into one axes per joint (or all into a single axes)."""
    t = result.t
    shared = len(axes) == 1
    if kind == "adaptation":
        ax = axes[0]
        plot_series(ax, t, result.W_hat_norm, color=ROLE_COLORS["actual"], lw=1.2, label=r"$\|\hat W\|_F$")
        ax.set_ylabel(r"$\|\hat W\|_F$ (N m/s)")
        ax.set_xlabel("time t (s)")
        ax.legend(loc="best")
        return
    if kind == "cartesian":
        series = [("actual x", result.x, "actual", "-"), ("reference x_r", result.x_r, "reference", "--"),
                  ("desired x_d", result.x_d, "desired", ":")]
        count, unit, sym = result.x.shape[1], "m", "x"
    elif kind == "joints":
        series = [("actual q", result.q, "actual", "-"), ("reference q_r", result.q_r, "reference", "--"),
                  ("desired q_d", result.q_d, "desired", ":")]
        count, unit, sym = _joint_count(result), "rad", "q"
    elif kind == "errors":
        series = [("e = q - q_r", result.q - result.q_r, "actual", "-")]
        count, unit, sym = _joint_count(result), "rad", "e"
    else:
        series = [("U", result.U, "actual", "-")]
        count, unit, sym = _joint_count(result), "N m", "U"
    for j in range(count):
        ax = axes[0] if shared else axes[j]
        for label, y, role, ls in series:
            color = ROLE_COLORS[role] if not shared else f"C{j}"
            which = f"coordinate {j + 1}" if kind == "cartesian" else f"joint {j + 1}"
            text = f"{label}, {which}" if shared else label
            plot_series(ax, t, y[:, j], color=color, ls=ls, lw=1.2, label=text)
        if not shared:
            ax.set_ylabel(f"${sym}_{j + 1}$ ({unit})")
        ax.legend(loc="best", ncol=2 if shared and len(series) > 1 else 1, fontsize=8)
    axes[0].set_title({"joints": "Joint tracking", "errors": "Tracking error", "control": "Control input",
                       "cartesian": "Cartesian tracking"}[kind])
    if shared:
        axes[0].set_ylabel(f"{sym} ({unit})")
    axes[-1].set_xlabel("time t (s)")


def _draw_beta(result, ax: Axes) -> None:
    plot_series(ax, result.t, result.beta, color=ROLE_COLORS["reference"], lw=1.2, label=r"$\beta$")
    ax.set_ylabel(r"$\beta$ (N m/s)")
    ax.set_xlabel("time t (s)")
    ax.set_title("Robust gain")
    ax.legend(loc="best")
