"""Report page: what the data determine, what they leave to the prior, and the ridge.

From ``calibration.json`` ``diagnostics["identifiability"]``
(:mod:`bayescal.calib.identify`): the least determined directions of the
calibration with posterior sd against prior sd, the named combinations that
the data fix where single parameters are not (a planar turn:
``k_z (x_z - O_z)``), and a pair plot of the draws along the ridge of one
sensor (offset against scale of its quiet axis) with the prior's 2-sd box.
"""

from __future__ import annotations

import numpy as np

__all__ = ["identifiability_page"]


def _f(v, f="{:.3g}"):
    return "–" if v is None or not np.isfinite(v) else f.format(v)


def _ridge_axes(idf, names):
    """(sensor index, axis) of the first quiet axis, else None."""
    for d in idf.get("determined", []):
        s = d["sensor"]
        ax = d["combination"].split("k_")[1][0]
        if s in names:
            return names.index(s), "xyz".index(ax), d
    return None


def identifiability_page(doc, cal, draws, n_points=1500, seed=0):
    """The identifiability page of the calibration report (skipped when absent)."""
    idf = (cal.diagnostics or {}).get("identifiability")
    p = doc.page("What the data determine")
    if not idf or "error" in idf:
        p.text("No identifiability analysis in this calibration"
               + (f" ({idf['error']})" if idf and "error" in idf else "") + ".", size=10)
        doc.add(p)
        return
    sm = idf["summary"]
    p.text(f"From the Fisher information of the residuals at the calibration against the prior: "
           f"{sm['determined']} of {sm['parameters']} parameters are determined by the data "
           f"(posterior sd < 0.3 prior sd), {sm['weak']} weakly, {sm['undetermined']} are left "
           f"to the prior (> 0.7). Undetermined parameters must come out as wide as their prior: "
           + ("the ratios below are measured from the posterior draws"
              if sm.get("measured") else "the ratios below are the Laplace prediction")
           + (f"; the narrowest undetermined direction has {sm['undetermined_ratio_min']:.2f} of "
              "its prior sd." if sm.get("undetermined_ratio_min") is not None else "."), size=8)
    combos = idf.get("combinations", [])
    if combos:
        rows = [[c["combination"][:70], _f(c["prior_sd"]), _f(c["posterior_sd"]),
                 _f(c["predicted_sd"]), _f(c["ratio"], "{:.2f}"), c["status"]]
                for c in combos[:10]]
        p.text("Least determined directions (a linear combination of parameters, leading term 1):",
               size=8, weight="bold")
        p.table(["combination", "prior sd", "posterior sd", "predicted", "ratio", ""], rows,
                [0.5, 0.1, 0.12, 0.1, 0.08, 0.1], size=6.5)
    det = idf.get("determined", [])
    if det:
        p.text("Determined combinations where single parameters are not (an axis whose reading "
               "barely moves during the recording):", size=8, weight="bold")
        rows = []
        for d in det:
            sg = d.get("singles", {})
            single = ", ".join(f"{k} {v['ratio']:.2f}" for k, v in sg.items())
            rows.append([d["combination"][:48], _f(d["prior_sd"]), _f(d["posterior_sd"]),
                         _f(d["ratio"], "{:.3f}"), single])
        p.table(["combination", "prior sd (nT)", "posterior sd (nT)", "ratio",
                 "alone: posterior/prior sd"], rows, [0.4, 0.13, 0.15, 0.08, 0.24], size=6.5)
    ridge = _ridge_axes(idf, list(cal.names))
    if ridge is None or not draws.sampled or not (draws.has("offset_nT") and draws.has("matrix")):
        p.text("No ridge to plot: every axis of every sensor moved during the recording, or "
               "there are no posterior draws." if ridge is None else
               "No posterior draws: the ridge cannot be drawn.", size=8)
        doc.add(p)
        return
    i, a, d = ridge
    idx = draws.subsample(n_points, seed)
    O = draws["offset_nT"][idx, i, a]
    k = draws["matrix"][idx, i, a, a]
    ax_name = "xyz"[a]
    sg = d.get("singles", {})
    ax1, ax2 = p.axes(min(3.4, p.remaining), 1, 2, wspace=0.35)
    ax1.scatter(O, k, s=2, alpha=0.4, color="C0")
    so = sg.get(f"offset {ax_name}", {}).get("prior_sd")
    sk = sg.get(f"matrix {ax_name}{ax_name}", {}).get("prior_sd")
    if so and sk:
        ax1.plot([-2 * so, 2 * so, 2 * so, -2 * so, -2 * so],
                 np.array([-2, -2, 2, 2, -2]) * sk + 1.0, color="C3", lw=0.8,
                 label="prior, 2 sd")
        ax1.legend(fontsize=6, loc="best")
    ax1.set_xlabel(f"O_{ax_name} (nT)", fontsize=7)
    ax1.set_ylabel(f"M_{ax_name}{ax_name}", fontsize=7)
    ax1.set_title(f"sensor {cal.names[i]}: the ridge", fontsize=8)
    comb = k * (d["mean_reading_nT"] - O)
    ax2.hist(comb, bins=40, color="C2", alpha=0.8)
    ax2.set_xlabel(f"M_{ax_name}{ax_name} (xbar_{ax_name} - O_{ax_name}) (nT)", fontsize=7)
    ax2.set_title("...and the determined combination", fontsize=8)
    for ax in (ax1, ax2):
        ax.tick_params(labelsize=6)
    doc.add(p)
