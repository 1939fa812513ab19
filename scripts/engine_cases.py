#!/usr/bin/env python
"""Issue 9's table, re-measured: coverage of 90 % intervals, z rms, path and k-hat per case.

Cases (4-sensor cross, errors drawn from the fluxgate prior unless said):
planar turn 1 nT 1000 epochs; +-10 deg tilt 1500 epochs; full sphere 40 epochs;
MEMS-sized errors (offsets ~10,000 nT, 300 nT noise) 600 epochs under the
default fluxgate prior (``mems``) and with ``sensor_type = "mems"``
(``mems_typed``). Per case and seed: the path taken (psis or mcmc), k-hat,
converged, the fraction of offsets and free matrix entries whose 90 % HDI
holds the truth, the rms of their z-scores, and the exit status the CLI would
give (0 converged, 3 not).

Usage::

    python scripts/engine_cases.py [--seeds 3] [--max-seconds 60] [--cases planar,tilt10,...]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bayescal.bayes.priors import priors_for  # noqa: E402
from bayescal.io.arrayfile import read_array  # noqa: E402
from bayescal.pipeline import calibrate  # noqa: E402
from bayescal.simulate import draw_errors, simulate  # noqa: E402

CASES = {
    "planar": dict(n=1000, noise_nT=1.0, attitudes="planar"),
    "tilt10": dict(n=1500, noise_nT=1.0, attitudes="tilt30", tilt_deg=10.0),
    "sphere40": dict(n=40, noise_nT=1.0, attitudes="sphere"),
    "mems": dict(n=600, noise_nT=300.0, attitudes="sphere"),
    "mems_typed": dict(n=600, noise_nT=300.0, attitudes="sphere"),   # sensor_type = "mems"
}


def score(cal, truth, kinds=("offset_nT", "matrix")):
    """Inside-90%-HDI flags and z-scores of offsets and/or free matrix entries."""
    inside, z = [], []
    for i, s in enumerate(cal.names):
        q = cal.sensors[s]
        for key, tv in (("offset_nT", truth.offsets[i]), ("matrix", truth.matrices[i])):
            if key not in kinds:
                continue
            sd = np.asarray(q[key]["sd"])
            h = np.asarray(q[key]["hdi90"])
            keep = sd > 0
            inside += list(((h[..., 0] <= tv) & (tv <= h[..., 1]))[keep])
            z += list(((np.asarray(q[key]["mean"]) - tv) / np.where(keep, sd, 1))[keep])
    return np.array(inside), np.array(z)


def heldout(arr, sim, cal, opts, n=2000):
    """Total-field rms (nT) on a fresh recording of the same kind: calibration, true calibration.

    Each against its own field: the calibration's (the posterior mean, or the point
    calibration's own when that is a draw, ``diagnostics["point_estimate"]``), the
    truth's true value.
    """
    o = {k: v for k, v in opts.items() if k not in ("n", "ranges")}
    fresh = simulate(arr, n=n, seed=9999, errors=sim.errors, **o)
    x = fresh.recording.stacked(arr.names)
    F_true = arr.field.total()
    F_est = (cal.diagnostics.get("point_estimate") or {}).get("field_total_nT",
                                                              cal.field_total["mean"])
    b, bt = cal.correct(x), sim.truth.correct(x)
    return (float(np.sqrt(np.mean((np.linalg.norm(b, axis=2) - F_est) ** 2))),
            float(np.sqrt(np.mean((np.linalg.norm(bt, axis=2) - F_true) ** 2))))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--max-seconds", type=float, default=60.0)
    p.add_argument("--cases", default=",".join(CASES))
    p.add_argument("--ranges", default=None,
                   help="draw the truth uniformly within simulate.HARDWARE_RANGES[RANGES] "
                        "(e.g. fluxgate) instead of a good build")
    args = p.parse_args(argv)
    array = read_array(REPO / "data" / "cross4-demo.toml")
    print("| case | seed | path (proposal) | k-hat | converged (exit) | 90 % coverage | z rms | "
          "offsets cov / z rms | matrix cov / z rms | held-out field nT (truth) | seconds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.cases.split(","):
        opts = dict(CASES[name])
        allin, allz = [], []
        for seed in range(args.seeds):
            errors = None
            arr = array
            if name == "mems_typed":
                arr = replace(array, sensor_type="mems",
                              sensors=[replace(x, sensor_type="mems") for x in array.sensors])
            if name.startswith("mems"):
                rng = np.random.default_rng(1000 + seed)
                errors = draw_errors(4, 0, "mems", priors_for("mems"), 300.0, rng)
                for e in errors:
                    e.bias_nT = rng.normal(0.0, 1e4, 3)
            if args.ranges and errors is None:
                opts["ranges"] = args.ranges
            sim = simulate(arr, seed=10 + seed, errors=errors, **opts)
            t0 = time.perf_counter()
            try:
                cal, _ = calibrate(sim.recording, arr, method="bayes", seed=seed,
                                   max_seconds=args.max_seconds)
            except Exception as e:  # a study reports, it does not stop
                print(f"| {name} | {seed} | CRASH {type(e).__name__}: {e} | | | | | |")
                continue
            dt = time.perf_counter() - t0
            d = cal.diagnostics
            inside, z = score(cal, sim.truth)
            allin.append(inside)
            allz.append(z)
            kinds = []
            for kind in ("offset_nT", "matrix"):
                ki, kz = score(cal, sim.truth, (kind,))
                kinds.append(f"{100 * ki.mean():.0f} % / {np.sqrt(np.mean(kz**2)):.2f}")
            ho, ho0 = heldout(arr, sim, cal, opts)
            print(f"| {name} | {seed} | {d['posterior_path']} ({d.get('psis_proposal')}, "
                  f"{d.get('field_model')}) | {d['psis_khat']} | "
                  f"{d['converged']} ({0 if d['converged'] else 3}) | "
                  f"{100 * inside.mean():.0f} % of {len(inside)} | "
                  f"{np.sqrt(np.mean(z**2)):.2f} | {kinds[0]} | {kinds[1]} | "
                  f"{ho:.2f} ({ho0:.2f}) | {dt:.0f} |", flush=True)
        if allin:
            a, z = np.concatenate(allin), np.concatenate(allz)
            print(f"| **{name}, all seeds** | | | | | {100 * a.mean():.0f} % of {len(a)} | "
                  f"{np.sqrt(np.mean(z**2)):.2f} | | | | |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
