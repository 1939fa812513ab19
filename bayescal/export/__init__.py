"""Export a calibration to the formats that flight stacks and tools read.

A pluggable family, like emcee's moves: each target is an
:class:`~bayescal.export.base.Exporter` subclass in its own module, registered
by name in :data:`FORMATS`; :func:`export_calibration` drives any of them and
measures, on raw readings, how far the target's corrected field is from
bayescal's (:class:`~bayescal.export.base.ExportLoss`).

=========== ======================================== ========== ==========
format      target, formula                          units      holds
=========== ======================================== ========== ==========
ardupilot   ``mat * (raw + COMPASS_OFS)``            milligauss symmetric
px4         ``S * (raw - CAL_MAGn_OFF)``             gauss      symmetric
magcal      MATLAB ``C = (D - b) * A``               uT         full
motioncal   ``invW * (raw - V)``                     uT         symmetric
c-header    ``SOFT_IRON * (raw - HARD_IRON)``        nT         full
ros-yaml    ``scaling * (field - bias)``             T          full
json        ``M * (raw - O)``                        nT         full
=========== ======================================== ========== ==========
"""

from __future__ import annotations

import numpy as np

from bayescal._version import __version__
from bayescal.errors import InputError
from bayescal.export.base import (
    FORMATS,
    ExportResult,
    SensorExport,
    export_loss,
    register,
    sphere_readings,
)

__all__ = ["FORMATS", "MOUNTING_DEG", "export_calibration", "get_exporter", "register"]

MOUNTING_DEG = 10.0  #: a lost rotation beyond this is a mounting orientation, and said so


def _load_all():
    from bayescal.export import (  # noqa: F401  (each module registers itself)
        ardupilot,
        cheader,
        jsonfmt,
        magcal,
        motioncal,
        px4,
        rosyaml,
    )


def get_exporter(name):
    """The exporter registered as ``name``; InputError naming the known ones otherwise."""
    _load_all()
    if name not in FORMATS:
        raise InputError(f"unknown export format {name!r}; known: {', '.join(sorted(FORMATS))}")
    return FORMATS[name]()


def _terms_notes(cal, names, chosen, fmt, raw, t, columns):
    """What the export leaves out of a calibration whose chosen models have terms.

    Every target holds an offset and a matrix only; a sensor whose chosen model
    also corrects nonlinearity, drift, temperature or eddy currents is named,
    and with the recording's readings and times the size of what is left out
    (rms over epochs of ``|M delta|``, nT) is said.
    """
    from bayescal.bayes.choose import chosen_models, term_names
    from bayescal.bayes.surveyterms import survey_terms

    diag = cal.diagnostics or {}
    which = {s: m for s, m in chosen_models(diag, names).items()
             if term_names(m) and s in chosen}
    if not which:
        return []
    size = {}
    if raw is not None and t is not None:
        terms = survey_terms(diag, names, list(columns or {}))
        if terms is not None and terms.sensors:
            delta, _ = terms.correction(raw, t, columns or {})
            for st in terms.sensors:
                d = delta[:, st.index] @ np.asarray(cal.matrices[st.index]).T
                size[st.name] = float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    out = []
    for s, m in which.items():
        line = (f"{s}: NOT exported: the calibration's model '{m}' also corrects "
                f"{', '.join(term_names(m))}, which {fmt} cannot hold (an offset and a matrix "
                "only); `bayescal apply` applies them")
        if s in size:
            line += f"; on the recording they correct by {size[s]:.3g} nT rms"
        out.append(line)
    return out


def export_calibration(cal, fmt, raw=None, source=None, sensors=None, t=None, columns=None):
    """Export a calibration in format ``fmt`` and measure what it costs.

    Parameters
    ----------
    cal : Calibration
    fmt : str
        A name in :data:`FORMATS`.
    raw : ndarray, shape (N, S, 3), optional
        Raw readings of every sensor of ``cal`` (the calibration recording).
        Without them, the loss is measured on a full sphere of field
        directions at the calibration's total field.
    source : str, optional
        What ``raw`` is (for the notes).
    sensors : list of str, optional
        Sensors to export, in the target's order (default: all, in the
        calibration's order, cut at what the target holds).
    t : ndarray, shape (N,), optional
        The times of ``raw`` (s): with them, the size of the chosen models'
        terms that the target cannot hold is measured on ``raw``.
    columns : dict of str to ndarray, optional
        The recording's other columns (a temperature term reads its column).

    Returns
    -------
    ExportResult
    """
    exporter = get_exporter(fmt)
    names = list(cal.names)
    chosen = list(sensors) if sensors else list(names)
    for s in chosen:
        if s not in names:
            raise InputError(f"--sensor {s!r} is not in the calibration ({', '.join(names)})")
    if len(set(chosen)) != len(chosen):
        raise InputError("a sensor is named twice in --sensor")
    left_out = []
    if exporter.max_sensors is not None and len(chosen) > exporter.max_sensors:
        if sensors:
            raise InputError(f"{fmt} holds at most {exporter.max_sensors} sensors, "
                             f"{len(chosen)} were asked for")
        chosen, left_out = chosen[:exporter.max_sensors], chosen[exporter.max_sensors:]
    F = cal.field_total.get("mean") if isinstance(cal.field_total, dict) else None
    F = float(F) if F is not None and np.isfinite(F) else 50000.0
    exporter.field_nT = F
    exporter.cal = cal
    if raw is None:
        source = f"a full sphere of field directions at {F:.0f} nT (no recording given)"
    out = []
    for k, s in enumerate(chosen):
        i = names.index(s)
        O, M = cal.offsets[i], cal.matrices[i]
        if np.linalg.det(M) <= 0:
            raise InputError(f"sensor {s!r}: the correction matrix has det <= 0", cal.path)
        params = exporter.params(O, M)
        x = raw[:, i, :] if raw is not None else sphere_readings(O, M, F)
        loss = export_loss(exporter, params, O, M, x, source or "the recording")
        out.append(SensorExport(name=s, index=k, params=params, loss=loss))
    notes = [f"bayescal {__version__} export ({fmt}) of {cal.path or 'a calibration'}",
             f"array {cal.array!r}, method {cal.method}, reference sensor {cal.reference}",
             "bayescal's model: B = M (x - O), nT, in the reference sensor's frame",
             exporter.description]
    head = len(notes)
    if exporter.symmetric:
        notes.append("this target holds only a symmetric matrix: exported is S of the polar "
                     "decomposition M = R S (|S y| = |M y|: the total field is kept; R is lost)")
    notes += [e.loss.line(e.name) for e in out]
    for e in out:
        notes += exporter.check(e)
        if exporter.symmetric and e.loss.rotation_deg > MOUNTING_DEG:
            notes.append(f"{e.name}: its axes are {e.loss.rotation_deg:.0f} deg from the output "
                         "frame (a mounting orientation?): the numbers are in its own axes; "
                         "the target's orientation setting must hold that rotation")
    notes += _terms_notes(cal, names, chosen, fmt, raw, t, columns)
    for s in left_out:
        notes.append(f"{s}: not exported ({fmt} holds {exporter.max_sensors} sensors; "
                     "choose them with --sensor)")
    if not cal.converged:
        notes.append("WARNING: this calibration did not converge")
    text = exporter.render(out, notes)
    return ExportResult(text=text, sensors=out, notes=notes, left_out=left_out,
                        messages=notes[head:])

