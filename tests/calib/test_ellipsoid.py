"""Stage 1: the per-sensor ellipsoid fit against known ellipsoids."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.calib.ellipsoid import algebraic_ellipsoid, fit_ellipsoid, scalar_residual
from bayescal.calib.geometry import rotation_matrix
from bayescal.errors import CalibrationError
from bayescal.simulate import simulate

F0 = 50000.0
OFFSET = np.array([300.0, -1200.0, 800.0])
#: a sensor: scale 5 %, 7 %, 10 % off, non-orthogonal, and rotated (so A is a full matrix)
C_UPPER = np.diag([1.05, 0.93, 1.10]) @ np.array([[1.0, 0.03, -0.02], [0.0, 1.0, 0.05],
                                                  [0.0, 0.0, 1.0]])
C_FULL = C_UPPER @ rotation_matrix([5.0, -8.0, 20.0])


def _sphere(n, rng):
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _readings(C, n=3000, noise=0.0, seed=0, F=F0):
    rng = np.random.default_rng(seed)
    u = _sphere(n, rng)
    F = np.broadcast_to(np.asarray(F, float), (n,))
    return (F[:, None] * u) @ C.T + OFFSET + rng.normal(0.0, 1.0, (n, 3)) * noise


@pytest.mark.parametrize("C", [C_UPPER, C_FULL], ids=["upper", "rotated"])
def test_algebraic_fit_recovers_a_noise_free_ellipsoid(C):
    x = _readings(C)
    O, A = algebraic_ellipsoid(x, F0)
    Ci = np.linalg.inv(C)
    A_true = Ci.T @ Ci
    np.testing.assert_allclose(O, OFFSET, rtol=0, atol=1e-8)
    np.testing.assert_allclose(A, A_true, rtol=0, atol=1e-12 * np.abs(A_true).max())


@pytest.mark.parametrize("C", [C_UPPER, C_FULL], ids=["upper", "rotated"])
def test_refined_fit_recovers_a_noise_free_ellipsoid(C):
    x = _readings(C)
    fit = fit_ellipsoid(x, F0)
    Ci = np.linalg.inv(C)
    U = fit.upper
    assert np.all(np.tril(U, -1) == 0) and np.all(np.diag(U) > 0)
    np.testing.assert_allclose(fit.offset, OFFSET, atol=1e-8)
    np.testing.assert_allclose(U.T @ U, Ci.T @ Ci, atol=1e-13)
    if C is C_UPPER:  # no rotation: U is C^-1 itself
        np.testing.assert_allclose(U, Ci, atol=1e-13)
    assert fit.rms < 1e-6 and fit.noise < 1e-6


def test_fit_with_noise_is_within_the_noise():
    x = _readings(C_FULL, n=3000, noise=1.0, seed=1)
    fit = fit_ellipsoid(x, F0)
    Ci = np.linalg.inv(C_FULL)
    # offset sd ~ sigma sqrt(3/N) = 0.03 nT; U entries ~ sigma/F sqrt(5/N) ~ 1e-6
    assert np.abs(fit.offset - OFFSET).max() < 0.15, fit.offset - OFFSET
    assert np.abs(fit.upper.T @ fit.upper - Ci.T @ Ci).max() < 1e-5
    assert fit.noise == pytest.approx(1.0, rel=0.05)
    r = scalar_residual(x, fit.offset, fit.upper, F0)
    assert r.shape == (3000,)
    assert np.sqrt(np.mean(r**2)) == pytest.approx(fit.rms)
    # the correction maps the readings onto the sphere of radius F
    b = (x - fit.offset) @ fit.upper.T
    assert np.std(np.linalg.norm(b, axis=1)) < 1.1


def test_robust_loss_resists_spikes():
    rng = np.random.default_rng(2)
    x = _readings(C_UPPER, n=3000, noise=1.0, seed=2)
    k = rng.choice(3000, 30, replace=False)
    x[k] += 2000.0 * rng.choice([-1.0, 1.0], (30, 3))
    plain = fit_ellipsoid(x, F0)
    robust = fit_ellipsoid(x, F0, loss="soft_l1", f_scale=3.0)
    err_plain = np.abs(plain.offset - OFFSET).max()
    err_robust = np.abs(robust.offset - OFFSET).max()
    assert err_plain > 3.0, err_plain
    assert err_robust < 0.5, err_robust
    assert robust.noise == pytest.approx(1.0, rel=0.1)


@pytest.mark.parametrize("case", ["one axis", "plane", "constant", "too few"])
def test_degenerate_data_is_a_clear_calibration_error(case):
    rng = np.random.default_rng(3)
    if case == "one axis":
        x = np.zeros((300, 3))
        x[:, 0] = rng.normal(0.0, 30000.0, 300)
        want = "s7: the readings cannot define an ellipsoid.*coverage"
    elif case == "plane":  # every field direction in the sensor's x-y plane
        u = rng.normal(size=(500, 3))
        u[:, 2] = 0.0
        x = u / np.linalg.norm(u, axis=1, keepdims=True) * F0 + OFFSET
        want = "s7: the readings cannot define an ellipsoid.*coverage"
    elif case == "constant":
        x = np.tile([1000.0, 2000.0, 3000.0], (50, 1))
        want = "s7: the readings do not vary; rotate the array"
    else:
        x = _readings(C_UPPER, n=9)
        want = r"s7: 9 epochs cannot define an ellipsoid \(>= 10 needed\)"
    with pytest.raises(CalibrationError, match=want):
        fit_ellipsoid(x, F0, where="s7")


def test_f_ref_per_epoch_removes_drift(cross_array):
    """Drift of 30 nT: with F_ref the fit is at the noise, without it 20x worse."""
    sim = simulate(cross_array, n=3000, noise_nT=1.0, attitudes="sphere", seed=7, drift_nT=30.0)
    x = sim.recording.stacked(cross_array.names)[:, 0]
    U_true = sim.truth.matrices[0]  # the reference: its M is upper triangular
    O_true = sim.truth.offsets[0]
    with_ref = fit_ellipsoid(x, sim.recording.f_ref)
    without = fit_ellipsoid(x, 54000.0)
    scale_err = [np.abs(np.diag(f.upper) / np.diag(U_true) - 1).max() for f in (with_ref, without)]
    off_err = [np.abs(f.offset - O_true).max() for f in (with_ref, without)]
    msg = f"scale error {scale_err}, offset error {off_err} nT, rms {with_ref.rms, without.rms}"
    assert with_ref.rms < 1.1 and without.rms > 15.0, msg  # the drift is 21 nT rms
    assert scale_err[0] < 5e-6 and scale_err[1] > 5 * scale_err[0], msg
    assert off_err[0] < 0.1 and off_err[1] > 5 * off_err[0], msg


def test_slow_drift_leaks_into_the_offset_without_f_ref():
    """A slow turn from -z to +z while the field drifts by 60 nT: without F_ref the drift
    is absorbed into offset_z (a perfect-looking fit, 1 nT residual, 30 nT wrong)."""
    n = 3000
    s = np.linspace(-1.0, 1.0, n)
    th, ph = np.arccos(-s), np.linspace(0.0, 80 * np.pi, n)
    u = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    F = F0 + 30.0 * s
    rng = np.random.default_rng(4)
    x = (F[:, None] * u) @ C_UPPER.T + OFFSET + rng.normal(0.0, 1.0, (n, 3))
    with_ref = fit_ellipsoid(x, F)
    without = fit_ellipsoid(x, F0)
    assert np.abs(with_ref.offset - OFFSET).max() < 0.1
    assert without.rms < 1.1  # nothing in the residual says anything is wrong ...
    assert abs(without.offset[2] - OFFSET[2]) > 25.0  # ... yet the offset is 30 nT off
