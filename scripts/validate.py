#!/usr/bin/env python
"""The honesty study: do the calibration's 90 % intervals hold the truth 90 % of the time?

The truth is NOT drawn from the model's priors: every sensor's errors come from
the realistic hardware ranges of :data:`bayescal.simulate.HARDWARE_RANGES`
(uniform within +-range: offsets, scale, non-orthogonality, soft iron,
mounting misalignment; noise log-uniform), so the study checks the calibration
against hardware, not against its own assumptions. The site's true total field
is drawn from the array file's field prior.

Regimes (full factorial):

- attitudes: full sphere, +-30 deg tilt, +-10 deg tilt (any heading), planar
  (heading only);
- epochs N = 40, 300, 3000;
- sensor sizes: fluxgate and MEMS (the array file's ``sensor_type`` is withheld,
  so the calibration must choose it from the data; ``--give-type`` gives it);
- arrays: the 4-sensor cross (``data/cross4-demo.toml``) and the 8-sensor ring
  (``data/ring8.toml``).

Per calibrated array (``bayescal.calibrate``, default criteria; only the public
API and ``calibration.json`` are used, so the study measures whatever engine
is installed): for every offset and matrix entry (the reference's structural
zeros excluded) whether the 90 % HDI holds the truth, the z-score
(mean - truth) / sd and the rank of the truth among the draws; then a level
survey line past a dipole with the same sensors, and the fraction of
epochs x tensor elements whose 90 % band (calibration draws and noise,
:func:`bayescal.calib.propagate.propagate`) holds the tensor that a perfectly
calibrated, noise-free array reads. A calibration that raises is counted and
named, never dropped silently.

Usage::

    python scripts/validate.py                       # 2 arrays per regime
    python scripts/validate.py --arrays 5 --seed 0   # bigger
    python scripts/validate.py --quick               # a few regimes, for CI

writes ``reports/validation.md``, ``reports/validation_ranks.png`` and
``reports/validation_results.json`` (``--out`` to change the folder).
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import math
import sys
import time
import traceback
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import bayescal  # noqa: E402
from bayescal.bayes.priors import Priors  # noqa: E402
from bayescal.calib.propagate import propagate  # noqa: E402
from bayescal.calib.tensor import tensor_columns, tensor_operator  # noqa: E402
from bayescal.io.arrayfile import read_array  # noqa: E402
from bayescal.io.draws import draws_from_posterior  # noqa: E402
from bayescal.simulate import HARDWARE_RANGES, draw_errors, simulate  # noqa: E402

ATTITUDES = {"sphere": ("sphere", 0.0), "tilt30": ("tilt30", 30.0),
             "tilt10": ("tilt30", 10.0), "planar": ("planar", 0.0)}
LENGTHS = (40, 300, 3000)
KINDS = ("fluxgate", "mems")
ARRAYS = {"cross4": "data/cross4-demo.toml", "ring8": "data/ring8.toml"}
LEVEL = 90.0
DETERMINED = 0.5   # a principal direction is determined below this posterior sd / prior sd
QUICK = [("sphere", 300, "fluxgate", "cross4"), ("planar", 300, "fluxgate", "cross4"),
         ("sphere", 300, "mems", "cross4")]


def wilson(k, n, z=1.96):
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z**2 / n
    c = (p + z**2 / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / d
    return (c - h, c + h)


def _array(key, kind, give_type):
    a = copy.deepcopy(read_array(REPO / ARRAYS[key]))
    a.sensor_type = kind
    for s in a.sensors:
        s.sensor_type = kind
        s.sensor_type_given = bool(give_type)
    return a


def one_case(regime, k, seed, give_type=False, max_seconds=60.0, n_draws=300, **options):
    """Simulate, calibrate and check one array of one regime. Returns a dict.

    ``options`` (e.g. ``direction``, ``bias_check``) are passed to :func:`bayescal.calibrate`.
    """
    att_key, n, kind, akey = regime
    ss = np.random.SeedSequence([seed, LENGTHS.index(n) if n in LENGTHS else n,
                                 list(ATTITUDES).index(att_key), KINDS.index(kind),
                                 list(ARRAYS).index(akey), k])
    rng = np.random.default_rng(ss)
    sim_seed, survey_seed, cal_seed = (int(v) for v in rng.integers(0, 2**31, 3))
    array = _array(akey, kind, give_type)
    names, S = array.names, len(array.sensors)
    errors = draw_errors(S, array.ref_index, kind, noise_nT=None, rng=rng, ranges=kind)
    noise = np.array([e.noise_nT for e in errors])
    F_true = float(rng.normal(array.field.total(), array.field.sd_nT))
    att, tilt = ATTITUDES[att_key]
    out = {"regime": "/".join(map(str, regime)), "attitudes": att_key, "epochs": n,
           "kind": kind, "array": akey, "k": k, "noise_nT": noise.tolist()}
    sim = simulate(array, n=n, noise_nT=noise, attitudes=att, seed=sim_seed, errors=errors,
                   field_total_nT=F_true, tilt_deg=tilt or 30.0)
    t0 = time.perf_counter()
    try:
        cal, post = bayescal.calibrate(sim.recording, array, method="bayes", seed=cal_seed,
                                       max_seconds=max_seconds, **options)
    except Exception as exc:
        out.update(error=f"{type(exc).__name__}: {exc}"[:300], seconds=time.perf_counter() - t0,
                   trace=traceback.format_exc(limit=3)[-600:])
        return out
    out["seconds"] = round(time.perf_counter() - t0, 2)
    d = cal.diagnostics
    out.update(converged=bool(d.get("converged")), rhat_max=d.get("rhat_max"),
               ess_bulk_min=d.get("ess_bulk_min"), path=d.get("posterior_path"),
               proposal=d.get("psis_proposal"), khat=d.get("psis_khat"))
    chosen = d.get("sensor_type_chosen") or {}
    out["type_chosen"] = sorted({v.get("sensor_type") for v in chosen.values()})
    out["prior_conflicts"] = len(d.get("prior_conflicts") or [])
    idf = (d.get("identifiability") or {}).get("summary")
    if idf:
        out["identifiability"] = idf
    truth = sim.truth
    draws = draws_from_posterior(post, names)
    D_off, D_mat = draws["offset_nT"], draws["matrix"]
    off = {"inside": [], "z": [], "rank": []}
    mat = {"inside": [], "z": [], "rank": []}
    for i, s in enumerate(names):
        q = cal.sensors[s]
        for a in range(3):
            lo, hi = q["offset_nT"]["hdi90"][a]
            tv = truth.offsets[i, a]
            off["inside"].append(bool(lo <= tv <= hi))
            off["z"].append(float((q["offset_nT"]["mean"][a] - tv) / q["offset_nT"]["sd"][a]))
            off["rank"].append(float(np.mean(D_off[:, i, a] < tv)))
        for r in range(3):
            for c in range(3):
                if i == array.ref_index and r > c:
                    continue
                lo, hi = np.asarray(q["matrix"]["hdi90"])[r, c]
                tv = truth.matrices[i, r, c]
                sd = np.asarray(q["matrix"]["sd"])[r, c]
                mat["inside"].append(bool(lo <= tv <= hi))
                mat["z"].append(float((np.asarray(q["matrix"]["mean"])[r, c] - tv) / sd))
                mat["rank"].append(float(np.mean(D_mat[:, i, r, c] < tv)))
    out["offsets"], out["matrix"] = off, mat
    out["determined"] = determined_z(D_off, D_mat, truth, array.ref_index,
                                     [Priors(**chosen[s]["priors"]) if chosen.get(s, {}).get(
                                         "priors") else None for s in names])
    # a survey line past a dipole, the same sensors
    mdir = rng.normal(size=3)
    scale = 1.0 if kind == "fluxgate" else 30.0
    dip = {"position_m": [0.0, float(rng.uniform(-1.0, 1.0)), -float(rng.uniform(2.0, 3.0))],
           "moment_Am2": (scale * float(rng.uniform(50.0, 200.0)) * mdir
                          / np.linalg.norm(mdir)).tolist()}
    sv = simulate(array, n=200, noise_nT=noise, attitudes="survey", seed=survey_seed,
                  errors=errors, dipole=dip, field_total_nT=F_true)
    xs = sv.recording.stacked(names)
    bands = propagate(cal, xs, draws, level=LEVEL, n_draws=n_draws, seed=cal_seed)
    op = tensor_operator(array.positions)
    g_true = np.stack(list(tensor_columns(op(sv.true_fields)).values()), axis=1)
    inside = (bands.lo <= g_true) & (g_true <= bands.hi)
    out["tensor"] = {"inside": int(inside.sum()), "total": int(inside.size),
                     "cal_sd_nT_per_m": float(np.mean(bands.cal_sd)),
                     "noise_sd_nT_per_m": float(np.mean(bands.noise_sd))}
    return out


def determined_z(D_off, D_mat, truth, ref, priors, ratio=DETERMINED):
    """The truth's z-scores along the directions the data determine, for one array.

    Offsets and matrix entries (the reference's upper triangle) in units of their prior
    sds; the draws' covariance there is diagonalised, and its eigenvectors (from the even
    draws) whose posterior sd (from the odd draws) is below ``ratio`` prior sds are the
    determined combinations (the others are the prior's, where a truth drawn from the
    narrower hardware ranges sits well inside the interval by design). Returns
    ``{"z": [...], "inside": [...]}`` with ``inside`` for the central 90 % (|z| < 1.645),
    or None without the priors.
    """
    if any(p is None for p in priors):
        return None
    cols, tv, sd = [], [], []
    for i, p in enumerate(priors):
        sd_d, sd_o = p.entry_sd()
        for a in range(3):
            cols.append(D_off[:, i, a])
            tv.append(truth.offsets[i, a])
            sd.append(p.offset_sd_nT)
        for r in range(3):
            for c in range(3):
                if i == ref and r > c:
                    continue
                cols.append(D_mat[:, i, r, c])
                tv.append(truth.matrices[i, r, c])
                sd.append(sd_d if r == c else sd_o)
    sd = np.asarray(sd)
    Y = np.column_stack(cols) / sd
    t = np.asarray(tv) / sd
    # directions from half the draws, their sds from the other half: the smallest eigenvalues
    # of a covariance estimated from as many draws as a few times the parameters are biased
    # low, and the directions chosen by the same draws would look too narrow
    _, V = np.linalg.eigh(np.cov(Y[0::2], rowvar=False))
    P = Y[1::2] @ V
    lam = P.var(axis=0, ddof=1)
    keep = np.sqrt(lam) < ratio
    z = (P.mean(axis=0) - t @ V)[keep] / np.sqrt(lam[keep])
    return {"z": z.tolist(), "inside": (np.abs(z) < 1.645).tolist()}


def _pool(rs, key):
    v = [x for r in rs if r.get(key) for x in r[key]["inside"]]
    return (sum(v), len(v))


def _zrms(rs, key):
    z = [x for r in rs if r.get(key) for x in r[key]["z"]]
    return float(np.sqrt(np.mean(np.square(z)))) if z else math.nan


def summarise(results, by):
    """Per group (a function of a result) pooled coverage, z rms, errors, convergence."""
    groups = {}
    for r in results:
        groups.setdefault(by(r), []).append(r)
    rows = {}
    for key, rs in groups.items():
        ok = [r for r in rs if "error" not in r]
        o, m, dz = _pool(ok, "offsets"), _pool(ok, "matrix"), _pool(ok, "determined")
        t = (sum(r["tensor"]["inside"] for r in ok), sum(r["tensor"]["total"] for r in ok))
        rows[key] = {"arrays": len(rs), "errors": len(rs) - len(ok),
                     "converged": sum(r.get("converged", False) for r in ok),
                     "offsets": o, "matrix": m, "tensor": t,
                     "z_rms_offsets": _zrms(ok, "offsets"), "z_rms_matrix": _zrms(ok, "matrix"),
                     "determined": dz, "z_rms_determined": _zrms(ok, "determined"),
                     "seconds_median": float(np.median([r["seconds"] for r in rs]))}
    return rows


def _pct(pair):
    k, n = pair
    return "–" if n == 0 else f"{100 * k / n:.0f} %"


def rank_histogram(results, bins=10):
    """Counts of the truth's rank among the draws (offsets and matrix entries pooled)."""
    r = [x for res in results if "offsets" in res
         for x in res["offsets"]["rank"] + res["matrix"]["rank"]]
    h, _ = np.histogram(r, bins=bins, range=(0, 1))
    return h.tolist()


