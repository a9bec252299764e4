"""Plot helpers: a long series is drawn from its pixel columns' envelope (each column's extremes as a
per-column loop finds them, the same column extents on screen as the full series), a figure laid out once
is the same PNG as ``savefig``'s; the experiment figures show what the run did (no stale limits, every
panel's time axis labelled, the data at its own scale, an emergency stop only where it is engaged)."""

import io
import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import phrikit as pk
from conftest import THREE_JOINT_XML
from phrikit.analysis.plots import column_envelope, plot_series, save_png


def _loop_envelope(x_px, y):
    """Independent reference: first, last, argmin and argmax of each pixel column, in a Python loop."""
    columns = np.floor(x_px).astype(int)
    idx = set()
    for c in np.unique(columns):
        members = np.flatnonzero(columns == c)
        seg = y[members]
        idx |= {members[0], members[-1], members[int(np.argmin(seg))], members[int(np.argmax(seg))]}
    return np.array(sorted(idx))


def _long_series(kind, n=20001):
    rng = np.random.default_rng(n)
    t = np.linspace(0.0, 20.0, n)
    return t, {
        "noise": rng.standard_normal(n),
        "chattering": np.sign(np.sin(97 * t)) * (1 + 0.1 * t),  # long runs of equal values: the first wins
        "spike": np.sin(t) + (np.abs(t - 7.3) < 0.0015),  # three samples high, one pixel column wide
    }[kind]


@pytest.mark.parametrize("kind", ["noise", "chattering", "spike"])
@pytest.mark.parametrize("columns", [997, 1650])
def test_column_envelope_keeps_each_columns_first_last_min_and_max(kind, columns):
    t, y = _long_series(kind)
    x_px = 12.3 + t / t[-1] * columns  # pixel columns do not start at a sample
    kept = column_envelope(x_px, y)
    np.testing.assert_array_equal(kept, _loop_envelope(x_px, y))
    assert len(kept) <= 4 * (columns + 1)


def test_column_envelope_keeps_non_finite_samples_and_their_neighbours():
    t, y = _long_series("noise", 5000)
    y[2000:2003] = np.nan
    kept = column_envelope(t * 100, y)  # 5 samples a column
    assert {1999, 2000, 2001, 2002, 2003} <= set(kept.tolist())


def _ink_extents(image):
    """Per pixel column, the top and bottom row of the line's ink (dark pixels)."""
    ink = np.any(image[..., :3] < 128, axis=-1)
    rows = np.arange(ink.shape[0])[:, None]
    return np.where(ink, rows, ink.shape[0]).min(axis=0), np.where(ink, rows, -1).max(axis=0)


def _render(t, y, envelope, **style):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3), dpi=150)  # the figures' width and dpi: about 1500 columns for 20,001 samples
    ax = fig.add_axes((0.05, 0.05, 0.9, 0.9))
    line = plot_series(ax, t, y, color="black", lw=1.2, **style) if envelope else \
        ax.plot(t, y, color="black", lw=1.2, **style)[0]
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba()).copy(), line


@pytest.mark.parametrize("kind", ["noise", "chattering", "spike"])
def test_the_envelope_draws_each_pixel_columns_extent_of_the_full_series(kind):
    t, y = _long_series(kind)
    full, _ = _render(t, y, envelope=False, antialiased=False)
    drawn, line = _render(t, y, envelope=True, antialiased=False)
    for got, want in zip(_ink_extents(drawn), _ink_extents(full), strict=True):
        np.testing.assert_array_equal(got, want)
    # The line keeps every sample (autoscaling, get_data, a zoom in an interactive window).
    assert len(line.get_xdata()) == len(t)


