"""SimulationResult.save / load on paths that are not a result: one ParameterError naming the path.

The result is built by hand (nothing is simulated), so these tests are cheap.
"""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

import phrikit as pk
from phrikit.errors import ParameterError
from phrikit.simulation.result import CHANNELS


def tiny_result() -> pk.SimulationResult:
    T = 3
    shapes = {"W_hat_norm": (T,), "beta": (T,)}
    arrays = {name: np.full(shapes.get(name, (T, 2)), 0.5) for name in CHANNELS}
    return pk.SimulationResult(t=np.arange(T) * 1e-3, **arrays, info={"dt": 1e-3})


def test_save_load_round_trip(tmp_path):
    res = tiny_result()
    loaded = pk.SimulationResult.load(res.save(tmp_path / "r"))
    for name in ("t", *CHANNELS):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(res, name))
    assert loaded.info == res.info and loaded.status == "completed"


def test_save_into_a_missing_folder_names_the_folder(tmp_path):
    target = tmp_path / "no" / "such" / "run.npz"
    with pytest.raises(ParameterError, match="is not one") as info:
        tiny_result().save(target)
    assert info.value.field == "path" and str(target.parent) in str(info.value)
    assert not (tmp_path / "no").exists()  # nothing was created on the way


def _write_npy(p):
    np.save(p, np.zeros(3))
    return p.with_name(p.name + ".npy")


def _write_foreign_npz(p):
    np.savez(p, a=np.zeros(3))
    return p.with_name(p.name + ".npz")


def _write_text(p):
    p.write_text("t,q\n0,0\n")
    return p


def _write_truncated_result(p):
    path = tiny_result().save(p)
    path.write_bytes(path.read_bytes()[:200])
    return path


def _write_bad_meta(p):
    res = tiny_result()
    arrays = {name: getattr(res, name) for name in ("t", *CHANNELS)}
    np.savez(p, **arrays, _meta=np.array("not json"))
    return p.with_name(p.name + ".npz")


@pytest.mark.parametrize(
    ("make", "says"),
    [
        (lambda p: p.with_name("missing.npz"), "found nothing"),
        (lambda p: p.parent, "found a folder"),
        (_write_text, "not a NumPy archive"),
        (_write_truncated_result, "not a NumPy archive"),
        (_write_npy, "single .npy array"),
        (_write_foreign_npz, "missing"),
        (_write_bad_meta, "damaged"),
    ],
    ids=["missing", "directory", "text-file", "truncated-npz", "npy-file", "foreign-npz", "bad-metadata"],
)
def test_load_of_anything_but_a_result_is_one_parameter_error(tmp_path, make, says):
    path = make(tmp_path / "x")
    with pytest.raises(ParameterError) as info:
        pk.SimulationResult.load(path)
    err = info.value
    assert err.field == "path" and err.value == str(path)
    assert says in err.allowed
    assert err.__cause__ is None and (err.__context__ is None or err.__suppress_context__)
    assert not isinstance(err, zipfile.BadZipFile | OSError)
