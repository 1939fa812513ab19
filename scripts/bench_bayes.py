#!/usr/bin/env python
"""Speed of the Bayesian calibration: fast (PSIS-checked) path, full (exact MCMC) path, naive.

Measures, in one run on this machine (4-sensor cross, full sphere, 1 nT):

1. Fast path (``path="auto"``: the collapsed Gaussian, checked by PSIS and used
   when k-hat allows), 10,000 and 100,000 epochs: total ``calibrate`` time,
   the path taken, k-hat, convergence. Goal: a few seconds.
2. Full path (``path="mcmc"``: emcee on the exact posterior of every
   parameter, :class:`bayescal.bayes.exact.ExactModel`, in the whitened ridge
   coordinates of :mod:`bayescal.bayes.ridge`), 10,000 and 100,000
   epochs: total and sampling time, R-hat, ESS, the number of log-posterior
   evaluations (walker rows) the converged run made. Goals: converged in
   <= 60 s at 10,000; 100,000 in <= 1.5x the time of 10,000.
3. The same model with a naive per-epoch likelihood
   (:meth:`~bayescal.bayes.exact.ExactModel.log_prob_naive`, every epoch's
   calibrated vectors formed from the raw readings): time per evaluation of
   the same walkers at 10,000 epochs (same values checked), extrapolated to
   the number of evaluations the converged full-path run made, plus that
   run's non-likelihood overhead. Goal: full path >= 30x faster.

Imports are warmed up before timing (a first small calibration). The machine
may be shared: the numbers are wall-clock times of one run.

Usage::

    python scripts/bench_bayes.py [--seed 0] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

t_import = time.perf_counter()
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import bayescal.bayes.engine as bayes  # noqa: E402
import bayescal.bayes.ridgepath as ridgepath  # noqa: E402
from bayescal.io.arrayfile import read_array  # noqa: E402
from bayescal.pipeline import calibrate, single_thread_blas  # noqa: E402
from bayescal.simulate import simulate  # noqa: E402

__import__("arviz")  # warm the import
t_import = time.perf_counter() - t_import


def run(sim, array, seed, path):
    """Calibrate; count the exact posterior's evaluations inside the MCMC run."""
    box = {"calls": 0, "rows": 0, "lp_seconds": 0.0}
    orig = bayes.run_until_converged

    def wrapped(log_prob, x_map, cov, names, **kw):
        owner = log_prob.__self__
        # emcee runs in the ridge coordinates (bayescal.bayes.ridge): the model is their exact one
        box["model"] = owner.ridge.exact if hasattr(owner, "ridge") else owner

        def counted(p):
            t = time.perf_counter()
            box["calls"] += 1
            box["rows"] += len(p)
            out = log_prob(p)
            box["lp_seconds"] += time.perf_counter() - t
            return out

        return orig(counted, x_map, cov, names, **kw)

    bayes.run_until_converged = ridgepath.run_until_converged = wrapped
    try:
        t0 = time.perf_counter()
        cal, _ = calibrate(sim.recording, array, method="bayes", seed=seed, max_seconds=300,
                           path=path)
        box["seconds"] = time.perf_counter() - t0
    finally:
        bayes.run_until_converged = ridgepath.run_until_converged = orig
    box["cal"] = cal
    return box


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the numbers to this JSON file")
    args = p.parse_args(argv)
    array = read_array(REPO / "data" / "cross4-demo.toml")
    warm = simulate(array, n=300, noise_nT=1.0, attitudes="sphere", seed=99)
    calibrate(warm.recording, array, method="bayes", seed=0, path="mcmc", max_seconds=20)

    rows = {}
    for n in (10_000, 100_000):
        sim = simulate(array, n=n, noise_nT=1.0, attitudes="sphere", seed=args.seed + 1)
        for path in ("auto", "mcmc"):
            r = rows[(n, path)] = run(sim, array, args.seed, path)
            d = r["cal"].diagnostics
            print(f"{n:>7} epochs, {path}: {r['seconds']:.2f} s, path {d['posterior_path']}, "
                  f"k-hat {d['psis_khat']}, converged {d['converged']}, R-hat {d['rhat_max']}, "
                  f"ESS bulk {d['ess_bulk_min']} tail {d['ess_tail_min']}, {d['steps']} steps, "
                  f"sampling {d['sampling_seconds']} s", flush=True)

    r = rows[(10_000, "mcmc")]
    model = r["model"]
    d = r["cal"].diagnostics
    W = int(d["walkers"])
    rng = np.random.default_rng(args.seed)
    samp = float(d["sampling_seconds"])
    with single_thread_blas():
        th0 = model.pack(r["cal"].offsets, r["cal"].matrices, r["cal"].noise,
                         r["cal"].field_total["mean"])
        sc = np.full(len(th0), 1e-6)
        th = th0 + rng.standard_normal((W, len(th0))) * sc * np.maximum(1, np.abs(th0))
        va, vb = model.log_prob(th), model.log_prob_naive(th, block=16)
        rel = float(np.max(np.abs(va - vb) / np.abs(va)))
        reps = 3
        t0 = time.perf_counter()
        for _ in range(reps):
            model.log_prob_naive(th, block=16)
        t_naive = (time.perf_counter() - t0) / reps
        t0 = time.perf_counter()
        for _ in range(50):
            model.log_prob(th)
        t_mom = (time.perf_counter() - t0) / 50
    evals = r["rows"] / W            # evaluations of the whole ensemble
    overhead = max(0.0, samp - r["lp_seconds"])
    naive_total = t_naive * evals + overhead
    out = {
        "import_seconds": round(t_import, 2),
        "runs": {f"{n}/{path}": {
            "seconds": round(rr["seconds"], 2),
            **{k: rr["cal"].diagnostics.get(k) for k in (
                "posterior_path", "psis_khat", "psis_ess", "converged", "rhat_max",
                "ess_bulk_min", "ess_tail_min", "steps", "sampling_seconds")}}
            for (n, path), rr in rows.items()},
        "full_ratio_100k_10k": round(rows[(100_000, "mcmc")]["seconds"] / r["seconds"], 2),
        "walkers": W, "ensemble_evaluations": round(evals),
        "seconds_per_ensemble_evaluation": {"moments": t_mom, "per_epoch": t_naive},
        "max_rel_difference": rel,
        "naive_extrapolated_seconds": round(naive_total, 1),
        "speedup_full_vs_naive": round(naive_total / samp, 1),
    }
    print()
    print("| measurement | value | goal |")
    print("|---|---|---|")
    for (n, path), rr in rows.items():
        dd = rr["cal"].diagnostics
        print(f"| calibrate, 4 x {n:,} epochs, path={path} | {rr['seconds']:.2f} s (ran "
              f"{dd['posterior_path']}, k-hat {dd['psis_khat']}, converged {dd['converged']}, "
              f"R-hat {dd['rhat_max']}, ESS {dd['ess_bulk_min']}/{dd['ess_tail_min']}, "
              f"sampling {dd['sampling_seconds']} s) | "
              f"{'a few s' if path == 'auto' else '<= 60 s' if n == 10_000 else ''} |")
    print(f"| full path 100,000 / 10,000 epochs | {out['full_ratio_100k_10k']:.2f} x | <= 1.5 x |")
    print(f"| exact log_prob, {W} walkers: moments / per epoch (10,000) | {1e3 * t_mom:.2f} ms / "
          f"{1e3 * t_naive:.0f} ms (same to {rel:.0e} relative) | |")
    print(f"| naive per-epoch emcee for the same {evals:.0f} ensemble evaluations + "
          f"{overhead:.1f} s overhead (extrapolated) | {naive_total:.0f} s | |")
    print(f"| full path speed-up over naive | {out['speedup_full_vs_naive']:.0f} x | >= 30 x |")
    print(f"| imports (not in the times above) | {t_import:.2f} s | |")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
