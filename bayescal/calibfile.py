"""Calibration results and their JSON file (``bayescal-calibration/1``, interfaces.md 5).

A :class:`Calibration` holds, per sensor, the offset O_i and the correction
matrix M_i (``B = M_i (x - O_i)``, in the reference sensor's frame) as point
estimates, and for each reported quantity its mean, sd and 90 % HDI (sd and
HDI are ``None`` for ``--method ls``). Posterior draws, when there are any,
live beside it in ``posterior.nc`` (see :mod:`bayescal.posterior_io`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .geometry import rotation_vector_deg, scale_nonorth, split_rotation_upper

__all__ = [
    "FORMAT",
    "Calibration",
    "derived_quantities",
    "point_summary",
    "read_calibration",
    "write_calibration",
]

FORMAT = "bayescal-calibration/1"
QUANTITIES = ("offset_nT", "matrix", "scale", "nonorthogonality_deg", "misalignment_deg",
              "noise_nT")


def derived_quantities(matrices):
    """Scale, non-orthogonality (deg) and misalignment (deg) of correction matrices.

    Parameters
    ----------
    matrices : ndarray, shape (..., S, 3, 3)

    Returns
    -------
    dict
        ``scale`` (..., S, 3), ``nonorthogonality_deg`` (..., S, 3) as psi,
        theta, phi, and ``misalignment_deg`` (..., S, 3), the rotation vector of R_i.
    """
    R, U = split_rotation_upper(matrices)
    k, ang = scale_nonorth(U)
    return {"scale": k, "nonorthogonality_deg": ang, "misalignment_deg": rotation_vector_deg(R)}


def point_summary(value):
    """A summary with a mean only (``sd`` and ``hdi90`` null), as ``--method ls`` gives."""
    return {"mean": np.asarray(value, float), "sd": None, "hdi90": None}


@dataclass
class Calibration:
    """A calibration of an array.

    Attributes
    ----------
    array : str
    reference : str
    names : list of str
    positions : ndarray, shape (S, 3)
        Sensor positions (m), needed for the tensor.
    offsets : ndarray, shape (S, 3)
        Point estimate (posterior mean) of each O_i, nT.
    matrices : ndarray, shape (S, 3, 3)
        Point estimate of each M_i.
    field_total : dict
        Summary of the site's total field (``mean``, ``sd``, ``hdi90``).
    sensors : dict of str to dict
        Per sensor, a summary dict per quantity of :data:`QUANTITIES`.
    residuals : dict
    diagnostics : dict
    warnings : list of str
    path : str or None
    """

    array: str
    reference: str
    names: list
    positions: np.ndarray
    offsets: np.ndarray
    matrices: np.ndarray
    field_total: dict
    sensors: dict
    residuals: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    path: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def method(self):
        """``"bayes"`` or ``"ls"`` (or ``"truth"`` for a simulator's truth)."""
        return self.diagnostics.get("method", "ls")

    @property
    def converged(self):
        """False only when a posterior was sampled and did not converge."""
        return bool(self.diagnostics.get("converged", True))

    @property
    def noise(self):
        """Point estimate of each sensor's noise sd (nT), shape (S,); NaN if unknown."""
        out = []
        for s in self.names:
            m = self.sensors[s].get("noise_nT", {}).get("mean")
            out.append(np.nan if m is None else float(m))
        return np.array(out)

    def correct(self, readings):
        """Calibrated fields ``M_i (x - O_i)`` of raw readings (N, S, 3)."""
        x = np.asarray(readings, float) - self.offsets[None]
        return np.einsum("sij,nsj->nsi", self.matrices, x)

    @classmethod
    def from_point(cls, array, reference, names, positions, offsets, matrices, field_total,
                   noise=None, **kw):
        """A calibration from point estimates only (sd and HDI null)."""
        offsets = np.asarray(offsets, float)
        matrices = np.asarray(matrices, float)
        der = derived_quantities(matrices)
        sensors = {}
        for i, s in enumerate(names):
            q = {"offset_nT": point_summary(offsets[i]), "matrix": point_summary(matrices[i])}
            for key, v in der.items():
                q[key] = point_summary(v[i])
            q["noise_nT"] = point_summary(np.nan if noise is None else noise[i])
            sensors[s] = q
        return cls(array=array, reference=reference, names=list(names),
                   positions=np.asarray(positions, float), offsets=offsets, matrices=matrices,
                   field_total=point_summary(field_total), sensors=sensors, **kw)


def _jsonable(v):
    if v is None:
        return None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    a = np.asarray(v)
    if a.dtype.kind in "fc":
        if a.ndim == 0:
            x = float(a)
            return x if np.isfinite(x) else None
        return [_jsonable(x) for x in a]
    if a.dtype.kind in "iu":
        return a.tolist()
    if a.dtype.kind == "b":
        return a.tolist()
    return v


def write_calibration(cal, path):
    """Write a :class:`Calibration` as ``bayescal-calibration/1`` JSON."""
    doc = {
        "format": FORMAT,
        "array": cal.array,
        "reference": cal.reference,
        "field_total_nT": _jsonable(cal.field_total),
        "sensors": {},
        "residuals": _jsonable(cal.residuals),
        "diagnostics": _jsonable(cal.diagnostics),
        "warnings": list(cal.warnings),
    }
    doc.update(_jsonable(cal.extra))
    for i, s in enumerate(cal.names):
        entry = {q: _jsonable(cal.sensors[s][q]) for q in QUANTITIES if q in cal.sensors[s]}
        entry["position_m"] = _jsonable(cal.positions[i])
        doc["sensors"][s] = entry
    tmp = f"{path}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")
    os.replace(tmp, path)


