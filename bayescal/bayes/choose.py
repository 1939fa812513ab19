"""Model checking by comparison: each sensor's model chosen by PSIS-LOO, as data.

:func:`choose_models` runs :func:`bayescal.bayes.selection.select_model` for
every sensor of an array (from its least-squares seed, in its own frame) and
returns a :class:`ModelChoice`: the comparison tables (for
``calibration.json`` and the report). For a one-sensor array, where the
sensor's own model *is* the whole calibration, :func:`one_sensor_posterior`
makes the chosen model's posterior the calibration, in the posterior file's
variables (:data:`bayescal.io.posterior.VARIABLES`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bayescal.bayes.selection import select_model
from bayescal.bayes.terms import TERMS, SensorData, applicable_terms
from bayescal.calib.result import derived_quantities

__all__ = ["FEATURE_WORDS", "ModelChoice", "choose_models", "chosen_correction", "chosen_models",
           "needs", "one_sensor_posterior", "sensor_data", "temperature_column",
           "term_coefficients"]

#: Below this many epochs a sensor keeps the seed paper's model (LOO has little to go on).
MIN_EPOCHS = 200


@dataclass
class ModelChoice:
    """The outcome of :func:`choose_models`.

    Attributes
    ----------
    per_sensor : dict of str to ModelSelection
    diagnostics : dict
        JSON-ready: per sensor the chosen model, the comparison table, k-hat,
        path and the chosen terms' coefficients (mean, sd).
    warnings : list of str
    """

    per_sensor: dict
    diagnostics: dict
    warnings: list = field(default_factory=list)


def temperature_column(columns, names, i):
    """The temperature column of sensor ``i`` among ``columns``: ``<name>_temp_C``, ``temp_C``.

    Returns
    -------
    str or None
    """
    for key in (f"{names[i]}_temp_C", "temp_C"):
        if key in columns:
            return key
    return None


def sensor_data(recording, names, i, F, f_known, field_sd):
    """The :class:`~bayescal.bayes.terms.SensorData` of sensor ``i`` of a recording."""
    x = recording.stacked(names)[:, i]
    key = temperature_column(recording.extra, names, i)
    temp = None if key is None else np.asarray(recording.extra[key], float)
    return SensorData(x=x, t=np.asarray(recording.t, float), F=np.asarray(F, float),
                      f_known=f_known, field_sd=field_sd, temperature=temp)


def _coefficients(sel):
    post = sel.posterior
    model = post.model
    out = {}
    m, sd = post.draws.mean(axis=0), post.draws.std(axis=0, ddof=1)
    for j, name in enumerate(model.names):
        if "." in name or name in ("atanh_rho", "fref_offset_nT") or name.startswith("log_n"):
            out[name] = {"mean": float(m[j]), "sd": float(sd[j])}
    if model.spec.ar1:
        rho = np.tanh(post.draws[:, model.names.index("atanh_rho")])
        out["rho"] = {"mean": float(rho.mean()), "sd": float(rho.std(ddof=1))}
    return out


def choose_models(recording, array, priors, F, f_known, seed_offsets, seed_uppers, seed_noise,
                  seed=0, max_terms=3, sensors=None, max_seconds=60.0):
    """Choose each sensor's model by PSIS-LOO.

    Parameters
    ----------
    recording : Recording
    array : ArrayConfig
    priors : list of Priors
        One per sensor.
    F : ndarray (N,)
        Total field per epoch.
    f_known : bool
        ``F`` is the ``F_ref`` column.
    seed_offsets, seed_uppers, seed_noise : ndarray
        The least-squares seed per sensor, (S, 3), (S, 3, 3), (S,).
    seed : int
    max_terms : int
    sensors : list of str, optional
        Only these sensors (default: every one).
    max_seconds : float
        emcee's budget for each chosen model's posterior (when needed).

    Returns
    -------
    ModelChoice
    """
    names = array.names
    fprior = (array.field.total(), array.field.sd_nT)
    per, diag, warns = {}, {}, []
    for i, s in enumerate(names):
        if sensors is not None and s not in sensors:
            continue
        data = sensor_data(recording, names, i, F, f_known, fprior[1])
        if data.n < MIN_EPOCHS:
            diag[s] = {"chosen": "base", "reason": f"{data.n} epochs (< {MIN_EPOCHS})"}
            continue
        sel = select_model(data, priors[i], fprior,
                           (seed_offsets[i], seed_uppers[i], float(seed_noise[i])),
                           seed=seed + 101 * i, max_terms=max_terms, max_seconds=max_seconds)
        per[s] = sel
        post = sel.posterior
        diag[s] = {"chosen": sel.chosen.name,
                   "candidates": ["axis-noise", "ar1", *(["fref-offset"] if f_known else []),
                                  *applicable_terms(data)],
                   "table": [{k: (round(v, 3) if isinstance(v, float) else v)
                              for k, v in row.items()} for row in sel.table],
                   "loo_epochs": sel.epochs_used, "elpd_epochs": sel.fit_epochs,
                   "path": post.path,
                   "khat": round(post.khat, 3), "converged": post.converged,
                   "coefficients": _coefficients(sel), "seconds": round(sel.seconds, 2)}
        diag[s]["needs"] = needs(sel.chosen)
        # the normalisation the chosen terms took from this recording: apply evaluates the
        # same corrections on a survey (bayescal.bayes.surveyterms)
        diag[s]["term_constants"] = {t: TERMS[t].constants(data) for t in sel.chosen.terms}
        if "temperature" in sel.chosen.terms:
            diag[s]["temperature_column"] = temperature_column(recording.extra, names, i)
        if sel.chosen.name != "base":
            base = next(r for r in sel.table if r["model"] == "base")
            warns.append(
                f"misfit: sensor {s}: the data ask for {', '.join(diag[s]['needs'])} beyond the "
                f"seed paper's model (the model '{sel.chosen.name}': elpd "
                f"+{-base['delta']:.0f} +- {base['delta_se']:.0f} by PSIS-LOO); "
                + ("the calibration reported is that model's" if len(names) == 1 else
                   "the array calibration keeps the seed paper's model: treat its intervals "
                   "as a lower bound"))
    return ModelChoice(per, diag, warns)


#: What each feature of a chosen model means, in words (warnings and the report).
FEATURE_WORDS = {"axis-noise": "a noise level per axis", "ar1": "correlated residuals (AR(1))",
                 "fref-offset": "an offset between F_ref and the field at the sensor",
                 "drift": "offset drift in time", "nonlinearity": "axis nonlinearity",
                 "temperature": "temperature coefficients", "eddy": "eddy-current terms"}


def needs(spec):
    """The features of a chosen :class:`ModelSpec` beyond the seed paper's model, in words."""
    parts = [] if spec.name == "base" else spec.name.split("+")
    return [f"{FEATURE_WORDS.get(p, p)} ({p})" for p in parts]


