"""The calibration pipeline: recording -> least-squares seed -> posterior -> result.

:func:`calibrate` runs the seed paper's two-stage method
(:mod:`bayescal.calib.twostage`) and, for ``method="bayes"``, uses it to seed
the joint posterior of :mod:`bayescal.bayes`. It returns a
:class:`CalibrationRun` (the :class:`~bayescal.calib.result.Calibration` with
residuals, coverage diagnostics and warnings, and the posterior); callers turn
it into messages and files.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from dataclasses import dataclass

import numpy as np

from bayescal.calib.result import Calibration
from bayescal.calib.sanity import UNROTATED_DEG, rotation_spread, units_check
from bayescal.calib.tensor import tensor_operator_or_none
from bayescal.calib.twostage import calibrate_ls, coverage_warnings, residuals
from bayescal.errors import CalibrationError, InputError
from bayescal.io.runid import new_run_id

__all__ = ["CalibrationRun", "calibrate", "field_for", "input_checks", "misfit_sensors",
           "misfit_warnings", "model_readings", "single_thread_blas", "static_noise"]

MISFIT_RATIO = 1.5   # posterior noise above this many times the static noise is a misfit


@dataclass
class CalibrationRun:
    """The result of :func:`calibrate`.

    Attributes
    ----------
    calibration : Calibration
        Point estimates and summaries, residuals, diagnostics and warnings.
    posterior : xarray.DataTree or None
        Every posterior draw (``method="bayes"``); None for ``"ls"``.

    Unpacks as ``calibration, posterior = calibrate(...)``.
    """

    calibration: Calibration
    posterior: object = None

    def __iter__(self):
        """Yield ``calibration`` then ``posterior``."""
        yield self.calibration
        yield self.posterior

    @property
    def warnings(self):
        """The calibration's warnings (list of str)."""
        return self.calibration.warnings


def field_for(recording, array):
    """The total field per epoch: ``F_ref`` when recorded, else the site value.

    Returns
    -------
    F : ndarray (N,)
    source : str
        ``"F_ref"``, ``"value"`` or ``"IGRF"``.
    """
    if recording.f_ref is not None:
        return np.asarray(recording.f_ref, float), "F_ref"
    src = "value" if array.field.total_nT is not None else "IGRF"
    return np.full(recording.n, array.field.total()), src



@contextlib.contextmanager
def single_thread_blas():
    """Run the block with BLAS on one thread (threadpoolctl; restored afterwards).

    The engine's linear algebra is many small problems (3 x 3 to ~60 x 60
    matrices, batched over walkers, and moments of the epochs with ~40
    columns): threads only add synchronisation, and on a loaded 2-core machine
    OpenBLAS's spinning threads made the calibration of 100,000 epochs 3x
    slower. ``BAYESCAL_BLAS_THREADS`` set keeps the threads as they are.
    """
    if os.environ.get("BAYESCAL_BLAS_THREADS"):
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def static_noise(static, names, where=None):
    """Per-sensor, per-axis noise sd (nT) of a recording at rest, after a linear detrend.

    Parameters
    ----------
    static : Recording
        The same sensors, not moved (e.g. ten minutes on a table).
    names : list of str

    Returns
    -------
    ndarray (S, 3)
    """
    x = static.stacked(names)
    if len(x) < 10:
        raise InputError(f"the static recording has {len(x)} rows; at least 10 are needed", where)
    t = np.asarray(static.t, float)
    A = np.column_stack([np.ones_like(t), t - t.mean()])
    flat = x.reshape(len(x), -1)
    coef, *_ = np.linalg.lstsq(A, flat, rcond=None)
    res = flat - A @ coef
    return (res.std(axis=0, ddof=2)).reshape(x.shape[1], 3)


def misfit_warnings(cal, static_sd):
    """Warnings where the calibration's noise clearly exceeds the noise at rest.

    The static per-axis sds are taken into the output frame through the
    calibration matrix (``M diag(s^2) M^T``) and compared, as an rms over the
    axes, with the calibration's isotropic noise sd.

    Returns
    -------
    at_rest : ndarray (S,)
        The static noise in the output frame (nT).
    warnings : list of str
    """
    at_rest = np.empty(len(cal.names))
    warns = []
    noise = cal.noise
    for i, s in enumerate(cal.names):
        M = cal.matrices[i]
        at_rest[i] = float(np.sqrt(np.trace(M @ np.diag(static_sd[i] ** 2) @ M.T) / 3.0))
        if np.isfinite(noise[i]) and noise[i] > MISFIT_RATIO * at_rest[i]:
            warns.append(
                f"misfit: sensor {s}: the calibration leaves {noise[i]:.3g} nT of noise, the "
                f"sensor shows {at_rest[i]:.3g} nT at rest; unmodelled errors (nonlinearity, "
                "temperature, timing, field not uniform)")
    return at_rest, warns


