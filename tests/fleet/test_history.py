"""``bayescal history``: a sensor recalibrated three times with a drifting offset."""

import contextlib
import io

import numpy as np
import pytest

from bayescal.cli import main
from bayescal.fleet.archive import open_archive
from bayescal.fleet.history import DRIFT_P, history
from bayescal.fleet.simulated import write_builds
from bayescal.simulate import draw_errors

SERIALS = [["SN-1", "SN-2", "SN-3", "SN-4"]] * 3


def run(*argv):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def drifting(tmp_path_factory):
    """The same hardware calibrated three times (Bayes); sensor SN-3's x offset drifts 5 nT."""
    root = tmp_path_factory.mktemp("drift")
    errors = draw_errors(4, 0, "fluxgate", noise_nT=1.0, rng=77)
    write_builds(str(root / "builds"), 3, seed=5, epochs=1500, spec=False, serials=SERIALS,
                 errors=errors, bias_drift=(2, [5.0, 0.0, 0.0]))
    db = root / "archive.sqlite"
    rc, _, err = run("batch", root / "builds", "-o", root / "out", "--workers", 0,
                     "--no-report", "--archive", db, "--quiet")
    assert rc == 0, err
    return root, db


def test_drift_found_with_its_probability(drifting):
    root, db = drifting
    rc, out, err = run("history", db, "--serial", "SN-3", "-o", root / "sn3.png")
    assert rc == 0, err
    assert "3 calibrations" in out and "DRIFT" in out
    arch = open_archive(str(db), create=False)
    try:
        h = history(arch, serial="SN-3")
        drifts = {(c.quantity, c.component) for c in h.drifts}
        assert drifts and all(q == "offset_nT" for q, _ in drifts)
        x = [c for c in h.changes if c.quantity == "offset_nT" and (c.quantity,
                                                                     c.component) in drifts]
        assert len(x) == 2 and all(c.probability >= DRIFT_P for c in x)
        # the change of the offset is the simulated 5 nT per calibration, within 4 sd
        for c in x:
            assert abs(abs(c.delta) - 5.0) < 4 * c.sd + 0.5
        for serial in ("SN-1", "SN-2", "SN-4"):
            other = history(arch, serial=serial)
            assert other.drifts == [], [(c.label, c.probability) for c in other.drifts]
            assert len(other.changes) == 2 * (3 + 3 + 3 + 3 + 1)
            assert all(c.probability is not None and 0 <= c.probability < DRIFT_P
                       for c in other.changes)
    finally:
        arch.close()
    assert (root / "sn3.png").stat().st_size > 1000


def test_history_of_a_build_and_errors(drifting):
    root, db = drifting
    rc, out, _ = run("history", db, "--build", "build02")
    assert rc == 0 and "1 calibrations" in out and "0 drifts found" in out
    rc, _, err = run("history", db, "--serial", "nope")
    assert rc == 2 and "no calibration of sensor serial nope" in err
    rc, _, err = run("history", root / "missing.sqlite", "--serial", "SN-1")
    assert rc == 2 and "no such archive" in err


def test_calibrate_archive(drifting, tmp_path):
    root, _ = drifting
    db = tmp_path / "a.sqlite"
    b = root / "builds" / "build01"
    for k in range(2):
        rc, _, err = run("calibrate", b / "recording.csv", "--array", b / "array.toml", "-o",
                         tmp_path / f"c{k}", "--method", "ls", "--no-report", "--archive", db,
                         "--build", "line-7")
        assert rc == 0, err
    arch = open_archive(str(db), create=False)
    try:
        rows = arch.builds()
        assert [r["build"] for r in rows] == ["line-7", "line-7"]
        h = history(arch, build="line-7")
        assert all(c.probability is None for c in h.changes)   # ls: no sds, no probability
        assert np.allclose([c.delta for c in h.changes], 0.0)
    finally:
        arch.close()


def test_calibrate_archive_stores_what_batch_stores(tmp_path):
    """Headline figures with intervals and the verdicts: calibrate --archive as batch."""
    import json

    from bayescal.fleet.build import find_build, run_build

    build = write_builds(str(tmp_path / "builds"), 1, seed=11, epochs=600, spec=True)[0]
    res = run_build(find_build(build), str(tmp_path / "out"), method="ls", report=False)
    assert res["status"] == "ok", res
    want = res["archive_entry"]                         # what batch archives for this build
    db = tmp_path / "cal.sqlite"
    rc, _, err = run("calibrate", f"{build}/recording.csv", "--array", f"{build}/array.toml",
                     "-o", tmp_path / "c", "--method", "ls", "--no-report", "--archive", db,
                     "--build", "build01", "--spec", f"{build}/spec.toml")
    assert rc == 0, err
    arch = open_archive(str(db), create=False)
    try:
        [row] = arch.builds()
    finally:
        arch.close()
    got = json.loads(row["figures"])
    assert got and got.keys() == want["figures"].keys()
    for k, f in got.items():
        assert f["lo"] <= f["median"] <= f["hi"], k
        assert (f["label"], f["unit"]) == (want["figures"][k]["label"], want["figures"][k]["unit"])
        assert [f[q] for q in ("lo", "median", "hi")] == pytest.approx(
            [want["figures"][k][q] for q in ("lo", "median", "hi")], rel=1e-9), k
    assert want["verdicts"] and json.loads(row["verdicts"]) == want["verdicts"]
    assert row["passed"] is not None and row["passed"] == want["passed"]
    rc, _, err = run("calibrate", f"{build}/recording.csv", "--array", f"{build}/array.toml",
                     "-o", tmp_path / "d", "--method", "ls", "--spec", f"{build}/spec.toml")
    assert rc == 2 and "--archive" in err