def one_sensor_posterior(recording, array, x, F, f_source, ls, seed=0, max_seconds=300.0,
                         select=True):
    """The posterior of a one-sensor array: its chosen model's, exact and PSIS-checked.

    For one sensor the array model is the sensor's own scalar model, so the
    richer models of :mod:`bayescal.bayes.selection` replace it outright: the
    priors are resolved as for an array (:func:`bayescal.bayes.conflict.resolve_priors`:
    the sensor type from the data when the file gives none, widened where in
    conflict), the model is chosen by PSIS-LOO, and its posterior (Laplace
    checked by PSIS, emcee on the exact posterior when the check fails) is the
    calibration. With ``select=False`` (``--models base``) the seed paper's
    model is the calibration, by the same exact one-sensor posterior.

    Returns
    -------
    PosteriorResult
    """
    from bayescal.bayes.conflict import resolve_priors
    from bayescal.bayes.engine import PosteriorResult
    from bayescal.bayes.sampler import _diagnostics
    from bayescal.calib.result import Calibration

    resolution = resolve_priors(array, ls, x, F)
    f_known = f_source == "F_ref"
    # the chosen model's sampler gets a quarter of the budget (at least 60 s): when it cannot
    # be sampled the seed paper's model is the fall-back, which gets the rest
    choice = (choose_models(recording, array, resolution.priors, F, f_known, ls.offsets,
                            ls.uppers, ls.noise, seed=seed,
                            max_seconds=max(60.0, max_seconds / 4)) if select
              else ModelChoice({}, {}, []))   # --models base: the seed paper's model only
    s = array.names[0]
    sel = choice.per_sensor.get(s)
    if sel is None:                     # too few epochs to choose: the base model
        from bayescal.bayes.selection import sensor_posterior
        from bayescal.bayes.sensor_model import ModelSpec, SensorModel

        data = sensor_data(recording, array.names, 0, F, f_known, array.field.sd_nT)
        model = SensorModel(ModelSpec(), data, resolution.priors[0],
                            (array.field.total(), array.field.sd_nT))
        post = sensor_posterior(model, model.pack(ls.offsets[0], ls.uppers[0],
                                                  noise=float(ls.noise[0])),
                                seed=seed, max_seconds=max_seconds)
        chosen = "base"
    else:
        post, chosen = sel.posterior, sel.chosen.name
        if not post.converged and chosen != "base":
            # the chosen model's exact posterior could not be sampled in the budget: the
            # seed paper's model where that one can, said so (its intervals are narrower
            # than the misfit allows)
            from bayescal.bayes.selection import sensor_posterior
            from bayescal.bayes.sensor_model import ModelSpec, SensorModel

            data = sensor_data(recording, array.names, 0, F, f_known, array.field.sd_nT)
            model = SensorModel(ModelSpec(), data, resolution.priors[0],
                                (array.field.total(), array.field.sd_nT))
            q = post.model.unpack(post.mode[None])
            base = sensor_posterior(model, model.pack(
                q["offset"][0], q["upper"][0], noise=float(np.exp(q["log_noise"][0]).mean()),
                field_nT=float(q["field"][0]) if "field" in q else None), seed=seed,
                max_seconds=max_seconds)
            if base.converged:
                choice.warnings.append(
                    f"approximation: the posterior of the chosen model '{chosen}' could not be "
                    f"sampled (PSIS k-hat {post.khat:.2f}, emcee not converged); the seed "
                    "paper's model is reported instead: its intervals do not include the misfit")
                post, chosen = base, "base (fallback)"
    values = _values_one_sensor_post(post, array.field.total())
    D = len(post.draws)
    chains = 4 if D % 4 == 0 else 1
    rhat, ess_b, ess_t, _ = _diagnostics(post.draws.reshape(chains, -1, post.draws.shape[1]))
    worst = int(np.nanargmax(rhat)) if np.any(np.isfinite(rhat)) else 0
    diag = {"method": "bayes", "converged": bool(post.converged), "posterior_path": post.path,
            "psis_khat": round(post.khat, 3),
            "psis_khat_threshold": post.diagnostics.get("khat_threshold"),
            "posterior_coordinates": post.diagnostics.get("coordinates", "model"),
            "psis_ess": round(post.ess, 1), "chosen_model": chosen,
            "rhat_max": round(float(np.nanmax(rhat)), 4),
            "ess_bulk_min": int(min(post.ess, np.nanmin(ess_b))),
            "ess_tail_min": int(min(post.ess, np.nanmin(ess_t))),
            "worst_parameter": post.model.names[worst], "draws": D, "walkers": chains,
            "sensor_type_chosen": resolution.sensor_type_chosen,
            "prior_conflicts": resolution.conflicts,
            "model_selection": choice.diagnostics,
            "engine": "one-sensor model (bayescal.bayes.sensor_model)"}
    cal = Calibration.from_draws(array.name, array.reference, array.names, array.positions,
                                 values, field_known=float(np.mean(F)) if f_known else None)
    cal.diagnostics = diag
    attrs = {"method": "bayes", "converged": int(post.converged), "reference": array.reference,
             "array": array.name, "model": chosen, "posterior_path": post.path}
    warns = list(resolution.warnings) + list(choice.warnings)
    if not post.converged:
        warns.append(f"convergence: the posterior of the model '{chosen}' did NOT converge "
                     f"(PSIS k-hat {post.khat:.2f}; {post.diagnostics}); record more "
                     "attitudes, or raise --max-seconds")
    lp = post.model.log_prob(post.draws).reshape(chains, -1)
    return PosteriorResult(calibration=cal, values=values, chains=chains, log_prob=lp,
                           attrs=attrs, diagnostics=diag, warnings=warns,
                           pointwise=_pointwise(post, chosen))


