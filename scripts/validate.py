#!/usr/bin/env python
"""The honesty study: do the calibration's 90 % intervals contain the truth 90 % of the time?

Over many simulated 4-sensor cross arrays whose errors are drawn from the
fluxgate prior (method.md section 5, "Honesty check"):

- every sensor's errors from :func:`bayescal.simulate.draw_errors` (fluxgate
  priors: offsets, scale, non-orthogonality, soft iron, mounting rotation);
- the site's true total field from its prior N(total_nT, sd_nT) of the array
  file (the absolute scale of every matrix rides on it), or, for a third of the
  arrays (every attitude and length), a 30 nT diurnal drift recorded per epoch
  in an ``F_ref`` column;
- the noise sd per sensor from the model's noise prior (log-normal, median
  1 nT, log-sd 1), kept within [0.2, 10] nT;
- a mix of attitude sequences (full sphere, +-30 deg tilt, +-15 deg tilt) and
  of recording lengths (600, 1500, 3000 epochs).

Each array is calibrated with ``method="bayes"``; the calibration is written
to ``calibration.json`` and read back, and for every offset and every matrix
entry (the reference's three structural zeros excluded) the study records
whether its ``hdi90`` contains the truth, the z-score (mean - truth) / sd and
the rank of the truth among the posterior draws. The same sensors then fly a
level survey line past a magnetic dipole; :func:`bayescal.propagate.propagate`
gives 90 % tensor bands (calibration draws and noise) and the study records
the fraction of epochs x elements whose band contains the true tensor.

The true tensor is the one a perfectly calibrated, noise-free array reads
(the cross's finite differences of the true fields); the analytic gradient at
the array centre differs from it by the finite-difference truncation error,
which is reported beside it but is not a calibration matter.

Usage (regenerates reports/validation.md, reports/validation_*.png and
reports/validation_results.json)::

    python scripts/validate.py --arrays 50 --seed 0
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bayescal.bayes.priors import priors_for  # noqa: E402
from bayescal.calib.propagate import propagate  # noqa: E402
from bayescal.calib.tensor import tensor_columns, tensor_operator  # noqa: E402
from bayescal.io.arrayfile import read_array  # noqa: E402
from bayescal.io.calibfile import read_calibration, write_calibration  # noqa: E402
from bayescal.io.draws import draws_from_posterior  # noqa: E402
from bayescal.pipeline import calibrate  # noqa: E402
from bayescal.simulate import draw_errors, simulate  # noqa: E402

SCENARIOS = [("sphere", 30.0), ("tilt30", 30.0), ("tilt30", 15.0)]
LENGTHS = [600, 1500, 3000]
LEVEL = 90.0


def wilson(k, n, z=1.96):
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z**2 / n
    c = (p + z**2 / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / d
    return (c - h, c + h)


def cluster_ci(per_array, rng, n_boot=2000):
    """95 % bootstrap interval of the pooled coverage, resampling whole arrays.

    ``per_array`` is a list of (inside, total) pairs; the checks within one
    array are correlated (one calibration), so this is the honest interval.
    """
    a = np.array(per_array, float)
    idx = rng.integers(0, len(a), (n_boot, len(a)))
    cov = a[idx, 0].sum(axis=1) / a[idx, 1].sum(axis=1)
    return tuple(np.quantile(cov, [0.025, 0.975]))


def one_array(k, seed, array, workdir):
    """Simulate, calibrate and check one array. Returns a dict of results."""
    ss = np.random.SeedSequence([seed, k])
    rng = np.random.default_rng(ss)
    sim_seed, survey_seed, cal_seed = (int(v) for v in rng.integers(0, 2**31, 3))
    att, tilt = SCENARIOS[k % len(SCENARIOS)]
    n = LENGTHS[(k // len(SCENARIOS)) % len(LENGTHS)]
    drift = 30.0 if (k // 9) % 3 == 1 else 0.0   # every attitude and length, both ways
    names = array.names
    S = len(names)
    pri = priors_for(array.sensor_type, array.priors, array.path)
    noise = np.clip(np.exp(np.log(pri.noise_median_nT) + pri.noise_log_sd * rng.standard_normal(S)),
                    0.2, 10.0)
    errors = draw_errors(S, array.ref_index, array.sensor_type, pri, noise, rng)
    F_true = float(rng.normal(array.field.total(), array.field.sd_nT))
    sim = simulate(array, n=n, noise_nT=noise, attitudes=att, seed=sim_seed, errors=errors,
                   drift_nT=drift, field_total_nT=F_true, tilt_deg=tilt)
    t0 = time.perf_counter()
    cal, post = calibrate(sim.recording, array, method="bayes", seed=cal_seed, max_seconds=120.0)
    secs = time.perf_counter() - t0
    path = os.path.join(workdir, f"calibration_{k}.json")
    write_calibration(cal, path)
    cj = read_calibration(path)
    raw = json.loads(Path(path).read_text())
    truth = sim.truth
    draws = draws_from_posterior(post, names)
    D_off, D_mat = draws["offset_nT"], draws["matrix"]
    off = {"inside": [], "z": [], "rank": []}
    mat = {"inside": [], "z": [], "rank": [], "diag": []}
    for i, s in enumerate(names):
        q = raw["sensors"][s]
        for a in range(3):
            lo, hi = q["offset_nT"]["hdi90"][a]
            tv = truth.offsets[i, a]
            off["inside"].append(bool(lo <= tv <= hi))
            off["z"].append((q["offset_nT"]["mean"][a] - tv) / q["offset_nT"]["sd"][a])
            off["rank"].append(float(np.mean(D_off[:, i, a] < tv)))
        for r in range(3):
            for c in range(3):
                if i == array.ref_index and r > c:
                    continue   # structural zero of the upper-triangular reference
                lo, hi = q["matrix"]["hdi90"][r][c]
                tv = truth.matrices[i, r, c]
                mat["inside"].append(bool(lo <= tv <= hi))
                mat["z"].append((q["matrix"]["mean"][r][c] - tv) / q["matrix"]["sd"][r][c])
                mat["rank"].append(float(np.mean(D_mat[:, i, r, c] < tv)))
                mat["diag"].append(r == c)
    # a survey line past a dipole, same sensors
    mdir = rng.normal(size=3)
    dip = {"position_m": [0.0, float(rng.uniform(-1.0, 1.0)), -float(rng.uniform(2.0, 3.0))],
           "moment_Am2": (float(rng.uniform(50.0, 200.0)) * mdir / np.linalg.norm(mdir)).tolist()}
    sv = simulate(array, n=300, noise_nT=noise, attitudes="survey", seed=survey_seed,
                  errors=errors, dipole=dip, field_total_nT=F_true)
    xs = sv.recording.stacked(names)
    bands = propagate(cj, xs, draws, level=LEVEL, n_draws=400, seed=cal_seed)
    op = tensor_operator(array.positions)
    g_true = np.stack(list(tensor_columns(op(sv.true_fields)).values()), axis=1)
    g_analytic = np.stack(list(tensor_columns(sv.true_tensor).values()), axis=1)
    inside_t = (bands.lo <= g_true) & (g_true <= bands.hi)
    # the calibration (systematic) part alone: the draws' 90 % interval of the tensor of
    # these very readings must contain what the TRUE calibration makes of them (same noise)
    idx = draws.subsample(400, cal_seed)
    b_d = np.einsum("dsab,dnsb->dnsa", D_mat[idx], xs[None] - D_off[idx][:, None])
    g_d = np.stack(list(tensor_columns(op(b_d)).values()), axis=-1)      # (D, N, 6)
    q = (1.0 - LEVEL / 100.0) / 2.0
    c_lo, c_hi = np.quantile(g_d, [q, 1.0 - q], axis=0)
    g_tc = np.stack(list(tensor_columns(op(truth.correct(xs))).values()), axis=1)
    inside_c = (c_lo <= g_tc) & (g_tc <= c_hi)
    inside_a = (bands.lo <= g_analytic) & (g_analytic <= bands.hi)
    trunc = float(np.sqrt(np.mean((g_true - g_analytic) ** 2)))
    d = cal.diagnostics
    return {
        "k": k, "attitudes": att, "tilt_deg": tilt if att != "sphere" else None, "epochs": n,
        "drift_nT": drift, "field_true_nT": F_true, "noise_nT": noise.tolist(),
        "converged": bool(d["converged"]), "rhat_max": d["rhat_max"],
        "ess_bulk_min": d["ess_bulk_min"], "seconds": round(secs, 2),
        "offsets": off, "matrix": mat,
        "tensor": {"inside": int(inside_t.sum()), "total": int(inside_t.size),
                   "inside_analytic": int(inside_a.sum()),
                   "inside_calibration_part": int(inside_c.sum()),
                   "per_element": inside_t.mean(axis=0).tolist(),
                   "band_halfwidth_nT_per_m": float(np.mean(bands.hi - bands.lo) / 2),
                   "cal_sd_nT_per_m": float(np.mean(bands.cal_sd)),
                   "noise_sd_nT_per_m": float(np.mean(bands.noise_sd)),
                   "truncation_rms_nT_per_m": trunc,
                   "peak_nT_per_m": float(np.max(np.abs(g_true)))},
    }


def summarise(results, seed):
    """Pooled coverage per quantity with binomial and array-bootstrap intervals."""
    rng = np.random.default_rng(seed)
    rows = {}

    def add(name, per_array):
        k = sum(a for a, _ in per_array)
        n = sum(b for _, b in per_array)
        rows[name] = {"inside": int(k), "n": int(n), "coverage": k / n,
                      "wilson95": wilson(k, n), "array_bootstrap95": cluster_ci(per_array, rng),
                      "arrays": len(per_array)}

    add("offsets", [(sum(r["offsets"]["inside"]), len(r["offsets"]["inside"])) for r in results])
    add("matrix entries", [(sum(r["matrix"]["inside"]), len(r["matrix"]["inside"]))
                           for r in results])
    add("matrix diagonal", [(sum(i for i, d in zip(r["matrix"]["inside"], r["matrix"]["diag"],
                                                    strict=True) if d),
                             sum(r["matrix"]["diag"])) for r in results])
    add("matrix off-diagonal", [(sum(i for i, d in zip(r["matrix"]["inside"], r["matrix"]["diag"],
                                                        strict=True) if not d),
                                 len(r["matrix"]["diag"]) - sum(r["matrix"]["diag"]))
                                for r in results])
    add("tensor bands", [(r["tensor"]["inside"], r["tensor"]["total"]) for r in results])
    add("tensor bands (analytic gradient)", [(r["tensor"]["inside_analytic"],
                                              r["tensor"]["total"]) for r in results])
    add("tensor calibration band alone", [(r["tensor"]["inside_calibration_part"],
                                           r["tensor"]["total"]) for r in results])
    by = {}
    for r in results:
        key = r["attitudes"] + (f" +-{r['tilt_deg']:g} deg" if r["tilt_deg"] else "")
        by.setdefault(key, []).append(r)
    groups = {}
    for key, rs in by.items():
        groups[key] = {
            "arrays": len(rs),
            "offsets": float(np.mean(np.concatenate([r["offsets"]["inside"] for r in rs]))),
            "matrix": float(np.mean(np.concatenate([r["matrix"]["inside"] for r in rs]))),
            "tensor": sum(r["tensor"]["inside"] for r in rs) / sum(r["tensor"]["total"]
                                                                   for r in rs)}
    return rows, groups


def plots(results, rows, out):
    """validation_coverage.png and validation_ranks.png under ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ["offsets", "matrix entries", "matrix diagonal", "matrix off-diagonal",
             "tensor bands", "tensor calibration band alone"]
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    y = np.arange(len(names))
    for j, nm in enumerate(names):
        r = rows[nm]
        c = 100 * r["coverage"]
        lo, hi = (100 * v for v in r["wilson95"])
        blo, bhi = (100 * v for v in r["array_bootstrap95"])
        ax.plot([blo, bhi], [j, j], color="0.7", lw=6, solid_capstyle="butt",
                label="95 % (arrays resampled)" if j == 0 else None)
        ax.errorbar(c, j, xerr=[[c - lo], [hi - c]], fmt="o", color="C0", capsize=4,
                    label="coverage, 95 % binomial" if j == 0 else None)
        ax.text(bhi + 0.6, j, f"{c:.1f} % (n={r['n']})", va="center", fontsize=8)
    ax.axvspan(85, 95, color="C2", alpha=0.12, label="target 85-95 %")
    ax.axvline(90, color="C2", lw=1)
    ax.set_yticks(y, names)
    ax.set_xlim(60, 105)
    ax.invert_yaxis()
    ax.set_xlabel("fraction of 90 % intervals that contain the truth (%)")
    ax.set_title(f"Honesty study: {len(results)} simulated arrays")
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "validation_coverage.png", dpi=120)
    plt.close(fig)

    fig, axs = plt.subplots(1, 3, figsize=(10, 3.2))
    zo = np.concatenate([r["offsets"]["z"] for r in results])
    zm = np.concatenate([r["matrix"]["z"] for r in results])
    ranks = np.concatenate([r["offsets"]["rank"] for r in results]
                           + [r["matrix"]["rank"] for r in results])
    grid = np.linspace(-4, 4, 200)
    for ax, z, t in ((axs[0], zo, "offsets"), (axs[1], zm, "matrix entries")):
        ax.hist(np.clip(z, -4, 4), bins=32, range=(-4, 4), density=True, color="C0", alpha=0.7)
        ax.plot(grid, np.exp(-grid**2 / 2) / np.sqrt(2 * np.pi), "k", lw=1)
        ax.set_title(f"z = (mean - truth) / sd: {t}\nsd of z = {np.std(z):.2f}", fontsize=9)
    axs[2].hist(ranks, bins=20, range=(0, 1), density=True, color="C1", alpha=0.7)
    axs[2].axhline(1, color="k", lw=1)
    axs[2].set_title("rank of the truth among the draws\n(uniform if calibrated)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "validation_ranks.png", dpi=120)
    plt.close(fig)


def fmt_ci(ci):
    return f"{100 * ci[0]:.1f}-{100 * ci[1]:.1f}"


def write_report(results, rows, groups, args, out, seconds):
    conv = sum(r["converged"] for r in results)
    ok = all(0.85 <= rows[k]["coverage"] <= 0.95
             for k in ("offsets", "matrix entries", "tensor bands"))
    zo = np.concatenate([r["offsets"]["z"] for r in results])
    zm = np.concatenate([r["matrix"]["z"] for r in results])
    t = [r["tensor"] for r in results]
    L = []
    L.append("# Honesty study: coverage of the Bayesian calibration's 90 % intervals\n")
    L.append(f"Generated by `python scripts/validate.py --arrays {args.arrays} --seed {args.seed}` "
             f"({len(results)} arrays, {seconds / 60:.1f} min on this machine). "
             "Everything here (this page, the plots, `validation_results.json`) is regenerated "
             "by that one command.\n")
    L.append("## Result\n")
    L.append(f"**{'PASS' if ok else 'FAIL'}**: the target is 85-95 % coverage of the 90 % "
             "intervals for offsets, matrix entries and tensor bands.\n")
    L.append("| quantity | inside / checks | coverage | 95 % binomial | 95 % arrays resampled |")
    L.append("|---|---|---|---|---|")
    for k, r in rows.items():
        L.append(f"| {k} | {r['inside']} / {r['n']} | **{100 * r['coverage']:.1f} %** | "
                 f"{fmt_ci(r['wilson95'])} % | {fmt_ci(r['array_bootstrap95'])} % |")
    L.append("")
    L.append("The binomial interval treats every check as independent; they are not (the 12 "
             "offsets and 33 matrix entries of one array come from one calibration, the 300 x 6 "
             "tensor checks of one survey from one set of draws), so the interval that resamples "
             "whole arrays is the honest one.\n")
    L.append(f"- z-scores (mean - truth) / sd: offsets mean {np.mean(zo):+.2f}, "
             f"sd {np.std(zo):.2f}; "
             f"matrix entries mean {np.mean(zm):+.2f}, sd {np.std(zm):.2f} (1.00 if calibrated).")
    L.append(f"- converged: {conv} of {len(results)} posteriors (R-hat <= 1.01, ESS >= 400); "
             f"worst R-hat {max(r['rhat_max'] for r in results):.4f}, smallest bulk ESS "
             f"{min(r['ess_bulk_min'] for r in results)}.")
    hw = np.mean([x["band_halfwidth_nT_per_m"] for x in t])
    L.append(f"- tensor bands: mean half-width {hw:.2f} nT/m, of which calibration sd "
             f"{np.mean([x['cal_sd_nT_per_m'] for x in t]):.3f} nT/m "
             f"and noise sd {np.mean([x['noise_sd_nT_per_m'] for x in t]):.2f} nT/m; dipole "
             f"signal up to {np.median([x['peak_nT_per_m'] for x in t]):.0f} nT/m (median peak).")
    L.append("- the tensor band is mostly noise (above), so the calibration's own share is "
             "checked apart: the 90 % interval of the tensor over the posterior draws, applied to "
             "the survey's own readings, against the tensor that the TRUE calibration makes of "
             "the same readings (same noise): row \"tensor calibration band alone\".")
    L.append(f"- finite-difference truncation (analytic gradient at the centre vs what a perfect "
             f"cross reads): rms {np.mean([x['truncation_rms_nT_per_m'] for x in t]):.3f} nT/m; "
             "the bands are checked against what a perfect cross reads (first tensor row) and, "
             "for information, against the analytic gradient.")
    L.append(f"- calibration time per array: median "
             f"{np.median([r['seconds'] for r in results]):.1f} s, "
             f"max {max(r['seconds'] for r in results):.1f} s.\n")
    L.append("By attitude sequence:\n")
    L.append("| attitudes | arrays | offsets | matrix entries | tensor bands |")
    L.append("|---|---|---|---|---|")
    for k, g in groups.items():
        L.append(f"| {k} | {g['arrays']} | {100 * g['offsets']:.1f} % | {100 * g['matrix']:.1f} % |"
                 f" {100 * g['tensor']:.1f} % |")
    L.append("")
    L.append("![coverage](validation_coverage.png)\n")
    L.append("![z-scores and ranks](validation_ranks.png)\n")
    L.append("## Method\n")
    L.append(
        "For array k (k = 0 .. arrays-1) every random number comes from "
        f"`numpy.random.SeedSequence([seed, k])` (seed {args.seed}), so one array can be rerun "
        "alone. The array is `data/cross4-demo.toml` (4 fluxgates, planar cross, +-0.1 m; site "
        "field prior 54000 +- 20 nT).\n")
    L.append(
        "1. Errors: `draw_errors` with the fluxgate priors (offset sd 100 nT, scale sd 1 %, "
        "non-orthogonality sd 0.2 deg, soft-iron sd 1e-3, mounting misalignment sd 0.5 deg); "
        "noise sd per sensor from the model's log-normal noise prior (median 1 nT, log-sd 1), "
        "clipped to [0.2, 10] nT.\n"
        "2. Field: the true total field is drawn from the array file's prior N(54000, 20) nT, "
        "since the absolute scale of every matrix rides on it: with the field fixed at the prior "
        "mean, the matrix diagonals would be over-covered; for a third of the arrays "
        "(k // 9 = 1 mod 3: every attitude and length) a 30 nT drift is recorded per epoch "
        "in `F_ref` instead (scale known from the reference).\n"
        "3. Recording: attitudes cycle through full sphere, +-30 deg tilt, +-15 deg tilt (any "
        "heading); lengths cycle through 600, 1500, 3000 epochs.\n"
        "4. Calibration: `calibrate(..., method=\"bayes\")` with the default convergence "
        "criteria; `calibration.json` is written and read back, and its `hdi90` decides "
        "inside/outside for each offset (12 per array) and each matrix entry (33: the "
        "reference's upper triangle and the other sensors' full matrices; the truth is in the "
        "output frame of interfaces.md 5, the reference sensor's own frame).\n"
        "5. Tensor: the same sensors on a level survey line of 300 epochs over 10 m past a "
        "dipole (50-200 A m^2, random direction, 2-3 m below the line); `propagate` with 400 "
        "posterior draws at the 90 % level; a check per epoch and tensor element.\n")
    L.append("## How to rerun\n")
    L.append("```\n.venv/bin/python scripts/validate.py --arrays 50 --seed 0\n```\n")
    L.append("Options: `--arrays N`, `--seed K`, `--out DIR` (default `reports/`). Results per "
             "array (coverage flags, z-scores, ranks, diagnostics) are in "
             "`validation_results.json`.\n")
    (out / "validation.md").write_text("\n".join(L) + "\n")
    return ok


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arrays", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(REPO / "reports"))
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    array = read_array(REPO / "data" / "cross4-demo.toml")
    t0 = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory() as work:
        for k in range(args.arrays):
            r = one_array(k, args.seed, array, work)
            results.append(r)
            print(f"[{k + 1}/{args.arrays}] {r['attitudes']} {r['epochs']} epochs "
                  f"drift {r['drift_nT']:g}: offsets {np.mean(r['offsets']['inside']):.2f} "
                  f"matrix {np.mean(r['matrix']['inside']):.2f} tensor "
                  f"{r['tensor']['inside'] / r['tensor']['total']:.2f} "
                  f"conv {r['converged']} ({r['seconds']:.1f} s)", flush=True)
    seconds = time.perf_counter() - t0
    rows, groups = summarise(results, args.seed)
    (out / "validation_results.json").write_text(json.dumps(
        {"seed": args.seed, "arrays": args.arrays, "summary": rows, "by_attitudes": groups,
         "results": results}, indent=1, default=float))
    plots(results, rows, out)
    ok = write_report(results, rows, groups, args, out, seconds)
    for k, r in rows.items():
        print(f"{k:34s} {100 * r['coverage']:5.1f} %  (n={r['n']}, arrays-resampled 95 % "
              f"{fmt_ci(r['array_bootstrap95'])} %)")
    print(f"wrote {out / 'validation.md'} ({'PASS' if ok else 'FAIL'})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
