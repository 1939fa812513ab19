"""Model checks on simulated data: clean, with spikes, and with an unmodelled axis nonlinearity.

For each case: a 4-sensor cross turned through the sphere (3000 epochs, 2 nT
noise by default), calibrated with the default Bayesian method; prints whether
the checks said ``misfit``, how many epochs the spike test and the robust
likelihood call spikes, the held-out band coverage and the share of 90 %
intervals (offsets and matrix entries) that hold the truth.

    .venv/bin/python scripts/study_misfit.py [--seeds 3] [--n 3000] [--noise 2] [--nonlin 50]
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from bayescal.io.arrayfile import read_array
from bayescal.pipeline import calibrate
from bayescal.simulate import simulate

ROOT = pathlib.Path(__file__).resolve().parents[1]


def add_nonlinearity(rec, amplitude_nT, F0, seed):
    """Raw readings plus a per-axis quadratic and cubic term of about ``amplitude_nT``."""
    rng = np.random.default_rng(seed + 1000)
    for s, x in rec.fields.items():
        u = x / F0
        a, b = rng.uniform(-1, 1, (2, 3)) * amplitude_nT
        rec.fields[s] = x + a * u**2 + b * u**3
    return rec


def coverage(cal, truth):
    """Share of offsets and matrix entries whose 90 % HDI holds the truth."""
    hits = []
    for i, s in enumerate(cal.names):
        for key, true in (("offset_nT", truth.offsets[i]), ("matrix", truth.matrices[i])):
            h = np.reshape(cal.sensors[s][key]["hdi90"], (-1, 2))
            t = np.ravel(true)
            hits += list((h[:, 0] <= t) & (t <= h[:, 1]))
    return float(np.mean(hits))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--noise", type=float, default=2.0)
    ap.add_argument("--nonlin", type=float, default=50.0)
    args = ap.parse_args()
    array = read_array(ROOT / "data" / "cross4-demo.toml")
    F0 = array.field.total()
    print("case       seed  misfit  spikes(test)  downweighted  holdout-cov  truth-in-90%")
    for case in ("clean", "nonlinear"):
        for seed in range(args.seeds):
            sim = simulate(array, n=args.n, noise_nT=args.noise, attitudes="sphere", seed=seed)
            rec = sim.recording
            if case == "nonlinear":
                rec = add_nonlinearity(rec, args.nonlin, F0, seed)
            cal, _ = calibrate(rec, array, seed=seed, max_seconds=120)
            d = cal.diagnostics
            mc = d["model_checks"]
            misfit = any(str(w).startswith("misfit:") for w in cal.warnings)
            h = d.get("holdout", {})
            sp, down = mc["spikes"], d["robust"]["downweighted_epochs"]
            print(f"{case:10s} {seed:4d}  {misfit!s:6s}  {sp['spike_epochs']:5d} "
                  f"({100 * sp['fraction']:.2f} %)  {down:6d}"
                  f"        {100 * h.get('band_coverage', np.nan):5.1f} %      "
                  f"{100 * coverage(cal, sim.truth):5.1f} %")


if __name__ == "__main__":
    main()