@pytest.mark.parametrize("panel", ["2d", "3d"])
def test_save_png_is_savefigs_picture(tmp_path, panel):
    """Laid out once, then drawn: the same pixels as savefig, which lays out inside a draw of its own
    (with a 3-D panel too, as the arm figures have, whose projection is set up at draw time)."""
    import matplotlib as mpl
    from PIL import Image

    from phrikit.analysis.plots import STYLE, new_figure

    def figure():
        fig = new_figure((6, 3.5))
        top, low = fig.subplots(2, 1)
        t, y = _long_series("noise", 3000)
        if panel == "3d":
            top.remove()
            top = fig.add_subplot(2, 1, 1, projection="3d")
            top.plot(np.sin(t), np.cos(t), 0.01 * t, label="path")
            top.set_zlabel("z (m)")
            assert type(plot_series(top, t, y)).__name__ == "Line3D"  # a 3-D line is left as it is
        else:
            plot_series(top, t, y, label="$q_{d,1}$ noise")
        plot_series(low, t, np.abs(y) + 1e-3, ls="--")
        low.set_yscale("log")
        top.set_title("left", loc="left")
        fig.suptitle("Figure 0: a title")
        fig.legend(loc="outside lower center", frameon=False)
        return fig

    with mpl.rc_context(STYLE):
        save_png(figure(), tmp_path / "once.png")
        buffer = io.BytesIO()
        figure().savefig(buffer, format="png")
    once = np.asarray(Image.open(tmp_path / "once.png"))
    twice = np.asarray(Image.open(buffer))
    assert once.shape == twice.shape == (525, 900, 4)
    np.testing.assert_array_equal(once, twice)


@pytest.mark.parametrize(("group", "only", "stems"), [
    ("hri_figures", (1, 6), ["figure12_hri_joint2", "figure17_hri_nn_weights"]),
    ("tracking_figures", (0, 5), ["figure05_tracking_joint1", "figure10_control_joint2"]),
])
def test_a_figure_group_draws_only_the_figures_asked_for(tmp_path, group, only, stems):
    """``only`` (how the CLI splits a group between two workers) keeps the group's numbering."""
    from phrikit.experiments import figures, load_experiment, run_experiment, shipped_experiments

    stem = {"hri_figures": "paper_hri", "tracking_figures": "paper_tracking"}[group]
    run = run_experiment(load_experiment(shipped_experiments()[stem]).with_overrides(t_final=0.5))
    first = {"hri_figures": 11, "tracking_figures": 5}[group]
    paths = getattr(figures, group)(run, tmp_path, first_number=first, only=only)
    assert [p.stem for p in paths] == stems
    assert sorted(p.stem for p in tmp_path.glob("*.png")) == stems


@pytest.mark.parametrize("bad", [5, ("a",), (0, 8), (1.5,), (-1,)])
def test_a_bad_figure_selection_is_rejected(tmp_path, bad):
    from phrikit.errors import ParameterError
    from phrikit.experiments import figures, load_experiment, run_experiment, shipped_experiments

    run = run_experiment(load_experiment(shipped_experiments()["paper_hri"]).with_overrides(t_final=0.2))
    with pytest.raises(ParameterError, match=r"^only = .* is invalid: None or a collection of figure indices 0\.\.7"):
        figures.hri_figures(run, tmp_path, only=bad)
    assert not list(tmp_path.glob("*.png"))


def test_a_figure_group_draws_only_the_kinds_asked_for(tmp_path):
    """``parts`` (how ``phrikit run`` draws only what an experiment contains) picks figure kinds."""
    from phrikit.errors import ParameterError
    from phrikit.experiments import figures, load_experiment, run_experiment, shipped_experiments

    run = run_experiment(load_experiment(shipped_experiments()["paper_hri"]).with_overrides(t_final=0.2))
    paths = figures.hri_figures(run, tmp_path, controller="ARINNSE", first_number=None, parts=("joint", "beta"))
    assert [p.stem for p in paths] == ["paper_hri_ARINNSE_joint1", "paper_hri_ARINNSE_joint2", "paper_hri_ARINNSE_beta"]
    for bad in ({"first_number": 11, "parts": ("beta",)}, {"first_number": None, "parts": ("yield",)}):
        with pytest.raises(ParameterError, match=r"^parts = "):
            figures.hri_figures(run, tmp_path, **bad)