def _site_field(array):
    """The array's site field (its value or the IGRF) and its name, or (None, "")."""
    try:
        v = float(array.field.total())
    except Exception:  # an IGRF that cannot be evaluated is reported where it is used
        return None, ""
    return v, ("the array's [field] total_nT" if array.field.total_nT is not None
               else "the IGRF at the array's place and date")


def input_checks(recording, array, x, F, fsrc):
    """Refuse inputs that make no sense; return the warnings for doubtful ones.

    Checks the units of every sensor and of ``F_ref`` against the array's
    site field (value or IGRF) with :func:`bayescal.calib.sanity.units_check`,
    and that the array turned at all (:func:`bayescal.calib.sanity.rotation_spread`).

    Raises
    ------
    InputError
        Naming the recording (and, for an array that never turned, its lines).
    """
    where = getattr(recording, "path", None)
    site, site_what = _site_field(array)
    warns = []
    expected = site if site is not None else float(np.median(F))
    what_exp = site_what if site is not None else "F_ref"
    found = []
    if fsrc == "F_ref" and site is not None:
        found.append(units_check(F, site, "F_ref", expected_what=site_what))
    if fsrc == "F_ref" and (found[-1:] == [None] or site is None):
        expected, what_exp = float(np.median(F)), "F_ref"
    for i, s in enumerate(array.names):
        found.append(units_check(np.linalg.norm(x[:, i], axis=1), expected, f"sensor {s}",
                                 expected_what=what_exp))
    for f in found:
        if f is None:
            continue
        if f.level == "refuse":
            raise InputError(f"{f.message} Refusing to calibrate.", where)
        warns.append(f"units: {f.message}")
    spread = rotation_spread(x, float(np.median(F)))
    turned = spread.max(axis=1)
    if turned.max() < UNROTATED_DEG:
        lines = getattr(recording, "lines", None)
        span = (f" (lines {int(lines[0])}-{int(lines[-1])})" if lines is not None and len(lines)
                else "")
        s = array.names[int(np.argmax(turned))]
        raise InputError(f"the array never turned: the field direction of every sensor varies by "
                         f"at most {turned.max():.2g} deg rms (sensor {s}) over the recording"
                         f"{span}; a calibration needs the array turned through many attitudes",
                         where, None if lines is None or not len(lines) else int(lines[0]),
                         f"{s}_x..{s}_z")
    return warns


def calibrate(recording, array, method="bayes", seed=0, progress=False, static=None,
              models="auto", holdout=True, **bayes_options):
    """Calibrate an array from a recording (see :func:`_calibrate`).

    ``static`` (a :class:`~bayescal.recording.Recording` of the same sensors at
    rest, optional) gives each sensor's noise independently of any fit: stored
    as ``diagnostics["static_noise_nT"]`` (per axis, detrended) and compared with
    the calibration's noise; a calibration that leaves more than
    :data:`MISFIT_RATIO` times the noise at rest gets a ``misfit`` warning.

    Every calibration is checked (:mod:`bayescal.validation`): the recording's
    field magnitude against the array's field (``diagnostics["units"]``; a
    recording in arbitrary units is calibrated to the site field), posterior
    predictive checks of the residuals (``diagnostics["model_checks"]``) and,
    with ``holdout`` and enough epochs, a held-out validation
    (``diagnostics["holdout"]``).
    """
    from bayescal.validation import after_calibration, before_calibration

    if models not in ("auto", "select", "base"):
        raise InputError(f"unknown --models {models!r} (auto, select or base)")
    run_id = new_run_id()
    with single_thread_blas():
        units, rec_in = before_calibration(recording, array)
        cal, posterior = _calibrate(rec_in, array, method, seed, progress, models,
                                    **bayes_options)
        after_calibration(cal, posterior, recording, array, units, holdout=holdout, seed=seed)
        if method == "bayes" and len(array.names) > 1:
            cal, posterior = _array_models(rec_in, recording, array, units, cal, posterior,
                                           models, seed, progress, holdout, bayes_options)
        cal.extra["run_id"] = run_id
        if posterior is not None:
            posterior["posterior"].attrs["run_id"] = run_id
        if static is not None:
            sd = static_noise(static, array.names, getattr(static, "path", None))
            at_rest, warns = misfit_warnings(cal, sd)
            cal.diagnostics["static_noise_nT"] = {
                s: [float(v) for v in sd[i]] for i, s in enumerate(array.names)}
            cal.diagnostics["noise_vs_static"] = {
                s: {"calibration_nT": float(cal.noise[i]), "at_rest_nT": float(at_rest[i]),
                    "ratio": float(cal.noise[i] / at_rest[i]), "threshold": MISFIT_RATIO}
                for i, s in enumerate(array.names)}
            cal.warnings = list(cal.warnings) + warns
    return CalibrationRun(cal, posterior)


