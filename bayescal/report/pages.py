"""The pages of the calibration report (see :mod:`bayescal.report` for the list).

Each ``*_page(s)`` function adds one or more pages to a :class:`~bayescal.pdfpage.PdfDoc`.
"""

from __future__ import annotations

import numpy as np

from bayescal.calib.coverage import PARAMETER_NAMES
from bayescal.calib.tensor import tensor_operator_or_none
from bayescal.report import plots
from bayescal.report.data import (
    ESS_MIN,
    RHAT_MAX,
    convergence_table,
    first_clause,
    flagged,
    reference_directions,
    residual_series,
    table_extremes,
    tensor_bands,
)

DASH = "–"
METHODS = {"bayes": "Bayesian joint posterior of the whole array (emcee, ArviZ diagnostics)",
           "ls": "least squares, the seed paper's two stages (ellipsoid fit, then Procrustes)",
           "truth": "simulated truth (no estimate)"}
PATH_TEXT = {"psis": "a Gaussian checked by PSIS", "mcmc": "emcee on the exact posterior"}
QUANTITY_ROWS = (  # key, label, components, format
    ("offset_nT", "offset (nT)", "xyz", "{:.2f}"),
    ("scale", "scale factor k", "xyz", "{:.6f}"),
    ("nonorthogonality_deg", "non-orthogonality (deg)", ("psi", "theta", "phi"), "{:.4f}"),
    ("misalignment_deg", "misalignment (deg)", "xyz", "{:.4f}"),
    ("noise_nT", "noise sd (nT)", ("",), "{:.3f}"),
)
FIELD_SOURCES = {"F_ref": "the recording's F_ref column",
                 "value": "the array file's site value",
                 "IGRF": "IGRF at the array file's site"}
LABELS = {"offset_nT": "offset", "scale": "scale", "nonorthogonality_deg": "non-orthogonality",
          "misalignment_deg": "misalignment", "noise_nT": "noise",
          "field_total_nT": "total field", "tensor_rms_nT_per_m": "tensor RMS"}
SHORT = {"offset_x": "O_x", "offset_y": "O_y", "offset_z": "O_z", "scale_x": "k_x",
         "nonorth_phi": "phi", "nonorth_theta": "theta", "scale_y": "k_y",
         "nonorth_psi": "psi", "scale_z": "k_z"}


def fmt(v, f="{:.3g}"):
    """A number as text, "–" for None or NaN."""
    if v is None:
        return DASH
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not np.isfinite(x):
        return DASH
    out = f.format(x)
    if out.startswith("-") and not any(c in "123456789" for c in out.split("e")[0]):
        out = out[1:]  # no "-0.000"
    return out


def _format_for(sd, default):
    """A fixed-point format that shows a value to the second significant digit of its sd."""
    try:
        x = float(sd)
    except (TypeError, ValueError):
        return default
    if not np.isfinite(x) or x <= 0:
        return default
    base = int(default.split(".")[1][0]) if "." in default else 2
    digits = min(9, max(base, 1 - int(np.floor(np.log10(x)))))
    return f"{{:.{digits}f}}"


def verdict(cal, table=None):
    """The convergence verdict in words and the line that explains it.

    With the per-quantity ``table`` (:func:`convergence_table`), the numbers are
    the worst over the sampled parameters and the table together, so page 1
    and the convergence page print the same R-hat, judged the same way
    (:func:`~bayescal.report.data.flagged`).
    """
    d = cal.diagnostics or {}
    if cal.method != "bayes":
        return "NOT SAMPLED", ("Least squares gives one point estimate: no posterior was sampled, "
                               "so there are no uncertainties and nothing to converge.")
    rh, eb, et = d.get("rhat_max"), d.get("ess_bulk_min"), d.get("ess_tail_min")
    n_flag = 0
    if table:
        trh, teb, tet = table_extremes(table)
        rh = np.nanmax([np.nan if rh is None else rh, trh])
        eb = np.nanmin([np.nan if eb is None else eb, teb])
        et = np.nanmin([np.nan if et is None else et, tet])
        n_flag = sum(flagged(*row) for row in _table_rows(table, cal.names))
    detail = (f"R-hat max {fmt(rh, '{:.4f}')}, bulk ESS min "
              f"{fmt(eb, '{:.0f}')}, tail ESS min "
              f"{fmt(et, '{:.0f}')}, {fmt(d.get('draws'), '{:.0f}')} draws")
    if cal.converged and n_flag:
        return "CONVERGED", (f"The sampled parameters converged, but {n_flag} derived "
                             f"quantit{'y' if n_flag == 1 else 'ies'} of the convergence page "
                             f"miss the criteria (R-hat <= {RHAT_MAX}, ESS >= {ESS_MIN}): "
                             f"{detail}.")
    if cal.converged:
        return "CONVERGED", f"The posterior converged: {detail}."
    return "NOT CONVERGED", (f"Do not use these numbers: the posterior did not converge ({detail})."
                             " Run calibrate again with more epochs or more steps.")


