"""Attitude coverage: the measures, and the warnings calibrate gives."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.calib.coverage import (
    N_CELLS,
    PARAMETER_NAMES,
    cell_index,
    coverage_fraction,
    coverage_report,
    direction_spread,
    missing_directions,
    parameter_inflation,
    unit,
)
from bayescal.cli import main
from bayescal.io.recording import write_recording
from bayescal.pipeline import calibrate
from bayescal.simulate import simulate


def _sphere(n, seed):
    return unit(np.random.default_rng(seed).normal(size=(n, 3)))


def test_cells_are_equal_area():
    u = _sphere(200_000, 41)
    idx = cell_index(u)
    assert idx.min() == 0 and idx.max() == N_CELLS - 1
    counts = np.bincount(idx, minlength=N_CELLS)
    np.testing.assert_allclose(counts / counts.mean(), 1.0, atol=0.05)


def test_full_sphere_measures():
    u = _sphere(3000, 42)
    assert coverage_fraction(u) == 1.0
    assert missing_directions(u) == []
    np.testing.assert_allclose(direction_spread(u), 1.0, atol=0.1)
    infl = parameter_inflation(u)
    assert infl.shape == (len(PARAMETER_NAMES),)
    np.testing.assert_allclose(infl, 1.0, atol=0.1)  # as good as a uniform sphere
    rep = coverage_report(u)
    assert rep["adequate"] and rep["poorly_determined"] == []


def test_hemisphere_misses_the_other_half():
    u = _sphere(3000, 43)
    u[:, 2] = np.abs(u[:, 2])
    assert coverage_fraction(u) == pytest.approx(0.5)
    miss = missing_directions(u)
    assert "-z" in miss and "+z" not in miss
    assert {m for m in miss} == {"-z", "+x+y-z", "+x-y-z", "-x+y-z", "-x-y-z"}


def test_planar_directions_leave_parameters_undetermined():
    u = _sphere(2000, 44)
    u[:, 2] = 0.0
    u = unit(u)
    spread = direction_spread(u)
    assert spread[0] < 1e-9 and spread[1] > 1.0  # one axis without any spread
    infl = dict(zip(PARAMETER_NAMES, parameter_inflation(u), strict=True))
    assert infl["offset_z"] == np.inf and infl["scale_z"] == np.inf
    rep = coverage_report(u)
    assert not rep["adequate"]
    assert {"offset_z", "scale_z"} <= set(rep["poorly_determined"])
    assert rep["inflation"]["offset_z"] is None
    assert {"+z", "-z"} <= set(rep["missing_directions"])


@pytest.fixture(scope="module")
def planar_sim(cross_array):
    """A planar turn (heading only): 500 epochs, 1 nT."""
    return simulate(cross_array, n=500, noise_nT=1.0, attitudes="planar", seed=45)


def test_planar_recording_warns_about_coverage(planar_sim, cross_array):
    cal, _ = calibrate(planar_sim.recording, cross_array, method="ls")
    cov = [w for w in cal.warnings if "coverage" in w]
    assert len(cov) == 4, cal.warnings  # every sensor
    assert all("poorly determined" in w for w in cov)
    for s in cross_array.names:
        rep = cal.diagnostics["coverage"][s]
        assert not rep["adequate"] and rep["fraction"] < 0.25


def test_full_sphere_has_no_coverage_warning(cross_cal_ls, cross_array):
    assert not any("coverage" in w for w in cross_cal_ls.warnings), cross_cal_ls.warnings
    for s in cross_array.names:
        rep = cross_cal_ls.diagnostics["coverage"][s]
        assert rep["adequate"] and rep["fraction"] == 1.0
        assert max(rep["inflation"].values()) < 1.2


def test_tilt30_lists_poorly_determined_parameters(cross_array):
    sim = simulate(cross_array, n=1500, noise_nT=5.0, attitudes="tilt30", seed=46)
    cal, _ = calibrate(sim.recording, cross_array, method="ls")
    for s in cross_array.names:
        rep = cal.diagnostics["coverage"][s]
        poor = rep["poorly_determined"]
        # the field's vertical component hardly changes sign: z is the weak axis
        assert "offset_z" in poor and "scale_z" in poor, rep
        assert rep["inflation"]["scale_z"] > 10
        assert set(poor) < set(PARAMETER_NAMES)  # some are still fine
        w = next(w for w in cal.warnings if f"sensor {s} " in w)
        assert "coverage" in w and "offset_z" in w and "scale_z" in w


def test_cli_warns_on_stderr_for_a_planar_recording(planar_sim, cross_array, tmp_path, capsys):
    rec = tmp_path / "planar.csv"
    write_recording(planar_sim.recording, rec)
    out = tmp_path / "out"
    code = main(["calibrate", str(rec), "--array", str(cross_array.path), "-o", str(out),
                 "--method", "ls", "--no-report"])
    err = capsys.readouterr().err
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if ln.startswith("warning:") and "coverage" in ln]
    assert len(lines) == 4, err
    assert (out / "calibration.json").exists() and not (out / "report.pdf").exists()