def plot_ranks(results, out):
    """validation_ranks.png: rank histograms per attitude regime."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in ATTITUDES if any(r["attitudes"] == k and "offsets" in r for r in results)]
    if not keys:
        return None
    fig, axs = plt.subplots(1, len(keys), figsize=(3 * len(keys), 2.8), squeeze=False)
    for ax, k in zip(axs[0], keys, strict=True):
        rs = [r for r in results if r["attitudes"] == k]
        h = np.array(rank_histogram(rs, 20), float)
        ax.bar(np.arange(20) / 20 + 0.025, h / max(h.mean(), 1e-9), width=0.045, color="C0")
        ax.axhline(1, color="k", lw=1)
        ax.set_title(f"{k}: rank of the truth", fontsize=9)
        ax.set_xlabel("rank among draws (uniform if calibrated)", fontsize=7)
    fig.tight_layout()
    path = out / "validation_ranks.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _table(rows, label):
    L = [f"| {label} | arrays | errors | converged | offsets | matrix entries | tensor bands "
         "| z rms offsets | z rms matrix | determined: 90 % / z rms | median s |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for k, r in rows.items():
        L.append(f"| {k} | {r['arrays']} | {r['errors']} | {r['converged']} | "
                 f"{_pct(r['offsets'])} | {_pct(r['matrix'])} | {_pct(r['tensor'])} | "
                 f"{r['z_rms_offsets']:.2f} | {r['z_rms_matrix']:.2f} | "
                 f"{_pct(r['determined'])} / {r['z_rms_determined']:.2f} ({r['determined'][1]}) | "
                 f"{r['seconds_median']:.1f} |")
    return [*L, ""]


def write_report(results, args, out, seconds):
    """reports/validation.md from the results."""
    allrow = summarise(results, lambda r: "all")["all"]
    L = ["# Honesty study: coverage of the Bayesian calibration's 90 % intervals\n",
         f"Generated by `python scripts/validate.py {' '.join(args.argv)}` "
         f"({len(results)} arrays, {seconds / 60:.1f} min on this machine, bayescal "
         f"{bayescal.__version__}). Truths from the hardware ranges "
         "(`bayescal.simulate.HARDWARE_RANGES`), not from the priors; the array files' "
         f"sensor_type {'given' if args.give_type else 'withheld (chosen from the data)'}.\n",
         "Target: 85-95 % of 90 % intervals hold the truth; z rms 0.9-1.1.\n",
         "*Determined*: the truth's z-scores along the posterior's principal directions "
         f"(offsets and matrix entries in prior sds) whose sd is below {DETERMINED} prior sds, "
         "the combinations the data fix (their count in brackets). The other directions "
         "keep the prior's width, wider than the hardware ranges the truths come from, so "
         "their intervals hold the truth more often than 90 % by design (a planar turn, "
         "40 epochs).\n",
         "## Overall\n"]
    L += _table({"all": allrow}, "")
    L += ["## Per regime (attitudes / epochs / sensor size / array)\n"]
    L += _table(summarise(results, lambda r: r["regime"]), "regime")
    for name, fn in (("attitudes", lambda r: r["attitudes"]), ("epochs", lambda r: r["epochs"]),
                     ("sensor size", lambda r: r["kind"]), ("array", lambda r: r["array"])):
        L += [f"## By {name}\n"]
        L += _table(summarise(results, fn), name)
    L += ["## Rank histograms (10 bins, offsets and matrix entries pooled; flat if calibrated)\n",
          "| attitudes | counts |", "|---|---|"]
    for k in ATTITUDES:
        rs = [r for r in results if r["attitudes"] == k]
        if rs:
            L.append(f"| {k} | {' '.join(str(c) for c in rank_histogram(rs))} |")
    L.append("")
    if (out / "validation_ranks.png").exists():
        L.append("![ranks](validation_ranks.png)\n")
    idf = [r for r in results if r.get("identifiability", {}).get("undetermined_ratio_min")]
    if idf:
        L += ["## Undetermined directions: posterior sd / prior sd (measured from the draws)\n",
              "| regime | undetermined directions | smallest ratio |", "|---|---|---|"]
        for r in idf:
            s = r["identifiability"]
            L.append(f"| {r['regime']} #{r['k']} | {s['undetermined_directions']} | "
                     f"{s['undetermined_ratio_min']:.2f} |")
        L.append("")
    errs = [r for r in results if "error" in r]
    L += ["## Failures\n"]
    L += [f"- {r['regime']} #{r['k']}: {r['error']}" for r in errs] or ["- none"]
    L += ["", "## Type chosen from the data\n"]
    wrong = [r for r in results if "type_chosen" in r and r["type_chosen"] != [r["kind"]]]
    L.append(f"{len(wrong)} of {sum('type_chosen' in r for r in results)} calibrations chose a "
             "sensor type other than the simulated one" + (": " + ", ".join(
                 f"{r['regime']} #{r['k']} -> {r['type_chosen']}" for r in wrong) if wrong
                 else "") + ".\n")
    L += ["## How to rerun\n", "```", f".venv/bin/python scripts/validate.py "
          f"{' '.join(args.argv)}", "```", "",
          "Options: `--arrays N` per regime, `--seed K`, `--quick`, `--give-type`, "
          "`--attitudes`, `--epochs`, `--kinds`, `--arrays-of`, `--max-seconds`, `--out DIR`. "
          "Every random number of array k of a regime comes from "
          "`numpy.random.SeedSequence([seed, regime indices..., k])`.\n"]
    (out / "validation.md").write_text("\n".join(L) + "\n")
    return allrow


def engine_options(args):
    """The ``--direction`` and ``--bias-check`` options as :func:`bayescal.calibrate` takes them."""
    out = {}
    if getattr(args, "direction", None):
        out["direction"] = args.direction
    if getattr(args, "bias_check", None):
        out["bias_check"] = False if args.bias_check == "off" else args.bias_check
    return out


def regimes(args):
    """The regimes to run, from the options."""
    if args.quick:
        return list(QUICK)
    return list(itertools.product(args.attitudes, args.epochs, args.kinds, args.arrays_of))


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arrays", type=int, default=2, help="arrays per regime")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="three regimes, for CI")
    p.add_argument("--give-type", action="store_true",
                   help="give the array files' sensor_type (default: withheld)")
    p.add_argument("--attitudes", nargs="+", default=list(ATTITUDES), choices=list(ATTITUDES))
    p.add_argument("--epochs", nargs="+", type=int, default=list(LENGTHS))
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=list(HARDWARE_RANGES))
    p.add_argument("--arrays-of", nargs="+", default=list(ARRAYS), choices=list(ARRAYS))
    p.add_argument("--max-seconds", type=float, default=60.0)
    p.add_argument("--draws", type=int, default=300, help="posterior draws for the bands")
    p.add_argument("--direction", default=None,
                   choices=["uniform", "auto", "conditional", "acg"],
                   help="the field direction's density (default: the engine's)")
    p.add_argument("--bias-check", default=None, choices=["auto", "always", "off"],
                   help="the bias check (default: the pipeline's)")
    p.add_argument("--out", default=str(REPO / "reports"))
    p.add_argument("--report-from", metavar="JSON",
                   help="only rewrite the report from a (partial) validation_results.json")
    args = p.parse_args(argv)
    args.argv = argv
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.report_from:
        saved = json.loads(Path(args.report_from).read_text())
        args.argv = saved["argv"]
        results = saved["results"]
        plot_ranks(results, out)
        write_report(results, args, out, saved.get("seconds", 0.0))
        return 0
    regs = regimes(args)
    t0 = time.perf_counter()
    results = []
    total = len(regs) * args.arrays
    partial = out / "validation_results.json"
    for reg in regs:
        for k in range(args.arrays):
            r = one_case(reg, k, args.seed, args.give_type, args.max_seconds, args.draws,
                         **engine_options(args))
            results.append(r)
            partial.write_text(json.dumps({"argv": argv, "partial": True, "results": results,
                                           "seconds": time.perf_counter() - t0},
                                          default=float))
            msg = r.get("error") or (
                f"offsets {_pct(_pool([r], 'offsets'))} matrix {_pct(_pool([r], 'matrix'))} "
                f"tensor {_pct((r['tensor']['inside'], r['tensor']['total']))} "
                f"conv {r['converged']} type {r['type_chosen']}")
            print(f"[{len(results)}/{total}] {r['regime']} #{k}: {msg} ({r['seconds']:.1f} s)",
                  flush=True)
    seconds = time.perf_counter() - t0
    partial.write_text(json.dumps({"argv": argv, "results": results, "seconds": seconds},
                                  indent=1, default=float))
    plot_ranks(results, out)
    row = write_report(results, args, out, seconds)
    print(f"all: offsets {_pct(row['offsets'])}, matrix {_pct(row['matrix'])}, tensor "
          f"{_pct(row['tensor'])}, errors {row['errors']}; wrote {out / 'validation.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
