"""Plots of simulation results, and the drawing helpers the paper figures share.

:func:`plot_result` draws one run (``SimulationResult.plot`` calls it). The
helpers (colours, the per-pixel-column envelope of long series, the shaded human-force window, a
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
from matplotlib.lines import Line2D

from phrikit.errors import ParameterError

__all__ = [
    "CONTROLLER_COLORS",
    "ROLE_COLORS",
    "STYLE",
    "column_envelope",
    "controller_color",
    "inch_grid",
    "new_figure",
    "plot_result",
    "plot_series",
    "save_png",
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


def new_figure(figsize: tuple[float, float], *, pyplot: bool = False, layout: str | None = "constrained") -> Figure:
    """A figure (size in inches) with a constrained layout (``layout=None``: placed by the caller, as
    :func:`inch_grid` does), from pyplot (interactive) or standalone (files)."""
    if pyplot:
        import matplotlib.pyplot as plt

        return plt.figure(figsize=figsize, layout=layout)
    return Figure(figsize=figsize, layout=layout)


def inch_grid(
    fig: Figure, nrows: int, ncols: int, *, left: float, right: float, top: float, bottom: float,
    wspace: float = 0.0, hspace: float = 0.0, **kwargs: Any,
):
    """A grid of panels with its margins and gaps in inches (``fig`` without a layout engine).

    A fixed layout for a figure kind whose decorations have a known size:
    the constrained layout measures every tick label two times over before
    the draw measures them again, 40 % of drawing a tracking figure
    (benchmarks/README.md, "Fifth stage"). ``left``, ``right``, ``top`` and
    ``bottom`` are the margins, ``wspace`` and ``hspace`` the gaps between
    panels; ``kwargs`` go to :meth:`Figure.add_gridspec` (``width_ratios``, ...).
    """
    width, height = fig.get_size_inches()
    panel_w = (width - left - right - (ncols - 1) * wspace) / ncols
    panel_h = (height - top - bottom - (nrows - 1) * hspace) / nrows
    if panel_w <= 0 or panel_h <= 0:
        raise ParameterError("figsize", (float(width), float(height)), "room for the panels inside the margins")
    return fig.add_gridspec(
        nrows, ncols, left=left / width, right=1 - right / width, top=1 - top / height, bottom=bottom / height,
        wspace=wspace / panel_w, hspace=hspace / panel_h, **kwargs,
    )


def save_png(fig: Figure, path, *, dpi: float | None = None) -> None:
    """Write ``fig`` to the PNG ``path`` at ``dpi`` (default ``savefig.dpi``), laid out once.

    ``Figure.savefig`` on a figure with a layout engine first draws every
    artist without rendering, only to run the layout inside that draw, then
    draws them again for the file (benchmarks/README.md, "Figures"). Here
    the constrained layout runs alone, at the file's dpi and on the Agg
    renderer that then draws the file, and Agg's ``print_png`` draws and
    writes it once: the same PNG, pixel for pixel (tests/test_plots.py).
    zlib level 1: a third of the encoding time of the default 6, for files
    about 1.3x larger.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig.dpi = mpl.rcParams["savefig.dpi"] if dpi is None else dpi
    canvas = FigureCanvasAgg(fig)
    engine = fig.get_layout_engine()
    if engine is not None:
        engine.execute(fig)
        fig.set_layout_engine("none")  # done: the draw below must not redo it
    canvas.print_png(path, pil_kwargs={"compress_level": 1})


def column_envelope(x_px: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the samples a line needs to look the same: per pixel column, its first, last, lowest
    and highest sample (M4, Jugel et al., "M4: a visualization-oriented time series data aggregation",
    PVLDB 7(10), 2014).

    ``x_px`` are the samples' horizontal display coordinates (pixels), in
    drawing order and non-decreasing (a time axis). A polyline through these
    samples covers, in every column, the same vertical span as the polyline
    through all of them, and enters and leaves each column where it did;
    plain striding would alias a chattering signal into a smooth-looking
    line. Non-finite samples, which break a line, are kept with their
    neighbours. At most 4 samples per column, whatever the run's length.
    """
    x_px, y = np.asarray(x_px), np.asarray(y)
    n = y.shape[0]
    if n <= 2:
        return np.arange(n)
    column = np.floor(x_px).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, column[1:] != column[:-1]])
    ends = np.r_[starts[1:], n] - 1
    run = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, n]))
    keep = [starts, ends]
    finite = np.isfinite(y)
    clean = np.where(finite, y, 0.0)
    for extreme in (np.minimum, np.maximum):
        hit = np.flatnonzero(clean == extreme.reduceat(clean, starts)[run])
        first = np.full(starts.size, -1)
        first[run[hit][::-1]] = hit[::-1]  # the first extreme sample of each column
        keep.append(first)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        keep.append(np.clip(np.concatenate([bad - 1, bad, bad + 1]), 0, n - 1))
    return np.unique(np.concatenate(keep))


class _EnvelopeLine(Line2D):
    """A line that keeps all its samples (autoscaling, ``get_data``) but draws only
    :func:`column_envelope`'s, found at draw time from the pixel columns of that draw."""

    #: Below this many samples per column drawing all of them costs nothing worth saving.
    min_samples_per_column = 4

    def draw(self, renderer) -> None:
        x, y = self.get_xdata(orig=True), self.get_ydata(orig=True)
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if not self.get_visible() or x.shape[0] < 16:
            return super().draw(renderer)
        x_px = self.get_transform().transform(np.column_stack([x, np.where(np.isfinite(y), y, 0.0)]))[:, 0]
        span = abs(float(np.nanmax(x_px) - np.nanmin(x_px))) if np.isfinite(x_px).any() else 0.0
        if x.shape[0] < self.min_samples_per_column * max(span, 1.0) or not np.all(np.diff(x_px) >= 0):
            return super().draw(renderer)
        keep = column_envelope(x_px, y)
        self.set_data(x[keep], y[keep])
        try:
            super().draw(renderer)
        finally:
            self.set_data(x, y)


def plot_series(ax: Axes, t, y, *, t_range: tuple[float, float] | None = None, **kwargs) -> Line2D:
    """``ax.plot`` of one series, cut to ``t_range``, drawn from its pixel columns' envelope.

    The line holds every sample; each draw passes Agg only
    :func:`column_envelope`'s (at most 4 a pixel column), so a 20,001-sample
    run costs a few thousand vertices and looks as drawn from all of them
    (tests/test_plots.py compares the pixels).
    """
    t, y = np.asarray(t), np.asarray(y)
    if t_range is not None:
        keep = (t >= t_range[0] - 1e-12) & (t <= t_range[1] + 1e-12)
        t, y = t[keep], y[keep]
    (line,) = ax.plot(t, y, **kwargs)
    # Made by ax.plot (colour cycle, autoscaling, legend as usual), drawn by the subclass; a 3-D
    # axes' Line3D (or any other subclass) is left as it is.
    if type(line) is Line2D:
        line.__class__ = _EnvelopeLine
    return line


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
