"""What every calibration is checked against, before and after it is made.

:func:`before_calibration` compares the recording's field magnitude with the
array's field (:mod:`bayescal.calib.units`) and, for a recording in arbitrary
units, hands the calibration a copy scaled to the site field;
:func:`after_calibration` folds that factor back, runs the posterior predictive
checks of the residuals (:mod:`bayescal.calib.checks`) and the held-out
validation (:mod:`bayescal.calib.holdout`), and puts their results in the
calibration's ``diagnostics`` (``units``, ``model_checks``, ``holdout``) and
its warnings. Used by :func:`bayescal.pipeline.calibrate`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from bayescal.bayes.choose import chosen_correction
from bayescal.bayes.priors import priors_for
from bayescal.calib.checks import check_warnings, find_temperature, model_checks
from bayescal.calib.holdout import MIN_EPOCHS, holdout_warnings
from bayescal.calib.holdout import holdout as run_holdout
from bayescal.calib.twostage import calibrate_ls, coverage_warnings
from bayescal.calib.units import field_sanity, fold_scale
from bayescal.errors import InputError
from bayescal.io.draws import draws_from_posterior
from bayescal.io.posterior import fold_units

__all__ = ["Units", "after_calibration", "before_calibration", "field_used"]


class Units:
    """What :func:`before_calibration` found: the report, its warnings, the factor applied."""

    def __init__(self, report, warnings, factor=None):
        self.report = report
        self.warnings = warnings
        self.factor = factor


def _field(recording, array):
    if recording.f_ref is not None:
        return np.asarray(recording.f_ref, float), "F_ref", 0.0
    src = "value" if array.field.total_nT is not None else "IGRF"
    return np.full(recording.n, array.field.total()), src, float(array.field.sd_nT)


def field_used(cal, recording):
    """The total field per epoch the calibration is judged against (nT, (N,))."""
    if recording.f_ref is not None:
        return np.asarray(recording.f_ref, float)
    return np.full(recording.n, float(cal.field_total["mean"]))


def before_calibration(recording, array):
    """Units and field sanity; the recording to calibrate (scaled when in arbitrary units).

    Returns
    -------
    units : Units
    recording : Recording
        ``recording`` itself, or a copy whose readings are multiplied by the
        factor that takes them to the site field.
    """
    names = array.names
    x = recording.stacked(names)
    F, src, sd = _field(recording, array)
    try:
        ls = calibrate_ls(x, F, array.ref_index, names)
        uppers = ls.uppers
    except Exception:  # the calibration itself says what is wrong with such data
        return Units({"checked": False}, []), recording
    pri = [priors_for(s.sensor_type, array.priors, array.path) for s in array.sensors]
    cov, _ = coverage_warnings(x, ls.offsets, uppers, names)
    raw = np.median(np.linalg.norm(x, axis=2), axis=0)
    rep, warns = field_sanity(uppers, float(np.mean(F)), sd, src, [p.scale_sd for p in pri],
                              names, adequate=[bool(cov[s]["adequate"]) for s in names],
                              raw=raw, offset_sds=[p.offset_sd_nT for p in pri])
    g = rep.get("arbitrary_factor")
    rep["checked"] = True
    if g is None:
        return Units(rep, warns), recording
    k = round(float(np.log10(g)))
    if src == "F_ref" and abs(np.log10(float(np.median(F)) / array.field.total())) > 0.5:
        return Units(rep, warns), recording   # the F_ref column is off: input_checks names it
    if abs(k) >= 2 and abs(np.log10(g) - k) < 0.05:
        # a clean power of ten is a unit, not a scale per count: say which, do not guess on
        unit = {3: "uT", 5: "gauss", 6: "mT", 9: "tesla"}.get(k)
        fix = f"convert them with --unit {unit}" if unit else "convert them to nT"
        raise InputError(f"the readings are 1e{k} times off the array's field "
                         f"({float(np.mean(F)):.6g} nT): they are not in nT"
                         + (f": is it in {unit}?" if unit else ";") + f" {fix}",
                         getattr(recording, "path", None))
    rep["applied_factor"] = g
    where = "F_ref column" if src == "F_ref" else "site field"
    pm = f" +- {sd:.3g} nT" if sd else ""
    warns = [*warns,
             f"units: the readings are in arbitrary units for this array (a factor {g:.4g} from "
             f"nT): they were calibrated to the {where} ({float(np.mean(F)):.5g} nT{pm}), so the "
             "correction matrices carry the factor (scale per count) and the offsets are in the "
             "recording's own unit; the calibrated field is only as good as that field"]
    fields = {k: np.asarray(v, float) * g for k, v in recording.fields.items()}
    return Units(rep, warns, g), replace(recording, fields=fields)


def _fold(cal, posterior, g):
    """Fold the factor ``g`` back: a calibration of the raw readings."""
    cal.offsets, cal.matrices = fold_scale(cal.offsets, cal.matrices, g)
    for s in cal.names:
        q = cal.sensors[s]
        for key, f in (("offset_nT", 1.0 / g), ("matrix", g), ("scale", 1.0 / g)):
            for part in ("mean", "sd", "hdi90"):
                if q.get(key, {}).get(part) is not None:
                    q[key][part] = np.asarray(q[key][part], float) * f
    if posterior is not None:
        fold_units(posterior, g)
        loo = cal.diagnostics.get("loo") or {}
        if loo.get("elpd") is not None and "log_likelihood" in posterior.children:
            # the density of the raw readings: the Jacobian of the units, per epoch
            shift = int(posterior["log_likelihood"].attrs.get("datum_dims", 0)) * float(
                np.log(g))
            loo["elpd"] += loo["epochs_stored"] * shift
            loo["elpd_per_epoch"] += shift
            loo["elpd_all_epochs"] += loo["epochs"] * shift


def _posterior_draws(posterior, names):
    if posterior is None:
        return None
    post = posterior["posterior"]
    if "offset_nT" not in post.data_vars or "matrix" not in post.data_vars:
        return None
    d = draws_from_posterior(posterior, names)
    Fd = None
    if "field_total_nT" in post.data_vars and np.std(d["field_total_nT"]) > 0:
        Fd = d["field_total_nT"]
    return d["offset_nT"], d["matrix"], Fd


def _spike_words(cal, checks):
    """The engine's spike count beside the spike test's, in one warning."""
    n_down = ((cal.diagnostics.get("robust") or {}).get("downweighted_epochs")) or 0
    k, n = checks["spikes"]["spike_epochs"], checks["epochs"]
    checks["spikes"]["downweighted_by_likelihood"] = int(n_down)
    keep = [w for w in cal.warnings if not str(w).startswith("spikes:")]
    if k == 0 and n_down == 0:
        return keep, []
    zs = checks["spikes"]["threshold_z"]
    line = (f"spikes: {k} of {n} epochs are spikes (the spike test at family-wise "
            f"{100 * checks['alpha']:.0f} %, |residual| beyond {zs:.2f}"
            " robust sds once the direction structure is removed)")
    if n_down and n_down != k:
        line += (f"; the robust likelihood down-weighted {n_down}"
                 + (", the rest is the misfit reported above, not spikes" if n_down > k
                    and checks["misfit"] else ""))
    elif n_down:
        line += "; the robust likelihood down-weighted them"
    return keep, [line]


def after_calibration(cal, posterior, recording, array, units, holdout=True, seed=0):
    """Fold units back, then model checks and held-out validation, into ``cal`` (in place).

    Parameters
    ----------
    cal : Calibration
    posterior : xarray.DataTree or None
    recording : Recording
        The recording as given (raw units).
    array : ArrayConfig
    units : Units
        From :func:`before_calibration`.
    holdout : bool
        Run the held-out validation (when the recording has enough epochs).
    seed : int
    """
    import time

    t0 = time.perf_counter()
    try:
        _after(cal, posterior, recording, array, units, holdout, seed)
    finally:  # the checks are part of the calibration's time
        if "seconds" in cal.diagnostics:
            cal.diagnostics["seconds"] = round(cal.diagnostics["seconds"]
                                               + time.perf_counter() - t0, 3)


def _after(cal, posterior, recording, array, units, holdout, seed):
    names = cal.names
    if units.factor is not None:
        _fold(cal, posterior, units.factor)
    cal.diagnostics["units"] = units.report
    x = recording.stacked(names)
    F = field_used(cal, recording)
    # the chosen model's residuals: its terms' corrections applied (one-sensor calibrations)
    corr = chosen_correction(cal.diagnostics, recording, names)
    model = "base"
    if corr is not None:
        x, F, model = x - corr[0], F + corr[1][0], corr[2]
    tname, temp = find_temperature(recording.extra)
    if not (np.all(np.isfinite(cal.offsets)) and np.all(np.isfinite(cal.matrices))
            and np.all(np.abs(cal.matrices) < 1e12)):
        cal.diagnostics["model_checks"] = {"skipped": "the calibration is not finite"}
        cal.diagnostics["holdout"] = {"skipped": "the calibration is not finite"}
        cal.warnings = list(cal.warnings) + list(units.warnings)
        return
    checks = model_checks(np.asarray(recording.t, float), x, cal.offsets, cal.matrices, F,
                          cal.noise, names, temperature=temp)
    if tname:
        checks["temperature_column"] = tname
    checks["model"] = (model if corr is not None else
                       str(cal.diagnostics.get("chosen_model") or "base") if len(names) == 1
                       else "base")
    cal.diagnostics["model_checks"] = checks
    keep, spike_line = _spike_words(cal, checks)
    warns = keep + list(units.warnings) + check_warnings(checks) + spike_line
    if holdout and recording.n >= MIN_EPOCHS:
        cov = cal.diagnostics.get("coverage") or {}
        determined = all(bool(cov.get(s, {}).get("adequate", True)) for s in names)
        h = run_holdout(x, F, array.ref_index, names, draws=_posterior_draws(posterior, names),
                        seed=seed, determined=determined)
        if corr is not None:
            h["model"] = (f"{model}: its terms at their posterior means (fitted to the whole "
                          "recording), offsets and matrix refitted on the training blocks")
        cal.diagnostics["holdout"] = h
        warns += holdout_warnings(h)
    elif holdout:
        cal.diagnostics["holdout"] = {"skipped": f"fewer than {MIN_EPOCHS} epochs"}
    else:
        cal.diagnostics["holdout"] = {"skipped": "switched off (--no-holdout)"}
    cal.warnings = warns
