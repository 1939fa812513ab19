"""The calibration JSON: exact round trips and one-line errors for bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bayescal.calib.result import Calibration
from bayescal.errors import InputError
from bayescal.io.calibfile import FORMAT, read_calibration, write_calibration


def _cal(seed=0):
    rng = np.random.default_rng(seed)
    names = ["s1", "s2"]
    M = np.eye(3) + rng.normal(0, 0.01, (2, 3, 3))
    M[0] = np.triu(M[0])
    cal = Calibration.from_point("cross", "s1", names, rng.normal(0, 0.1, (2, 3)),
                                 rng.normal(0, 100, (2, 3)), M, 54000.123456789,
                                 noise=np.array([1.25, np.nan]),
                                 diagnostics={"method": "ls", "seconds": 0.1})
    cal.extra = {"simulation": {"seed": 3, "frame": [[1, 0, 0]]}}
    return cal


def test_round_trip_exact(tmp_path):
    cal = _cal()
    p = tmp_path / "c.json"
    write_calibration(cal, p)
    back = read_calibration(p)
    assert back.names == cal.names and back.reference == "s1" and back.array == "cross"
    assert np.array_equal(back.offsets, cal.offsets)
    assert np.array_equal(back.matrices, cal.matrices)
    assert np.array_equal(back.positions, cal.positions)
    assert back.noise[0] == 1.25 and np.isnan(back.noise[1])  # NaN is written as null
    assert float(back.field_total["mean"]) == 54000.123456789
    assert back.extra == cal.extra and back.method == "ls" and back.converged
    for q in ("scale", "nonorthogonality_deg", "misalignment_deg"):
        assert np.array_equal(back.sensors["s2"][q]["mean"], cal.sensors["s2"][q]["mean"])
        assert back.sensors["s2"][q]["sd"] is None
    # and again: the file itself is stable
    p2 = tmp_path / "c2.json"
    write_calibration(back, p2)
    assert json.loads(p.read_text()) == json.loads(p2.read_text())
    assert not list(tmp_path.glob("*.tmp"))


def test_a_point_calibration_that_is_a_draw_is_read_back(tmp_path):
    """The sensors' means stay the posterior's; the point (calib/point.py) is the correction."""
    cal = _cal()
    rng = np.random.default_rng(5)
    po = cal.offsets + rng.normal(0, 50, cal.offsets.shape)
    pm = cal.matrices + rng.normal(0, 1e-3, cal.matrices.shape)
    cal.diagnostics = {**cal.diagnostics, "point_estimate": {
        "kind": "highest-density draw", "draw": 7,
        "offset_nT": {s: po[i].tolist() for i, s in enumerate(cal.names)},
        "matrix": {s: pm[i].tolist() for i, s in enumerate(cal.names)}}}
    write_calibration(cal, tmp_path / "c.json")
    back = read_calibration(tmp_path / "c.json")
    assert np.array_equal(back.offsets, po) and np.array_equal(back.matrices, pm)
    assert np.array_equal(back.sensors["s1"]["offset_nT"]["mean"], cal.offsets[0])
    x = rng.normal(0, 30000, (5, 2, 3))
    assert np.allclose(back.correct(x), np.einsum("sij,nsj->nsi", pm, x - po[None]))


def test_folder_and_summaries_with_hdi(tmp_path):
    cal = _cal()
    s = cal.sensors["s1"]
    s["offset_nT"]["sd"] = np.array([1.0, 2.0, 3.0])
    s["offset_nT"]["hdi90"] = np.array([[-1, 1], [-2, 2], [-3, 3.0]])
    write_calibration(cal, tmp_path / "calibration.json")
    back = read_calibration(tmp_path)
    assert back.sensors["s1"]["offset_nT"]["hdi90"].shape == (3, 2)
    assert np.array_equal(back.sensors["s1"]["offset_nT"]["sd"], [1, 2, 3])


def _bad(tmp_path, doc_or_text):
    p = tmp_path / "bad.json"
    p.write_text(doc_or_text if isinstance(doc_or_text, str) else json.dumps(doc_or_text))
    with pytest.raises(InputError) as e:
        read_calibration(p)
    assert e.value.path == str(p) and "\n" not in str(e.value)
    return e.value


def _doc(tmp_path):
    write_calibration(_cal(), tmp_path / "ok.json")
    return json.loads((tmp_path / "ok.json").read_text())


def test_bad_json_names_line_and_column(tmp_path):
    err = _bad(tmp_path, '{\n "format": "bayescal-calibration/1",\n "array": ,\n}')
    assert "not valid JSON" in str(err) and (err.line, err.column) == (3, 11)


@pytest.mark.parametrize("change, words", [
    (lambda d: d.update(format="other/1"), "not a calibration file"),
    (lambda d: d.pop("sensors"), "has no sensors"),
    (lambda d: d.update(reference="s9"), "reference 's9' is not one of the sensors"),
    (lambda d: d["sensors"]["s2"].pop("matrix"), "lacks matrix"),
    (lambda d: d["sensors"]["s2"]["matrix"].update(mean=[[1, 0], [0, 1]]), "shape (2, 2)"),
    (lambda d: d["sensors"]["s1"]["offset_nT"].update(mean=["a", 1, 2]), "not numeric"),
    (lambda d: d["sensors"]["s1"]["offset_nT"].update(mean=[None, 1, 2]), "must be finite"),
    (lambda d: d["sensors"]["s1"].update(scale=[1, 1, 1]), "must be an object"),
    (lambda d: d["sensors"]["s1"].update(position_m=[1, 2]), "position_m has shape"),
    (lambda d: d["sensors"]["s1"]["offset_nT"].update(hdi90=[1, 2, 3]), "hdi90 has shape"),
    (lambda d: d.update(warnings="oops"), "warnings must be a list"),
    (lambda d: d["diagnostics"].update(point_estimate={"offset_nT": {"s1": [0, 0, 0]}}),
     "point_estimate must give offset_nT and matrix for every sensor"),
    (lambda d: d["diagnostics"].update(point_estimate={
        "offset_nT": {"s1": [0, 0, None], "s2": [0, 0, 0]},
        "matrix": {"s1": np.eye(3).tolist(), "s2": np.eye(3).tolist()}}), "must be finite"),
])
def test_bad_documents(tmp_path, change, words):
    doc = _doc(tmp_path)
    change(doc)
    assert words in str(_bad(tmp_path, doc))


def test_not_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_calibration(tmp_path / "none.json")
    with pytest.raises(InputError, match=r"no calibration\.json"):
        read_calibration(tmp_path)
    (tmp_path / "bin.json").write_bytes(b'{"format": \x00}')
    with pytest.raises(InputError, match="binary"):
        read_calibration(tmp_path / "bin.json")
    with pytest.raises(InputError, match="cannot write"):
        write_calibration(_cal(), tmp_path / "no" / "such" / "dir.json")
    assert FORMAT == "bayescal-calibration/1"