@pytest.mark.parametrize("scale", [1.0, 1e-3, 1e4])
def test_the_tracking_figures_fixed_layout_keeps_every_text_inside_the_figure_and_apart(tmp_path, monkeypatch,
                                                                                      scale):
    """The comparison figures are placed by ``inch_grid`` (no layout engine measures them): at the paper's
    scale, and with values that need an offset text ("1e-3", "1e4") on both linear panels, every text stays
    on the page and none overlaps another (titles, offset texts, axis labels, legend, tick labels against the
    rest)."""
    import dataclasses

    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    from phrikit.experiments import figures, load_experiment, run_experiment, shipped_experiments
    from phrikit.experiments.figure_data import as_figure_run

    run = as_figure_run(run_experiment(load_experiment(shipped_experiments()["paper_tracking"]).with_overrides(
        t_final=0.5)))
    scaled = {k: dataclasses.replace(r, q=r.q * scale, q_r=r.q_r * scale, q_d=r.q_d * scale, U=r.U * scale)
              for k, r in run.results.items()}
    figs = _captured(monkeypatch, figures)
    figures.tracking_figures(dataclasses.replace(run, results=scaled), tmp_path, first_number=None)
    assert len(figs) == 6
    offsets = 0
    for fig in figs:
        assert fig.get_layout_engine() is None
        renderer = FigureCanvasAgg(fig).get_renderer()
        with mpl.rc_context(figures.STYLE):
            fig.draw(renderer)
        page = fig.bbox
        ticks = {id(t) for ax in fig.axes for t in (*ax.get_xticklabels(), *ax.get_yticklabels())}
        boxes = [(t.get_text(), t.get_window_extent(renderer), id(t) in ticks) for t in fig.findobj(Text)
                 if t.get_visible() and t.get_text().strip()]
        offsets += sum(bool(ax.yaxis.offsetText.get_text()) for ax in fig.axes)
        for text, bb, _ in boxes:
            assert page.x0 - 0.5 <= bb.x0 and bb.x1 <= page.x1 + 0.5, (text, bb, page)
            assert page.y0 - 0.5 <= bb.y0 and bb.y1 <= page.y1 + 0.5, (text, bb, page)
        for i, (a, box_a, tick_a) in enumerate(boxes):
            for b, box_b, tick_b in boxes[i + 1:]:
                if tick_a and tick_b:  # two tick labels meeting at an axes' corner: matplotlib's, any layout's
                    continue
                w = min(box_a.x1, box_b.x1) - max(box_a.x0, box_b.x0)
                h = min(box_a.y1, box_b.y1) - max(box_a.y0, box_b.y0)
                assert w <= 1 or h <= 1, f"{a!r} overlaps {b!r} (scale {scale})"
    if scale != 1.0:
        assert offsets >= 4  # the case the layout has to leave room for did happen


def test_inch_grid_places_panels_at_the_margins_it_is_given_and_refuses_no_room():
    from matplotlib.figure import Figure

    from phrikit.analysis.plots import inch_grid
    from phrikit.errors import ParameterError

    fig = Figure(figsize=(10, 4))
    grid = inch_grid(fig, 1, 2, left=1.0, right=0.5, top=0.5, bottom=1.0, wspace=0.5)
    a, b = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])
    pa, pb = (ax.get_position().bounds for ax in (a, b))  # figure fractions: (x0, y0, width, height)
    np.testing.assert_allclose([pa[0] * 10, pa[1] * 4, (pa[1] + pa[3]) * 4], [1.0, 1.0, 3.5])
    np.testing.assert_allclose([(pb[0] - pa[0] - pa[2]) * 10, (pb[0] + pb[2]) * 10, pa[2] * 10], [0.5, 9.5, 4.0])
    with pytest.raises(ParameterError, match=r"^figsize = \(2\.0, 4\.0\) is invalid: room for the panels"):
        inch_grid(Figure(figsize=(2, 4)), 1, 2, left=1.0, right=0.5, top=0.5, bottom=1.0, wspace=0.5)


# --- what the figures of issue #20 show ------------------------------------------------


def _series(**arrays):
    """A stand-in result: the figure functions read only these attributes."""
    from types import SimpleNamespace

    return SimpleNamespace(**arrays)


def _captured(monkeypatch, module):
    """The figures ``module._save`` is given, instead of written."""
    figs = []
    monkeypatch.setattr(module, "_save", lambda fig, out_dir, name: figs.append(fig) or Path(out_dir) / name)
    return figs


