"""The gradient tensor from calibrated fields (method.md section 4, paper eq. 2).

For the planar cross the paper's finite differences, symmetrised and made
traceless; for any other geometry of >= 4 sensors not on one line, the least
squares fit of ``B(r) = B0 + G (r - r0)`` with G symmetric and traceless.
All functions work on whole recordings at once: fields (N, S, 3) -> G (N, 3, 3).
"""

from __future__ import annotations

import numpy as np

from bayescal.errors import InputError

__all__ = [
    "TENSOR_COLUMNS",
    "TensorOperator",
    "cross_layout",
    "six_elements",
    "tensor_columns",
    "tensor_operator",
    "tensor_operator_or_none",
    "tensor_rms",
]

TENSOR_COLUMNS = ("G_xx", "G_xy", "G_xz", "G_yy", "G_yz", "G_zz")
_COL_IJ = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]


def cross_layout(positions, rtol=1e-6):
    """Indices (+x, +y, -x, -y) and half-baseline d if the positions are the paper's cross.

    Returns None for any other geometry.
    """
    p = np.asarray(positions, float)
    if p.shape != (4, 3):
        return None
    c = p.mean(axis=0)
    q = p - c
    d = np.max(np.abs(q))
    if d == 0:
        return None
    tol = rtol * d + 1e-12
    want = {"+x": np.array([d, 0, 0]), "+y": np.array([0, d, 0]),
            "-x": np.array([-d, 0, 0]), "-y": np.array([0, -d, 0])}
    idx = []
    for v in want.values():
        hit = np.flatnonzero(np.all(np.abs(q - v) <= tol, axis=1))
        if hit.size != 1:
            return None
        idx.append(int(hit[0]))
    return tuple(idx), float(d)


class TensorOperator:
    """A linear map from the stacked fields of one epoch (3S,) to the 5 tensor unknowns.

    Attributes
    ----------
    matrix : ndarray (5, 3S)
        Rows give G_xx, G_xy, G_xz, G_yy, G_yz; G_zz = -(G_xx + G_yy).
    method : str
        ``"cross"`` (paper eq. 2) or ``"lsq"``.
    """

    def __init__(self, matrix, method):
        self.matrix = np.asarray(matrix, float)
        self.method = method

    def __call__(self, fields):
        """Tensor (..., 3, 3) of fields (..., S, 3)."""
        f = np.asarray(fields, float)
        g5 = f.reshape((*f.shape[:-2], -1)) @ self.matrix.T
        return _full(g5)

    @property
    def matrix6(self):
        """The map (6, 3S) to the six elements of :data:`TENSOR_COLUMNS`."""
        return six_elements(self.matrix.T).T

    def noise_sd(self, noise):
        """Per-element sd (..., 6) of the tensor from white noise of sd ``noise`` (..., S)."""
        var_in = np.repeat(np.asarray(noise, float) ** 2, 3, axis=-1)
        return np.sqrt(var_in @ (self.matrix6**2).T)

    def noise_floor(self, noise):
        """RMS over the six elements of :meth:`noise_sd` (the uniform-field tensor floor)."""
        return np.sqrt(np.mean(self.noise_sd(noise) ** 2, axis=-1))


def six_elements(g5):
    """The six elements (..., 6) of :data:`TENSOR_COLUMNS` from the five unknowns (..., 5)."""
    g5 = np.asarray(g5, float)
    return np.concatenate([g5, -(g5[..., :1] + g5[..., 3:4])], axis=-1)


def _full(g5):
    gxx, gxy, gxz, gyy, gyz = np.moveaxis(g5, -1, 0)
    gzz = -(gxx + gyy)
    return np.stack([np.stack([gxx, gxy, gxz], -1), np.stack([gxy, gyy, gyz], -1),
                     np.stack([gxz, gyz, gzz], -1)], -2)


def tensor_operator(positions, method="auto"):
    """The tensor operator of an array geometry.

    Parameters
    ----------
    positions : ndarray (S, 3)
        Sensor positions (m).
    method : {"auto", "cross", "lsq"}
        ``auto`` uses the paper's formula for the planar cross, least squares otherwise.

    Raises
    ------
    InputError
        When the geometry cannot give a tensor (fewer than 4 sensors, or all on one line).
    """
    p = np.asarray(positions, float)
    S = len(p)
    if S < 4:
        raise InputError(f"the gradient tensor needs at least 4 sensors, the array has {S}")
    cross = cross_layout(p)
    if method == "cross" and cross is None:
        raise InputError("the sensors are not the paper's planar cross; use method 'lsq'")
    if cross is not None and method in ("auto", "cross"):
        (px, py, mx, my), d = cross
        m = np.zeros((5, S, 3))
        m[0, px, 0], m[0, mx, 0] = 1, -1                 # G_xx = (B1x - B3x) / 2d
        m[1, py, 0], m[1, my, 0] = 0.5, -0.5             # G_xy: mean of (B2x - B4x)/2d
        m[1, px, 1], m[1, mx, 1] = 0.5, -0.5             #       and (B1y - B3y)/2d
        m[2, px, 2], m[2, mx, 2] = 1, -1                 # G_xz = (B1z - B3z) / 2d
        m[3, py, 1], m[3, my, 1] = 1, -1                 # G_yy = (B2y - B4y) / 2d
        m[4, py, 2], m[4, my, 2] = 1, -1                 # G_yz = (B2z - B4z) / 2d
        return TensorOperator(m.reshape(5, -1) / (2 * d), "cross")
    r = p - p.mean(axis=0)
    A = np.zeros((S, 3, 8))
    for s in range(S):
        A[s, :, :3] = np.eye(3)
        dx, dy, dz = r[s]
        A[s, 0, 3:] = [dx, dy, dz, 0, 0]          # B_x: G_xx dx + G_xy dy + G_xz dz
        A[s, 1, 3:] = [0, dx, 0, dy, dz]          # B_y: G_xy dx + G_yy dy + G_yz dz
        A[s, 2, 3:] = [-dz, 0, dx, -dz, dy]       # B_z: G_xz dx + G_yz dy - (G_xx+G_yy) dz
    A = A.reshape(3 * S, 8)
    if np.linalg.matrix_rank(A, tol=1e-9 * np.abs(A).max()) < 8:
        raise InputError("the gradient tensor needs at least 4 sensors not all on one line")
    return TensorOperator(np.linalg.pinv(A)[3:], "lsq")


def tensor_operator_or_none(positions):
    """:func:`tensor_operator`, or ``(None, reason)`` when the geometry gives no tensor.

    Returns
    -------
    op : TensorOperator or None
    reason : str or None
        Why there is no tensor.
    """
    try:
        return tensor_operator(positions), None
    except InputError as exc:
        return None, str(exc)


def tensor_columns(G):
    """The six independent elements of tensors (N, 3, 3) as a dict of columns."""
    return {c: G[..., i, j] for c, (i, j) in zip(TENSOR_COLUMNS, _COL_IJ, strict=True)}


def tensor_rms(G):
    """RMS over epochs and the six independent elements (nT/m)."""
    G = np.asarray(G, float)
    return float(np.sqrt(np.mean(np.stack(list(tensor_columns(G).values())) ** 2)))
