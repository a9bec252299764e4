"""Plot helpers: the min/max decimation keeps each bucket's extremes, as a per-bucket loop finds them."""

import itertools

import numpy as np
import pytest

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
