"""Units and field sanity: whether the recording's field magnitude agrees with the array's field.

The least-squares ellipsoid fit of a sensor maps its readings onto a sphere of
radius F (the site field or ``F_ref``) with an upper-triangular ``U``; the
overall scale it needed, ``g = det(U)^(1/3)``, is 1 for a sensor that reads in
nT with no scale error. The sensor's prior allows ``|g - 1|`` of about its
``scale_sd``; the site field its relative sd. When ``|ln g|`` is beyond
:data:`Z_WARN` times both together, the recording and the array disagree, and
the likely cause is named from the factor: a power of ten is a unit (gauss,
uT, mT, tesla read as nT), a power of two a gain or range setting of the
scale per count, anything else the site field or the scale per count.

A factor beyond :data:`ARBITRARY` is no sensor's scale error: the recording is
taken to be in arbitrary units and is calibrated to the site field (the factor
is folded into the correction matrices, :func:`fold_scale`). Pure functions.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ARBITRARY", "Z_WARN", "field_sanity", "fold_scale", "likely_cause"]

Z_WARN = 5.0          #: disagreement (in combined sds of ln g) that gets a ``units`` warning
ARBITRARY = 1.5       #: a factor beyond this (or below 1/ARBITRARY): arbitrary units
_UNITS = {1e3: "uT", 1e5: "gauss", 1e6: "mT", 1e9: "tesla", 1e-3: "pT"}


def likely_cause(g, f_source):
    """The likely cause of an overall scale ``g`` (nT per recorded unit), in words."""
    for k, name in _UNITS.items():
        if abs(math.log(g / k)) < math.log(1.15):
            return (f"units: the readings look like {name}, not nT (a factor {k:g}); convert "
                    f"them with --unit {name}")
    for p in (2, 4, 8, 16, 0.5, 0.25, 0.125, 1 / 16):
        if abs(math.log(g / p)) < math.log(1.1):
            return (f"scale per count: a factor {p:g}, as a gain or range setting gives (the "
                    "QMC5883L's 2 G and 8 G ranges differ by 4); check --counts-per-gauss")
    if f_source == "F_ref":
        return ("the scale per count or the sensor's scale factor (beyond its prior), or the "
                "F_ref column's unit")
    return ("a wrong site field ([field] total_nT, --field-nT or the IGRF place and date), or "
            "the scale per count (counts per gauss)")


def field_sanity(uppers, F, field_sd, f_source, scale_sds, names, adequate=None, raw=None,
                 offset_sds=None):
    """Compare each sensor's field magnitude with the array's field.

    Parameters
    ----------
    uppers : ndarray (S, 3, 3)
        The least-squares fit's upper-triangular matrices (readings -> nT).
    F : float
        The (mean) total field the fit used (nT).
    field_sd : float or None
        Its sd (nT); 0 or None for ``F_ref``.
    f_source : str
        ``"F_ref"``, ``"value"`` or ``"IGRF"``.
    scale_sds : sequence of float (S,)
        Each sensor's prior sd of its scale factors.
    names : list of str
    adequate : sequence of bool (S,), optional
        Whether each sensor's attitudes cover the sphere well enough for its
        ellipsoid fit; where not, the fit's ``g`` can be anything, and the
        median raw magnitude ``raw[i]`` is used instead (``g = F / raw``, its
        tolerance widened by the offsets the prior allows, ``offset_sds``).
    raw : sequence of float (S,), optional
    offset_sds : sequence of float (S,), optional

    Returns
    -------
    report : dict
        Per sensor ``factor`` (g), ``recording_field`` (F / g, in the recording's
        unit), ``z`` (disagreement in sds), ``agrees`` (bool), ``cause``; and
        ``arbitrary_factor`` (the common g when every sensor is beyond
        :data:`ARBITRARY`, else None).
    warnings : list of str
    """
    rel_f = (float(field_sd) / float(F)) if field_sd else 0.0
    rep, warns, gs = {"sensors": {}}, [], []
    for i, s in enumerate(names):
        d = float(np.prod(np.diag(uppers[i])))
        g = abs(d) ** (1.0 / 3.0) if np.isfinite(d) and d != 0 else float("nan")
        tol = math.sqrt((scale_sds[i] / math.sqrt(3.0)) ** 2 + rel_f**2)
        how = "ellipsoid fit"
        if adequate is not None and not adequate[i] and raw is not None:
            g = float(F) / float(raw[i]) if raw[i] > 0 else float("nan")
            off = 3.0 * float(offset_sds[i]) / float(F) if offset_sds is not None else 0.0
            tol = math.sqrt(tol**2 + off**2)
            how = "median raw magnitude (the attitudes do not determine the ellipsoid)"
        z = abs(math.log(g)) / tol if np.isfinite(g) and g > 0 else float("nan")
        agrees = not (np.isfinite(z) and z > Z_WARN)
        one = {"factor": g, "recording_field": float(F) / g if g else float("nan"),
               "z": z, "agrees": bool(agrees), "cause": None, "from": how}
        if not agrees:
            one["cause"] = likely_cause(g, f_source)
            src = {"F_ref": "the F_ref column"}.get(f_source, f"the site field ({f_source})")
            warns.append(
                f"units: sensor {s}: the recording's field magnitude is {float(F) / g:.5g} "
                f"(in its own unit) where {src} is {float(F):.5g} nT "
                + (f"+- {float(field_sd):.3g} " if field_sd else "")
                + f"(a factor {g:.4g}, {z:.0f} sds beyond what the sensor's scale prior and "
                f"the field allow); likely cause: {one['cause']}")
        rep["sensors"][s] = one
        gs.append(g)
    if len(warns) > 1:  # one line for the array: the sensors' factors side by side
        bad = [s for s in names if not rep["sensors"][s]["agrees"]]
        facs = ", ".join(f"{s} {rep['sensors'][s]['factor']:.4g}" for s in bad)
        causes = sorted({rep["sensors"][s]["cause"] for s in bad})
        warns = [f"units: {len(bad)} sensors' field magnitudes disagree with the field "
                 f"({float(F):.5g} nT) beyond their scale priors, by factors {facs}; likely "
                 f"cause: {'; or '.join(causes)}"]
    gs = np.asarray(gs, float)
    arbitrary = bool(np.all(np.isfinite(gs)) and np.all((gs > ARBITRARY) | (gs < 1 / ARBITRARY))
                     and (adequate is None or all(adequate)))
    rep["arbitrary_factor"] = float(np.exp(np.mean(np.log(gs)))) if arbitrary else None
    return rep, warns


def fold_scale(offsets, matrices, g):
    """A calibration of readings scaled by ``g`` as a calibration of the raw readings.

    ``B = M (g x - O) = (g M) (x - O / g)``: offsets divide by g, matrices
    multiply by it (and the scale factors ``k``, from ``U^-1``, divide by it).
    """
    return np.asarray(offsets, float) / g, np.asarray(matrices, float) * g
