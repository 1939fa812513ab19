"""Inputs that make no sense: units, an array that never turned, coincident sensors."""

from __future__ import annotations

import numpy as np

from bayescal.calib.coverage import coverage_report, unit
from bayescal.calib.sanity import (
    UNROTATED_DEG,
    coincident_positions,
    rotation_spread,
    unit_guess,
    units_check,
)
from bayescal.calib.twostage import calibrate_ls, coverage_warnings


def test_units_check_levels():
    F = 54000.0
    assert units_check(np.full(50, 53990.0), F, "sensor s1") is None
    f = units_check(np.full(50, 54.0), F, "sensor s1")
    assert f.level == "refuse" and "uT" in f.message and "sensor s1" in f.message
    assert abs(f.ratio - 1e-3) < 1e-9
    assert units_check(np.full(50, 54000.0 * 1e26), F, "s").level == "refuse"
    w = units_check(np.full(50, 54000.0 * 2.0), F, "s")
    assert w.level == "warn" and "hard iron" in w.message   # a MEMS offset can do this too
    assert units_check(np.full(50, 0.54), F, "F_ref").message.count("gauss") == 1
    assert unit_guess(1.0) == ""


def test_rotation_spread_tells_a_turned_array_from_one_that_never_turned(cross_sim):
    x = cross_sim.recording.stacked()
    full = rotation_spread(x, 54000.0)
    assert full.shape == (4, 3) and np.all(full > 25.0)  # ~33 deg on every axis
    rng = np.random.default_rng(0)
    still = x[0] + rng.normal(0.0, 1.0, size=(300, *x.shape[1:]))
    assert rotation_spread(still, 54000.0).max() < 0.01 < UNROTATED_DEG


def test_coverage_of_an_unrotated_recording_is_not_adequate(cross_sim):
    """The fit makes a sphere of the noise; the raw readings' turn says it is not one."""
    x = cross_sim.recording.stacked()
    rng = np.random.default_rng(1)
    still = x[0] + rng.normal(0.0, 1.0, size=(400, *x.shape[1:]))
    F = np.full(len(still), 54000.0)
    ls = calibrate_ls(still, F, 0)
    fitted = unit(np.einsum("ij,nj->ni", ls.uppers[0], still[:, 0] - ls.offsets[0]))
    assert not coverage_report(fitted, rotation_spread(still[:, 0], 54000.0))["adequate"]
    reps, warns = coverage_warnings(still, ls.offsets, ls.uppers, ["a", "b", "c", "d"], F=F)
    assert all(not r["adequate"] for r in reps.values())
    assert all(r["fraction"] < 0.05 for r in reps.values())
    assert len(warns) == 4
    full = calibrate_ls(x, 54000.0, 0)
    reps, _ = coverage_warnings(x, full.offsets, full.uppers, ["a", "b", "c", "d"],
                                F=np.full(len(x), 54000.0))
    assert all(r["adequate"] and r["fraction"] > 0.9 for r in reps.values())


def test_coincident_positions():
    p = [[0.1, 0, 0], [0, 0.1, 0], [0.1, 0, 0]]
    assert coincident_positions(p, ["a", "b", "c"]) == [("a", "c")]
    assert coincident_positions(p[:2], ["a", "b"]) == []
