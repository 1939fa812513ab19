"""The numbers behind the report's pages, computed apart from any plotting.

Residual series, tensor elements with their calibration bands, per-quantity
convergence diagnostics and the report's date. Pure functions of a
calibration, its draws and the recording.
"""

from __future__ import annotations

import warnings

import numpy as np

from bayescal.calib.coverage import unit
from bayescal.calib.tensor import TENSOR_COLUMNS, tensor_operator
from bayescal.errors import InputError

__all__ = [
    "CONVERGENCE_QUANTITIES",
    "ESS_MIN",
    "RHAT_MAX",
    "convergence_table",
    "first_clause",
    "flagged",
    "reference_directions",
    "report_date",
    "residual_series",
    "rhat_text",
    "table_extremes",
    "tensor_bands",
]

RHAT_MAX = 1.01   # flag above (rank-normalised split R-hat; the usual ArviZ guidance)
ESS_MIN = 400     # flag below (bulk and tail)
CONVERGENCE_QUANTITIES = ("offset_nT", "scale", "nonorthogonality_deg", "misalignment_deg",
                          "noise_nT")
ARRAY_QUANTITIES = ("field_total_nT", "tensor_rms_nT_per_m")
_DATE_KEYS = ("created", "date", "calibrated", "start", "started")  # acquire: started


def report_date(cal, recording=None):
    """The date of a calibration as text, or None when nothing records it.

    Looks at the calibration's diagnostics and extra fields, then the
    recording's metadata, for ``created``, ``date``, ``calibrated``, ``start`` or
    ``started`` (what ``bayescal acquire`` writes).
    """
    for src in (cal.diagnostics or {}, cal.extra or {},
                {} if recording is None else recording.metadata):
        for k in _DATE_KEYS:
            v = src.get(k)
            if isinstance(v, str) and v.strip():
                return v.strip()
    return None


def _field(cal, recording):
    if recording.f_ref is not None:
        return np.asarray(recording.f_ref, float), "F_ref column"
    ft = (cal.field_total or {}).get("mean")
    return np.full(recording.n, float(ft)), f"site field {float(ft):.1f} nT"


def residual_series(cal, recording):
    """Total-field residuals per epoch and sensor, raw and calibrated (point estimate).

    The calibrated ones are the chosen model's (its terms applied, one-sensor
    calibrations: :func:`bayescal.bayes.choose.chosen_correction`).

    Returns
    -------
    dict
        ``t`` (N,), ``raw`` and ``calibrated`` (N, S) in nT, ``field`` (what F is).
    """
    x = recording.stacked(cal.names)
    F, src = _field(cal, recording)
    raw = np.linalg.norm(x, axis=2) - F[:, None]
    from bayescal.bayes.choose import chosen_correction

    corr = chosen_correction(cal.diagnostics or {}, recording, cal.names)  # the chosen model's
    xm, Fm = (x, F) if corr is None else (x - corr[0], F + corr[1][0])
    cal_ = np.linalg.norm(cal.correct(xm), axis=2) - Fm[:, None]
    return {"t": np.asarray(recording.t, float), "raw": raw, "calibrated": cal_, "field": src}


def reference_directions(cal, recording):
    """Unit field directions seen by the reference sensor, in its corrected frame (N, 3)."""
    i = cal.names.index(cal.reference)
    x = recording.stacked([cal.reference])[:, 0]
    return unit((x - cal.offsets[i]) @ cal.matrices[i].T)


def tensor_bands(cal, draws, recording, n_draws=200, level=0.9, max_epochs=3000, seed=0):
    """The tensor over a recording, with its calibration band from posterior draws.

    The readings are those the calibration's model sees: less the chosen
    correction terms of ``diagnostics["array_terms"]`` (as ``apply`` does).
    Each draw (every sensor's offset and matrix) is a complete calibration;
    applied to the same epochs it gives the band of the systematic error
    (method.md 5). The noise, a per-epoch spread, is reported apart as the
    floor sd per element.

    Returns
    -------
    dict or None
        ``t`` (n,), ``point`` (n, 6), ``lo``/``hi`` (n, 6) or None without draws,
        ``floor_sd`` (6,), ``columns``, ``method``; None when the geometry gives no tensor.
    """
    try:
        op = tensor_operator(cal.positions)
    except InputError:
        return None
    n = recording.n
    k = np.arange(n) if n <= max_epochs else np.linspace(0, n - 1, max_epochs).astype(int)
    x = recording.stacked(cal.names)
    from bayescal.bayes.choose import chosen_correction

    corr = chosen_correction(cal.diagnostics or {}, recording, cal.names)  # an array's terms
    x = (x if corr is None else x - corr[0])[k]
    cols = list(TENSOR_COLUMNS)
    ij = [("xyz".index(c[2]), "xyz".index(c[3])) for c in cols]

    def six(G):
        return np.stack([G[..., i, j] for i, j in ij], axis=-1)

    point = six(op(cal.correct(x)))
    lo = hi = None
    if draws is not None and draws.sampled and draws.has("offset_nT") and draws.has("matrix"):
        idx = draws.subsample(n_draws, seed)
        O, M = draws["offset_nT"][idx], draws["matrix"][idx]
        g = np.empty((len(idx), len(k), 6))
        for d in range(len(idx)):
            b = np.einsum("sij,nsj->nsi", M[d], x - O[d][None])
            g[d] = six(op(b))
        a = (1.0 - level) / 2.0
        lo, hi = np.quantile(g, [a, 1.0 - a], axis=0)
    noise = cal.noise
    floor = op.noise_sd(noise) if np.all(np.isfinite(noise)) else np.full(6, np.nan)
    return {"t": np.asarray(recording.t, float)[k], "point": point, "lo": lo, "hi": hi,
            "floor_sd": floor, "columns": cols, "method": op.method}