def _arr(v, shape, what, path):
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{what} is not numeric", path) from None
    if a.shape != shape:
        raise InputError(f"{what} has shape {a.shape}, expected {shape}", path)
    return a


def read_calibration(path):
    """Read a calibration JSON (a file, or a calibrate output folder).

    Raises
    ------
    InputError
        When the file is missing, not JSON, or not ``bayescal-calibration/1``.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "calibration.json")
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON: {exc}", path) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else None
        raise InputError(f"not a calibration file: format is {got!r}, expected {FORMAT!r}", path)
    try:
        sensors = doc["sensors"]
        names = list(sensors)
        offsets = np.array([_arr(sensors[s]["offset_nT"]["mean"], (3,), f"{s} offset_nT", path)
                            for s in names])
        matrices = np.array([_arr(sensors[s]["matrix"]["mean"], (3, 3), f"{s} matrix", path)
                             for s in names])
        positions = np.array([_arr(sensors[s].get("position_m", [0, 0, 0]), (3,),
                                   f"{s} position_m", path) for s in names])
        reference = doc["reference"]
    except (KeyError, TypeError) as exc:
        raise InputError(f"calibration file lacks {exc}", path) from None
    if reference not in names:
        raise InputError(f"reference {reference!r} is not one of the sensors", path)
    quant = {}
    for s in names:
        quant[s] = {}
        for q in QUANTITIES:
            if q in sensors[s]:
                d = sensors[s][q]
                quant[s][q] = {k: (None if d.get(k) is None else np.array(d[k], dtype=float))
                               for k in ("mean", "sd", "hdi90")}
    ft = doc.get("field_total_nT") or {}
    ft = {k: (None if ft.get(k) is None else np.array(ft[k], dtype=float))
          for k in ("mean", "sd", "hdi90")}
    return Calibration(array=doc.get("array", ""), reference=reference, names=names,
                       positions=positions, offsets=offsets, matrices=matrices, field_total=ft,
                       sensors=quant, residuals=doc.get("residuals", {}),
                       diagnostics=doc.get("diagnostics", {}), warnings=doc.get("warnings", []),
                       path=path)
