"""The paper's Figures 5-18, redrawn from our runs, as PNG files.

Section 4.1 (tracking, three controllers): Figures 5/6 joint tracking
(desired black solid; SMC, RISE, ARINNSE dashed in the paper's yellow, blue,
red), 7/8 tracking errors, 9/10 control inputs. Section 4.2 (interaction,
ARINNSE): 11/12 joint tracking (actual blue, reference red, desired black),
13/14 Cartesian tracking of x1 and x2, 15 errors, 16 control inputs,
17 the norm of the network weights, 18 the adaptive gain beta.

Every figure is titled with the paper's figure number, has SI units on its
axes and a legend; the tracking figures add a panel zooming on the first
2 s, where the transient is, and the interaction figures shade the 10-15 s
window of the human's push. The same drawings, unnumbered, serve
``phrikit run`` for any experiment file.

The drawings read a :class:`~phrikit.experiments.figure_data.FigureRun`
(an ``ExperimentRun`` is converted on entry), so this module imports
neither JAX nor the experiment schema: the figure workers of the CLI
import it without them.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from phrikit.analysis.plots import (
    ROLE_COLORS,
    STYLE,
    controller_color,
    inch_grid,
    new_figure,
    plot_series,
    save_png,
    shade_window,
)
from phrikit.errors import ParameterError
from phrikit.experiments.figure_data import FigureRun, FigureSeries, as_figure_run, push_window
from phrikit.experiments.figure_plan import PARTS, FigureGroup
from phrikit.experiments.paper import FIGURE_GROUPS

if TYPE_CHECKING:
    from phrikit.experiments.runner import ExperimentRun

__all__ = ["experiment_figures", "hri_figures", "paper_figures", "push_window", "tracking_figures"]

#: Length of the zoom on the transient, s.
ZOOM_S = 2.0


def _title(number: int | None, text: str, prefix: str) -> str:
    return f"Figure {number}: {text}" if number is not None else f"{prefix}: {text}"


def _save(fig: Figure, out_dir: Path, name: str) -> Path:
    path = out_dir / f"{name}.png"
    save_png(fig, path)
    return path


def _setting(run: FigureRun) -> str:
    return f"phrikit, RK4 dt = {run.dt:g} s"


def _subtitle(ax: Axes, text: str) -> None:
    """The run's settings, small and grey, right-aligned above ``ax``."""
    ax.set_title(text, loc="right", fontsize=8.5, color="0.35")


def _fixed_header(fig: Figure, title: str, setting: str) -> None:
    """The title and, small and grey, the run's settings above the panels of a figure laid out by
    :func:`inch_grid` with a top margin of at least 0.7 in (the constrained figures put the settings at the right
    of the top panel's title instead)."""
    height = fig.get_size_inches()[1]
    fig.suptitle(title, fontsize=12, y=1 - 0.1 / height, va="top")
    fig.text(0.5, 1 - 0.4 / height, setting, ha="center", va="top", fontsize=8.5, color="0.35")


def _legend_below(fig: Figure, ax: Axes, ncol: int | None = None) -> None:
    """``ax``'s legend, one row under the panels: outside them by the constrained layout, or at the bottom
    edge of a figure laid out by :func:`inch_grid` (no layout engine)."""
    handles, labels = ax.get_legend_handles_labels()
    seen: dict[str, object] = {}
    for h, lab in zip(handles, labels, strict=True):
        if isinstance(h, Line2D) and h.get_linestyle() not in ("-", "solid"):
            # A staggered dash offset looks broken in a short legend swatch; show a plain dash.
            h = Line2D([], [], color=h.get_color(), lw=h.get_linewidth(), ls="--")
        seen.setdefault(lab, h)
    loc = "lower center" if fig.get_layout_engine() is None else "outside lower center"
    fig.legend(list(seen.values()), list(seen), loc=loc, ncol=ncol or len(seen), frameon=False)


# --- Section 4.1: several controllers on one joint ----------------------------------


