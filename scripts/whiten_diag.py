#!/usr/bin/env python
"""Whitened errors of one array's posterior over repeated noise (issue 9: bias or width).

For one array of a regime (its errors drawn as in ``scripts/validate.py``), simulates the
recording with several noise seeds, calibrates each, and prints per seed the posterior's
whitened error ``e = L^-1 (truth - mean)`` of the offsets and matrix entries (``L L^T``
the draws' covariance): ``chi2 / p`` (1 if the intervals are honest), the largest
whitened component, the z-scores of the offsets and of the sensors' mean offset per axis
(the common mode, which the scalar term alone fixes); then over the seeds the spread of the
posterior means against the mean posterior sd (the intervals' width against the
estimator's scatter) and the mean error in sds (the bias).

Usage::

    python scripts/whiten_diag.py sphere/3000/mems/cross4 --k 0 --seeds 0 1 2 3 4
    CALNOISE=1 python scripts/whiten_diag.py ...   # noise in the calibrated frame
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import regime_diag as R
import validate as V


def _vector(off, mat, ref):
    """Offsets and matrix entries (reference: upper triangle) as one vector per draw."""
    S = off.shape[-2]
    keep = [(i, r, c) for i in range(S) for r in range(3) for c in range(3)
            if not (i == ref and r > c)]
    m = np.stack([mat[..., i, r, c] for i, r, c in keep], axis=-1)
    return np.concatenate([off.reshape(*off.shape[:-2], -1), m], axis=-1)


def one(regime, k, noise_seed, calnoise):
    """Posterior mean, covariance and truth vector of one noise realisation."""
    att_key, n, kind, akey = regime
    ss = np.random.SeedSequence([0, V.LENGTHS.index(n), list(V.ATTITUDES).index(att_key),
                                 V.KINDS.index(kind), list(V.ARRAYS).index(akey), k])
    rng = np.random.default_rng(ss)
    sim_seed, _, cal_seed = (int(v) for v in rng.integers(0, 2**31, 3))
    array = V._array(akey, kind, False)
    S = len(array.sensors)
    errors = V.draw_errors(S, array.ref_index, kind, noise_nT=None, rng=rng, ranges=kind)
    noise = np.array([e.noise_nT for e in errors])
    F_true = float(rng.normal(array.field.total(), array.field.sd_nT))
    att, tilt = V.ATTITUDES[att_key]
    sim_fn = R._calibrated_noise if calnoise else V.simulate
    seed = sim_seed if noise_seed < 0 else 1000 + noise_seed
    sim = sim_fn(array, n=n, noise_nT=noise, attitudes=att, seed=seed, errors=errors,
                 field_total_nT=F_true, tilt_deg=tilt or 30.0)
    cal, post = V.bayescal.calibrate(sim.recording, array, method="bayes", seed=cal_seed)
    d = V.draws_from_posterior(post, array.names)
    X = _vector(d["offset_nT"], d["matrix"], array.ref_index)
    t = _vector(sim.truth.offsets, sim.truth.matrices, array.ref_index)
    common = d["offset_nT"].mean(axis=1)                   # (D, 3) the sensors' mean offset
    zc = (common.mean(axis=0) - sim.truth.offsets.mean(axis=0)) / common.std(axis=0)
    return X.mean(axis=0), np.cov(X.T), t, cal.diagnostics.get("posterior_path"), zc


def main(argv=None):
    """Print one JSON line per seed and a summary line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("regime")
    p.add_argument("--k", type=int, default=0)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4],
                   help="noise seeds; -1 is the honesty study's own realisation")
    args = p.parse_args(argv)
    att, n, kind, arr = args.regime.split("/")
    reg = (att, int(n), kind, arr)
    cal = bool(os.environ.get("CALNOISE"))
    means, sds, chis = [], [], []
    for s in args.seeds:
        m, C, t, path, zc = one(reg, args.k, s, cal)
        n_off = 3 * ((len(t) + 3) // 12)   # p = 3 S offsets + 9 S - 3 entries
        L = np.linalg.cholesky(C + 1e-30 * np.eye(len(C)))
        e = np.linalg.solve(L, t - m)
        z = (m - t) / np.sqrt(np.diag(C))
        chis.append(float(e @ e / len(e)))
        means.append(m)
        sds.append(np.sqrt(np.diag(C)))
        print(json.dumps({"seed": s, "path": path, "p": len(e), "chi2_per_p": round(chis[-1], 2),
                          "z_rms": round(float(np.sqrt(np.mean(z**2))), 2),
                          "max_abs_whitened": round(float(np.max(np.abs(e))), 2),
                          "z_common_offset": np.round(zc, 2).tolist(),
                          "z_offsets": np.round(z[:n_off], 2).tolist()}), flush=True)
        truth = t
    means, sds = np.array(means), np.array(sds)
    bias = (means.mean(axis=0) - truth) / sds.mean(axis=0)
    spread = means.std(axis=0, ddof=1) / sds.mean(axis=0)
    print(json.dumps({"regime": args.regime, "k": args.k, "calnoise": cal,
                      "chi2_per_p_mean": round(float(np.mean(chis)), 2),
                      "spread_over_sd_rms": round(float(np.sqrt(np.mean(spread**2))), 2),
                      "bias_over_sd": np.round(bias, 2).tolist(),
                      "spread_over_sd": np.round(spread, 2).tolist()}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