def _field_source(d, src):
    """Where the total field came from, in words."""
    given = d.get("field_given_by")
    if src != "F_ref" and given in ("--field-nT", "--igrf"):
        return f"{given} ({fmt(d.get('field_site_nT'), '{:.1f}')} nT)"
    return FIELD_SOURCES.get(src, src)


def _res(cal, key, which):
    return ((cal.residuals or {}).get(key) or {}).get(which)


def method_text(cal):
    """The calibration's method in words, with the posterior's path where there is one.

    A Bayesian run's draws come either from emcee or from a Gaussian checked by
    PSIS (``diagnostics["posterior_path"]``); the line says which, and the k-hat.
    """
    d = cal.diagnostics or {}
    if cal.method != "bayes":
        return METHODS.get(cal.method, cal.method)
    how = PATH_TEXT.get(d.get("posterior_path"))
    if how is None:
        return METHODS["bayes"]
    if d.get("posterior_path") == "psis" and d.get("psis_proposal") == "walkers":
        how = "a Student-t from emcee checked by PSIS"
    if d.get("posterior_path") == "psis" and d.get("psis_khat") is not None:
        how += f", k-hat {d['psis_khat']:.2f}"
    what = "the sensor" if len(cal.names) == 1 else "the whole array"
    return f"Bayesian joint posterior of {what} ({how})"