def _comparison(
    run: FigureRun, signal: str, joint: int, title: str, ylabel: str, *, log_panel: bool = False,
    abs_label: str | None = None,
) -> Figure:
    """Full run (left), the first 2 s (right) and optionally ``|signal|`` on a log scale (below)."""
    results = run.results
    # The longest run gives the time axis and q_d: a run cut short (diverged) just ends early.
    first = max(results.values(), key=lambda r: r.t.shape[0])
    t_end = float(first.t[-1])
    height = 6.4 if log_panel else 4.2
    # A fixed layout (inches): the suptitle and the setting above the panels, the legend under them. The
    # y offset text ("1e-3") sits at the right end, so it never meets a panel's title on the left.
    fig = new_figure((11, height), layout=None)
    grid = inch_grid(fig, 2 if log_panel else 1, 2, left=0.85, right=0.3, top=0.85, bottom=0.95, wspace=0.85,
                     hspace=0.9, width_ratios=(3, 1.25))
    if log_panel:
        full, zoom, low = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, :])
    else:
        full, zoom, low = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1]), None
    for ax in (full, zoom):
        ax.yaxis.set_offset_position("right")
    zoom_range = (float(first.t[0]), min(float(first.t[0]) + ZOOM_S, t_end))
    if signal == "q":
        for ax, rng in ((full, None), (zoom, zoom_range)):
            plot_series(ax, first.t, first.q_d[:, joint], t_range=rng, color="black", lw=1.6,
                        label=f"desired $q_{{d,{joint + 1}}}$")
    completed = []  # (t, y) of the runs that reached Tf, whose range the axes show
    for i, (name, r) in enumerate(results.items()):
        y = {"q": r.q, "e": r.q - r.q_r, "U": r.U}[signal][:, joint]
        cut = "" if r.status == "completed" else f", {r.status.replace('_', ' ')} at t = {float(r.t[-1]):.3g} s"
        legend = name + (f" ({cut[2:]})" if cut else "")
        style = {"color": controller_color(name, i), "lw": 1.4, "label": legend}
        if not cut:
            completed.append((r.t, y))
        if signal == "q":
            # Curves that coincide at this scale still differ: the legend says by how much.
            style["label"] = f"{name} (max |e| = {np.max(np.abs(r.q[:, joint] - r.q_r[:, joint])):.2g} rad{cut})"
            # The paper's dashed lines; staggered dash offsets keep coinciding curves (RISE and
            # ARINNSE track almost identically) visible as alternating colours.
            style["ls"] = (4 * i, (4, 4 * max(len(results) - 1, 1)))
        for ax, rng in ((full, None), (zoom, zoom_range)):
            plot_series(ax, r.t, y, t_range=rng, **style)
        if low is not None:
            plot_series(low, r.t, np.abs(y), color=style["color"], lw=1.0, label=legend)
    if completed and len(completed) < len(results):
        # A diverged run's last samples are huge: keep the axes on the runs that finished.
        for ax, (lo_t, hi_t) in ((full, (-np.inf, np.inf)), (zoom, zoom_range)):
            parts = [y[(t >= lo_t) & (t <= hi_t)] for t, y in completed]
            if signal == "q":
                parts.append(first.q_d[:, joint][(first.t >= lo_t) & (first.t <= hi_t)])
            values = np.concatenate(parts)
            values = values[np.isfinite(values)]
            if values.size:
                pad = 0.05 * max(float(np.ptp(values)), 1e-12)
                ax.set_ylim(float(values.min()) - pad, float(values.max()) + pad)
        magnitudes = np.abs(np.concatenate([y for _, y in completed]))
        magnitudes = magnitudes[np.isfinite(magnitudes) & (magnitudes > 0)]
        if low is not None and magnitudes.size:
            low.set_ylim(float(magnitudes.min()) / 3, float(magnitudes.max()) * 3)
    # y given: matplotlib then does not lay out each axis's ticks again to look for an offset text to avoid.
    full.set_title(f"whole run, 0-{t_end:g} s", loc="left", y=1.0)
    zoom.set_title(f"zoom: first {zoom_range[1] - zoom_range[0]:g} s (transient)", loc="left", y=1.0)
    for ax in (full, zoom):
        ax.set_xlabel("time t (s)")
        ax.set_ylabel(ylabel)
    full.set_xlim(first.t[0], t_end)
    zoom.set_xlim(*zoom_range)
    if low is not None:
        low.set_yscale("log")
        window = run.metrics_window
        low.axvspan(t_end - window, t_end, color="0.85", alpha=0.7, lw=0, zorder=0,
                    label=f"Ema window (last {window:g} s)")
        low.set_xlim(first.t[0], t_end)
        low.set_xlabel("time t (s)")
        low.set_ylabel(abs_label or ylabel)
        low.set_title("magnitude on a log scale (steady-state accuracy)", loc="left", y=1.0)
    _fixed_header(fig, title, _setting(run))
    _legend_below(fig, low if low is not None else full)
    return fig


