"""The report's model-checking page: posterior predictive checks, held-out validation, units.

Reads ``diagnostics["model_checks"]``, ``["holdout"]``, ``["units"]``,
``["model_selection"]`` and ``["loo"]`` of a calibration
(:mod:`bayescal.validation`, :mod:`bayescal.pipeline`) and lays them out on one
page (more when there are many sensors): a table of every check with its
statistic, p-value and verdict, a map on the sphere of the mean residual per
direction cell against what the noise gives, the held-out residual and
predictive band coverage beside the in-sample residual, and the model
comparison by PSIS-LOO.
"""

from __future__ import annotations

import numpy as np

from bayescal.report import plots

__all__ = ["model_check_page"]

DASH = "–"


def _f(v, f="{:.3g}"):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return DASH
    return f.format(x) if np.isfinite(x) else DASH


def _p(p):
    try:
        x = float(p)
    except (TypeError, ValueError):
        return DASH
    if not np.isfinite(x):
        return DASH
    return "< 1e-16" if x < 1e-16 else f"{x:.2g}"


def _rows(s, c, level):
    d, t, tp = c["direction"], c["time"], c.get("temperature")
    rows = [[s, "direction (72 cells)", f"chi2 {_f(d['statistic'], '{:.4g}')}",
             f"chi2({d['dof']})", _p(d["p_value"]), d["verdict"]],
            ["", "lag-1 autocorrelation",
             f"{_f(t['lag1_destructured'], '{:.3f}')} ({_f(t['lag1'], '{:.2f}')} raw)",
             "N(0, 1/N)", _p(t["lag1_p"]), t["correlation_verdict"]],
            ["", "drift (20 blocks)", f"chi2 {_f(t['drift_statistic'], '{:.4g}')}",
             f"chi2({t['drift_dof']})", _p(t["drift_p"]), t["drift_verdict"]]]
    if tp:
        rows.append(["", "temperature", f"{_f(tp['slope_nT_per_degC'], '{:+.3g}')} nT/degC",
                     "t test", _p(tp["p_value"]), tp["verdict"]])
    return rows


def model_check_page(doc, cal):
    """The model-checking page (nothing when the calibration holds no checks)."""
    d = cal.diagnostics or {}
    mc = d.get("model_checks")
    if not mc:
        return
    if "sensors" not in mc:
        p = doc.page("Model checks")
        p.text(f"No model checks: {mc.get('skipped', 'not run')}.", size=10)
        doc.add(p)
        return
    p = doc.page("Model checks")
    level = mc["level"]
    p.text("Posterior predictive checks of the calibrated total-field residual |B| − F. The "
           "model says it is white Gaussian noise of the estimated sd, apart from rare spikes. "
           f"Each check has a statistic, its distribution under the model, a p-value and a "
           f"verdict at level {level:.2g} (family-wise {100 * mc['alpha']:.0f} % over the "
           f"{mc['tests']} tests, Bonferroni). The autocorrelation is of the residual less "
           "its direction structure (raw in brackets).", size=8)
    rows = []
    for s, c in mc["sensors"].items():
        rows += _rows(s, c, level)
    p = doc.table(p, "Model checks", ["sensor", "check", "statistic", "under the model",
                                      "p", "verdict"], rows,
                  [0.1, 0.25, 0.22, 0.15, 0.12, 0.16], align="llrrrl", size=7.5)
    sp = mc["spikes"]
    corr = [s for s, c in mc["sensors"].items()
            if c["time"].get("correlation_verdict") == "correlated"]
    verdict = "MISFIT: the residual is structured beyond noise" if mc["misfit"] else \
        "no structure beyond noise"
    if corr:
        verdict += (f"; CORRELATED in time ({', '.join(corr)}): the intervals, which assume "
                    "white noise, are too narrow")
    p.text(f"Verdict: {verdict}. Spike test: {sp['spike_epochs']} of {mc['epochs']} epochs "
           f"beyond {sp['threshold_z']:.2f} robust sds (family-wise {100 * sp['family_alpha']:.0f}"
           " % over every epoch and sensor)"
           + (f"; the robust likelihood down-weighted {sp['downweighted_by_likelihood']}"
              if sp.get("downweighted_by_likelihood") is not None else "") + ".",
           size=8.5, weight="bold")
    names = list(mc["sensors"])[:2]
    for s in names:
        c = mc["sensors"][s]["direction"]
        z = np.asarray(c["cell_z"], float)
        if not np.any(np.isfinite(z)) or p.remaining < 3.2:
            continue
        lim = max(3.0, float(np.nanmax(np.abs(z))))
        gs = p.grid(3.0, pad_left=0.0, pad_right=0.4, pad_bottom=0.15, pad_top=0.3)
        ax = p.fig.add_subplot(gs[0, 0], projection="mollweide")
        plots.cell_map(ax, z, lim, "cell mean / (σ/√n)")
        ax.set_title(f"sensor {s}: mean residual per direction cell, in units of what the noise "
                     f"gives (structure rms {_f(c['structure_rms_nT'])} nT)", fontsize=8, pad=10)
    p.text("Map: each equal-area cell of calibrated field direction coloured by its mean residual "
           "over the noise's standard error; under the model these are standard normal (|z| "
           "above 3 is rare), blank cells hold no epoch. A pattern of large values is a misfit "
           "over direction: nonlinearity, soft iron the model lacks, or a field that is not "
           "uniform.", size=7.5)
    p = _holdout_block(doc, doc.ensure(p, 1.6, "Model checks"), d.get("holdout"), mc)
    p = _selection_block(doc, doc.ensure(p, 1.6, "Model checks"), d)
    doc.add(p)


