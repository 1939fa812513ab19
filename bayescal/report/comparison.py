"""The PDF of ``bayescal compare``: two builds side by side, figure by figure."""

from __future__ import annotations

import os

import numpy as np
from matplotlib.ticker import MaxNLocator

from bayescal.io.outdir import atomic_path
from bayescal.qa.compare import THRESHOLD
from bayescal.report import plots
from bayescal.report.data import report_date
from bayescal.report.layout import PdfDoc, fixed_date
from bayescal.report.pages import DASH, fmt, verdict

__all__ = ["write_comparison_pdf"]

_AB = [{"color": "#000000", "marker": "o", "linestyle": "-"},
       {"color": "#777777", "marker": "s", "linestyle": "--"}]


def _short_folders(a, b):
    """The two folders' names, with as many parent folders as it takes to tell them apart."""
    pa, pb = (os.path.normpath(os.path.abspath(x)).split(os.sep) for x in (a, b))
    for k in range(1, max(len(pa), len(pb)) + 1):
        sa, sb = os.sep.join(pa[-k:]), os.sep.join(pb[-k:])
        if sa != sb:
            return sa, sb
    return sa, sb


def _build_rows(comp):
    rows = []
    folders = _short_folders(comp.a.folder, comp.b.folder)
    keys = [("array", "array"), ("folder", "folder"), ("method", "method"),
            ("verdict", "convergence"), ("draws", "draws"), ("epochs", "epochs")]
    if report_date(comp.a.calibration) or report_date(comp.b.calibration):
        keys.append(("date", "date"))  # no row when neither build records one
    for key, label in keys:
        vals = []
        for r in (comp.a, comp.b):
            c = r.calibration
            v = {"array": c.array, "folder": folders[r is comp.b],
                 "method": c.method, "verdict": verdict(c)[0],
                 "draws": str(r.draws.n) if r.draws.sampled else "point estimate",
                 "epochs": fmt((c.diagnostics or {}).get("epochs"), "{:.0f}"),
                 "date": report_date(c) or "not recorded"}[key]
            vals.append(v)
        rows.append([label, *vals])
    return rows


def _cell(s, unit):
    m, lo, hi = s
    return fmt(m, "{:.4g}") if lo == hi else f"{m:.4g} [{lo:.4g}, {hi:.4g}]"


def write_comparison_pdf(comp, path):
    """Write the comparison PDF; returns the path.

    Pages: (1) both builds and a table of every figure with the probability
    that A is better and the verdict; (2) the figures as intervals, A above
    B; (3) the draws of each figure as overlaid histograms.
    """
    path = os.fspath(path)
    date = report_date(comp.a.calibration)
    with atomic_path(path) as tmp, PdfDoc(
            tmp, title=f"comparison, {comp.a.calibration.array} vs "
            f"{comp.b.calibration.array}", subject="Comparison of two calibrated array builds",
            date=fixed_date(date), date_text=date or "date not recorded") as doc:
        p = doc.page("Comparison of two array builds")
        p.table(["", "A", "B"], _build_rows(comp), [0.2, 0.4, 0.4], align="lll", size=8)
        p.text(f"A: {comp.a.folder}\nB: {comp.b.folder}", size=7.5)
        p.space(0.1)
        p.heading("Figures of merit (lower is better)", size=11)
        rows = [[f.label, f.unit, _cell(f.summary_a, f.unit), _cell(f.summary_b, f.unit),
                 DASH if f.p_a_better is None else f"{f.p_a_better:.3f}", f.verdict]
                for f in comp.figures]
        p.table(["figure", "unit", "A", "B", "P(A better)", "verdict"], rows,
                [0.24, 0.06, 0.2, 0.2, 0.1, 0.2], align="llrrrl", size=7)
        if comp.probabilities:
            p.text("A and B: posterior median [90 % interval]. P(A better) is the posterior "
                   "probability that A's figure is lower than B's, from random pairs of draws of "
                   f"the two posteriors (seed {comp.seed}). Verdict: 'A better' when P >= "
                   f"{THRESHOLD}, 'B better' when P <= {1 - THRESHOLD:.2f} (the P shown is then "
                   "B's), otherwise 'no clear difference'. Two builds of the same hardware show "
                   "a clear difference on about one figure in ten by chance.", size=8)
        else:
            p.text("Probabilities are unavailable: at least one build has no posterior draws "
                   "(least squares), so only the point values are compared.", size=9,
                   weight="bold")
        for n in comp.notes:
            p.text("Note: " + n, size=8)
        doc.add(p)

        p = doc.page("Figures side by side")
        p.text("Each panel: A (black circle, solid) above B (grey square, dashed); dot at the "
               "median, bar over the 90 % interval of the posterior draws.", size=8)
        n = len(comp.figures)
        ncol = 3
        nrow = int(np.ceil(n / ncol))
        gs = p.grid(min(p.remaining, 1.7 * nrow + 0.3), nrow, ncol, hspace=1.0, wspace=0.35,
                    pad_left=0.3, pad_top=0.5)
        for k, f in enumerate(comp.figures):
            ax = p.fig.add_subplot(gs[k // ncol, k % ncol])
            plots.intervals(ax, [f.summary_a, f.summary_b], ["A", "B"], styles=_AB, unit=f.unit)
            ax.set_title(f"{f.label}\n{f.verdict}", fontsize=7.5)
        doc.add(p)

        if comp.probabilities:
            p = doc.page("Posterior draws of each figure")
            p.text("Histograms of the draws: A filled grey, B as a black outline.", size=8)
            gs = p.grid(min(p.remaining, 1.7 * nrow + 0.3), nrow, ncol, hspace=0.9,
                        wspace=0.3, pad_left=0.3, pad_top=0.4)
            for k, f in enumerate(comp.figures):
                ax = p.fig.add_subplot(gs[k // ncol, k % ncol])
                lo = min(f.a.min(), f.b.min())
                hi = max(f.a.max(), f.b.max())
                bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 40)
                ax.hist(f.a, bins=bins, color=plots.BAND, density=True)
                ax.hist(f.b, bins=bins, histtype="step", color=plots.INK, density=True, lw=1.0)
                ax.set_yticks([])
                ax.set_xlabel(f.unit)
                ax.set_title(f.label, fontsize=7.5)
                ax.xaxis.set_major_locator(MaxNLocator(3))
            doc.add(p)
    return path
