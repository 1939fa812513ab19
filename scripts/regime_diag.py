#!/usr/bin/env python
"""Chosen regimes of the honesty study with the engine's diagnostics (issue 9).

Runs :func:`validate.one_case` (same seeds as ``scripts/validate.py``) for the named
regimes and prints one JSON line each: coverage of the 90 % intervals of offsets and
matrix entries, z rms, converged, path, k-hat (ridge and collapsed), R-hat, walkers,
steps, wall seconds and the warnings (truncated).

Usage::

    python scripts/regime_diag.py planar/3000/fluxgate/ring8 sphere/300/fluxgate/cross4 --k 0
    CALNOISE=1 python scripts/regime_diag.py planar/3000/mems/cross4   # noise in the
        # calibrated frame (the likelihood's assumption) instead of in raw counts
    CALFRAME=1 python scripts/regime_diag.py tilt10/3000/mems/cross4   # the likelihood
        # with calibrated-frame noise everywhere, planar turns included (ExactModel.NOISE_FRAME;
        # the default before session 6; raw-axis noise, the default, needs no switch)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import validate as V

CAP = {}
_calibrate = V.bayescal.calibrate
_simulate = V.simulate


def _capturing(*a, **k):
    t0 = time.perf_counter()
    cal, post = _calibrate(*a, **k)
    CAP.update(diag=cal.diagnostics, warnings=list(cal.warnings), sec=time.perf_counter() - t0)
    return cal, post


def _calibrated_noise(array, **kw):
    """The simulation with each sensor's noise in the calibrated frame (M^-1 e added)."""
    sim = _simulate(array, **kw)
    if kw.get("attitudes") == "survey":
        return sim
    t, names = sim.truth, array.names
    x = sim.recording.stacked(names)
    Minv = np.linalg.inv(t.matrices)
    x0 = np.einsum("sab,nsb->nsa", Minv, sim.true_fields) + t.offsets[None]
    xn = x0 + np.einsum("sab,nsb->nsa", Minv, x - x0)
    for i, nm in enumerate(names):
        sim.recording.fields[nm] = xn[:, i, :]
    return sim


def main(argv=None):
    """Run the regimes; one JSON line per array."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("regimes", nargs="+", help="attitudes/epochs/kind/array")
    p.add_argument("--k", type=int, nargs="+", default=[0], help="array indices")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-seconds", type=float, default=60.0)
    p.add_argument("--direction", default=None,
                   choices=["uniform", "auto", "conditional", "acg"],
                   help="the field direction's density (default: the engine's)")
    p.add_argument("--bias-check", default=None, choices=["auto", "always", "off"],
                   help="the bias check (default: the pipeline's)")
    args = p.parse_args(argv)
    V.bayescal.calibrate = _capturing
    if os.environ.get("CALFRAME"):
        from bayescal.bayes.exact import ExactModel
        ExactModel.NOISE_FRAME = "calibrated"
    if os.environ.get("CALNOISE"):
        V.simulate = _calibrated_noise
    for reg in args.regimes:
        att, n, kind, arr = reg.split("/")
        for k in args.k:
            CAP.clear()
            r = V.one_case((att, int(n), kind, arr), k, args.seed, max_seconds=args.max_seconds,
                           **V.engine_options(args))
            d = CAP.get("diag", {})
            det = V._pool([r], "determined")
            print(json.dumps({
                "regime": reg, "k": k, "error": r.get("error"), "converged": r.get("converged"),
                "seconds": r.get("seconds"), "offsets": V._pct(V._pool([r], "offsets")),
                "matrix": V._pct(V._pool([r], "matrix")),
                "tensor": (V._pct((r["tensor"]["inside"], r["tensor"]["total"]))
                           if "tensor" in r else None),
                "direction": d.get("direction_density"),
                "bias": {k: (d.get("bias_check") or {}).get(k)
                         for k in ("checked", "significant", "z_max")},
                "z_offsets": round(V._zrms([r], "offsets"), 2),
                "z_matrix": round(V._zrms([r], "matrix"), 2),
                "determined": f"{V._pct(det)} of {det[1]}",
                "z_determined": round(V._zrms([r], "determined"), 2),
                "z_off": [round(z, 2) for z in r.get("offsets", {}).get("z", [])],
                "z_mat": [round(z, 2) for z in r.get("matrix", {}).get("z", [])],
                "path": d.get("posterior_path"), "proposal": d.get("psis_proposal"),
                "khat": d.get("psis_khat"),
                "khat_collapsed": d.get("psis_khat_collapsed"), "psis_ess": d.get("psis_ess"),
                "rhat": d.get("rhat_max"),
                "walkers": d.get("walkers"), "steps": d.get("steps"),
                "mode_gap": d.get("mode_gap"),
                "warnings": [w[:120] for w in CAP.get("warnings", [])]}, default=float),
                flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