def summary_page(doc, cal, draws, date, recording, array, notes=(), table=None):
    """Page 1: what was calibrated, the verdict and the headline numbers."""
    p = doc.page("Calibration report")
    d = cal.diagnostics or {}
    ft = cal.field_total or {}
    ft_text = fmt(ft.get("mean"), "{:.1f}") + " nT"
    if ft.get("sd") is not None:
        ft_text += f" ± {fmt(ft.get('sd'), '{:.2f}')} nT (sd)"
    stype = f", {array.sensor_type}" if array is not None else ""
    chosen = d.get("sensor_type_chosen") or {}
    kinds = sorted({str(v.get("sensor_type")) for v in chosen.values() if isinstance(v, dict)})
    if any(isinstance(v, dict) and v.get("source") == "data" for v in chosen.values()):
        stype = f", {' and '.join(kinds)} (from the data)"   # not the array file's default
    src = d.get("field_source")
    rows = [
        ["array", f"{cal.array} ({len(cal.names)} sensors{stype}: {', '.join(cal.names)})"],
        ["reference sensor", f"{cal.reference} (its frame is the output frame)"],
        *([["date", date]] if date else []),  # no row at all when nothing records one
        ["method", method_text(cal)],
        ["epochs", fmt(d.get("epochs"), "{:.0f}")
         + (f" (total field from {_field_source(d, src)})" if src else "")],
        ["total field", ft_text],
        ["calibration time", f"{fmt(d.get('seconds'), '{:.3g}')} s"],
    ]
    if cal.path:
        rows.append(["file", str(cal.path)])
    p.table(None, rows, [0.22, 0.78], align="ll", size=8)
    word, why = verdict(cal, table)
    p.space(0.1)
    p.big(word, size=30, boxed=True)
    p.space(0.08)
    p.text(why, size=9)
    p.space(0.12)
    p.heading("Total-field residual per sensor (RMS over the recording)", size=11)
    rows = []
    raw, calr = _res(cal, "tmi_rms_nT", "raw") or {}, _res(cal, "tmi_rms_nT", "calibrated") or {}
    cov = d.get("coverage") or {}
    for i, s in enumerate(cal.names):
        nz = cal.sensors[s].get("noise_nT", {})
        noise = fmt(nz.get("mean"), "{:.3f}")
        if nz.get("sd") is not None:
            noise += f" ± {fmt(nz.get('sd'), '{:.3f}')}"
        c = cov.get(s, {})
        rows.append([s + (" (ref)" if s == cal.reference else ""), fmt(raw.get(s), "{:.2f}"),
                     fmt(calr.get(s), "{:.3f}"), noise,
                     fmt(np.max(np.abs(cal.offsets[i])), "{:.1f}"),
                     fmt(100 * c["fraction"], "{:.0f} %") if "fraction" in c else DASH])
    p = doc.table(p, "Calibration report", ["sensor", "raw (nT)", "calibrated (nT)",
                                            "noise sd (nT)", "max |offset| (nT)", "coverage"],
                  rows, [0.16, 0.16, 0.18, 0.2, 0.18, 0.12], size=8)
    if raw and calr and p.remaining > 4.5 + 0.28 * len(cal.names):
        ax = p.axes(min(max(1.3, 0.45 + 0.28 * len(cal.names)), 2.6), pad_left=0.8,
                    pad_right=0.8,
                    pad_top=0.35, pad_bottom=0.45)
        plots.residual_dots(ax, cal.names, [float(raw.get(s, np.nan)) for s in cal.names],
                            [float(calr.get(s, np.nan)) for s in cal.names], cal.noise)
    traw, tcal = _res(cal, "tensor_rms_nT_per_m", "raw"), _res(cal, "tensor_rms_nT_per_m",
                                                                  "calibrated")
    floor = (cal.residuals or {}).get("tensor_noise_floor_nT_per_m")
    if tcal is None:
        p = doc.ensure(p, 0.6, "Calibration report")
        p.space(0.05)
        p.text(f"{no_tensor_text(cal)} The report has no tensor pages.", size=8.5)
    else:
        p = doc.ensure(p, 1.6, "Calibration report")
        p.heading("Uniform-field gradient tensor (RMS over epochs and elements)", size=11)
        ratio = (float(tcal) / float(floor)) if floor else np.nan
        p.table(["", "raw", "calibrated", "noise floor", "calibrated / floor"],
                [["tensor RMS (nT/m)", fmt(traw, "{:.1f}"), fmt(tcal, "{:.2f}"),
                  fmt(floor, "{:.2f}"), fmt(ratio, "{:.3f}")]],
                [0.28, 0.16, 0.18, 0.18, 0.2], size=8)
        if draws.sampled and draws.has("tensor_rms_nT_per_m"):
            lo, med, hi = np.quantile(draws["tensor_rms_nT_per_m"], [0.05, 0.5, 0.95])
            p.text(f"Posterior of the calibrated tensor RMS: median {med:.2f} nT/m, 90 % interval "
                   f"[{lo:.2f}, {hi:.2f}] nT/m.", size=8)
        p.text("The true tensor of a uniform field is zero, so the calibrated tensor RMS measures "
               "the calibration directly; the noise floor is what the sensors' own noise leaves "
               f"(tensor formula: {(cal.residuals or {}).get('tensor_method', 'unknown')}). "
               "A ratio near 1 means the calibration adds next to nothing to the noise.", size=8)
    n = len(warning_items(cal, notes))
    p.space(0.1)
    p.text(f"Warnings: {n}" + (" (see the last page)" if n else " (none)"), size=10,
           weight="bold")
    doc.add(p)


def no_tensor_text(cal):
    """Why an array has no gradient tensor, in one sentence."""
    n = len(cal.names)
    what = "a single sensor" if n == 1 else f"an array of {n} sensors"
    return (f"No tensor: {what} gives no gradient tensor (it needs at least 4 sensors not all "
            "on one line); the calibration is of each sensor's own errors"
            + ("." if n == 1 else " and their misalignment onto the reference."))