def _selection(only: Collection[int] | None, count: int) -> Collection[int] | None:
    """``only`` checked: None (every figure) or figure indices of a group of ``count``."""
    if only is None:
        return None
    try:
        chosen = {int(i) for i in only if int(i) == i}
        ok = len(chosen) == len(set(only)) and all(0 <= i < count for i in chosen)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError("only", only, f"None or a collection of figure indices 0..{count - 1}")
    return chosen


def tracking_figures(
    run: FigureRun | ExperimentRun, out_dir: Path, *, first_number: int | None = 5, only: Collection[int] | None = None
) -> list[Path]:
    """Figures 5-10 (or their unnumbered equivalents): tracking, error and control per joint.

    ``only`` draws just those figures of the group (0-based, in order; the
    numbering is unchanged), so the group can be split between workers.
    """
    run = as_figure_run(run)
    out_dir = Path(out_dir)
    prefix = run.name
    n_joints = next(iter(run.results.values())).q.shape[1]
    paths = []
    # (signal, caption, y label, with a log panel of |e_j|, file stem)
    specs = (
        ("q", "Tracking performance of joint {j} in joint space", "$q_{j}$ (rad)", False, "tracking_joint{j}"),
        ("e", "Tracking error of joint {j}", "$e_{j} = q_{j} - q_{{r,{j}}}$ (rad)", True, "error_joint{j}"),
        ("U", "Control input of joint {j}", "$U_{j}$ (N m)", False, "control_joint{j}"),
    )
    number = first_number
    only = _selection(only, len(specs) * n_joints)
    index = -1
    with mpl.rc_context(STYLE):
        for signal, text, ylabel, log_panel, slug in specs:
            for j in range(n_joints):
                index += 1
                if only is not None and index not in only:
                    number = None if number is None else number + 1
                    continue
                title = _title(number, text.format(j=j + 1), prefix)
                fig = _comparison(run, signal, j, title, ylabel.format(j=j + 1), log_panel=log_panel,
                                  abs_label=f"$|e_{j + 1}|$ (rad)")
                stem = f"figure{number:02d}_{slug.format(j=j + 1)}" if number is not None else \
                    f"{prefix}_{slug.format(j=j + 1)}"
                paths.append(_save(fig, out_dir, stem))
                number = None if number is None else number + 1
    return paths


# --- Section 4.2: one controller under interaction ---------------------------------


def _deviation_pair(
    fig: Figure, r: FigureSeries, actual: np.ndarray, reference: np.ndarray, desired: np.ndarray,
    sym: str, index: int, unit: str, small_unit: str, factor: float, window,
) -> Axes:
    """Actual, reference and desired (top) and their deviations from desired (bottom); returns the top axes."""
    act, ref, des = f"{sym}_{{{index}}}", f"{sym}_{{r,{index}}}", f"{sym}_{{d,{index}}}"
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(1.4, 1))
    plot_series(top, r.t, desired, color=ROLE_COLORS["desired"], lw=1.6, label=f"desired ${des}$")
    plot_series(top, r.t, reference, color=ROLE_COLORS["reference"], lw=1.3, ls=(0, (5, 3)),
                label=f"reference ${ref}$")
    plot_series(top, r.t, actual, color=ROLE_COLORS["actual"], lw=1.1, ls=(0, (1.5, 1.5)), label=f"actual ${act}$")
    bottom.axhline(0.0, color=ROLE_COLORS["desired"], lw=1.2)
    plot_series(bottom, r.t, (reference - desired) * factor, color=ROLE_COLORS["reference"], lw=1.3,
                label=f"${ref} - {des}$ (admittance yield)")
    plot_series(bottom, r.t, (actual - desired) * factor, color=ROLE_COLORS["actual"], lw=1.0,
                ls=(0, (1.5, 1.5)), label=f"${act} - {des}$ (actual)")
    for ax in (top, bottom):
        ax.set_xlim(r.t[0], r.t[-1])
        shade_window(ax, window)
    top.set_ylabel(f"${act}$ ({unit})")
    bottom.set_ylabel(f"deviation from ${des}$ ({small_unit})")
    bottom.set_xlabel("time t (s)")
    top.legend(loc="best")
    bottom.legend(loc="best")
    return top


