"""The seed paper's two-stage least-squares calibration of an array.

:func:`calibrate_ls` fits each sensor's ellipsoid (offset and upper-triangular
matrix), then rotates every sensor onto the reference by orthogonal Procrustes.
:func:`residuals` and :func:`coverage_warnings` are the checks every method
reports. Pure functions of arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bayescal.calib.coverage import coverage_report, unit
from bayescal.calib.ellipsoid import fit_ellipsoid
from bayescal.calib.misalignment import procrustes_rotation
from bayescal.calib.tensor import tensor_rms

__all__ = ["LSResult", "calibrate_ls", "coverage_warnings", "residuals"]


@dataclass
class LSResult:
    """Point estimates of the two-stage method, arrays over sensors."""

    offsets: np.ndarray   # (S, 3)
    uppers: np.ndarray    # (S, 3, 3)
    matrices: np.ndarray  # (S, 3, 3)
    noise: np.ndarray     # (S,)


def calibrate_ls(readings, F, ref_index=0, names=None, loss="linear"):
    """The seed paper's two-stage least-squares calibration.

    Parameters
    ----------
    readings : ndarray (N, S, 3)
        Raw readings, nT.
    F : ndarray (N,) or float
        Total field per epoch.
    ref_index : int
        The reference sensor (its frame is the output frame).
    names : list of str, optional
        For messages.
    loss : str
        ``"linear"`` or a robust loss of scipy's least_squares (``"soft_l1"``).

    Returns
    -------
    LSResult
    """
    x = np.asarray(readings, float)
    S = x.shape[1]
    names = names or [f"sensor {i + 1}" for i in range(S)]
    F = np.broadcast_to(np.asarray(F, float), (x.shape[0],))
    fits = []
    for i in range(S):
        f0 = fit_ellipsoid(x[:, i], F, where=names[i])
        if loss != "linear":
            f0 = fit_ellipsoid(x[:, i], F, where=names[i], loss=loss,
                               f_scale=3.0 * max(f0.noise, 1e-6 * float(np.mean(F))))
        fits.append(f0)
    offsets = np.array([f.offset for f in fits])
    uppers = np.array([f.upper for f in fits])
    b = np.einsum("sij,nsj->nsi", uppers, x - offsets[None])
    keep = np.ones((x.shape[0], S), bool)
    if loss != "linear":  # the rotation stage is robust too: without the rejected epochs
        r = np.abs(np.linalg.norm(b, axis=2) - F[:, None])
        keep = r <= 5.0 * np.maximum([f.noise for f in fits], 1e-9)[None]
    matrices = uppers.copy()
    for i in range(S):
        if i != ref_index:
            w = (keep[:, i] & keep[:, ref_index]).astype(float)
            matrices[i] = procrustes_rotation(b[:, i], b[:, ref_index], weights=w) @ uppers[i]
    return LSResult(offsets, uppers, matrices, np.array([f.noise for f in fits]))


def residuals(readings, offsets, matrices, F, positions=None, tensor_op=None):
    """Total-field and uniform-field tensor residuals, raw and calibrated.

    Returns
    -------
    dict
        ``tmi_rms_nT`` {``raw``, ``calibrated``} per sensor index and, when the
        geometry allows it, ``tensor_rms_nT_per_m`` {``raw``, ``calibrated``}.
    """
    x = np.asarray(readings, float)
    F = np.broadcast_to(np.asarray(F, float), (x.shape[0],))
    b = np.einsum("sij,nsj->nsi", matrices, x - offsets[None])
    raw = np.sqrt(np.mean((np.linalg.norm(x, axis=2) - F[:, None]) ** 2, axis=0))
    cal = np.sqrt(np.mean((np.linalg.norm(b, axis=2) - F[:, None]) ** 2, axis=0))
    out = {"tmi_rms_nT": {"raw": raw, "calibrated": cal}}
    if tensor_op is not None:
        out["tensor_rms_nT_per_m"] = {"raw": tensor_rms(tensor_op(x)),
                                      "calibrated": tensor_rms(tensor_op(b))}
    return out


def coverage_warnings(readings, offsets, uppers, names, F=None):
    """Per-sensor coverage diagnostics and the warnings they call for.

    With ``F`` (the total field, nT), the raw readings' turn
    (:func:`bayescal.calib.sanity.rotation_spread`) is part of the verdict: an
    ellipsoid fitted to readings that hardly turned fits their noise, and its
    directions alone would look like a full sphere.
    """
    from bayescal.calib.sanity import rotation_spread

    reports, warns = {}, []
    turn = None
    if F is not None:
        turn = rotation_spread(readings, float(np.median(np.asarray(F, float))))
    for i, s in enumerate(names):
        u = unit(np.einsum("ij,nj->ni", uppers[i], readings[:, i] - offsets[i]))
        rep = coverage_report(u, None if turn is None else turn[i],
                              unit(readings[:, i]))
        reports[s] = rep
        if not rep["adequate"]:
            warns.append(
                f"coverage: sensor {s} saw {100 * rep['fraction']:.0f} % of the sphere of field "
                f"directions; poorly determined: {', '.join(rep['poorly_determined'])}"
                + (f"; missing directions: {' '.join(rep['missing_directions'][:6])}"
                   if rep["missing_directions"] else "")
            )
    return reports, warns