def coverage_page(doc, cal, recording):
    """Page 2: field directions on the sphere and what the coverage leaves unknown."""
    p = doc.page("Attitude coverage")
    cov = (cal.diagnostics or {}).get("coverage") or {}
    if recording is not None:
        u = reference_directions(cal, recording)
        missing = cov.get(cal.reference, {}).get("missing_directions", [])
        gs = p.grid(4.1, pad_left=0.0, pad_right=0.0, pad_bottom=0.1)
        ax = p.fig.add_subplot(gs[0, 0], projection="mollweide")
        plots.sphere_coverage(ax, u, missing)
        ax.set_title(f"field directions seen by the reference sensor {cal.reference} "
                     "(Mollweide, equal area)", fontsize=9, pad=14)
        p.text("Dots: field directions; grey cells: one of the 72 equal-area cells holds at least "
               "one direction, white cells: none. Circles: the six axes and eight octant "
               "diagonals; open circles are directions with nothing within 30°: turn the array "
               "towards them. Longitude is the azimuth from +x, latitude the elevation to +z.",
               size=7.5)
    else:
        p.text("No recording was given, so the directions cannot be drawn; the numbers below come "
               "from calibration.json.")
    p.space(0.1)
    if not cov:
        p.text("The calibration holds no coverage diagnostics.")
        doc.add(p)
        return
    rows = []
    for s in cal.names:
        c = cov.get(s, {})
        infl = c.get("inflation") or {}
        rows.append([s, fmt(100 * c.get("fraction", np.nan), "{:.0f} %"),
                     "yes" if c.get("adequate") else "NO"]
                    + [("undet." if infl.get(k, 0) is None else fmt(infl.get(k), "{:.2f}"))
                       for k in PARAMETER_NAMES])
    p.heading("Coverage and parameter inflation per sensor", size=11)
    p = doc.table(p, "Attitude coverage",
                  ["sensor", "cells", "adequate"] + [SHORT[k] for k in PARAMETER_NAMES], rows,
                  [0.1, 0.08, 0.1] + [0.08] * 9, size=7)
    p.text("Inflation: how many times larger the sd of a parameter of the scalar fit is than "
           "with the same number of epochs spread over the whole sphere (1 = as good as a full "
           "sphere, above 3 = poorly determined, 'undet.' = not determined at all). O: offset, "
           "k: scale factor, psi/theta/phi: non-orthogonality angles.", size=7.5)
    for s in cal.names:
        c = cov.get(s, {})
        miss, poor = c.get("missing_directions") or [], c.get("poorly_determined") or []
        spread = ", ".join(fmt(x, "{:.2f}") for x in c.get("spread", []))
        line = (f"{s}: spread of directions {spread} (1, 1, 1 on a full sphere); missing "
                "directions: "
                + (" ".join(miss) if miss else "none") + "; poorly determined: "
                + (", ".join(poor) if poor else "none") + ".")
        p = doc.ensure(p, p.text_height(line, 8), "Attitude coverage")
        p.text(line, size=8)
    doc.add(p)