def _per_joint(
    fig: Figure, r: FigureSeries, y: np.ndarray, sym: str, unit: str, window, *, zoom: bool
) -> Axes:
    """One row per joint (plus a zoom on the first 2 s); returns the top-left axes."""
    n = y.shape[1]
    if zoom:
        grid = fig.add_gridspec(n, 2, width_ratios=(3, 1.25))
        rows = [(fig.add_subplot(grid[j, 0]), fig.add_subplot(grid[j, 1])) for j in range(n)]
    else:
        rows = [(ax, None) for ax in np.atleast_1d(fig.subplots(n, 1, sharex=True))]
    z_range = (float(r.t[0]), min(float(r.t[0]) + ZOOM_S, float(r.t[-1])))
    for j, (ax, zax) in enumerate(rows):
        color = ROLE_COLORS["actual"] if j == 0 else ROLE_COLORS["reference"]
        plot_series(ax, r.t, y[:, j], color=color, lw=1.1, label=sym.format(j=j + 1))
        ax.set_xlim(r.t[0], r.t[-1])
        shade_window(ax, window)
        ax.set_ylabel(sym.format(j=j + 1) + f" ({unit}), joint {j + 1}")
        if zax is not None:
            plot_series(zax, r.t, y[:, j], t_range=z_range, color=color, lw=1.1)
            zax.set_xlim(*z_range)
            if j == 0:
                zax.set_title(f"zoom: first {z_range[1] - z_range[0]:g} s", loc="left")
        if j == n - 1:
            ax.set_xlabel("time t (s)")
            if zax is not None:
                zax.set_xlabel("time t (s)")
    handles = [h for ax, _ in rows for h in ax.get_legend_handles_labels()[0]]
    labels = [lab for ax, _ in rows for lab in ax.get_legend_handles_labels()[1]]
    unique = dict(zip(labels, handles, strict=True))
    unique = dict(sorted(unique.items(), key=lambda kv: "human force" in kv[0]))  # the band last
    fig.legend(list(unique.values()), list(unique), loc="outside lower center", ncol=len(unique), frameon=False)
    return rows[0][0]


def _operator_panels(fig: Figure, run: FigureRun, r: FigureSeries, window) -> Axes:
    """Top: the operator's intent ``x_i``, ``x_r`` and ``x`` as deviations from ``x_d`` (mm) along the axis the
    intent leaves ``x_d`` most, with the safety layer's box there; bottom: ``F_h`` (N)."""
    x_i = r.intent
    k = int(np.argmax(np.max(np.abs(x_i - r.x_d), axis=0)))
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    curves = []
    for y, role, label in ((x_i, "desired", "operator's intent $x_i$"), (r.x_r, "reference", "reference $x_r$"),
                           (r.x, "actual", "actual $x$")):
        curves.append(1e3 * (y[:, k] - r.x_d[:, k]))
        plot_series(top, r.t, curves[-1], color=ROLE_COLORS[role], lw=1.3, label=label,
                    ls="--" if role == "desired" else "-")
    # Scaled to the data: a box face far off (77 mm in a 2 mm motion) would flatten every curve.
    finite = np.concatenate([c[np.isfinite(c)] for c in curves] + [np.zeros(1)])
    pad = max(0.08 * float(np.ptp(finite)), 0.05)
    low, high = float(finite.min()) - pad, float(finite.max()) + pad
    for bound, name in ((run.box_lower, "lower"), (run.box_upper, "upper")):
        if bound is None:
            continue
        face = 1e3 * (bound[k] - r.x_d[:, k])
        if np.any((face >= low) & (face <= high)):
            top.plot(r.t, face, color="0.4", lw=1.0, ls=":", label=f"safety box, {name} face")
        else:
            # Off the scale: an arrow at the edge it lies beyond, its distance in the legend (where no curve
            # or other label can cover it).
            below = bool(np.all(face < low))
            top.annotate("", xy=(0.01, 0.0 if below else 1.0), xytext=(0.01, 0.12 if below else 0.88),
                         xycoords="axes fraction", arrowprops={"arrowstyle": "->", "color": "0.3", "lw": 1.2})
            top.plot([], [], ls="none", marker=r"$\downarrow$" if below else r"$\uparrow$", color="0.3",
                     label=f"safety box, {name} face: {float(np.min(np.abs(face))):.3g} mm "
                     f"{'below' if below else 'above'} $x_d$ at its closest")
    top.set_ylim(low, high)
    top.axhline(0.0, color="0.6", lw=0.8, zorder=0)  # under the intent, which is often x_d itself
    top.set_ylabel(f"deviation from $x_{{d,{k + 1}}}$ (mm)")
    top.legend(loc="best", fontsize=9)
    for j in range(r.F_h.shape[1]):
        plot_series(bottom, r.t, r.F_h[:, j], lw=1.2, label=f"$F_{{h,{j + 1}}}$")
    bottom.set_ylabel("$F_h$ (N)")
    bottom.set_xlabel("time t (s)")
    bottom.set_xlim(r.t[0], r.t[-1])
    bottom.legend(loc="best", fontsize=9)
    for ax in (top, bottom):
        shade_window(ax, window)
    return top


