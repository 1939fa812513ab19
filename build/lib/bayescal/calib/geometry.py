"""Matrix algebra of the sensor model: pure functions of numpy arrays.

The model of one sensor (method.md section 1) is ``x = C B + O + w``; the
correction is ``B = M (x - O)`` with ``M = R U``, R a rotation and U upper
triangular with a positive diagonal. ``U^{-1} = C_SF C_NO`` gives the scale
factors and the paper's non-orthogonality angles psi, theta, phi.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "c_no",
    "rotation_matrix",
    "rotation_vector_deg",
    "scale_nonorth",
    "split_rotation_upper",
    "upper_from_scale_nonorth",
]


def c_no(psi_deg, theta_deg, phi_deg):
    """The paper's non-orthogonality matrix C_NO (eq. 4) from its angles in degrees."""
    psi, theta, phi = np.radians([psi_deg, theta_deg, phi_deg])
    return np.array([
        [np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), np.sin(theta)],
        [0.0, np.cos(psi), np.sin(psi)],
        [0.0, 0.0, 1.0],
    ])


def upper_from_scale_nonorth(scale, angles_deg):
    """U = (C_SF C_NO)^{-1} from scale factors (3,) and angles psi, theta, phi (deg)."""
    return np.linalg.inv(np.diag(scale) @ c_no(*angles_deg))


def rotation_matrix(rotvec_deg):
    """Rotation matrix of a rotation vector in degrees (any leading shape)."""
    return Rotation.from_rotvec(np.asarray(rotvec_deg, float), degrees=True).as_matrix()


def rotation_vector_deg(R):
    """Rotation vector in degrees of rotation matrices R (..., 3, 3)."""
    R = np.asarray(R, float)
    flat = R.reshape(-1, 3, 3)
    out = Rotation.from_matrix(flat).as_rotvec(degrees=True)
    return out.reshape((*R.shape[:-2], 3))


def split_rotation_upper(M):
    """Write M = R U with R a rotation and U upper triangular, positive diagonal.

    Parameters
    ----------
    M : ndarray, shape (..., 3, 3)
        Correction matrices with positive determinant.

    Returns
    -------
    R, U : ndarray, shape (..., 3, 3)
    """
    M = np.asarray(M, float)
    q, r = np.linalg.qr(M)
    d = np.sign(np.diagonal(r, axis1=-2, axis2=-1))
    d = np.where(d == 0, 1.0, d)
    q = q * d[..., None, :]
    r = r * d[..., :, None]
    return q, r


def scale_nonorth(U):
    """Scale factors and non-orthogonality angles from upper-triangular U.

    ``U^{-1} = C_SF C_NO``: the scale factors are the row norms of U^{-1}; the
    normalised rows are ``[cos t cos p, cos t sin p, sin t]``, ``[0, cos psi,
    sin psi]`` and ``[0, 0, 1]``.

    Parameters
    ----------
    U : ndarray, shape (..., 3, 3)

    Returns
    -------
    scale : ndarray, shape (..., 3)
    angles_deg : ndarray, shape (..., 3)
        psi, theta, phi in degrees.
    """
    C = np.linalg.inv(np.asarray(U, float))
    k = np.linalg.norm(C, axis=-1)
    n = C / k[..., None]
    psi = np.arctan2(n[..., 1, 2], n[..., 1, 1])
    theta = np.arcsin(np.clip(n[..., 0, 2], -1.0, 1.0))
    phi = np.arctan2(n[..., 0, 1], n[..., 0, 0])
    return k, np.degrees(np.stack([psi, theta, phi], axis=-1))