def _posterior_priors(array, diag):
    """Each sensor's priors as the posterior used them (``diag["sensor_type_chosen"]``).

    For least squares, or a sensor the engine did not record, the array file's.
    """
    from bayescal.bayes.priors import Priors, priors_for

    chosen = diag.get("sensor_type_chosen") or {}
    return [Priors(**chosen[s.name]["priors"]) if "priors" in chosen.get(s.name, {})
            else priors_for(s.sensor_type, array.priors, array.path) for s in array.sensors]


def _identifiability(x, F, cal, array, diag, fsrc, values):
    """What the data determine (:func:`bayescal.calib.identify.identify_calibration`).

    The priors are the ones the posterior used (``diag["sensor_type_chosen"]``)
    or, for least squares, the array file's; never fatal: a failure is recorded.
    """
    from bayescal.calib.identify import identify_calibration

    pri = _posterior_priors(array, diag)
    try:
        return identify_calibration(x, F, cal, pri, fsrc != "F_ref", array.field.sd_nT, values)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}


def model_readings(diag, recording, names, x, F, factor=None):
    """Readings and field as the chosen model sees them: ``(x - delta, F + c, model name)``.

    For a one-sensor calibration whose chosen model has terms (drift,
    nonlinearity, temperature, eddy currents) or an F_ref offset
    (:func:`bayescal.bayes.choose.chosen_correction`), its residuals are those
    of the corrected readings; otherwise ``x`` and ``F`` themselves and the
    name of the model the calibration is (``"base"`` for an array).
    """
    from bayescal.bayes.choose import chosen_correction

    corr = chosen_correction(diag, recording, names, factor=factor)
    model = str(diag.get("chosen_model") or "base") if len(names) == 1 else "base"
    if corr is not None and len(names) > 1:   # the readings calibrated were corrected already
        return x, F, corr[2]
    if corr is None:
        return x, F, model
    delta, c, model = corr
    return x - delta, np.asarray(F, float) + c[0], model


def _array_pointwise(x, F, values, fsrc, noise_frame="calibrated", ref=0):
    """Per-epoch log likelihoods of the array model's draws (:mod:`bayescal.bayes.pointwise`)."""
    from bayescal.bayes.exact import direction_scatter
    from bayescal.bayes.pointwise import Pointwise, array_loglik, epoch_subset

    D = len(values["offset_nT"])
    ep = epoch_subset(len(x), D)
    free = fsrc != "F_ref"
    dirs = (direction_scatter(x[:, ref], np.mean(values["offset_nT"][:, ref], axis=0),
                              np.mean(values["matrix"][:, ref], axis=0))
            if noise_frame == "raw" else None)
    ll = array_loglik(x[ep], F[ep], values["offset_nT"], values["matrix"], values["noise_nT"],
                      field=np.asarray(values["field_total_nT"], float) if free else None,
                      noise_frame=noise_frame, directions=dirs)
    S = x.shape[1]
    return Pointwise(ll, ep, len(x), f"each epoch's {3 * S} readings (nT) under the array "
                     "model (bayescal.bayes.exact), the robust weights not applied", 3 * S)


