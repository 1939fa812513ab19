"""Matrix algebra of the sensor model (bayescal.geometry) against known values."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bayescal.calib.geometry import (
    c_no,
    rotation_matrix,
    rotation_vector_deg,
    scale_nonorth,
    split_rotation_upper,
    upper_from_scale_nonorth,
)


def test_c_no_is_the_papers_matrix():
    assert np.array_equal(c_no(0.0, 0.0, 0.0), np.eye(3))
    psi, theta, phi = 2.0, -1.5, 0.7
    C = c_no(psi, theta, phi)
    p, t, f = np.radians([psi, theta, phi])
    want = np.array([[np.cos(t) * np.cos(f), np.cos(t) * np.sin(f), np.sin(t)],
                     [0.0, np.cos(p), np.sin(p)],
                     [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(C, want, rtol=0, atol=1e-15)
    # every row is a unit vector: the sensor axes are unit directions
    np.testing.assert_allclose(np.linalg.norm(C, axis=1), 1.0, rtol=0, atol=1e-15)


def test_scale_nonorth_round_trip():
    rng = np.random.default_rng(11)
    for _ in range(50):
        k = 1.0 + rng.normal(0.0, 0.05, 3)
        ang = rng.normal(0.0, 2.0, 3)
        U = upper_from_scale_nonorth(k, ang)
        assert np.allclose(np.tril(U, -1), 0.0, atol=1e-15)
        assert np.all(np.diag(U) > 0)
        np.testing.assert_allclose(np.linalg.inv(U), np.diag(k) @ c_no(*ang), atol=1e-14)
        k2, ang2 = scale_nonorth(U)
        np.testing.assert_allclose(k2, k, rtol=0, atol=1e-13)
        np.testing.assert_allclose(ang2, ang, rtol=0, atol=1e-10)


def test_scale_nonorth_batched_and_identity():
    k, ang = scale_nonorth(np.eye(3))
    assert np.allclose(k, 1.0) and np.allclose(ang, 0.0)
    ks = np.array([[1.01, 0.98, 1.2], [0.9, 1.1, 1.0]])
    angs = np.array([[0.5, -0.3, 1.0], [-2.0, 0.1, 0.0]])
    U = np.stack([upper_from_scale_nonorth(a, b) for a, b in zip(ks, angs, strict=True)])
    k2, ang2 = scale_nonorth(U)
    assert k2.shape == (2, 3) and ang2.shape == (2, 3)
    np.testing.assert_allclose(k2, ks, atol=1e-13)
    np.testing.assert_allclose(ang2, angs, atol=1e-10)


def test_split_rotation_upper_reconstructs():
    rng = np.random.default_rng(12)
    R0 = Rotation.random(20, random_state=rng).as_matrix()
    U0 = np.triu(rng.normal(0.0, 0.05, (20, 3, 3))) + np.eye(3)
    M = R0 @ U0
    R, U = split_rotation_upper(M)
    assert R.shape == U.shape == (20, 3, 3)
    np.testing.assert_allclose(R @ U, M, atol=1e-14)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    assert np.allclose(np.tril(U, -1), 0.0, atol=1e-14)
    assert np.all(np.diagonal(U, axis1=-2, axis2=-1) > 0)
    # the factorisation is unique: it gives back the factors we built M from
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(U, U0, atol=1e-12)


def test_split_rotation_upper_of_upper_is_identity_rotation():
    U0 = upper_from_scale_nonorth([1.02, 0.97, 1.05], [1.0, -0.5, 0.3])
    R, U = split_rotation_upper(U0)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(U, U0, atol=1e-15)


@pytest.mark.parametrize("rotvec", [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, -35.0, 0.0],
                                    [1.0, 2.0, 3.0], [-120.0, 40.0, 60.0]])
def test_rotation_vectors(rotvec):
    R = rotation_matrix(rotvec)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(rotation_vector_deg(R), rotvec, atol=1e-10)
    # the rotation angle is the vector's length, about its direction
    ang = np.linalg.norm(rotvec)
    assert np.isclose(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))), ang,
                      atol=1e-6)


def test_rotation_about_z_by_90_degrees():
    R = rotation_matrix([0.0, 0.0, 90.0])
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


def test_rotation_vector_deg_shapes():
    v = np.array([[[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]], [[0.0, 0.0, 3.0], [1.0, 1.0, 1.0]]])
    R = rotation_matrix(v.reshape(-1, 3)).reshape(2, 2, 3, 3)
    out = rotation_vector_deg(R)
    assert out.shape == (2, 2, 3)
    np.testing.assert_allclose(out, v, atol=1e-12)
