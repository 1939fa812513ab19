"""The fleet summary of a batch: every build's headline figures with intervals, and outliers.

Outliers: for each figure, a build is compared with the *other* builds (leave
one out): their posterior medians give the fleet's mean and build-to-build sd
``s`` (m builds), and so the fleet's :data:`PREDICTION` prediction interval for
one more build, ``mean +- t_{m-1} s sqrt(1 + 1/m)`` (Student t). The
probability that the build differs from the fleet is the posterior probability
that its figure lies outside that interval (its own draws, through 101 stored
quantiles); it is flagged when that probability is at least :data:`OUTLIER_P`.
With fewer than :data:`MIN_BUILDS` successful builds there is no fleet to
compare with and nothing is flagged. Builds of one design drawn from the same
prior are expected to show about ``(1 - PREDICTION)`` x (builds x figures)
chance flags: 0.2 in a batch of 20 builds and 10 figures.

Written: ``fleet.csv`` (one row per build and figure), ``fleet.md`` (a table)
and ``fleet.pdf`` (the table and a page of every figure as intervals per build).
"""

from __future__ import annotations

import csv
import os

import numpy as np

__all__ = ["MIN_BUILDS", "OUTLIER_P", "PREDICTION", "outliers", "write_summary"]

PREDICTION = 0.999
OUTLIER_P = 0.95
MIN_BUILDS = 4


def outliers(results):
    """Per figure and build, the probability that the build differs from the rest of the fleet.

    Parameters
    ----------
    results : list of dict
        Build results (``status``, ``name``, ``figures`` with ``median`` and ``quantiles``).

    Returns
    -------
    dict of (build, figure key) to (probability, flagged, direction)
        ``direction`` is ``"high"`` or ``"low"``.
    """
    ok = [r for r in results if r.get("status") == "ok"]
    out = {}
    if len(ok) < MIN_BUILDS:
        return out
    keys = sorted({k for r in ok for k in r["figures"]})
    for key in keys:
        have = [r for r in ok if key in r["figures"]]
        if len(have) < MIN_BUILDS:
            continue
        from scipy import stats

        med = np.array([r["figures"][key]["median"] for r in have])
        for i, r in enumerate(have):
            others = np.delete(med, i)
            m = len(others)
            c = float(np.mean(others))
            sd = max(float(np.std(others, ddof=1)), 1e-12 * max(abs(c), 1.0))
            half = float(stats.t.ppf(0.5 + PREDICTION / 2, m - 1)) * sd * np.sqrt(1 + 1 / m)
            q = np.asarray(r["figures"][key]["quantiles"], float)
            p = float(np.mean(np.abs(q - c) > half))      # posterior mass outside the interval
            out[(r["name"], key)] = (p, p >= OUTLIER_P, "high" if med[i] > c else "low")
    return out


def _rows(results, flags):
    rows = []
    for r in results:
        base = {"build": r["name"], "status": r["status"],
                "converged": r.get("converged"), "passed": r.get("passed"),
                "error": r.get("error") or ""}
        if r["status"] != "ok":
            rows.append({**base, "figure": "", "unit": "", "median": "", "lo": "", "hi": "",
                         "p_differs": "", "outlier": ""})
            continue
        for key, f in r["figures"].items():
            p, flag, direction = flags.get((r["name"], key), (None, False, ""))
            rows.append({**base, "figure": f["label"], "unit": f["unit"],
                         "median": f"{f['median']:.6g}", "lo": f"{f['lo']:.6g}",
                         "hi": f"{f['hi']:.6g}",
                         "p_differs": "" if p is None else f"{p:.3f}",
                         "outlier": direction if flag else ""})
    return rows


def _verdict(r):
    if r["status"] != "ok":
        return "FAILED"
    if r.get("passed") is None:
        return "converged" if r.get("converged") else "NOT converged"
    return "PASS" if r["passed"] else "FAIL"


