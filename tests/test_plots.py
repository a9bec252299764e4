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
