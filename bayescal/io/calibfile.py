"""The calibration JSON file (``bayescal-calibration/1``, interfaces.md 5).

:func:`write_calibration` and :func:`read_calibration` are the one home of the
format; the in-memory result is :class:`bayescal.calib.result.Calibration`.
"""

from __future__ import annotations

import json
import os

import numpy as np

from bayescal.calib.result import QUANTITIES, Calibration
from bayescal.errors import InputError
from bayescal.io.outdir import atomic_write_text, settle

__all__ = ["FORMAT", "read_calibration", "write_calibration"]

FORMAT = "bayescal-calibration/1"
#: A matrix whose smallest singular value is below this fraction of its largest is refused.
MIN_CONDITION = 1e-6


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
    written under a temporary name and renamed (:func:`bayescal.io.outdir.atomic_path`),
    so it is never half written.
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
    text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
    atomic_write_text(path, text)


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
        ``bayescal-calibration/1`` (an unknown version is named), a quantity
        has the wrong shape, or a matrix is zero or singular.
    """
    from bayescal.io.recording import read_text

    path = os.fspath(path)
    settle(path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path)))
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
        if isinstance(got, str) and got.startswith("bayescal-calibration/"):
            raise InputError(f"calibration format version {got.split('/', 1)[1]!r} is not known "
                             f"to this bayescal (it reads {FORMAT!r}); upgrade bayescal", path)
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
    diag = doc.get("diagnostics")
    point = diag.get("point_estimate") if isinstance(diag, dict) else None
    if isinstance(point, dict) and "offset_nT" in point:
        # the point calibration is a posterior draw, not the mean (bayescal/calib/point.py)
        where = "diagnostics.point_estimate"
        po, pm = point.get("offset_nT"), point.get("matrix")
        if not (isinstance(po, dict) and isinstance(pm, dict)
                and set(po) == set(names) and set(pm) == set(names)):
            raise InputError(f"{where} must give offset_nT and matrix for every sensor", path)
        offsets = np.array([_arr(po[s], (3,), f"{where}.offset_nT.{s}", path) for s in names])
        matrices = np.array([_arr(pm[s], (3, 3), f"{where}.matrix.{s}", path) for s in names])
        if not (np.isfinite(offsets).all() and np.isfinite(matrices).all()):
            raise InputError(f"{where} offsets and matrices must be finite numbers", path)
    for s, m in zip(names, matrices, strict=True):
        sv = np.linalg.svd(m, compute_uv=False)
        if not sv[0] > 0 or sv[-1] < MIN_CONDITION * sv[0]:
            kind = "zero" if not sv[0] > 0 else "singular"
            raise InputError(f"sensor {s!r} matrix mean is {kind}"
                             f" (singular values {', '.join(f'{v:.3g}' for v in sv)}): not a "
                             "correction a sensor can have", path)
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