def misfit_sensors(checks):
    """Sensors whose model checks find structure beyond noise (direction, drift, temperature)."""
    out = []
    for s, c in ((checks or {}).get("sensors") or {}).items():
        if (c["direction"].get("verdict") == "structured"
                or c["time"].get("drift_verdict") == "drift"
                or (c.get("temperature") or {}).get("verdict") == "depends"):
            out.append(s)
    return out


_KEEPS = ("the array calibration keeps the seed paper's model: treat its intervals as a lower "
          "bound")
_PLUGIN = ("the array posterior was sampled with these terms subtracted from its readings at "
           "their one-sensor posterior means (plug-in), and widened for their own uncertainty "
           "by imputation (diagnostics.term_spread)")


def _selection_scope(models, cal):
    """The sensors of an array whose models are chosen, and the scope in words."""
    names = list(cal.names)
    if models == "base":
        return [], None
    if models == "select" or len(names) <= 2:
        return names, "every sensor"
    bad = misfit_sensors(cal.diagnostics.get("model_checks"))
    if not bad:
        return [], ("auto: not run (no sensor's model checks found a misfit; --models select "
                    "runs it on every sensor)")
    return bad, f"auto: the sensors whose model checks found a misfit ({', '.join(bad)})"


def _array_models(rec_in, recording, array, units, cal, posterior, models, seed, progress,
                  holdout, bayes_options):
    """Arrays of two or more sensors: the sensors' models; the array posterior with their terms.

    Each sensor in scope (:func:`_selection_scope`: every one for ``select`` and
    for arrays of two, the misfit ones for ``auto`` on larger arrays; model
    selection costs ~10-60 s per sensor) gets its model chosen by PSIS-LOO
    (``diagnostics["model_selection"]``, a warning naming the sensor and the
    terms). When some need correction terms (drift, nonlinearity, temperature,
    eddy currents), the array posterior is sampled again on the readings less
    those terms at their one-sensor posterior means (``diagnostics["array_terms"]``),
    widened by the terms' own uncertainty by imputation (:mod:`bayescal.bayes.termspread`,
    ``diagnostics["term_spread"]``), and checked again;
    noise features (per-axis noise, AR(1)) are reported only: the array model
    has neither.

    Returns
    -------
    (Calibration, posterior)
    """
    import time
    from dataclasses import replace

    from bayescal.bayes.choose import choose_models, chosen_correction, term_names
    from bayescal.validation import after_calibration

    sensors, scope = _selection_scope(models, cal)
    if scope:
        cal.diagnostics["model_selection_scope"] = scope
    if not sensors:
        return cal, posterior
    t0 = time.perf_counter()
    names = array.names
    x = rec_in.stacked(names)
    F, fsrc = field_for(rec_in, array)
    ls = calibrate_ls(x, F, array.ref_index, names)
    choice = choose_models(rec_in, array, _posterior_priors(array, cal.diagnostics), F,
                           fsrc == "F_ref", ls.offsets, ls.uppers, ls.noise, seed=seed,
                           sensors=sensors)
    terms = {s: v["chosen"] for s, v in choice.diagnostics.items()
             if term_names(v.get("chosen", ""))}
    warns = list(choice.warnings)
    extra = {"model_selection": choice.diagnostics, "model_selection_scope": scope}
    if terms:
        delta = chosen_correction({**extra, "array_terms": terms}, rec_in, names, factor=1.0)[0]
        fields = dict(rec_in.fields)
        for i, s in enumerate(names):
            fields[s] = np.asarray(fields[s], float) - delta[:, i]
        def spread(post):   # the terms' own uncertainty, by imputation (bayes/termspread)
            from bayescal.bayes.termspread import spread_posterior

            return spread_posterior(post, rec_in, array, F, delta, choice, terms, seed=seed)

        cal, posterior = _calibrate(replace(rec_in, fields=fields), array, "bayes", seed,
                                    progress, "base", adjust=spread, **bayes_options)
        cal.diagnostics.update(extra, array_terms=terms)
        after_calibration(cal, posterior, recording, array, units, holdout=holdout, seed=seed)
        cal.residuals["model"] = chosen_correction(cal.diagnostics, rec_in, names, 1.0)[2]
        if posterior is not None and "observed_data" in posterior.children:
            posterior["observed_data"].attrs["note"] = (
                "the readings less the chosen terms of diagnostics.array_terms (at their "
                "posterior means), as the array posterior saw them")
        warns = [w.replace(_KEEPS, _PLUGIN) if any(w.startswith(f"misfit: sensor {s}:")
                                                   for s in terms) else w for w in warns]
    else:
        cal.diagnostics.update(extra)
    cal.warnings = list(cal.warnings) + warns
    if "seconds" in cal.diagnostics:
        cal.diagnostics["seconds"] = round(cal.diagnostics["seconds"]
                                           + time.perf_counter() - t0, 3)
    return cal, posterior