def test_arm_torques_of_an_arm_without_limits_says_so_and_labels_every_bottom_panel(tmp_path, monkeypatch):
    """A 3-joint arm (2 columns, joint 2 above an empty slot): no "against the torque limits" in the title,
    and joint 2's panel, the lowest of its column, keeps its time tick labels."""
    import matplotlib as mpl

    from phrikit.experiments import arm_figures

    xml = tmp_path / "arm3.xml"
    xml.write_text(THREE_JOINT_XML)
    robot = pk.from_mjcf(xml, end_effector="tool")
    assert not np.isfinite(np.asarray(robot.torque_limit, dtype=float)).any()
    t = np.linspace(0.0, 1.0, 101)
    wave = np.sin(np.outer(t, [1.0, 2.0, 3.0]))
    r = _series(t=t, q=wave, q_r=0.9 * wave, tau=wave)
    figs = _captured(monkeypatch, arm_figures)
    with mpl.rc_context(arm_figures.STYLE):
        arm_figures._joint_figure({"ARINNSE": r}, {"ARINNSE": "tab:red"}, None, "three", tmp_path, robot, "torques")
    fig = figs[0]
    fig.canvas.draw()
    title = fig._suptitle.get_text()
    assert "against the torque limits" not in title and "no torque limits" in title
    panels = {ax.get_title(): ax for ax in fig.axes if ax.get_visible() and ax.get_title()}
    for joint in ("joint 2", "joint 3"):
        labels = [tick.get_text() for tick in panels[joint].get_xticklabels() if tick.get_visible()]
        assert any(labels), joint
        assert panels[joint].get_xlabel() == "t (s)"
    assert not [tick.get_text() for tick in panels["joint 1"].get_xticklabels() if tick.get_text()]


def test_the_emergency_stop_band_is_drawn_only_where_the_stop_is_engaged():
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    from phrikit.experiments.modes_figure import draw_modes

    t = np.linspace(0.0, 4.0, 401)
    estop = ((t >= 1.0) & (t < 2.0)).astype(float)
    r = _series(t=t, F_h=np.zeros((t.size, 2)), x_r=np.zeros((t.size, 2)), x_d=np.zeros((t.size, 2)),
                outer={"mode": np.zeros(t.size), "estop": estop})
    fig = Figure()
    draw_modes(fig, r, None, {"F_stop": 0.2, "F_release": 0.05})
    bands = [c for c in fig.axes[1].collections if isinstance(c, PolyCollection)]
    assert len(bands) == 1
    x = np.concatenate([p.vertices[:, 0] for p in bands[0].get_paths()])
    # From the first engaged sample to the end of the last one's hold (step "post"), and nowhere else.
    assert x.min() == pytest.approx(1.0) and x.max() == pytest.approx(2.0)
    assert bands[0].get_linewidth()[0] == 0


@pytest.fixture(scope="module")
def operator_run():
    from phrikit.experiments import load_experiment, run_experiment, shipped_experiments

    return run_experiment(load_experiment(shipped_experiments()["hri_operator"]).with_overrides(t_final=0.5))


def test_the_operator_figure_is_scaled_to_the_data_and_marks_a_box_face_beyond_it(operator_run):
    """At 0.5 s the arm moves about a millimetre while the box's lower face is 77 mm off: the panel keeps
    the curves' scale and names the face's distance instead of drawing it."""
    from matplotlib.figure import Figure

    from phrikit.experiments.figure_data import figure_run
    from phrikit.experiments.figures import _operator_panels

    drawn = figure_run(operator_run)  # what the figure workers get: the intent x_i(t) computed here
    r = drawn.results["ARINNSE"]
    fig = Figure()
    top = _operator_panels(fig, drawn, r, None)
    curves = [line.get_ydata() for line in top.get_lines() if line.get_label() in ("reference $x_r$", "actual $x$")]
    span = max(float(np.ptp(np.concatenate(curves))), 1e-9)
    low, high = top.get_ylim()
    assert high - low < 2 * span  # the data fills the panel
    labels = [line.get_label() for line in top.get_lines()]
    box = operator_run.config.reference.safety
    faces = {"lower": box.box_lower, "upper": box.box_upper}
    assert "x_{d,1}" in top.get_ylabel()  # the axis the operator's intent leaves x_d most
    k = 0
    for name, bound in faces.items():
        face = 1e3 * (bound[k] - r.x_d[:, k])
        if np.any((face >= low) & (face <= high)):
            assert f"safety box, {name} face" in labels
        else:
            marked = [lab for lab in labels if lab.startswith(f"safety box, {name} face:")]
            assert len(marked) == 1 and f"{np.min(np.abs(face)):.3g} mm" in marked[0]
    assert any(lab.startswith("safety box, lower face:") for lab in labels)  # the far face of this run
