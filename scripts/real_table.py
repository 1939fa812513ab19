"""Every shared real recording end to end, and the table of what the calibration says about it.

Converts each recording of ``../shared/data/real`` with its preset, calibrates
it with the default (Bayesian) method, the HMC5883L runs with ``--static`` (the
10-minute run at rest), and prints one markdown row per recording: exit
status, the chosen model, warnings by category, in-sample (the chosen model's)
and held-out residual, the share of held-out epochs inside the 90 % predictive
band, the noise (model, and at rest where measured), ``arviz.loo`` run on the
written ``posterior.nc`` beside bayescal's own PSIS-LOO (``diagnostics.loo``)
and the offsets with their 90 % intervals.

    .venv/bin/python scripts/real_table.py [-o OUTDIR] [--data ../shared/data/real]
                                           [--max-seconds 300] [--extra-args ...]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
H, Q = "hmc5883l_sensor_fusion", "qmc5883l_magnetometer_calibration"
RUNS = [  # name, folder, file, preset, static file
    ("hmc5883l-full-sphere", H, "full-sphere_hmc5883l_mag.csv", "hmc5883l",
     "unmoved-with-x-pointing-forward-10min_hmc5883l_mag.csv"),
    ("hmc5883l-roll-and-tilt", H, "roll-and-tilt-at-45-90_hmc5883l_mag.csv", "hmc5883l",
     "unmoved-with-x-pointing-forward-10min_hmc5883l_mag.csv"),
    ("hmc5883l-z-turn", H, "rotate-ccw-around-z-pointing-up_hmc5883l_mag.csv", "hmc5883l", None),
    ("qmc5883l-filtered", Q, "filtered_raw_data.csv", "qmc5883l", None),
    ("qmc5883l-noisy", Q, "noisy_raw_data.csv", "qmc5883l", None),
    ("magnav-fluxgate", "fluxgate_magnav_sgl2020", "TL_segment_fluxA_mag1.csv", "magnav", None),
]


def run(cmd, log):
    with open(log, "w") as f:
        return subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT).returncode


def _loo(folder, dg):
    """arviz.loo on the written posterior.nc beside bayescal's own number, as one cell."""
    import warnings

    import arviz as az
    import numpy as np

    path = folder / "posterior.nc"
    if not path.exists():
        return "no posterior.nc"
    tree = az.from_netcdf(path)
    if "log_likelihood" not in tree.children:
        return "no log_likelihood group"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = az.loo(tree)
    post = tree["posterior"]
    const = [k for k in post.data_vars
             if np.all(post[k].values.reshape(-1, *post[k].shape[2:]) == post[k].values[0, 0])]
    ours = dg.get("loo") or {}
    return (f"{float(ref.elpd):.1f} +- {float(ref.se):.1f} / {ours.get('elpd', float('nan')):.1f}"
            f" ({ours.get('epochs_stored')} of {ours.get('epochs')}; "
            f"{', '.join(const) if const else 'none'})")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="/tmp/bayescal-real")
    ap.add_argument("--data", default=os.environ.get("BAYESCAL_REAL_DATA")
                    or str(ROOT.parent / "shared" / "data" / "real"))
    ap.add_argument("--bayescal", default=str(ROOT / ".venv" / "bin" / "bayescal"))
    ap.add_argument("--max-seconds", default="300")
    args = ap.parse_args()
    out = pathlib.Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    B, D = args.bayescal, pathlib.Path(args.data)
    rows = []
    for name, folder, file, preset, static in RUNS:
        d = out / name
        d.mkdir(exist_ok=True)
        rec, arr = d / "rec.csv", d / "array.toml"
        rc = run([B, "convert", str(D / folder / file), "--preset", preset, "-o", str(rec),
                  "--array-out", str(arr)], d / "convert.log")
        extra = []
        if static:
            st = d / "static.csv"
            run([B, "convert", str(D / folder / static), "--preset", preset, "-o", str(st)],
                d / "convert-static.log")
            extra = ["--static", str(st)]
        t0 = time.time()
        rc = run([B, "calibrate", str(rec), "--array", str(arr), "-o", str(d / "out"),
                  "--max-seconds", args.max_seconds, *extra], d / "calibrate.log")
        secs = time.time() - t0
        cj = d / "out" / "calibration.json"
        if not cj.exists():
            last = (d / "calibrate.log").read_text().strip().splitlines()[-1][:120]
            rows.append(f"| {name} | {rc} | {last} | | | | | | |")
            continue
        doc = json.loads(cj.read_text())
        dg, s = doc["diagnostics"], doc["sensors"]["s1"]
        cats = {}
        for w in doc["warnings"]:
            head = w.split(":", 1)[0]
            cats[head] = cats.get(head, 0) + 1
        h = (dg.get("holdout") or {}).get("sensors", {}).get("s1", {})
        mc = (dg.get("model_checks") or {}).get("sensors", {}).get("s1", {})
        noise = s["noise_nT"]["mean"]
        st = dg.get("noise_vs_static", {}).get("s1", {}).get("at_rest_nT")
        off = " ".join(f"{m:.0f} [{lo:.0f}, {hi:.0f}]" for m, (lo, hi) in
                       zip(s["offset_nT"]["mean"], s["offset_nT"]["hdi90"] or [[None] * 2] * 3,
                           strict=True)) if s["offset_nT"]["hdi90"] else ""
        lag = mc.get("time", {}).get("lag1")
        res = doc.get("residuals", {})
        rin = res.get("tmi_rms_nT", {}).get("calibrated", {}).get("s1", float("nan"))
        model = (f"{dg.get('chosen_model', 'base')} ({dg.get('posterior_path')}, "
                 f"{dg.get('psis_khat')})")
        rows.append(
            f"| {name} | {rc} ({secs:.0f} s) | {model} | "
            + ", ".join(f"{k} {v}" for k, v in cats.items())
            + f" | {rin:.4g} ({res.get('model', '?')}) | "
            f"{h.get('held_out_rms_nT', float('nan')):.4g} | "
            f"{100 * h.get('band_coverage', float('nan')):.1f} % | {noise:.4g}"
            + (f" / {st:.4g}" if st else "") + f" | {lag:.2f} | {_loo(d / 'out', dg)} | {off} |")
        print(rows[-1], file=sys.stderr)
    print("| recording | exit | chosen model (path, k-hat) | warnings | in-sample rms (nT) "
          "(model) | held-out rms (nT) | inside 90 % band | noise model / at rest (nT) | lag-1 | "
          "az.loo on posterior.nc / bayescal's (epochs; constant variables) | "
          "offsets x y z [90 % HDI] (nT) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"\noutputs in {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    sys.exit(main())