NO_BIAS_CHECK = ("the field directions' density is conditional (docs/method.md section 12): "
                 "it removes the partial turn's bias in the model itself "
                 "(--bias-check always runs the check)")


def _bias_checked(post, x, F, array, fsrc, bayes_options, mode, seed, recording=None):
    """The posterior after :func:`bayescal.bayes.biascheck.check_and_correct`.

    With ``recording`` (a one-sensor array) the replicate is calibrated by the
    one-sensor engine with the seed paper's model (no model selection).
    """
    from bayescal.bayes.biascheck import check_and_correct
    from bayescal.bayes.engine import sample_posterior

    ref = array.ref_index

    def sample(xr, seed):
        with np.errstate(all="ignore"):
            ls_r = calibrate_ls(xr, F, ref, array.names)
        if recording is not None:
            from bayescal.bayes.choose import one_sensor_posterior

            rep = dataclasses.replace(recording, fields={array.names[0]: xr[:, 0]})
            return one_sensor_posterior(rep, array, xr, F, fsrc, ls_r, seed=seed,
                                        max_seconds=bayes_options.get("max_seconds", 300.0),
                                        select=False)
        return sample_posterior(xr, F, array, ls_r, f_source=fsrc, seed=seed, **bayes_options)

    try:
        post2, report, warns = check_and_correct(post, x, F, array, sample,
                                                 seed=seed,
                                                 force=mode == "always")
    except (CalibrationError, np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        post.diagnostics["bias_check"] = {"checked": False,
                                          "reason": f"the replicate failed: {exc}"}
        post.warnings.append(f"bias: the bias check could not run (the replicate failed: {exc})")
        return post
    post2.diagnostics["bias_check"] = report
    post2.warnings.extend(warns)
    return post2


def _calibrate(recording, array, method="bayes", seed=0, progress=False, models="auto",
               bias_check="auto", adjust=None, **bayes_options):
    """Calibrate an array from a recording.

    Parameters
    ----------
    recording : Recording
    array : ArrayConfig
    method : {"bayes", "ls"}
    seed : int
        Seed of the sampler (``bayes``).
    progress : bool
        Show a progress bar while sampling.
    models : {"auto", "select", "base"}
        Choose each sensor's model by PSIS-LOO (:mod:`bayescal.bayes.choose`):
        ``auto`` for every sensor of arrays of one or two sensors and, on larger
        arrays, for the sensors whose model checks find a misfit
        (:func:`calibrate`); ``select`` for every sensor; ``base`` never (the
        seed paper's model only). Only for one sensor does the chosen model
        become the calibration; an array's posterior is the seed paper's model.
    bias_check : {"auto", "always", False}
        The bias check of :mod:`bayescal.bayes.biascheck`: ``auto`` when the
        attitudes leave part of the sphere uncovered.
    adjust : callable, optional
        ``adjust(PosteriorResult) -> PosteriorResult``, applied to an array's
        posterior before it is summarised (the plug-in terms' uncertainty).
    **bayes_options
        Passed to :func:`bayescal.bayes.sample_posterior`.

    Returns
    -------
    calibration : Calibration
    posterior : xarray.DataTree or None
        The ArviZ posterior (``bayes`` only).
    """
    if method not in ("bayes", "ls"):
        raise InputError(f"unknown method {method!r} (bayes or ls)")
    t0 = time.perf_counter()
    names = array.names
    x = recording.stacked(names)
    F, fsrc = field_for(recording, array)
    sense = input_checks(recording, array, x, F, fsrc)
    ref = array.ref_index
    ls = calibrate_ls(x, F, ref, names)
    cov, warns = coverage_warnings(x, ls.offsets, ls.uppers, names, F=F)
    warns = [*sense, *warns]
    op, _ = tensor_operator_or_none(array.positions)
    posterior = None
    if method == "ls":
        cal = Calibration.from_point(array.name, array.reference, names, array.positions,
                                     ls.offsets, ls.matrices, float(np.mean(F)), noise=ls.noise)
        diag = {"method": "ls", "converged": True}
    else:
        from bayescal.bayes.engine import sample_posterior
        from bayescal.bayes.pointwise import pointwise_loo
        from bayescal.io.posterior import posterior_tree

        one = len(names) == 1
        if one:  # the array model of one sensor is its own model: the chosen one, exactly
            from bayescal.bayes.choose import one_sensor_posterior

            post = one_sensor_posterior(recording, array, x, F, fsrc, ls, seed=seed,
                                        max_seconds=bayes_options.get("max_seconds", 300.0),
                                        select=models != "base")
            if bias_check:
                post = _bias_checked(post, x, F, array, fsrc, bayes_options, bias_check, seed,
                                     recording=recording)
        else:
            post = sample_posterior(x, F, array, ls, f_source=fsrc, seed=seed,
                                    progress=progress, **bayes_options)
            if bias_check == "always" or (
                    bias_check and post.diagnostics.get("direction_density") != "conditional"):
                # partial coverage: a replicate of the data checks the fit's bias
                post = _bias_checked(post, x, F, array, fsrc, bayes_options, bias_check, seed)
            elif bias_check:
                post.diagnostics["bias_check"] = {"checked": False, "reason": NO_BIAS_CHECK}
            if adjust is not None:
                post = adjust(post)
        cal, diag = post.calibration, post.diagnostics
        values, chains, log_prob, attrs = post.values, post.chains, post.log_prob, post.attrs
        warns += post.warnings
        pw = post.pointwise if post.pointwise is not None else _array_pointwise(
            x, F, values, fsrc, diag.get("noise_frame", "calibrated"), array.ref_index)
        diag["loo"] = pointwise_loo(pw)
        observed = {"readings": x[pw.epochs], "t": np.asarray(recording.t, float)[pw.epochs],
                    "F_ref": F[pw.epochs] if fsrc == "F_ref" else None}
        posterior = posterior_tree(values, chains, names, log_prob, attrs, pointwise=pw,
                                   observed=observed)
    F_res = F
    if fsrc != "F_ref" and cal.field_total.get("mean") is not None:
        F_res = np.full(len(F), float(cal.field_total["mean"]))  # the estimated site field
    x_res, F_mod, model = model_readings(diag, recording, names, x, F_res, factor=1.0)
    if method == "bayes":   # the mean, unless it is off a curved ridge (calib/point.py)
        from bayescal.calib.point import choose_point, point_warning

        pt, cal.offsets, cal.matrices, res, f_pt = choose_point(
            x_res, F_mod, cal.offsets, cal.matrices, values, log_prob, tensor_op=op,
            field_free=fsrc != "F_ref")
        rms_pt = res["tmi_rms_nT"]["calibrated"]
        diag["point_estimate"] = pt.as_dict(names, rms_pt, f_pt, cal.offsets, cal.matrices)
        if pt.index is not None:
            warns.append(point_warning(names[pt.worst], pt, rms_pt, f_pt))
    else:
        res = residuals(x_res, cal.offsets, cal.matrices, F_mod, tensor_op=op)
    res["tmi_rms_nT"]["raw"] = residuals(x, cal.offsets, cal.matrices, F_res)["tmi_rms_nT"]["raw"]
    cal.residuals = {"tmi_rms_nT": {k: dict(zip(names, map(float, v), strict=True))
                                    for k, v in res["tmi_rms_nT"].items()}, "model": model}
    if op is not None:
        cal.residuals["tensor_rms_nT_per_m"] = res["tensor_rms_nT_per_m"]
        cal.residuals["tensor_noise_floor_nT_per_m"] = float(op.noise_floor(cal.noise))
        cal.residuals["tensor_method"] = op.method
    diag["identifiability"] = _identifiability(x, F, cal, array, diag, fsrc,
                                               post.values if method == "bayes" else None)
    diag.update({"seconds": round(time.perf_counter() - t0, 3), "epochs": int(recording.n),
                 "field_source": fsrc, "coverage": cov})
    if recording.skipped:
        diag["skipped_rows"] = len(recording.skipped)
        warns.append(f"input: {len(recording.skipped)} bad rows skipped")
    cal.diagnostics = {**diag, **{k: v for k, v in cal.diagnostics.items() if k not in diag}}
    cal.warnings = warns
    return cal, posterior
