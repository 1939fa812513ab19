"""Stage 2 of the seed paper: misalignment between sensors (method.md section 3).

After stage 1 every sensor's ``b_i = U_i (x_i - O_i)`` is the reference's
``b_ref`` up to a rotation; orthogonal Procrustes finds it. The relative fit of
method.md section 6 instead regresses each sensor's raw reading on the
calibrated reference (offset and full 3x3 at once).
"""

from __future__ import annotations

import numpy as np

from bayescal.errors import CalibrationError

__all__ = ["procrustes_rotation", "relative_fit"]


def procrustes_rotation(b, b_ref, weights=None):
    """The rotation R minimising ``sum_k w_k |b_ref,k - R b_k|^2`` (det R = +1).

    Parameters
    ----------
    b, b_ref : ndarray (N, 3)
    weights : ndarray (N,), optional

    Returns
    -------
    ndarray (3, 3)
    """
    b = np.asarray(b, float)
    b_ref = np.asarray(b_ref, float)
    w = np.ones(len(b)) if weights is None else np.asarray(weights, float)
    H = (b * w[:, None]).T @ b_ref
    u, _, vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def relative_fit(x, b_ref, weights=None, where="sensor"):
    """Map a sensor's raw readings onto the calibrated reference: ``b_ref = M (x - O)``.

    A linear least-squares problem wherever the field directions span three
    dimensions.

    Returns
    -------
    offset : ndarray (3,)
    matrix : ndarray (3, 3)
    """
    x = np.asarray(x, float)
    w = np.ones(len(x)) if weights is None else np.asarray(weights, float)
    sw = np.sqrt(w)[:, None]
    c = x.mean(axis=0)
    D = np.hstack([x - c, np.ones((len(x), 1))]) * sw
    coef, _, rank, _ = np.linalg.lstsq(D, b_ref * sw, rcond=None)
    if rank < 4:
        raise CalibrationError(f"{where}: the field directions do not span three dimensions; "
                               "the relative calibration is undetermined (coverage)")
    M = coef[:3].T
    t = coef[3]
    return c - np.linalg.solve(M, t), M