def _pointwise(post, chosen):
    """The chosen model's per-epoch log likelihoods of the draws (bounded in size)."""
    from bayescal.bayes.pointwise import Pointwise, epoch_subset, sensor_loglik

    N = post.model.data.n
    ep = epoch_subset(N, len(post.draws))
    ll = sensor_loglik(post.model, post.draws, ep)
    what = ("each epoch's raw normal displacement (nT) under the one-sensor model "
            f"'{chosen}'" + (", given the epoch before (AR(1) residuals)"
                             if post.model.spec.ar1 else ""))
    return Pointwise(ll, ep, N, what, 1)


def _values_one_sensor_post(post, F_site):
    p = post.model.unpack(post.draws)
    D = len(post.draws)
    M = p["upper"][:, None]
    Fd = p["field"] if "field" in p else np.full(D, float(F_site))
    d, _ = post.model.displacement(p)
    return {"offset_nT": p["offset"][:, None, :], "matrix": M,
            "noise_nT": np.exp(p["log_noise"]).mean(axis=1)[:, None], "field_total_nT": Fd,
            **derived_quantities(M), "tmi_rms_nT": np.sqrt(np.mean(d**2, axis=1))[:, None]}


def term_names(model):
    """The correction terms (:data:`bayescal.bayes.terms.TERMS`) of a model name, in order."""
    from bayescal.bayes.terms import TERMS

    return [p for p in str(model).split("+") if p in TERMS]


