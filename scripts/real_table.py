"""Every shared real recording end to end, and the table of what the calibration says about it.

Converts each recording of ``../shared/data/real`` with its preset, calibrates
it with the default (Bayesian) method, the HMC5883L runs with ``--static`` (the
10-minute run at rest), and prints one markdown row per recording: exit
status, warnings by category, in-sample and held-out residual, the share of
held-out epochs inside the 90 % predictive band, the noise (model, and at rest
where measured) and the offsets with their 90 % intervals.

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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="/tmp/bayescal-real")
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "real"))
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
        rows.append(
            f"| {name} | {rc} ({secs:.0f} s) | "
            + ", ".join(f"{k} {v}" for k, v in cats.items())
            + f" | {mc.get('residual_rms_nT', float('nan')):.3g} | "
            f"{h.get('held_out_rms_nT', float('nan')):.3g} | "
            f"{100 * h.get('band_coverage', float('nan')):.1f} % | {noise:.3g}"
            + (f" / {st:.3g}" if st else "") + f" | {lag:.2f} | {off} |")
        print(rows[-1], file=sys.stderr)
    print("| recording | exit | warnings | in-sample rms (nT) | held-out rms (nT) | "
          "inside 90 % band | noise model / at rest (nT) | lag-1 | offsets x y z [90 % HDI] (nT) |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"\noutputs in {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    sys.exit(main())
