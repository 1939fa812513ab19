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
    """Write a :class:`Calibration` as ``bayescal-calibration/1`` JSON.

    Floats are written exactly (``repr``), NaN as ``null``; the file is
    written to ``PATH.tmp`` and renamed, so it is never half written.
    """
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
    path = os.fspath(path)
    tmp = f"{path}.tmp"
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1, allow_nan=False)
            fh.write("\n")
        os.replace(tmp, path)
    except OSError as exc:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise InputError(f"cannot write: {exc.strerror or exc}", path) from None


_KNOWN_TOP = {"format", "array", "reference", "field_total_nT", "sensors", "residuals",
              "diagnostics", "warnings"}


def _arr(v, shape, what, path):
    """``v`` as a float array of ``shape`` (``None`` entries become NaN)."""
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{what} is not numeric: {str(v)[:60]}", path) from None
    if shape is not None and a.shape != shape:
        raise InputError(f"{what} has shape {a.shape}, expected {shape}", path)
    return a


def _summary(d, shape, what, path):
    """A ``{"mean", "sd", "hdi90"}`` summary read back as arrays (or None)."""
    if not isinstance(d, dict):
        raise InputError(f"{what} must be an object with mean, sd and hdi90", path)
    out = {}
    for k, shp in (("mean", shape), ("sd", shape), ("hdi90", None if shape is None
                                                     else (*shape, 2))):
        v = d.get(k)
        out[k] = None if v is None else _arr(v, shp, f"{what} {k}", path)
    return out


_SHAPES = {"offset_nT": (3,), "matrix": (3, 3), "scale": (3,), "nonorthogonality_deg": (3,),
           "misalignment_deg": (3,), "noise_nT": ()}


def read_calibration(path):
    """Read a calibration JSON (a file, or a calibrate output folder).

    Returns
    -------
    Calibration
        Unknown top-level keys are kept in ``extra``, so writing it back
        gives the same document.

    Raises
    ------
    InputError
        When the file is missing, not JSON (with its line and column), not
        ``bayescal-calibration/1``, or a quantity has the wrong shape.
    """
    from .recording import read_text

    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "calibration.json")
        if not os.path.exists(path):
            raise InputError("the folder has no calibration.json (is it a calibrate output "
                             "folder?)", os.path.dirname(path))
    text = read_text(path, "a calibration JSON file")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON: {exc.msg}", path, exc.lineno, exc.colno) from None
    except RecursionError:
        raise InputError("not valid JSON: nested too deeply", path) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else None
        raise InputError(f"not a calibration file: format is {got!r}, expected {FORMAT!r}", path)
    sensors = doc.get("sensors")
    if not isinstance(sensors, dict) or not sensors:
        raise InputError("calibration file has no sensors", path)
    names = list(sensors)
    quant = {}
    for s in names:
        entry = sensors[s]
        if not isinstance(entry, dict):
            raise InputError(f"sensor {s!r} must be an object", path)
        for q in ("offset_nT", "matrix"):
            if q not in entry:
                raise InputError(f"sensor {s!r} lacks {q}", path)
        quant[s] = {q: _summary(entry[q], _SHAPES[q], f"sensor {s!r} {q}", path)
                    for q in QUANTITIES if q in entry}
        for q in ("offset_nT", "matrix"):
            if quant[s][q]["mean"] is None or not np.isfinite(quant[s][q]["mean"]).all():
                raise InputError(f"sensor {s!r} {q} mean must be finite numbers", path)
    offsets = np.array([quant[s]["offset_nT"]["mean"] for s in names])
    matrices = np.array([quant[s]["matrix"]["mean"] for s in names])
    positions = np.array([_arr(sensors[s].get("position_m", [0, 0, 0]), (3,),
                               f"sensor {s!r} position_m", path) for s in names])
    reference = doc.get("reference")
    if reference not in names:
        raise InputError(f"reference {reference!r} is not one of the sensors "
                         f"({', '.join(names)})", path)
    ft = doc.get("field_total_nT") or {}
    ft = _summary(ft, (), "field_total_nT", path)
    for key in ("residuals", "diagnostics"):
        if not isinstance(doc.get(key, {}), dict):
            raise InputError(f"{key} must be an object", path)
    warns = doc.get("warnings", [])
    if not isinstance(warns, list):
        raise InputError("warnings must be a list of strings", path)
    return Calibration(array=str(doc.get("array", "")), reference=reference, names=names,
                       positions=positions, offsets=offsets, matrices=matrices, field_total=ft,
                       sensors=quant, residuals=doc.get("residuals", {}),
                       diagnostics=doc.get("diagnostics", {}), warnings=[str(w) for w in warns],
                       path=path, extra={k: v for k, v in doc.items() if k not in _KNOWN_TOP})
