#!/usr/bin/env python
"""The exact posterior's mode against the truth under each field-direction density.

For one array of an honesty-study regime (``scripts/validate.py``'s seeds), the
exact model (:class:`bayescal.bayes.exact.ExactModel`, the type's default priors,
the array file's field prior) is maximised from the truth under the uniform, the
ACG and the conditional direction densities (method.md section 12). Printed: the
mode's log-density gain over the truth (an unbiased mode gains ~D/2), and its
distance from the truth in Laplace sds (the Hessian at the truth) over the offsets
and matrix entries: rms, max, and the worst parameters.

Usage::

    python scripts/direction_bias.py tilt10 3000 [--kind mems] [--array cross4] [--k 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

import validate as V  # noqa: E402

from bayescal.bayes.exact import ExactModel  # noqa: E402
from bayescal.bayes.priors import priors_for  # noqa: E402
from bayescal.simulate import draw_errors, simulate  # noqa: E402


def case(att, n, kind, akey, k=0, seed=0):
    """The regime's simulated recording exactly as ``validate.one_case`` draws it."""
    ss = np.random.SeedSequence([seed, V.LENGTHS.index(n), list(V.ATTITUDES).index(att),
                                 V.KINDS.index(kind), list(V.ARRAYS).index(akey), k])
    rng = np.random.default_rng(ss)
    sim_seed = int(rng.integers(0, 2**31, 3)[0])
    array = V._array(akey, kind, True)
    errors = draw_errors(len(array.sensors), array.ref_index, kind, noise_nT=None, rng=rng,
                         ranges=kind)
    noise = np.array([e.noise_nT for e in errors])
    F_true = float(rng.normal(array.field.total(), array.field.sd_nT))
    a, tilt = V.ATTITUDES[att]
    sim = simulate(array, n=n, noise_nT=noise, attitudes=a, seed=sim_seed, errors=errors,
                   field_total_nT=F_true, tilt_deg=tilt or 30.0)
    return array, sim.recording.stacked(array.names), sim.truth, noise, F_true


def mode_from_truth(ex, th0, C):
    """BFGS in the coordinates whitened by the Laplace covariance C at the truth."""
    from bayescal.bayes.direction import whitened_mode

    return whitened_mode(ex.log_prob, th0, C)


def main(argv=None):
    """Print the comparison for one regime."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("attitudes", choices=list(V.ATTITUDES))
    p.add_argument("epochs", type=int)
    p.add_argument("--kind", default="mems")
    p.add_argument("--array", default="cross4")
    p.add_argument("--k", type=int, default=0)
    a = p.parse_args(argv)
    array, x, truth, noise, F_true = case(a.attitudes, a.epochs, a.kind, a.array, a.k)
    S = len(array.sensors)
    fprior = (array.field.total(), array.field.sd_nT)
    pri = [priors_for(a.kind)] * S
    F = np.full(len(x), fprior[0])
    models = {d: ExactModel(x, F, array.ref_index, (truth.offsets, truth.matrices), True,
                            fprior, pri, direction=d) for d in ("uniform", "acg", "conditional")}
    ex = models["uniform"]
    th0 = ex.pack(truth.offsets, truth.matrices, noise, F_true)
    D = len(th0)
    h = np.abs(th0) * 1e-5 + 1e-4
    E = np.eye(D) * h
    pts = [th0 + s * E[i] + t * E[j] for i in range(D) for j in range(D)
           for s, t in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
    cal = np.concatenate([np.r_[ex.layout.offset[i], ex.layout.matrix[i]] for i in range(S)])
    print(f"{a.attitudes}/{a.epochs}/{a.kind}/{a.array} #{a.k}: D = {D}, noise {noise.round()}")
    for name, m in models.items():
        v = m.log_prob(np.array(pts)).reshape(D, D, 4)
        H = (v[..., 0] - v[..., 1] - v[..., 2] + v[..., 3]) / (4 * h[:, None] * h[None])
        C = np.linalg.inv(-(H + H.T) / 2)
        th = mode_from_truth(m, th0, C)
        z = (th - th0) / np.sqrt(np.diag(C))
        worst = np.argsort(-np.abs(z[cal]))[:4]
        print(f"  {name:12s} gain {float(m.log_prob(th) - m.log_prob(th0)):8.1f}  "
              f"rms {np.sqrt(np.mean(z[cal] ** 2)):6.2f}  max {np.abs(z[cal]).max():6.2f}  "
              + ", ".join(f"{ex.names[cal[i]]} {z[cal[i]]:+.1f}" for i in worst))


if __name__ == "__main__":
    main()