def parameter_pages(doc, cal, per_page=3):
    """Page 3 (and on): a table of the estimated errors of each sensor."""
    for k in range(0, len(cal.names), per_page):
        p = doc.page("Sensor parameters" + (" (continued)" if k else ""))
        if k == 0:
            p.text("Mean, standard deviation and 90 % highest-density interval of the marginal "
                   "posterior of each quantity; '–' where there is none (least squares gives "
                   "point estimates only). Scale and non-orthogonality come from the upper "
                   "triangular factor of each correction matrix, misalignment is the rotation "
                   "vector onto the reference sensor's frame (none for the reference itself).",
                   size=8)
        for s in cal.names[k:k + per_page]:
            p.heading(f"Sensor {s}" + (" (reference)" if s == cal.reference else ""), size=11)
            rows = []
            for key, label, comps, f in QUANTITY_ROWS:
                if key == "misalignment_deg" and s == cal.reference:
                    continue  # zero by definition: the reference's frame is the output frame
                q = cal.sensors[s].get(key, {})
                mean = np.atleast_1d(q.get("mean")) if q.get("mean") is not None else None
                sd = np.atleast_1d(q.get("sd")) if q.get("sd") is not None else None
                hdi = np.reshape(q["hdi90"], (-1, 2)) if q.get("hdi90") is not None else None
                for j, comp in enumerate(comps):
                    fj = f if sd is None else _format_for(sd[j], f)
                    hd = DASH if hdi is None else f"[{fmt(hdi[j, 0], fj)}, {fmt(hdi[j, 1], fj)}]"
                    rows.append([label if j == 0 else "", comp,
                                 DASH if mean is None else fmt(mean[j] + 0.0, fj),
                                 DASH if sd is None else fmt(sd[j], "{:.2g}"), hd])
            p.table(["quantity", "axis", "mean", "sd", "90 % HDI"], rows,
                    [0.3, 0.1, 0.17, 0.15, 0.28], align="llrrr", size=7.5)
        doc.add(p)


def residual_pages(doc, cal, recording, per_page=6):
    """Page 4: the total-field residual against time and as histograms."""
    if recording is None:
        p = doc.page("Total-field residual")
        p.text("No recording was given: the residual series cannot be drawn. RMS values are on "
               "page 1.")
        doc.add(p)
        return
    r = residual_series(cal, recording)
    for k in range(0, len(cal.names), per_page):
        names = cal.names[k:k + per_page]
        p = doc.page("Total-field residual" + (" (continued)" if k else ""))
        p.text("|B| − F per epoch, raw (left) and calibrated with the posterior mean (right), "
               f"F from the {r['field']}; histograms share the vertical axis. The dashed curve "
               "is a normal density with the sensor's estimated noise sd.", size=8)
        h = min(2.0 * len(names) + 0.4, p.remaining)
        gs = p.grid(h, len(names), 5, width_ratios=[3, 1, 0.55, 3, 1], hspace=0.4, wspace=0.06,
                    pad_left=0.6)
        first = None
        for row, s in enumerate(names):
            i = cal.names.index(s)
            st = plots.sensor_style(i)
            axs = [p.fig.add_subplot(gs[row, c], sharex=None if first is None or k % 2 else
                                     first[k]) for k, c in enumerate((0, 1, 3, 4))]
            axs[1].sharey(axs[0])
            axs[3].sharey(axs[2])
            first = first or axs
            plots.residual_series(axs[0], axs[1], r["t"], r["raw"][:, i], st, "")
            plots.residual_series(axs[2], axs[3], r["t"], r["calibrated"][:, i], st, "")
            sig = cal.noise[i]
            if np.isfinite(sig) and sig > 0 and np.all(np.isfinite(r["calibrated"][:, i])):
                y = np.linspace(*np.quantile(r["calibrated"][:, i], [0.0005, 0.9995]), 200)
                n, lo, hi = len(r["t"]), *np.quantile(r["calibrated"][:, i], [0.0, 1.0])
                width = (hi - lo) / 40
                axs[3].plot(n * width * np.exp(-0.5 * (y / sig) ** 2) / (sig * np.sqrt(2 * np.pi)),
                            y, color=plots.INK, ls="--", lw=0.8)
            for c, what in ((0, "raw"), (2, "calibrated")):
                rms = np.sqrt(np.mean(r[what][:, i] ** 2))
                axs[c].set_title(f"{s} {what}: RMS {rms:.3g} nT", fontsize=8, loc="left")
            axs[0].set_ylabel(f"{s} (nT)")
            if row < len(names) - 1:
                for a in axs:
                    a.tick_params(labelbottom=False)
            else:
                axs[0].set_xlabel("time (s)")
                axs[2].set_xlabel("time (s)")
                axs[1].set_xlabel("count")
                axs[3].set_xlabel("count")
        doc.add(p)


