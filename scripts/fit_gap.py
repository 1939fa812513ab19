#!/usr/bin/env python
"""Where the engine's ridge fit ends against the mode of the posterior it fits (issue 9).

For one array of an honesty-study regime (``scripts/validate.py``'s seeds), runs
:func:`bayescal.bayes.engine.sample_posterior` up to its ridge fit
(:func:`bayescal.bayes.ridgepath.ridge_start_fit`) and stops there. Printed: the fit's
log density, the mode found from the fit's end and from the truth by
:func:`bayescal.bayes.direction.whitened_mode` (BFGS in the fit's whitened
coordinates, where one unit is about one posterior sd), the gap in log density and
in whitened units, and the gradient norm at the fit's end.

Usage::

    python scripts/fit_gap.py tilt10 3000 [--kind mems] [--array cross4] [--k 0]
        [--direction conditional]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

import direction_bias as DB  # noqa: E402

import bayescal.bayes.engine as E  # noqa: E402
from bayescal.bayes.direction import whitened_mode  # noqa: E402
from bayescal.bayes.sampler import _grad  # noqa: E402
from bayescal.calib.twostage import calibrate_ls  # noqa: E402


class _Stop(Exception):
    pass


def th_true_of(rf, truth, noise, F_true):
    """The truth in the fit's exact-model parameters."""
    return rf.ridge.exact.pack(truth.offsets, truth.matrices, noise, F_true)


def main(argv=None):
    """Print the gap for one regime."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("attitudes")
    p.add_argument("epochs", type=int)
    p.add_argument("--kind", default="mems")
    p.add_argument("--array", default="cross4")
    p.add_argument("--k", type=int, default=0)
    p.add_argument("--direction", default="conditional")
    p.add_argument("--save", help="pickle (fit, truth) here")
    a = p.parse_args(argv)
    array, x, truth, noise, F_true = DB.case(a.attitudes, a.epochs, a.kind, a.array, a.k)
    F = np.full(len(x), array.field.total())
    cap = {}
    inner = E.anchored_fit

    def capture(model, exact, imp, phi_map):
        t0 = time.perf_counter()
        rf = inner(model, exact, imp, phi_map)
        cap.update(rf=rf, sec=time.perf_counter() - t0)
        raise _Stop

    E.anchored_fit = capture
    ls = calibrate_ls(x, F, array.ref_index, array.names)
    V = DB.V
    ss = np.random.SeedSequence([0, V.LENGTHS.index(a.epochs), list(V.ATTITUDES).index(a.attitudes),
                                 V.KINDS.index(a.kind), list(V.ARRAYS).index(a.array), a.k])
    cal_seed = int(np.random.default_rng(ss).integers(0, 2**31, 3)[2])   # validate's
    try:
        E.sample_posterior(x, F, array, ls, seed=cal_seed, direction=a.direction, path="mcmc")
    except _Stop:
        pass
    rf = cap["rf"]
    if a.save:
        import pickle

        Path(a.save).write_bytes(pickle.dumps((rf, th_true_of(rf, truth, noise, F_true))))
    ex = rf.ridge.exact
    n = len(rf.z_mode)
    f = rf.log_prob
    lp_fit = float(f(rf.z_mode[None])[0])
    g = _grad(f, rf.z_mode, np.full(n, 1e-3))
    th_true = ex.pack(truth.offsets, truth.matrices, noise, F_true)
    z_true = rf.z_of(rf.ridge.from_exact(th_true[None]))[0]
    print(f"{a.attitudes}/{a.epochs}/{a.kind}/{a.array} #{a.k} {a.direction} "
          f"(density {ex.direction}): n = {n}, ridge fit {cap['sec']:.1f} s")
    print(f"  fit end: log p {lp_fit:.2f}, |grad| {np.linalg.norm(g):.3g} (whitened), "
          f"truth at |z| {np.linalg.norm(z_true - rf.z_mode):.1f}, "
          f"log p(truth) {float(f(z_true[None])[0]):.2f}")
    eye = np.eye(n)
    for name, z0 in (("from fit", rf.z_mode), ("from truth", z_true)):
        t0 = time.perf_counter()
        zm = whitened_mode(f, z0, eye)
        d = zm - rf.z_mode
        print(f"  mode {name:10s}: log p {float(f(zm[None])[0]):.2f} "
              f"(gap {float(f(zm[None])[0]) - lp_fit:+.2f}), |z - fit| {np.linalg.norm(d):.2f}, "
              f"max |dz| {np.abs(d).max():.2f}, {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