def _array_terms_text(d):
    """What an array's posterior did with its sensors' chosen models (one sentence or two)."""
    terms = d.get("array_terms") or {}
    if not terms:
        return (" The array posterior keeps the seed paper's model (base): where a sensor "
                "needs more, its intervals are a lower bound.")
    spread = (d.get("term_spread") or {}).get("sensors") or {}
    parts = []
    for s, m in terms.items():
        r = spread.get(s) or {}
        wid = (f", offsets' sd x{r['offset_sd_ratio']:.2f}, matrix x{r['matrix_sd_ratio']:.2f}"
               if r else "")
        parts.append(f"{s} ({m}{wid})")
    return (" The array posterior was sampled on the readings less the chosen correction terms "
            "of " + "; ".join(parts) + ", and widened for the terms' own uncertainty by "
            "imputation. Noise features (per-axis noise, AR(1)) are not in the array model: "
            "where a sensor needs them, its intervals are a lower bound.")


def _selection_block(doc, p, d, per_sensor=5):
    """The model comparison by PSIS-LOO (``diagnostics["model_selection"]``) and ``loo``."""
    sel = {s: v for s, v in (d.get("model_selection") or {}).items() if isinstance(v, dict)}
    loo = d.get("loo") or {}
    scope = d.get("model_selection_scope")
    if not sel and not loo.get("elpd"):
        return p
    p.space(0.08)
    p.heading("Model comparison (PSIS-LOO)", size=11)
    if sel:
        one = len(sel) == 1 and d.get("chosen_model")
        p.text("Each sensor's model chosen by greedy forward selection on the expected log "
               "predictive density (PSIS-LOO): a feature (per-axis noise, AR(1) residuals, F_ref "
               "offset, drift, nonlinearity, temperature, eddy currents) is added while it gains "
               "more than max(4, 2 se). Δ is against the chosen model; elpd is over the "
               "epochs the candidates were fitted on ("
               + ", ".join(f"{s} {v.get('elpd_epochs', '?')}" for s, v in sel.items()
                           if "table" in v) + "), estimated from a subsample of them."
               + (f" Scope: {scope}." if scope else "")
               + (" The chosen model is the calibration reported." if one else
                  _array_terms_text(d)), size=8)
        rows = []
        for s, v in sel.items():
            if "table" not in v:
                rows.append([s, "base", DASH, DASH, DASH, DASH, v.get("reason", "")])
                continue
            for k, r in enumerate(v["table"][:per_sensor]):
                rows.append([s if k == 0 else "", r["model"], _f(r["elpd"], "{:.1f}"),
                             _f(r["se"], "{:.1f}"),
                             f"{_f(r['delta'], '{:+.1f}')} ± {_f(r['delta_se'], '{:.1f}')}",
                             _f(r.get("khat"), "{:.2f}"),
                             "chosen" if r.get("chosen") else
                             ("unreliable" if r.get("unreliable") else "")])
        p = doc.table(p, "Model checks", ["sensor", "model", "elpd", "se", "Δ elpd ± se",
                                          "k-hat", ""], rows,
                      [0.08, 0.3, 0.13, 0.09, 0.18, 0.08, 0.14], align="llrrrrl", size=7.5)
        needs = [f"{s}: {', '.join(v['needs'])}" for s, v in sel.items() if v.get("needs")]
        p.text("The data ask for: " + ("; ".join(needs) if needs else
                                       "nothing beyond the seed paper's model") + ".",
               size=8.5, weight="bold")
    if loo.get("elpd") is not None:
        thin = (f" ({loo['epochs_stored']} of {loo['epochs']} epochs, evenly spaced: the file's "
                "size is bounded)" if loo["epochs_stored"] < loo["epochs"] else "")
        p.text(f"posterior.nc holds each epoch's log likelihood under every draw "
               f"(log_likelihood, observed_data{thin}): arviz.loo(arviz.from_netcdf("
               f"'posterior.nc')) gives elpd {loo['elpd']:.1f} ± {loo['se']:.1f}, p_loo "
               f"{loo['p_loo']:.1f}; {100 * loo['khat_above_0.7']:.1f} % of epochs with Pareto "
               "k above 0.7.", size=7.5)
    return p