def _diag_table(p, cal):
    d = cal.diagnostics or {}
    keys = [("method", "method"), ("converged", "converged"),
            ("posterior_path", "posterior path (psis: checked proposal; mcmc: exact emcee)"),
            ("psis_proposal", "PSIS proposal (collapsed, ridge or emcee's walkers)"),
            ("psis_khat", "PSIS k-hat of the proposal"), ("psis_khat_threshold", "k-hat threshold"),
            ("rhat_max", "R-hat max (sampled parameters)"),
            ("ess_bulk_min", "bulk ESS min"), ("ess_tail_min", "tail ESS min"),
            ("draws", "draws"), ("seconds", "seconds")]
    rows = [[lab, str(d[k]) if isinstance(d.get(k), str | bool) else
             fmt(d.get(k), "{:.4f}" if k == "rhat_max" else "{:.4g}")]  # R-hat: one rounding
            for k, lab in keys if k in d]
    bc = d.get("bias_check")
    if bc:
        rows.append(["bias check (a replicate)",
                     (f"|z| {bc['z_max']:.1f} vs {bc['critical_z']:.1f}: "
                      + (f"corrected ({bc['worst']})" if bc.get("corrected") else "no bias"))
                     if bc.get("checked") else f"not made: {first_clause(bc.get('reason', ''))}"])
    p.table(["from calibration.json", "value"], rows, [0.4, 0.45], size=7.5)



def _table_rows(table, names, full=False):
    """(R-hat, bulk ESS, tail ESS[, quantity, j, sensor]) per row of a convergence table."""
    out = []
    for q, v in table.items():
        per = isinstance(v["rhat"], list)
        if not np.any(np.isfinite(v["rhat"])):
            continue  # constant for every sensor (a one-sensor array's misalignment)
        for j, who in enumerate(names if per else ["(array)"]):
            row = ((v["rhat"][j], v["ess_bulk"][j], v["ess_tail"][j]) if per
                   else (v["rhat"], v["ess_bulk"], v["ess_tail"]))
            out.append((*row, q, j, who) if full else row)
    return out


def convergence_pages(doc, cal, posterior, draws, rows_per_page=6, max_chains=8, table=None):
    """Page 5: R-hat and ESS per quantity and sensor, trace and rank plots."""
    p = doc.page("Convergence")
    if cal.method != "bayes":
        p.text("No sampling was done: this is a least-squares calibration (method ls), one point "
               "estimate found by an optimiser. There are no chains, so there is no R-hat, no "
               "effective sample size and no trace to show. Calibrate with --method bayes for a "
               "posterior with uncertainties.", size=10)
        _diag_table(p, cal)
        doc.add(p)
        return
    if posterior is not None and table is None:
        table = convergence_table(posterior, cal.names)
    word, why = verdict(cal, table)
    p.big(word, size=20)
    p.text(why, size=8.5)
    _diag_table(p, cal)
    if posterior is None:
        p.text("The posterior draws were not given to the report, so there is no table per "
               "quantity and no trace plot.")
        doc.add(p)
        return
    rows, n_flagged = [], 0
    for rh, eb, et, q, j, who in _table_rows(table, cal.names, full=True):
        bad = flagged(rh, eb, et)
        n_flagged += bad
        rows.append([LABELS.get(q, q) if j == 0 else "", who, fmt(rh, "{:.4f}"),
                     fmt(eb, "{:.0f}"), fmt(et, "{:.0f}"), "CHECK" if bad else ""])
    p.text(f"Per quantity: worst R-hat and smallest ESS over its components; flagged 'CHECK' "
           f"when R-hat > {RHAT_MAX} or an ESS < {ESS_MIN}. {n_flagged} row(s) flagged. '–': the "
           "quantity is constant (the reference sensor has no misalignment).", size=8)
    p = doc.table(p, "Convergence", ["quantity", "sensor", "R-hat", "bulk ESS", "tail ESS", ""],
                  rows, [0.26, 0.14, 0.14, 0.14, 0.14, 0.12], align="llrrrl", size=7)
    doc.add(p)
    series = [("field_total_nT", None, "F (nT)"), ("lp", None, "log posterior")]
    series += [("noise_nT", i, f"σ {s} (nT)") for i, s in enumerate(cal.names)]
    series = [x for x in series if draws.has(x[0])]
    for k in range(0, len(series), rows_per_page):
        chunk = series[k:k + rows_per_page]
        p = doc.page("Convergence: traces and ranks")
        shown = min(draws.chains, max_chains)
        p.text(f"Left: every chain's draws in order ({shown} of {draws.chains} chains, one colour "
               "each). "
               "Right: histogram of each chain's ranks among all draws (line styles tell the "
               "chains apart); for a converged posterior every chain's ranks are uniform, near "
               "the dotted line, and the traces overlap without trends.", size=8)
        gs = p.grid(min(1.45 * len(chunk) + 0.3, p.remaining), len(chunk), 2,
                    width_ratios=[3, 1.2], hspace=0.35, wspace=0.12, pad_left=0.65)
        for row, (var, i, label) in enumerate(chunk):
            ch = draws.by_chain(var)
            ch = (ch if i is None else ch[:, :, i])[:max_chains]
            at, ar = p.fig.add_subplot(gs[row, 0]), p.fig.add_subplot(gs[row, 1])
            plots.trace_and_rank(at, ar, ch, label)
            if row == len(chunk) - 1:
                at.set_xlabel("draw (per chain)")
                ar.set_xlabel("rank")
        doc.add(p)