def write_summary(results, out_dir, title="Fleet summary"):
    """Write ``fleet.csv``, ``fleet.md`` and ``fleet.pdf``; return their paths and the flags."""
    flags = outliers(results)
    rows = _rows(results, flags)
    csv_path = os.path.join(out_dir, "fleet.csv")
    fields = ["build", "status", "converged", "passed", "figure", "unit", "median", "lo",
              "hi", "p_differs", "outlier", "error"]
    with open(csv_path, "w", encoding="utf-8", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    md_path = os.path.join(out_dir, "fleet.md")
    keys = sorted({k for r in results if r["status"] == "ok" for k in r["figures"]})
    labels = {}
    for r in results:
        for k, f in r.get("figures", {}).items():
            labels[k] = f"{f['label']} ({f['unit']})"
    lines = [f"# {title}", "", f"{len(results)} builds: "
             f"{sum(r['status'] == 'ok' for r in results)} calibrated, "
             f"{sum(r['status'] != 'ok' for r in results)} failed. Figures: posterior median "
             "[90 % interval]; an outlier is flagged (**!**) with the probability that the build "
             f"lies outside the other builds' {100 * PREDICTION:g} % prediction interval "
             f"(flagged at P >= {OUTLIER_P}).", "",
             "| build | verdict | " + " | ".join(labels[k] for k in keys) + " |",
             "|---|---|" + "---|" * len(keys)]
    for r in results:
        cells = []
        for k in keys:
            f = r.get("figures", {}).get(k)
            if f is None:
                cells.append("")
                continue
            p, flag, _ = flags.get((r["name"], k), (None, False, ""))
            mark = f" **! P={p:.2f}**" if flag else ""
            cells.append(f"{f['median']:.4g} [{f['lo']:.4g}, {f['hi']:.4g}]{mark}")
        lines.append(f"| {r['name']} | {_verdict(r)} | " + " | ".join(cells) + " |")
    failed = [r for r in results if r["status"] != "ok"]
    if failed:
        lines += ["", "## Failed builds", ""] + [f"- {r['name']}: {r['error']}" for r in failed]
    with open(md_path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    pdf_path = os.path.join(out_dir, "fleet.pdf")
    _pdf(results, flags, keys, labels, pdf_path, title)
    return {"csv": csv_path, "md": md_path, "pdf": pdf_path, "flags": flags}


def _pdf(results, flags, keys, labels, path, title):
    from bayescal.report import plots
    from bayescal.report.layout import PdfDoc

    ok = [r for r in results if r["status"] == "ok"]
    with PdfDoc(path, title=title, subject="Fleet summary of a batch of array builds") as doc:
        p = doc.page(title)
        p.text(f"{len(results)} builds, {len(ok)} calibrated, {len(results) - len(ok)} failed. "
               "Median [90 % interval] of each headline figure; '!' marks an outlier among the "
               f"builds, with the probability that it lies outside the other builds' "
               f"{100 * PREDICTION:g} % prediction interval.", size=8)
        head = ["build", "verdict"] + [labels[k].split(" (")[0][:18] for k in keys[:5]]
        rows = []
        for r in results:
            row = [r["name"][:16], _verdict(r)]
            for k in keys[:5]:
                f = r.get("figures", {}).get(k)
                if f is None:
                    row.append("")
                    continue
                pr, flag, _ = flags.get((r["name"], k), (None, False, ""))
                row.append(f"{f['median']:.3g} [{f['lo']:.3g}, {f['hi']:.3g}]"
                           + (f" ! {pr:.2f}" if flag else ""))
            rows.append(row)
        widths = [0.14, 0.1] + [0.76 / max(len(keys[:5]), 1)] * len(keys[:5])
        p.table(head, rows[:45], widths, size=6)
        for r in results:
            if r["status"] != "ok":
                p.text(f"{r['name']}: {r['error']}"[:300], size=7)
        doc.add(p)
        if ok and keys:
            p = doc.page("Headline figures, build by build")
            ncol = 3
            nrow = int(np.ceil(len(keys) / ncol))
            gs = p.grid(min(p.remaining, 2.4 * nrow + 0.3), nrow, ncol, hspace=0.8,
                        wspace=0.6, pad_left=0.6, pad_top=0.4)
            for j, k in enumerate(keys):
                ax = p.fig.add_subplot(gs[j // ncol, j % ncol])
                have = [r for r in ok if k in r["figures"]]
                rows_ = [(r["figures"][k]["median"], r["figures"][k]["lo"],
                          r["figures"][k]["hi"]) for r in have]
                names = [("! " if flags.get((r["name"], k), (0, False))[1] else "") +
                         r["name"][:12] for r in have]
                plots.intervals(ax, rows_, names, styles=[{"color": "black", "marker": "o"}],
                                unit=labels[k].split("(")[-1].rstrip(")"))
                ax.tick_params(axis="y", labelsize=max(3, 7 - len(have) // 8))
                ax.set_title(labels[k].split(" (")[0], fontsize=7)
            doc.add(p)