def term_coefficients(coef, term, key="mean"):
    """A term's coefficients (``key``: ``"mean"`` or ``"sd"``), missing ones 0.

    ``coef`` is a calibration's ``coefficients``: ``"term.label"`` to ``{"mean", "sd"}``.
    """
    return np.array([float((coef.get(f"{term.name}.{lab}") or {}).get(key, 0.0) or 0.0)
                     for lab in term.labels])


def chosen_models(diagnostics, names):
    """Sensor to the chosen model whose corrections a calibration makes to its readings.

    For a one-sensor array, its chosen model (``diagnostics["chosen_model"]``)
    when that is not the seed paper's; for a larger array, the sensors of
    ``diagnostics["array_terms"]`` whose models have correction terms.

    Returns
    -------
    dict of str to str
    """
    sel = diagnostics.get("model_selection") or {}
    if not isinstance(sel, dict):
        return {}
    if len(names) > 1:
        terms = diagnostics.get("array_terms") or {}
        if not isinstance(terms, dict):
            return {}
        return {s: m for s, m in terms.items()
                if s in names and isinstance(sel.get(s), dict) and term_names(m)}
    chosen = str(diagnostics.get("chosen_model") or "base")
    info = sel.get(names[0])
    if chosen.startswith("base") or not isinstance(info, dict) or info.get("chosen") != chosen:
        return {}
    return {names[0]: chosen}


def _sensor_delta(recording, names, i, model, coef, g, constants=None):
    """Sensor ``i``'s corrections (N, 3) in the recording's units, the terms at ``coef``.

    ``constants`` (term to its normalisation, as stored in ``calibration.json``) where
    given, else each term's normalisation of this recording (the same numbers for the
    calibration's own recording).
    """
    F = recording.f_ref if recording.f_ref is not None else np.full(recording.n, 5e4)
    data = sensor_data(recording, names, i, F, recording.f_ref is not None, 0.0)
    if g != 1.0:   # the terms were fitted to the readings scaled by g
        from dataclasses import replace

        data = replace(data, x=data.x * g)
    delta = np.zeros((recording.n, 3))
    for t in term_names(model):
        term = TERMS[t]
        beta = term_coefficients(coef, term)
        k = (constants or {}).get(t)
        f = term.features(data) if k is None else term.features_at(data, k)
        delta += np.einsum("p,npa->na", beta, f)
    return delta / g


def chosen_correction(diagnostics, recording, names, factor=None):
    """The chosen model's corrections per epoch, from a calibration's diagnostics.

    For a one-sensor array the chosen model (``diagnostics["chosen_model"]``,
    e.g. ``"ar1+nonlinearity+drift"``) *is* the calibration, so its residuals
    are ``|U (x - O - delta)| - (F + c)``: ``delta`` the terms' corrections
    (:mod:`bayescal.bayes.terms`) at their posterior means
    (``diagnostics["model_selection"][s]["coefficients"]``), ``c`` the F_ref
    offset. For a larger array, the terms of ``diagnostics["array_terms"]``
    (sensor to model: the terms subtracted from its readings before the array
    posterior, plug-in) and no F_ref offset. Everything needed is in
    ``calibration.json`` and the recording, so the report regenerated later
    shows the same residuals.

    Parameters
    ----------
    diagnostics : dict
        The calibration's diagnostics.
    recording : Recording
        The recording as given (raw units).
    names : list of str
    factor : float, optional
        The units factor the calibration was made at (``diagnostics["units"]
        ["applied_factor"]``; read from there by default).

    Returns
    -------
    (delta (N, S, 3), f_offset (S,), model) or None
        None when the calibration is the seed paper's model.
    """
    sel = (diagnostics.get("model_selection") or {})
    g = factor if factor is not None else (diagnostics.get("units") or {}).get("applied_factor")
    g = float(g) if g else 1.0
    models = chosen_models(diagnostics, names)
    if len(names) > 1:
        terms = models
        if not terms:
            return None
        delta = np.zeros((recording.n, len(names), 3))
        for s, m in terms.items():
            i = names.index(s)
            delta[:, i] = _sensor_delta(recording, names, i, m, sel[s].get("coefficients") or {},
                                        g, sel[s].get("term_constants"))
        label = "; ".join(f"{s}: {'+'.join(term_names(m))}" for s, m in terms.items())
        return delta, np.zeros(len(names)), f"base, with {label} subtracted (plug-in)"
    if not models:
        return None
    chosen = models[names[0]]
    info = sel[names[0]]
    coef = info.get("coefficients") or {}
    c = float((coef.get("fref_offset_nT") or {}).get("mean", 0.0))
    if not term_names(chosen) and c == 0.0:
        return None
    delta = _sensor_delta(recording, names, 0, chosen, coef, g, info.get("term_constants"))
    return delta[:, None, :], np.array([c]), chosen