def _scale_note(draws, idx, k):
    """A sentence on the scale factors moving with the site field, when they do."""
    if not draws.has("field_total_nT"):
        return ""
    F = draws["field_total_nT"][idx]
    if not (np.all(np.isfinite(F)) and np.std(F) > 0 and np.all(np.std(k, axis=0) > 0)):
        return ""
    r = float(np.corrcoef(F, k[:, 0])[0, 1])
    if abs(r) < 0.9:
        return ""
    return (f" The scale factors move together with the site total field F (r = {r:+.2f} with "
            f"k_x): without an F_ref column the recording fixes them only relative to F, known "
            f"to ± {np.std(F):.3g} nT (sd), that is ± {1e6 * np.std(F) / np.mean(F):.0f} ppm; "
            "their ratios are known much better.")


def pair_page(doc, cal, draws, n_points=1500, seed=0):
    """Page 6: corner plot of one sensor's offset, scale and noise draws."""
    others = [s for s in cal.names if s != cal.reference]
    s = others[0] if others else cal.names[0]
    i = cal.names.index(s)
    p = doc.page(f"Posterior pairs: sensor {s}")
    if not draws.sampled or not all(draws.has(v) for v in ("offset_nT", "scale", "noise_nT")):
        p.text("No posterior draws: this page shows the joint posterior of one sensor's main "
               "parameters when there is one. A least-squares calibration has a single point "
               "estimate, so there is nothing to plot.", size=10)
        doc.add(p)
        return
    idx = draws.subsample(n_points, seed)
    O, k, sig = draws["offset_nT"][idx, i], draws["scale"][idx, i], draws["noise_nT"][idx, i]
    means = list(O.mean(0)) + list(k.mean(0)) + [sig.mean()]
    cols = [O[:, a] - O[:, a].mean() for a in range(3)]
    cols += [(k[:, a] - k[:, a].mean()) * 1e6 for a in range(3)] + [sig]
    labels = ["ΔO_x (nT)", "ΔO_y (nT)", "ΔO_z (nT)", "Δk_x (ppm)", "Δk_y (ppm)", "Δk_z (ppm)",
              "σ (nT)"]
    p.text(f"{len(idx)} of {draws.n} draws of sensor {s}: offsets and scale factors as deviations "
           "from their posterior means (O = " + ", ".join(f"{m:.2f}" for m in means[:3])
           + " nT; k = " + ", ".join(f"{m:.6f}" for m in means[3:6]) + f"), noise sd σ "
           f"(mean {means[6]:.3f} nT). r: correlation of the pair." + _scale_note(draws, idx, k),
           size=8)
    gs = p.grid(min(7.4, p.remaining), 7, 7, hspace=0.08, wspace=0.08, pad_left=0.6,
                pad_bottom=0.7)
    plots.pair_plot(p.fig, gs, np.column_stack(cols), labels)
    doc.add(p)


