"""Stage 2: Procrustes misalignment, and the relative fit of method.md section 6."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bayescal.calib.geometry import rotation_matrix
from bayescal.calib.misalignment import procrustes_rotation, relative_fit
from bayescal.calib.tensor import tensor_operator, tensor_rms
from bayescal.calib.twostage import calibrate_ls
from bayescal.errors import CalibrationError
from bayescal.simulate import simulate


def _directions(n, rng, F=50000.0):
    u = rng.normal(size=(n, 3))
    return F * u / np.linalg.norm(u, axis=1, keepdims=True)


def test_procrustes_recovers_a_known_rotation():
    rng = np.random.default_rng(31)
    for R in Rotation.random(10, random_state=rng).as_matrix():
        b = _directions(500, rng)
        R_est = procrustes_rotation(b, b @ R.T)
        np.testing.assert_allclose(R_est, R, atol=1e-12)


def test_procrustes_small_misalignment_with_noise():
    rng = np.random.default_rng(32)
    R = rotation_matrix([0.3, -0.5, 0.8])  # degrees, as real mounting errors
    b = _directions(3000, rng)
    b_ref = b @ R.T + rng.normal(0.0, 1.0, b.shape)
    R_est = procrustes_rotation(b, b_ref)
    # angle error ~ sigma / F / sqrt(N) ~ 4e-7 rad
    ang = np.linalg.norm(Rotation.from_matrix(R_est @ R.T).as_rotvec())
    assert ang < 3e-6, ang
    np.testing.assert_allclose(R_est @ R_est.T, np.eye(3), atol=1e-14)


def test_procrustes_is_a_rotation_even_for_a_reflection():
    rng = np.random.default_rng(33)
    b = _directions(200, rng)
    P = np.diag([1.0, 1.0, -1.0])  # the best orthogonal map is a reflection
    R_est = procrustes_rotation(b, b @ P.T)
    assert np.isclose(np.linalg.det(R_est), 1.0)
    np.testing.assert_allclose(R_est @ R_est.T, np.eye(3), atol=1e-14)


def test_procrustes_weights_ignore_outliers():
    rng = np.random.default_rng(34)
    R = rotation_matrix([2.0, 1.0, -3.0])
    b = _directions(300, rng)
    b_ref = b @ R.T
    b_ref[:10] += 5000.0
    w = np.ones(300)
    w[:10] = 0.0
    np.testing.assert_allclose(procrustes_rotation(b, b_ref, weights=w), R, atol=1e-12)
    assert np.abs(procrustes_rotation(b, b_ref) - R).max() > 1e-4


def test_relative_fit_exact_without_noise():
    rng = np.random.default_rng(35)
    b_ref = _directions(200, rng)
    M = np.eye(3) + rng.normal(0.0, 0.03, (3, 3))  # a full matrix: scale, non-orth, rotation
    O = rng.normal(0.0, 500.0, 3)
    x = b_ref @ np.linalg.inv(M).T + O  # b_ref = M (x - O)
    O_est, M_est = relative_fit(x, b_ref)
    np.testing.assert_allclose(M_est, M, rtol=0, atol=1e-12)
    np.testing.assert_allclose(O_est, O, rtol=0, atol=1e-8)


def test_relative_fit_needs_three_dimensions():
    rng = np.random.default_rng(36)
    b_ref = _directions(200, rng)
    b_ref[:, 2] = 0.0  # every field direction in one plane
    with pytest.raises(CalibrationError, match="s3: the field directions do not span three"):
        relative_fit(b_ref + 10.0, b_ref, where="s3")


def _relative_calibration(x, ls, ref):
    """Reference from the two-stage fit, every other sensor regressed onto it."""
    b_ref = (x[:, ref] - ls.offsets[ref]) @ ls.matrices[ref].T
    O, M = ls.offsets.copy(), ls.matrices.copy()
    for i in range(x.shape[1]):
        if i != ref:
            O[i], M[i] = relative_fit(x[:, i], b_ref)
    return O, M


def _correct(O, M, x):
    return np.einsum("sij,nsj->nsi", M, x - O[None])


SEEDS = (0, 1, 2, 3, 4, 5)


@pytest.fixture(scope="module")
def tilt30_study(cross_array):
    """tilt30, 5 nT, 1500 epochs to calibrate; 3000 fresh epochs to judge. Over SEEDS."""
    op = tensor_operator(cross_array.positions)
    ref = cross_array.ref_index
    out = []
    for seed in SEEDS:
        sim = simulate(cross_array, n=1500, noise_nT=5.0, attitudes="tilt30", seed=seed)
        x = sim.recording.stacked(cross_array.names)
        ls = calibrate_ls(x, 54000.0, ref)
        O, M = _relative_calibration(x, ls, ref)
        fresh = simulate(cross_array, n=3000, noise_nT=5.0, attitudes="tilt30", seed=100 + seed,
                         errors=sim.errors)
        xf = fresh.recording.stacked(cross_array.names)
        floor = tensor_rms(op(fresh.truth.correct(xf)))
        out.append({
            "seed": seed,
            "floor": floor,
            "ls": tensor_rms(op(_correct(ls.offsets, ls.matrices, xf))) / floor - 1,
            "relative": tensor_rms(op(_correct(O, M, xf))) / floor - 1,
            "common_offset_err": float(np.abs(O[ref] - sim.truth.offsets[ref]).max()),
        })
    return out


def test_relative_fit_reaches_the_floor_where_two_stage_does_not(tilt30_study):
    """method.md section 6. Measured (seeds 0-5): the two-stage LS tensor is 0.9 % to 9.9 %
    above the floor (mean 4.9 %), the relative fit 0.04 % to 0.22 % (mean 0.12 %). Over seeds
    0-19 two-stage ranges from 0.2 % to 9.9 % (mean 4.1 %): how far above depends on the error
    draw (method.md's 12.6 % is one draw), so several seeds are judged together."""
    msg = "; ".join(f"seed {r['seed']}: floor {r['floor']:.2f} nT/m, LS +{100 * r['ls']:.2f} %, "
                    f"relative +{100 * r['relative']:.3f} %" for r in tilt30_study)
    rel = np.array([r["relative"] for r in tilt30_study])
    ls = np.array([r["ls"] for r in tilt30_study])
    assert np.all(np.abs(rel) < 0.01), msg  # within 1 % of the floor, every seed
    assert np.all(ls > rel), msg  # two-stage is worse every time ...
    assert ls.mean() > 0.03 and ls.max() > 0.06, msg  # ... and clearly so on average
    assert ls.mean() > 10 * rel.mean(), msg


def test_relative_fit_leaves_the_common_offset_uncertain(tilt30_study):
    """The tensor does not see the common (reference) offset: with tilt30 it is still
    off by nT, although the tensor is at its floor."""
    err = [r["common_offset_err"] for r in tilt30_study]
    assert max(err) > 3.0, err
