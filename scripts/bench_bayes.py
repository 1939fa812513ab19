#!/usr/bin/env python
"""Speed of the Bayesian calibration, and what the moments buy over a per-epoch likelihood.

Measures, in one run on this machine:

1. ``calibrate(method="bayes")`` of a simulated 4-sensor cross, 10,000 epochs
   (full sphere, 1 nT): total time, and that the posterior converged (R-hat <=
   1.01, bulk and tail ESS >= 400). Goal: <= 14 s on a 2-core machine.
2. The same with 100,000 epochs. Goal: <= 2x the time of 10,000 (the
   likelihood's cost does not grow with the epochs; only reading them,
   the seed and forming the moments do).
3. The speed-up over the same model with a per-epoch likelihood, 10,000
   epochs, vectorised over the same 32 walkers:

   - the full model (every offset, matrix, noise sd and F):
     :meth:`bayescal.model.ArrayModel.log_prob` (moments) against
     :meth:`~bayescal.model.ArrayModel.log_prob_naive` (every epoch's calibrated
     vectors formed and summed), same values checked; time per evaluation, the
     time per emcee step with the per-epoch one, and the time it needs for the
     number of steps the engine's converged run made (emcee run for a few steps
     and scaled, plus the same convergence checks). Goal: >= 30x.
   - for transparency, the sampled marginal model with its moments kept
     against rebuilt from the epochs at every call (a per-epoch cost, but the
     epochs are still summed once per call for all walkers with BLAS).

   A per-epoch sampler of the full 50-dimensional model would in practice
   also need many more steps than the engine's 5-dimensional marginal (the
   calibration is drawn exactly given the noise sds and F); the "same number
   of steps" figure leaves that advantage out.

Imports are warmed up before timing (a first small calibration), so the
times are those of the calibration itself; the import time is printed apart.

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
from bayescal.bayes.marginal import MarginalModel  # noqa: E402
from bayescal.bayes.model import ArrayModel  # noqa: E402
from bayescal.io.arrayfile import read_array  # noqa: E402
from bayescal.pipeline import calibrate, single_thread_blas  # noqa: E402
from bayescal.simulate import simulate  # noqa: E402

__import__("arviz")  # warm the import
t_import = time.perf_counter() - t_import


class NaiveMarginal:
    """The marginal posterior with its moments rebuilt from every epoch at each call."""

    def __init__(self, base):
        self.b = base

    def log_prob(self, phi):
        b = self.b
        fresh = ArrayModel(b._x, b._F, b.ref, (b.Oc, b.Mc), b.free_field, b.field_prior,
                           b.priors, b.epoch_weights, b.a)
        return MarginalModel(fresh).log_prob(phi)


def capture_run(sim, array, seed):
    """Calibrate, recording the sampled marginal model and the number of its evaluations."""
    box = {"calls": 0}
    orig = bayes.run_until_converged

    def wrapped(log_prob, x_map, cov, names, **kw):
        box["mm"] = log_prob.__self__
        box["x_map"], box["cov"] = x_map, cov

        def counted(p):
            box["calls"] += 1
            return log_prob(p)

        return orig(counted, x_map, cov, names, **kw)

    bayes.run_until_converged = wrapped
    try:
        t0 = time.perf_counter()
        cal, _ = calibrate(sim.recording, array, method="bayes", seed=seed, max_seconds=300)
        box["seconds"] = time.perf_counter() - t0
    finally:
        bayes.run_until_converged = orig
    box["cal"] = cal
    return box


def per_call(f, phi, reps):
    t0 = time.perf_counter()
    for _ in range(reps):
        f(phi)
    return (time.perf_counter() - t0) / reps


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the numbers to this JSON file")
    args = p.parse_args(argv)
    array = read_array(REPO / "data" / "cross4-demo.toml")

    warm = simulate(array, n=300, noise_nT=1.0, attitudes="sphere", seed=99)
    calibrate(warm.recording, array, method="bayes", seed=0)

    rows = {}
    for n in (10_000, 100_000):
        sim = simulate(array, n=n, noise_nT=1.0, attitudes="sphere", seed=args.seed + 1)
        rows[n] = capture_run(sim, array, args.seed)
        d = rows[n]["cal"].diagnostics
        print(f"{n:>7} epochs: {rows[n]['seconds']:.2f} s, converged {d['converged']}, "
              f"R-hat {d['rhat_max']}, ESS bulk {d['ess_bulk_min']} tail {d['ess_tail_min']}, "
              f"{d['steps']} steps, sampling {d['sampling_seconds']} s", flush=True)

    # the per-epoch ("naive") likelihood against the moments, 10,000 epochs
    import emcee

    r = rows[10_000]
    mm, cal = r["mm"], r["cal"]
    base = mm.base
    W = int(cal.diagnostics["walkers"])
    steps_run = int(cal.diagnostics["steps"])
    samp = float(cal.diagnostics["sampling_seconds"])
    rng = np.random.default_rng(args.seed)
    with single_thread_blas():
        # (a) the full model (every offset, matrix, noise sd and F) at 32 points around the
        # posterior mean: ArrayModel.log_prob (moments) against log_prob_naive (per epoch)
        th0 = base.pack(cal.offsets, cal.matrices, cal.noise, cal.field_total["mean"])
        sc = np.ones(len(th0))
        for i in range(base.S):
            sc[base.layout.offset[i]] = 0.05
            sc[base.layout.matrix[i]] = 1e-6
            sc[base.layout.lognoise[i]] = 1e-3
        sc[base.layout.field] = 5.0
        th = th0 + rng.standard_normal((W, len(th0))) * sc
        va, vb = base.log_prob(th), base.log_prob_naive(th)
        full_rel = float(np.max(np.abs(va - vb) / np.abs(va)))
        t_full_mom = per_call(base.log_prob, th, 100)
        t_full_naive = per_call(base.log_prob_naive, th, 5)
        # ... and in emcee (stretch moves, vectorised over the walkers), per step
        # (emcee's stretch move needs at least twice as many walkers as dimensions)
        steps = 5
        W_full = 2 * len(th0) + 2
        th_full = th0 + rng.standard_normal((W_full, len(th0))) * sc
        es = emcee.EnsembleSampler(W_full, len(th0), base.log_prob_naive, vectorize=True)
        t0 = time.perf_counter()
        es.run_mcmc(th_full, steps, progress=False)
        t_step_naive = (time.perf_counter() - t0) / steps
        # (b) the sampled marginal model: moments kept, or rebuilt from the epochs each call
        L = np.linalg.cholesky(r["cov"])
        phi = r["x_map"] + 0.5 * rng.standard_normal((W, len(r["x_map"]))) @ L.T
        naive = NaiveMarginal(base)
        marg_diff = float(np.max(np.abs(mm.log_prob(phi) - naive.log_prob(phi))))
        t_marg = per_call(mm.log_prob, phi, 200)
        t_marg_naive = per_call(naive.log_prob, phi, 10)
        es = emcee.EnsembleSampler(W, len(r["x_map"]), mm.log_prob, vectorize=True)
        t0 = time.perf_counter()
        es.run_mcmc(phi, 200, progress=False)
        t_step_marg = (time.perf_counter() - t0) / 200
    # the engine's run: emcee steps on the marginal plus convergence checks and the exact
    # conditional draws of the calibration; the per-epoch run would have the same checks
    overhead = max(0.0, samp - t_step_marg * steps_run)
    naive_same_steps = t_step_naive * steps_run + overhead
    out = {
        "import_seconds": round(t_import, 2),
        "calibrate_seconds": {str(k): round(v["seconds"], 2) for k, v in rows.items()},
        "converged": {str(k): bool(v["cal"].converged) for k, v in rows.items()},
        "rhat_max": {str(k): v["cal"].diagnostics["rhat_max"] for k, v in rows.items()},
        "ess_bulk_min": {str(k): v["cal"].diagnostics["ess_bulk_min"] for k, v in rows.items()},
        "ratio_100k_10k": round(rows[100_000]["seconds"] / rows[10_000]["seconds"], 2),
        "walkers": W, "steps": steps_run, "evaluations": r["calls"],
        "full_model_seconds_per_evaluation": {"moments": t_full_mom, "per_epoch": t_full_naive},
        "full_model_speedup_per_evaluation": round(t_full_naive / t_full_mom, 1),
        "full_model_max_rel_difference": full_rel,
        "marginal_seconds_per_evaluation": {"moments": t_marg, "rebuilt_each_call": t_marg_naive},
        "marginal_speedup_per_evaluation": round(t_marg_naive / t_marg, 1),
        "marginal_max_abs_difference": marg_diff,
        "emcee_seconds_per_step": {"engine_marginal": t_step_marg,
                                   "per_epoch_full_model": t_step_naive},
        "walkers_per_epoch_full_model": W_full,
        "sampling_seconds_engine": samp,
        "sampling_seconds_per_epoch_same_steps": round(naive_same_steps, 1),
        "speedup_sampling_same_steps": round(naive_same_steps / samp, 1),
        "speedup_step_vs_per_epoch_full": round(t_step_naive / t_step_marg, 1),
    }
    r100 = rows[100_000]
    print()
    print("| measurement | value | goal |")
    print("|---|---|---|")
    for n, rr in rows.items():
        d = rr["cal"].diagnostics
        print(f"| calibrate, 4 sensors x {n:,} epochs | {rr['seconds']:.2f} s (converged "
              f"{d['converged']}, R-hat {d['rhat_max']}, ESS bulk {d['ess_bulk_min']}) | "
              f"{'<= 14 s, converged' if n == 10_000 else ''} |")
    print(f"| 100,000 / 10,000 epochs | {out['ratio_100k_10k']:.2f} x | <= 2 x |")
    print(f"| full model, {W} walkers: log_prob (moments) | {1e3 * t_full_mom:.2f} ms | |")
    print(f"| full model, {W} walkers: log_prob_naive (per epoch, 10,000) | "
          f"{1e3 * t_full_naive:.1f} ms | |")
    print(f"| speed-up per evaluation (same values to {full_rel:.0e} relative) | "
          f"{out['full_model_speedup_per_evaluation']:.0f} x | >= 30 x |")
    print(f"| emcee step: engine ({W} walkers, marginal) / per-epoch full model "
          f"({W_full} walkers, the fewest emcee allows in {len(th0)} dimensions) | "
          f"{1e3 * t_step_marg:.2f} ms / {1e3 * t_step_naive:.1f} ms "
          f"({out['speedup_step_vs_per_epoch_full']:.0f} x) | |")
    print(f"| sampling to convergence: engine ({steps_run} steps, {r['calls']} evaluations) "
          f"| {samp:.2f} s | |")
    print(f"| the same {steps_run} steps with the per-epoch likelihood (+ the same "
          f"{overhead:.2f} s of checks and draws) | {naive_same_steps:.1f} s | |")
    print(f"| speed-up at the same number of steps | "
          f"{out['speedup_sampling_same_steps']:.0f} x | >= 30 x |")
    print(f"| marginal: moments kept / rebuilt from the 10,000 epochs at each call | "
          f"{1e3 * t_marg:.2f} ms / {1e3 * t_marg_naive:.1f} ms "
          f"({out['marginal_speedup_per_evaluation']:.0f} x; same to {marg_diff:.0e}) | |")
    print(f"| imports (not in the times above) | {t_import:.2f} s | |")
    print(f"(100,000 epochs: sampling {r100['cal'].diagnostics['sampling_seconds']} s of "
          f"{r100['seconds']:.2f} s; the rest is reading the epochs, the seed and the moments)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
