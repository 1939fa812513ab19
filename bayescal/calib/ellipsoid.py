"""Stage 1 of the seed paper: the per-sensor ellipsoid fit (method.md section 2).

An ellipsoid-specific algebraic fit (Li and Griffiths, 2004) on normalised data
gives the offset O and the quadric A = U^T U with ``(x - O)^T A (x - O) = F^2``;
U is its upper-triangular Cholesky factor. A Gauss-Newton refinement of the
geometric residual ``|U (x - O)| - F`` then removes the algebraic fit's bias
and accepts a per-epoch reference field F_k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg, optimize

from bayescal.errors import CalibrationError

__all__ = ["EllipsoidFit", "algebraic_ellipsoid", "fit_ellipsoid", "scalar_residual"]

_IU = np.triu_indices(3)


@dataclass
class EllipsoidFit:
    """One sensor's scalar calibration.

    Attributes
    ----------
    offset : ndarray (3,)
        O, nT.
    upper : ndarray (3, 3)
        U, upper triangular with a positive diagonal.
    noise : float
        Robust sd of the residual ``|U (x - O)| - F`` (nT).
    rms : float
        RMS of that residual (nT).
    """

    offset: np.ndarray
    upper: np.ndarray
    noise: float
    rms: float


def scalar_residual(x, offset, upper, F):
    """``|U (x - O)| - F`` for readings x (N, 3)."""
    return np.linalg.norm((np.asarray(x) - offset) @ np.asarray(upper).T, axis=1) - F


def algebraic_ellipsoid(x, F, where="sensor"):
    """Ellipsoid-specific algebraic fit of readings x (N, 3) on normalised data.

    Returns
    -------
    offset : ndarray (3,)
    A : ndarray (3, 3)
        Positive definite, ``(x - O)^T A (x - O) = F^2`` on the ellipsoid.

    Raises
    ------
    CalibrationError
        When the data cannot define an ellipsoid.
    """
    x = np.asarray(x, float)
    if len(x) < 10:
        raise CalibrationError(f"{where}: {len(x)} epochs cannot define an ellipsoid "
                               "(>= 10 needed)")
    c = x.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((x - c) ** 2, axis=1)))
    if not s > 0:
        raise CalibrationError(f"{where}: the readings do not vary; rotate the array")
    z = (x - c) / s
    X, Y, Z = z.T
    D = np.column_stack([X * X, Y * Y, Z * Z, 2 * Y * Z, 2 * X * Z, 2 * X * Y,
                         2 * X, 2 * Y, 2 * Z, np.ones_like(X)])
    S = D.T @ D
    S11, S12, S22 = S[:6, :6], S[:6, 6:], S[6:, 6:]
    k = 4.0
    C1 = np.zeros((6, 6))
    C1[:3, :3] = k / 2 - 1
    np.fill_diagonal(C1[:3, :3], -1.0)
    C1[3:, 3:] = -k * np.eye(3) / 4.0
    try:
        T = np.linalg.solve(S22, S12.T)
        Mred = np.linalg.solve(C1, S11 - S12 @ T)
    except np.linalg.LinAlgError:
        raise CalibrationError(f"{where}: the readings cannot define an ellipsoid "
                               "(degenerate coverage: rotate through more attitudes)") from None
    w, v = np.linalg.eig(Mred)
    w, v = w.real, v.real
    # the ellipsoid's eigenvalue is the one positive one; on noise-free readings it is zero to
    # rounding, which can fall either side of zero
    pos = np.flatnonzero(w > -1e-10 * np.max(np.abs(w)))
    if pos.size == 0:
        raise CalibrationError(f"{where}: no ellipsoid fits the readings (coverage too poor)")
    v1 = v[:, pos[np.argmax(w[pos])]]
    v2 = -T @ v1
    a, b, cc, f, g, h = v1
    A = np.array([[a, h, g], [h, b, f], [g, f, cc]])
    bv, d = v2[:3], v2[3]
    if np.trace(A) < 0:
        A, bv, d = -A, -bv, -d
    try:
        o = -np.linalg.solve(A, bv)
    except np.linalg.LinAlgError:
        raise CalibrationError(f"{where}: the fitted quadric is singular "
                               "(coverage too poor)") from None
    gamma = o @ A @ o - d
    An = A / gamma
    if not (gamma > 0 and np.all(np.linalg.eigvalsh(An) > 0)):
        raise CalibrationError(f"{where}: the best quadric is not an ellipsoid (coverage too poor "
                               "or the field is not uniform)")
    F2 = float(np.mean(np.asarray(F, float) ** 2))
    return c + s * o, An * F2 / s**2


def _pack(offset, upper):
    return np.concatenate([offset, upper[_IU]])


def _unpack(p):
    U = np.zeros((3, 3))
    U[_IU] = p[3:]
    return p[:3], U


def fit_ellipsoid(x, F, where="sensor", refine=True, loss="linear", f_scale=1.0):
    """Fit one sensor's offset and upper-triangular correction.

    Parameters
    ----------
    x : ndarray (N, 3)
        Raw readings, nT.
    F : float or ndarray (N,)
        Total field (site value, or the reference magnetometer per epoch).
    where : str
        Names the sensor in error messages.
    refine : bool
        Refine the algebraic fit by least squares on ``|U (x - O)| - F``.
    loss, f_scale
        Passed to :func:`scipy.optimize.least_squares` (``"soft_l1"`` for a robust fit).

    Returns
    -------
    EllipsoidFit
    """
    x = np.asarray(x, float)
    F = np.broadcast_to(np.asarray(F, float), (len(x),))
    O, A = algebraic_ellipsoid(x, F, where)
    try:
        U = linalg.cholesky(A, lower=False)
    except linalg.LinAlgError:
        raise CalibrationError(f"{where}: the fitted quadric is not positive definite") from None
    if refine:
        def fun(p):
            o, u = _unpack(p)
            return scalar_residual(x, o, u, F)

        def jac(p):
            o, u = _unpack(p)
            d = x - o
            b = d @ u.T
            n = b / np.linalg.norm(b, axis=1, keepdims=True)
            jo = -n @ u
            ju = np.column_stack([n[:, i] * d[:, j] for i, j in zip(*_IU, strict=True)])
            return np.hstack([jo, ju])

        sol = optimize.least_squares(fun, _pack(O, U), jac=jac, method="lm" if loss == "linear"
                                     else "trf", loss=loss, f_scale=f_scale, x_scale="jac")
        O, U = _unpack(sol.x)
    d = np.sign(np.diag(U))
    U = U * d[:, None]
    if np.any(np.diag(U) <= 0):
        raise CalibrationError(f"{where}: the fitted correction is singular")
    r = scalar_residual(x, O, U, F)
    mad = 1.4826 * np.median(np.abs(r - np.median(r)))
    return EllipsoidFit(offset=O, upper=U, noise=float(mad), rms=float(np.sqrt(np.mean(r**2))))