def hri_figures(
    run: FigureRun | ExperimentRun,
    out_dir: Path,
    *,
    controller: str | None = None,
    first_number: int | None = 11,
    only: Collection[int] | None = None,
    parts: Collection[str] | None = None,
    prefixed: bool = True,
) -> list[Path]:
    """Figures 11-18 (or their unnumbered equivalents) for one controller of ``run``.

    ``only`` draws just those figures of the group, as in :func:`tracking_figures`.
    ``parts`` (unnumbered figures only) draws just those kinds, a subset of
    ``"joint"``, ``"cartesian"``, ``"errors"``, ``"control"``, ``"nn_weights"``,
    ``"beta"``, ``"modes"``, ``"passivity"`` and ``"operator"`` (see :mod:`phrikit.experiments.figure_plan`); their file
    names carry the controller's label when ``controller`` is given and
    ``prefixed`` is true.
    """
    run = as_figure_run(run)
    out_dir = Path(out_dir)
    name = controller or next(iter(run.results))
    r = run.results[name]
    window = run.push
    prefix = run.name if controller is None or not prefixed else f"{run.name}_{name}"
    if parts is not None and (first_number is not None or not set(parts) <= set(PARTS)):
        raise ParameterError("parts", parts, f"None, or with first_number=None a subset of {', '.join(PARTS)}")
    push = f"; human push {window[0]:g}-{window[1]:g} s shaded" if window is not None else ""
    tag = f"{name}, {_setting(run)}{push}"
    number = first_number
    paths = []

    def emit(fig: Figure, top: Axes, text: str, slug: str) -> None:
        nonlocal number
        if fig.get_layout_engine() is None:  # laid out by inch_grid
            _fixed_header(fig, _title(number, text, prefix), tag)
        else:
            fig.suptitle(_title(number, text, prefix), fontsize=12)
            _subtitle(top, tag)
        stem = f"figure{number:02d}_hri_{slug}" if number is not None else f"{prefix}_{slug}"
        paths.append(_save(fig, out_dir, stem))

    def joint(j):
        fig = new_figure((11, 6))
        top = _deviation_pair(fig, r, r.q[:, j], r.q_r[:, j], r.q_d[:, j], "q", j + 1, "rad", "mrad", 1e3, window)
        emit(fig, top, f"Tracking performance of joint {j + 1} in joint space", f"joint{j + 1}")

    def cartesian(k):
        fig = new_figure((11, 6))
        top = _deviation_pair(fig, r, r.x[:, k], r.x_r[:, k], r.x_d[:, k], "x", k + 1, "m", "mm", 1e3, window)
        emit(fig, top, f"Tracking performance in Cartesian space, coordinate x{k + 1}", f"cartesian_x{k + 1}")

    def per_joint(y, symbol, unit, text, slug):
        fig = new_figure((11, 5.5))
        top = _per_joint(fig, r, y, symbol, unit, window, zoom=True)
        emit(fig, top, text, slug)

    def adaptation(y, role, symbol, title, stem):
        fig = new_figure((11, 4), layout=None)  # one panel, no offset text to meet a title: a fixed layout
        ax = fig.add_subplot(inch_grid(fig, 1, 1, left=0.85, right=0.3, top=0.7, bottom=0.6)[0, 0])
        plot_series(ax, r.t, y, color=ROLE_COLORS[role], lw=1.3, label=symbol)
        ax.set_xlim(r.t[0], r.t[-1])
        shade_window(ax, window)
        ax.set_xlabel("time t (s)")
        ax.set_ylabel(f"{symbol} (N m/s)")
        ax.legend(loc="best")
        emit(fig, ax, title, stem)

    def modes():
        from phrikit.experiments.modes_figure import draw_modes

        fig = new_figure((11, 8))
        top = draw_modes(fig, r, run.modes, run.stop)
        emit(fig, top, "Cooperation mode and emergency stop on the measured force", "modes")

    def passivity():
        from phrikit.experiments.passivity_figure import draw_passivity

        fig = new_figure((11, 6))
        top = draw_passivity(fig, r, run.tank)
        emit(fig, top, "Passivity layers: energy tank level, observed energy, gain and damping ratio", "passivity")

    def operator():
        fig = new_figure((11, 7))
        top = _operator_panels(fig, run, r, window)
        emit(fig, top, "Simulated operator: its intent, the reference and the arm; the force it exerts", "operator")

    # One entry per figure, in the paper's order: (kind, drawn only when called).
    figures = [
        *(("joint", lambda j=j: joint(j)) for j in range(r.q.shape[1])),
        *(("cartesian", lambda k=k: cartesian(k)) for k in range(r.x.shape[1])),
        ("errors", lambda: per_joint(r.q - r.q_r, "$e_{j}$", "rad", "Tracking error of joint 1 and joint 2", "errors")),
        ("control", lambda: per_joint(r.U, "$U_{j}$", "N m", "Control input of joint 1 and joint 2", "control")),
        ("nn_weights", lambda: adaptation(r.W_hat_norm, "actual", r"$\|\hat W\|_F$",
                                          "Norm of the NN weights of the designed controller", "nn_weights")),
        ("beta", lambda: adaptation(r.beta, "reference", r"$\beta$",
                                    "Adaptive term β of the designed controller", "beta")),
        *((("modes", modes),) if run.has_modes else ()),
        *((("passivity", passivity),) if run.has_passivity else ()),
        *((("operator", operator),) if run.has_operator else ()),
    ]
    only = _selection(only, len(figures))
    with mpl.rc_context(STYLE):
        for index, (kind, draw) in enumerate(figures):
            if (only is None or index in only) and (parts is None or kind in parts):
                draw()
            number = None if number is None else number + 1
    return paths


# --- entry points ------------------------------------------------------------------


def paper_figures(runs: Mapping[str, FigureRun | ExperimentRun], out_dir: Path) -> list[Path]:
    """Figures 5-18 from the ``"tracking"`` and ``"hri"`` runs of ``phrikit reproduce``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for section, (name, first, _) in FIGURE_GROUPS.items():
        paths += globals()[name](runs[section], out_dir, first_number=first)
    return paths


def experiment_figures(
    run: FigureRun | ExperimentRun, out_dir: Path, group: FigureGroup | None = None
) -> list[Path]:
    """Unnumbered figures for any experiment (``phrikit run``), as
    :func:`~phrikit.experiments.figure_plan.figure_plan` lists them.

    ``group`` draws one group of that plan (so the groups can be shared
    between workers); default: all of them.
    """
    run = as_figure_run(run)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for g in run.plan if group is None else [group]:
        if g.parts == ("arm",):
            from phrikit.experiments.arm_figures import arm_figures

            paths += arm_figures(run, out_dir)
        elif g.controller is None:
            paths += tracking_figures(run, out_dir, first_number=None)
        else:
            paths += hri_figures(run, out_dir, controller=g.controller, first_number=None, parts=g.parts,
                                 prefixed=g.prefixed)
    return paths