def rhat_text(rh):
    """An R-hat as the report prints it: 4 decimals (the one rounding)."""
    return f"{float(rh):.4f}"


def flagged(rh, eb, et):
    """Whether a row of the convergence table fails the criteria, judged on the printed values.

    R-hat is compared after the report's rounding (:func:`rhat_text`), so a
    value printed 1.0100 is never flagged and one printed 1.0101 always is, on
    every page (the one comparison).
    """
    def fin(v):
        return v is not None and np.isfinite(v)
    return bool((fin(rh) and float(rhat_text(rh)) > RHAT_MAX) or (fin(eb) and eb < ESS_MIN)
                or (fin(et) and et < ESS_MIN))


def table_extremes(table):
    """Worst R-hat and smallest bulk and tail ESS over a :func:`convergence_table`."""
    def vals(key):
        out = []
        for v in table.values():
            x = v[key]
            out += [float(a) for a in (x if isinstance(x, list) else [x]) if np.isfinite(a)]
        return out
    rh, eb, et = vals("rhat"), vals("ess_bulk"), vals("ess_tail")
    return (max(rh) if rh else np.nan, min(eb) if eb else np.nan, min(et) if et else np.nan)


def _reduce(da, names, how):
    v = np.asarray(da.values, float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if "sensor" in da.dims:
            order = [list(map(str, da["sensor"].values)).index(s) for s in names]
            v = np.moveaxis(v, da.dims.index("sensor"), 0)[order].reshape(len(names), -1)
            return [float(how(r)) if np.any(np.isfinite(r)) else np.nan for r in v]
        entry = [d for d in da.dims if str(d).endswith("_entry")]
        if entry:        # stacked over its varying entries (io/posterior): "s1, x, y" labels
            owner = np.array([str(e).split(", ")[0] for e in da[entry[0]].values])
            v = np.moveaxis(v, da.dims.index(entry[0]), 0)
            rows = [v[owner == s].reshape(-1) for s in names]
            return [float(how(r)) if np.any(np.isfinite(r)) else np.nan for r in rows]
        return float(how(v)) if np.any(np.isfinite(v)) else np.nan


def convergence_table(posterior, names):
    """R-hat (max) and bulk/tail ESS (min) per quantity and sensor, from ArviZ.

    Returns
    -------
    dict
        ``{quantity: {"rhat": [...] or x, "ess_bulk": ..., "ess_tail": ...}}``,
        lists over ``names`` for per-sensor quantities; NaN where a quantity is
        constant (the reference sensor's misalignment).
    """
    import arviz

    post = posterior["posterior"]
    want = [q for q in CONVERGENCE_QUANTITIES + ARRAY_QUANTITIES if q in post.data_vars]
    if not want:
        return {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = arviz.rhat(posterior, var_names=want)
        eb = arviz.ess(posterior, var_names=want, method="bulk")
        et = arviz.ess(posterior, var_names=want, method="tail")
    out = {}
    for q in want:
        out[q] = {"rhat": _reduce(r[q], names, np.nanmax),
                  "ess_bulk": _reduce(eb[q], names, np.nanmin),
                  "ess_tail": _reduce(et[q], names, np.nanmin)}
    return out


def first_clause(reason, most=60):
    """A reason cut to its first clause (before ": " or " (") when longer than ``most``.

    The table's cell does not wrap; the whole reason stays in calibration.json.
    """
    reason = str(reason)
    if len(reason) <= most:
        return reason
    cut = min((i for i in (reason.find(": "), reason.find(" (")) if i > 0), default=most)
    return reason[:min(cut, most)].rstrip() + " ..."
