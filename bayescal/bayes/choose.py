"""Model checking by comparison: each sensor's model chosen by PSIS-LOO, as data.

:func:`choose_models` runs :func:`bayescal.bayes.selection.select_model` for
every sensor of an array (from its least-squares seed, in its own frame) and
returns a :class:`ModelChoice`: the comparison tables (for
``calibration.json`` and the report), and for a one-sensor array, where the
sensor's own model *is* the whole calibration, the chosen model's posterior
draws in the posterior file's variables (:data:`bayescal.io.posterior.VARIABLES`)
so that the reported calibration is the chosen model's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bayescal.bayes.selection import select_model
from bayescal.bayes.terms import SensorData, applicable_terms
from bayescal.calib.result import derived_quantities

__all__ = ["ModelChoice", "choose_models", "sensor_data"]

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
    values : dict of str to ndarray or None
        For a one-sensor array whose chosen model is not the base one: draws
        of every posterior variable, flattened over chains; else None.
    warnings : list of str
    """

    per_sensor: dict
    diagnostics: dict
    values: dict | None = None
    warnings: list = field(default_factory=list)


def sensor_data(recording, names, i, F, f_known, field_sd):
    """The :class:`~bayescal.bayes.terms.SensorData` of sensor ``i`` of a recording."""
    x = recording.stacked(names)[:, i]
    temp = None
    for key in (f"{names[i]}_temp_C", "temp_C"):
        if key in recording.extra:
            temp = np.asarray(recording.extra[key], float)
            break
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


def _values_one_sensor(sel, F_site, f_known):
    """Posterior variables of a one-sensor array from its chosen model's draws."""
    post = sel.posterior
    p = post.model.unpack(post.draws)
    D = len(post.draws)
    off = p["offset"][:, None, :]
    M = p["upper"][:, None]
    noise = np.exp(p["log_noise"]).mean(axis=1)[:, None]
    Fd = p["field"] if "field" in p else np.full(D, float(F_site))
    d, _ = post.model.displacement(p)
    tmi = np.sqrt(np.mean(d**2, axis=1))[:, None]
    out = {"offset_nT": off, "matrix": M, "noise_nT": noise, "field_total_nT": Fd,
           **derived_quantities(M), "tmi_rms_nT": tmi}
    return out


def choose_models(recording, array, priors, F, f_known, seed_offsets, seed_uppers, seed_noise,
                  seed=0, max_terms=3):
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

    Returns
    -------
    ModelChoice
    """
    names = array.names
    fprior = (array.field.total(), array.field.sd_nT)
    per, diag, warns = {}, {}, []
    for i, s in enumerate(names):
        data = sensor_data(recording, names, i, F, f_known, fprior[1])
        if data.n < MIN_EPOCHS:
            diag[s] = {"chosen": "base", "reason": f"{data.n} epochs (< {MIN_EPOCHS})"}
            continue
        sel = select_model(data, priors[i], fprior,
                           (seed_offsets[i], seed_uppers[i], float(seed_noise[i])),
                           seed=seed + 101 * i, max_terms=max_terms)
        per[s] = sel
        post = sel.posterior
        diag[s] = {"chosen": sel.chosen.name,
                   "candidates": ["axis-noise", "ar1", *(["fref-offset"] if f_known else []),
                                  *applicable_terms(data)],
                   "table": [{k: (round(v, 3) if isinstance(v, float) else v)
                              for k, v in row.items()} for row in sel.table],
                   "loo_epochs": sel.epochs_used, "path": post.path,
                   "khat": round(post.khat, 3), "converged": post.converged,
                   "coefficients": _coefficients(sel), "seconds": round(sel.seconds, 2)}
        if sel.chosen.name != "base":
            base = next(r for r in sel.table if r["model"] == "base")
            warns.append(
                f"misfit: sensor {s}: the data prefer the model '{sel.chosen.name}' to the seed "
                f"paper's (elpd +{-base['delta']:.0f} +- {base['delta_se']:.0f} by PSIS-LOO); "
                + ("the calibration reported is that model's" if len(names) == 1 else
                   "the array calibration keeps the seed paper's model: treat its intervals "
                   "as a lower bound"))
    values = None
    if len(names) == 1 and names[0] in per and per[names[0]].chosen.name != "base":
        values = _values_one_sensor(per[names[0]], fprior[0], f_known)
    return ModelChoice(per, diag, values, warns)
