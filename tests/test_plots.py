"""Plot helpers: the min/max decimation keeps each bucket's extremes, as a per-bucket loop finds them;
the experiment figures show what the run did (no stale limits, every panel's time axis labelled, the data
at its own scale, an emergency stop only where it is engaged)."""

import itertools
import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import phrikit as pk
from conftest import THREE_JOINT_XML
from phrikit.analysis.plots import decimate


def _loop_decimate(t, y, max_points):
    """Independent reference: argmin and argmax of each bucket, in a Python loop."""
    n = t.shape[0]
    edges = np.linspace(0, n, max_points // 2 + 1).astype(int)
    idx = [0, n - 1]
    for a, b in itertools.pairwise(edges):
        idx += [a + int(np.argmin(y[a:b])), a + int(np.argmax(y[a:b]))]
    idx = np.unique(idx)
    return t[idx], y[idx]


@pytest.mark.parametrize("n", [4001, 4002, 12345, 20001])
@pytest.mark.parametrize("kind", ["noise", "chattering", "ties"])
def test_decimate_matches_loop(n, kind):
    rng = np.random.default_rng(n)
    t = np.arange(n) * 1e-3
    y = {
        "noise": rng.standard_normal(n),
        "chattering": np.sign(np.sin(50 * t)),  # long runs of equal values: the first index must win
        "ties": np.round(rng.standard_normal(n)),
    }[kind]
    td, yd = decimate(t, y, 4000)
    tr, yr = _loop_decimate(t, y, 4000)
    np.testing.assert_array_equal(td, tr)
    np.testing.assert_array_equal(yd, yr)
    assert len(td) <= 4002
    # The envelope is exact: the extremes of the thinned series are those of the series.
    assert yd.min() == y.min() and yd.max() == y.max()


def test_decimate_short_series_untouched():
    t = np.arange(100.0)
    td, yd = decimate(t, t**2, 4000)
    assert td is t and np.array_equal(yd, t**2)  # returned as is, not copied


def test_decimate_nan_bucket_keeps_a_point():
    t = np.arange(10_000.0)
    y = np.sin(t)
    y[5000] = np.nan
    td, _ = decimate(t, y, 4000)
    assert 5000 in td or np.any((td >= 4995) & (td <= 5005))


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

    from phrikit.experiments.figures import _operator_panels

    r = operator_run.results["ARINNSE"]
    fig = Figure()
    top = _operator_panels(fig, operator_run, r, None)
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
