"""The two-stage least-squares calibration (``--method ls``) against known truth and real data.

Simulated arrays: the seed paper's cross and an 8-sensor ring turned through the
full sphere (3000 epochs, 1 nT), then a dipole survey calibrated with it. Real
data: the HMC5883L full-sphere run, whose noise is known independently from the
static run of the same sensor.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bayescal.calib.tensor import tensor_columns, tensor_operator, tensor_rms
from bayescal.calib.twostage import calibrate_ls, residuals
from bayescal.cli import main
from bayescal.io.arrayfile import read_array
from bayescal.io.recording import read_recording
from bayescal.pipeline import calibrate
from bayescal.simulate import simulate

# --- full sphere, known truth ---------------------------------------------------------------


@pytest.fixture(params=["cross", "ring"])
def case(request):
    """(array, simulation, ls calibration) for the cross and the ring."""
    arr = request.getfixturevalue(f"{request.param}_array")
    sim = request.getfixturevalue(f"{request.param}_sim")
    cal = request.getfixturevalue(f"{request.param}_cal_ls")
    return arr, sim, cal


def test_offsets_within_0p2_nT(case):
    """Measured: max error 0.048 nT (cross), 0.070 nT (ring)."""
    _, sim, cal = case
    err = np.abs(cal.offsets - sim.truth.offsets)
    assert err.max() < 0.2, f"offset error (nT) per sensor:\n{err}"
    assert err.max() > 0.0  # a real estimate, not the truth copied


def test_matrices_within_10_ppm(case):
    """Measured: max entry error 1.5e-6 (cross), 2.0e-6 (ring)."""
    _, sim, cal = case
    err = np.abs(cal.matrices - sim.truth.matrices)
    assert err.max() < 1e-5, f"matrix entry errors: max {err.max():.3g}"
    # the raw errors are far larger than that: the calibration did something
    assert np.abs(sim.truth.matrices - np.eye(3)).max() > 1e-3


def test_reference_matrix_upper_triangular(case):
    arr, _, cal = case
    M = cal.matrices[arr.ref_index]
    assert np.all(np.tril(M, -1) == 0.0) and np.all(np.diag(M) > 0)


def test_uniform_tensor_at_the_noise_floor(case):
    """Calibrated uniform-field tensor RMS within 2 % of what the true calibration gives on
    the same noisy data. Measured: cross 7.356 vs 7.358 nT/m (-0.03 %), ring 3.469 vs 3.468
    (+0.03 %)."""
    arr, sim, cal = case
    x = sim.recording.stacked(arr.names)
    op = tensor_operator(arr.positions)
    floor = tensor_rms(op(sim.truth.correct(x)))
    got = tensor_rms(op(cal.correct(x)))
    assert abs(got / floor - 1) < 0.02, f"tensor RMS {got:.4f} vs floor {floor:.4f} nT/m"
    raw = tensor_rms(op(x))
    assert raw > 100 * floor  # uncalibrated: hundreds of times the floor
    # the stored residuals say the same, and the predicted floor agrees
    res = cal.residuals
    assert res["tensor_rms_nT_per_m"]["calibrated"] == pytest.approx(got)
    assert res["tensor_rms_nT_per_m"]["raw"] == pytest.approx(raw)
    assert res["tensor_noise_floor_nT_per_m"] == pytest.approx(floor, rel=0.03)
    assert res["tensor_method"] == ("cross" if arr.name.startswith("cross") else "lsq")


def test_total_field_residual_is_the_noise(case):
    arr, _, cal = case
    tmi = cal.residuals["tmi_rms_nT"]
    for s in arr.names:
        assert tmi["calibrated"][s] == pytest.approx(1.0, rel=0.05)
        assert tmi["raw"][s] > 100.0
    np.testing.assert_allclose(cal.noise, 1.0, rtol=0.06)
    assert cal.method == "ls" and cal.converged and cal.warnings == []


def test_calibrate_ls_agrees_with_calibrate(cross_sim, cross_array, cross_cal_ls):
    x = cross_sim.recording.stacked(cross_array.names)
    ls = calibrate_ls(x, 54000.0, cross_array.ref_index, cross_array.names)
    assert ls.offsets.shape == (4, 3) and ls.matrices.shape == ls.uppers.shape == (4, 3, 3)
    np.testing.assert_array_equal(ls.offsets, cross_cal_ls.offsets)
    np.testing.assert_array_equal(ls.matrices, cross_cal_ls.matrices)
    np.testing.assert_array_equal(ls.matrices[0], ls.uppers[0])
    for i in range(1, 4):  # M_i = R_i U_i with R_i a rotation
        R = ls.matrices[i] @ np.linalg.inv(ls.uppers[i])
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.all(np.tril(ls.uppers[i], -1) == 0)
    r = residuals(x, ls.offsets, ls.matrices, 54000.0, tensor_op=tensor_operator(
        cross_array.positions))
    np.testing.assert_allclose(r["tmi_rms_nT"]["calibrated"],
                               list(cross_cal_ls.residuals["tmi_rms_nT"]["calibrated"].values()))


def test_robust_loss_with_spikes(cross_array):
    sim = simulate(cross_array, n=3000, noise_nT=1.0, seed=7, spikes=0.01)
    x = sim.recording.stacked(cross_array.names)
    plain = calibrate_ls(x, 54000.0, 0)
    robust = calibrate_ls(x, 54000.0, 0, loss="soft_l1")
    assert np.abs(plain.offsets - sim.truth.offsets).max() > 3.0  # 7.4 nT
    assert np.abs(robust.offsets - sim.truth.offsets).max() < 0.5  # 0.10 nT
    assert np.abs(robust.uppers[0] - sim.truth.matrices[0]).max() < 1e-5  # 2.6e-6
    # the rotation is fitted without the epochs the robust stage rejects (1.1e-4 before)
    assert np.abs(robust.matrices - sim.truth.matrices).max() < 1e-5


# --- a dipole survey, calibrated on a uniform-field sphere ---------------------------------

DIPOLE = {"position_m": [0.0, 4.0, -1.5], "moment_Am2": [100.0, -160.0, 240.0]}


@pytest.mark.parametrize("name", ["cross", "ring"])
def test_dipole_survey_tensor_within_the_noise(name, request):
    """Calibrate on the sphere, apply to a 10 m survey past a dipole >= 4.27 m away.

    Measured (2000 epochs, 1 nT): true |G| up to 455 nT/m; finite-difference truncation
    (noise-free fields) 0.22 nT/m RMS for the cross, 0.23 for the ring; error against the
    analytic tensor 7.37 nT/m RMS (cross, noise floor 7.36) and 3.49 (ring, floor 3.47);
    what the calibration itself adds, against the true calibration on the same data,
    0.49 nT/m (cross) and 0.09 nT/m (ring) RMS. Uncalibrated: 2376 and 1409 nT/m.
    """
    arr = request.getfixturevalue(f"{name}_array")
    sim = request.getfixturevalue(f"{name}_sim")
    cal = request.getfixturevalue(f"{name}_cal_ls")
    sv = simulate(arr, n=2000, noise_nT=1.0, attitudes="survey", seed=12, errors=sim.errors,
                  dipole=DIPOLE)
    T = sv.true_tensor
    op = tensor_operator(arr.positions)
    sd = op.noise_sd(np.ones(len(arr.names)))
    floor = float(np.sqrt(np.mean(sd**2)))
    x = sv.recording.stacked(arr.names)
    trunc = tensor_rms(op(sv.true_fields) - T)
    err = op(cal.correct(x)) - T
    by_cal = tensor_rms(err - (op(sv.truth.correct(x)) - T))
    cols = np.stack(list(tensor_columns(err).values()), axis=-1)
    rms_el = np.sqrt(np.mean(cols**2, axis=0))
    msg = (f"max |G| {np.abs(T).max():.0f} nT/m, truncation {trunc:.2f}, error "
           f"{tensor_rms(err):.2f} (floor {floor:.2f}), by calibration {by_cal:.2f} nT/m; "
           f"per element {rms_el.round(2)} vs sd {sd.round(2)}")
    assert np.abs(T).max() > 50 * floor, msg  # a strong anomaly
    assert trunc < 0.1 * floor, msg  # the dipole is far enough for finite differences
    assert by_cal < 0.1 * floor, msg  # what the calibration adds is a small part of the noise
    np.testing.assert_allclose(rms_el, sd, rtol=0.1, err_msg=msg)  # the noise, element by element
    assert abs(tensor_rms(err) / floor - 1) < 0.05, msg
    # uncalibrated, the same survey is nowhere near the truth
    assert tensor_rms(op(x) - T) > 100 * floor, msg


# --- real data -------------------------------------------------------------------------------

HMC = "hmc5883l_sensor_fusion"


def _spread(b):
    F = np.linalg.norm(b, axis=-1)
    return float(np.std(F) / np.mean(F))


def _detrended_sd(rec):
    """Per-axis sd of a static recording after removing a straight line in time."""
    y = rec.stacked()[:, 0]
    t = rec.t - rec.t.mean()
    out = []
    for k in range(3):
        p = np.polyfit(t, y[:, k], 1)
        out.append(float(np.std(y[:, k] - np.polyval(p, t), ddof=2)))
    return np.array(out)


@pytest.fixture(scope="module")
def hmc_full(real_data_dir, tmp_path_factory):
    """The HMC5883L full-sphere and static runs converted with the preset, the full-sphere
    run calibrated with ``bayescal calibrate --method ls``."""
    d = tmp_path_factory.mktemp("hmc")
    src = real_data_dir / HMC
    for stem, out in (("full-sphere_hmc5883l_mag", "sphere"),
                      ("unmoved-with-x-pointing-forward-10min_hmc5883l_mag", "static")):
        assert main(["convert", "--preset", "hmc5883l", str(src / f"{stem}.csv"),
                     "-o", str(d / f"{out}.csv"), "--array-out", str(d / f"{out}.toml")]) == 0
    assert main(["calibrate", str(d / "sphere.csv"), "--array", str(d / "sphere.toml"),
                 "-o", str(d / "cal"), "--method", "ls", "--no-report"]) == 0
    from bayescal.io.calibfile import read_calibration

    return {"sphere": read_recording(d / "sphere.csv"), "static": read_recording(d / "static.csv"),
            "cal": read_calibration(d / "cal"),
            "doc": json.loads((d / "cal" / "calibration.json").read_text())}


def test_real_hmc5883l_total_field_spread(hmc_full):
    """Measured: |B| spread (std/mean) 13.62 % raw, 0.46 % calibrated (8190 epochs)."""
    rec, cal = hmc_full["sphere"], hmc_full["cal"]
    assert rec.n == 8190
    x = rec.stacked(cal.names)
    raw, calib = _spread(x), _spread(cal.correct(x))
    msg = f"spread raw {100 * raw:.2f} %, calibrated {100 * calib:.2f} %"
    assert raw > 0.12, msg
    assert calib < 0.007, msg
    assert hmc_full["doc"]["diagnostics"]["method"] == "ls"


def test_real_hmc5883l_residual_exceeds_static_noise(hmc_full):
    """Measured: calibrated total-field residual 230 nT RMS; static noise (10 min, linear
    trend removed) 137, 157, 160 nT on x, y, z. The residual is ~1.5x the noise: a
    misfit the linear model leaves (MEMS nonlinearity, hand motion, a field that is not
    quite uniform), not noise."""
    cal = hmc_full["cal"]
    resid = cal.residuals["tmi_rms_nT"]["calibrated"]["s1"]
    static = _detrended_sd(hmc_full["static"])
    msg = (f"calibrated residual {resid:.1f} nT RMS; static noise per axis "
           f"{', '.join(f'{s:.1f}' for s in static)} nT (detrended, {hmc_full['static'].n} "
           "epochs)")
    assert 100.0 < static.min() and static.max() < 200.0, msg  # one to two counts (91.7 nT)
    assert resid > static.max(), msg  # model misfit beyond the noise exists
    assert resid < 3 * static.max(), msg  # ... but the calibration is not far off
    assert cal.residuals["tmi_rms_nT"]["raw"]["s1"] > 30 * resid, msg


def test_shipped_real_small_excerpt_calibrates(repo_root):
    """Works without ../shared. Measured: spread 13.63 % -> 0.45 %, residual 226 nT."""
    d = repo_root / "data" / "real-small"
    arr = read_array(d / "hmc5883l.toml")
    rec = read_recording(d / "hmc5883l_full_sphere.csv", sensors=arr.names)
    cal, post = calibrate(rec, arr, method="ls")
    assert post is None
    x = rec.stacked(arr.names)
    raw, calib = _spread(x), _spread(cal.correct(x))
    assert raw > 0.12 and calib < 0.007, (raw, calib)
    assert not any("coverage" in w for w in cal.warnings), cal.warnings
    static = _detrended_sd(read_recording(d / "hmc5883l_static.csv"))
    assert 100.0 < static.min() and static.max() < 200.0, static
    assert cal.residuals["tmi_rms_nT"]["calibrated"]["s1"] > static.max()


def test_bench_core_runs(repo_root, capsys):
    """``scripts/bench_core.py`` keeps working (a tiny size; the real run is by hand)."""
    import runpy

    mod = runpy.run_path(str(repo_root / "scripts" / "bench_core.py"), run_name="bench_core")
    assert mod["main"](["--n", "2000", "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    assert "read_recording s" in out and "calibrate_ls s" in out
    row = next(ln for ln in out.splitlines() if ln.strip().startswith("2000"))
    assert float(row.split()[-2]) < 0.5  # offset error (nT) in the table