def tensor_page(doc, cal, draws, recording):
    """Page 7: the tensor elements over the recording, with calibration bands."""
    if tensor_operator_or_none(cal.positions)[0] is None:
        return  # no tensor: page 1 says so, and there is no page for it
    p = doc.page("Gradient tensor over the recording")
    if recording is None:
        p.text("No recording was given: the tensor over the recording cannot be drawn.")
        doc.add(p)
        return
    tb = tensor_bands(cal, draws, recording)
    if tb is None:
        return  # no tensor: page 1 says so, and there is no page for it
    band = tb["lo"] is not None
    p.text("Left: each element with the posterior-mean calibration (dots) and, when there are "
           "draws, its 90 % calibration band (grey). Every draw is a complete calibration applied "
           "to the same epochs, so the band is the systematic error, the same at every epoch of "
           "a survey; the sensors' noise is a separate per-epoch spread, dashed at ± its sd. "
           "Right: the two side by side, the band's half-width per epoch against the noise sd."
           + ("" if band else " Least squares: no draws, so no band."), size=8)
    rows = []
    for j, c in enumerate(tb["columns"]):
        g = tb["point"][:, j]
        w = np.mean(tb["hi"][:, j] - tb["lo"][:, j]) if band else np.nan
        rows.append([c, fmt(np.mean(g), "{:.2f}"), fmt(np.sqrt(np.mean(g ** 2)), "{:.2f}"),
                     fmt(tb["floor_sd"][j], "{:.2f}"), fmt(w, "{:.3f}")])
    p.table(["element", "mean (nT/m)", "RMS (nT/m)", "noise sd (nT/m)", "mean band width (nT/m)"],
            rows, [0.16, 0.2, 0.2, 0.2, 0.24], size=7.5)
    ncol = 2 if band else 1
    gs = p.grid(p.remaining, 6, ncol, hspace=0.3, wspace=0.3, pad_left=0.65,
                width_ratios=[2, 1] if band else None)
    t = tb["t"]
    for j, c in enumerate(tb["columns"]):
        row = [p.fig.add_subplot(gs[j, 0])]
        plots.tensor_series(row[0], t, tb["point"][:, j], tb["lo"][:, j] if band else None,
                            tb["hi"][:, j] if band else None, tb["floor_sd"][j], f"{c} (nT/m)")
        if band:
            row.append(p.fig.add_subplot(gs[j, 1]))
            plots.band_width(row[1], t, (tb["hi"][:, j] - tb["lo"][:, j]) / 2, tb["floor_sd"][j])
        if j == 0:
            row[0].set_title("element over the recording", fontsize=8)
            if band:
                row[1].set_title("band half-width (dots), noise sd (dashed)", fontsize=8)
        for a in row:
            if j < 5:
                a.tick_params(labelbottom=False)
            else:
                a.set_xlabel("time (s)")
    doc.add(p)


def warning_items(cal, notes=()):
    """Every warning of a calibration as (category, plain words) pairs."""
    items = []
    own = any(str(w).startswith("convergence:") for w in cal.warnings)
    if cal.method == "bayes" and not cal.converged and not own:  # the engine says it itself
        items.append(("convergence", verdict(cal)[1]))
    for w in cal.warnings:
        head, sep, rest = str(w).partition(": ")
        if sep and " " not in head and len(head) < 20:
            items.append((head, rest))
        else:
            items.append(("", str(w)))
    if cal.method == "ls":
        items.append(("method", "Least squares: the numbers are point estimates with no "
                                "uncertainty; acceptance and comparisons can use point values "
                                "only."))
    items += [("report", n) for n in notes]
    return items


def warnings_page(doc, cal, notes):
    """Page 8: every warning in plain words."""
    p = doc.page("Warnings")
    items = warning_items(cal, notes)
    if not items:
        p.text("No warnings: the calibration raised none.", size=10)
    for k, (head, text) in enumerate(items, 1):
        line = f"{k}. {head.upper() + ': ' if head else ''}{text}"
        p = doc.ensure(p, p.text_height(line, 9, 0.1), "Warnings")
        p.text(line, size=9, after=0.1)
    doc.add(p)