def _holdout_block(doc, p, h, mc=None):
    """The held-out validation: text and table; returns the page it ends on."""
    p.space(0.08)
    p.heading("Held-out validation", size=11)
    if not h or "sensors" not in h:
        why = (h or {}).get("skipped", "not run")
        p.text(f"Not done: {why}.", size=8.5)
        return p
    lv = 100 * h["level"]
    p.text(f"The recording cut into {h['blocks']} consecutive blocks: the least-squares "
           + (f"calibration (model {h['model']}) " if h.get("model") else "calibration ")
           + f"of the even blocks ({h['train_epochs']} epochs) predicts the odd ones "
           f"({h['test_epochs']}). The {lv:.0f} % predictive band of |B| combines the training "
           f"residual's sd with the calibration's uncertainty ({h['uncertainty']}); "
           f"{lv - 5:.0f}-{lv + 5:.0f} % of held-out epochs inside it is honest. 'calibration': "
           "the calibration's own residual over every epoch (in sample)."
           + ("" if h.get("determined", True) else
              " The attitudes do not determine a least-squares calibration of half the "
              "recording (see the coverage page): these are the numbers of an ill-posed fit."),
           size=8)
    full = (mc or {}).get("sensors", {})
    rows = [[s, _f(full.get(s, {}).get("residual_rms_nT")), _f(v["in_sample_rms_nT"]),
             _f(v["held_out_rms_nT"]), _f(v["ratio"], "{:.2f}"),
             _f(100 * v["band_coverage"], "{:.1f} %"), _f(v["band_halfwidth_nT"]), v["verdict"]]
            for s, v in h["sensors"].items()]
    return doc.table(p, "Model checks", ["sensor", "calibration (nT)", "train (nT)",
                                         "held out (nT)", "ratio", f"in {lv:.0f} % band",
                                         "half-width (nT)", "verdict"],
                     rows, [0.08, 0.15, 0.12, 0.13, 0.08, 0.14, 0.15, 0.15], size=7.5)
