"""Test helpers: simulated builds and fabricated posteriors shaped like ``posterior.nc``.

Until the Bayesian engine lands, :func:`fabricate_posterior` makes an ArviZ
DataTree with exactly the engine's variables and dimensions: normal draws
around a least-squares calibration with widths of the size the data give
(offset sd ~ sigma sqrt(3/N), noise sd ~ sigma / sqrt(2N)), and every derived
variable (scale, angles, residuals per draw) computed from the drawn matrices
and offsets, so the draws are internally consistent.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import warnings

import arviz
import numpy as np

from bayescal.arrayfile import read_array
from bayescal.calibfile import derived_quantities, write_calibration
from bayescal.calibrate import calibrate
from bayescal.posterior_io import write_posterior
from bayescal.simulate import draw_errors, simulate
from bayescal.tensor import tensor_operator, tensor_rms

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CROSS = os.path.join(ROOT, "data", "cross4-demo.toml")
RING = os.path.join(ROOT, "data", "ring8.toml")


def hardware(array, seed=123, noise_nT=1.0):
    """One simulated build's sensor errors (drawn from the fluxgate prior)."""
    return draw_errors(len(array.sensors), array.ref_index, "fluxgate", noise_nT=noise_nT,
                       rng=seed)


def with_noise(errors, noise):
    """Copies of sensor errors with new noise sds (a number or one per sensor)."""
    noise = np.broadcast_to(np.asarray(noise, float), (len(errors),))
    return [dataclasses.replace(e, noise_nT=float(n)) for e, n in zip(errors, noise, strict=True)]


def build(array, errors, n=2000, seed=1, attitudes="sphere"):
    """Simulate and calibrate by least squares: (calibration, recording)."""
    sim = simulate(array, n=n, attitudes=attitudes, seed=seed, errors=errors)
    cal, _ = calibrate(sim.recording, array, method="ls")
    return cal, sim.recording


def _hdi(v):
    return np.moveaxis(np.quantile(v, [0.05, 0.95], axis=0), 0, -1)


def fabricate_posterior(cal, recording, chains=4, draws=150, seed=0, converged=True):
    """A Bayesian calibration and its posterior, fabricated around a ``ls`` calibration.

    Returns
    -------
    cal : Calibration
        A copy with method ``bayes``, summaries (mean, sd, 5-95 % interval as the
        HDI) and diagnostics from the draws.
    posterior : xarray.DataTree
        Groups ``posterior`` and ``sample_stats`` as the engine writes them.
    """
    rng = np.random.default_rng(seed)
    names = list(cal.names)
    S, N, D = len(names), recording.n, chains * draws
    ref = names.index(cal.reference)
    x = recording.stacked(names)
    F = float(cal.field_total["mean"])
    sig = np.asarray(cal.noise, float)
    so = sig * np.sqrt(3.0 / N)
    sm = sig / F * np.sqrt(3.0 / N)
    off = cal.offsets[None] + rng.normal(size=(D, S, 3)) * so[None, :, None]
    mat = cal.matrices[None] + rng.normal(size=(D, S, 3, 3)) * sm[None, :, None, None]
    mat[:, ref] = np.triu(mat[:, ref])
    noise = sig[None] * (1.0 + rng.normal(size=(D, S)) / np.sqrt(2.0 * N))
    if not converged:  # chains stuck in different places
        shift = (np.repeat(np.arange(chains), draws) - (chains - 1) / 2)[:, None]
        noise = noise + 4.0 * shift * sig[None] / np.sqrt(2.0 * N)
        off = off + 4.0 * shift[:, :, None] * so[None, :, None]
    der = derived_quantities(mat)
    op = tensor_operator(cal.positions) if S >= 4 else None
    tmi = np.empty((D, S))
    ten = np.empty(D)
    floor = np.empty(D)
    for d in range(D):
        b = np.einsum("sij,nsj->nsi", mat[d], x - off[d][None])
        tmi[d] = np.sqrt(np.mean((np.linalg.norm(b, axis=2) - F) ** 2, axis=0))
        if op is not None:
            ten[d] = tensor_rms(op(b))
            floor[d] = np.sqrt(np.mean(op.noise_sd(noise[d]) ** 2))
    ft = F + rng.normal(size=D)
    post = {"offset_nT": off, "matrix": mat, "noise_nT": noise, "field_total_nT": ft,
            "tmi_rms_nT": tmi, **der}
    if op is not None:
        post["tensor_rms_nT_per_m"] = ten
        post["tensor_noise_floor_nT_per_m"] = floor
    shaped = {k: v.reshape((chains, draws, *v.shape[1:])) for k, v in post.items()}
    dims = {"offset_nT": ["sensor", "axis"], "matrix": ["sensor", "row", "col"],
            "noise_nT": ["sensor"], "scale": ["sensor", "axis"],
            "nonorthogonality_deg": ["sensor", "angle"], "misalignment_deg": ["sensor", "axis"],
            "tmi_rms_nT": ["sensor"]}
    coords = {"sensor": names, "axis": list("xyz"), "row": list("xyz"), "col": list("xyz"),
              "angle": ["psi", "theta", "phi"]}
    lp = -0.5 * rng.chisquare(10, size=(chains, draws))
    dt = arviz.from_dict({"posterior": shaped, "sample_stats": {"lp": lp}}, dims=dims,
                         coords=coords)
    out = copy.deepcopy(cal)
    out.offsets, out.matrices = off.mean(0), mat.mean(0)
    for i, s in enumerate(names):
        for q in ("offset_nT", "matrix", "scale", "nonorthogonality_deg", "misalignment_deg",
                  "noise_nT"):
            v = post[q][:, i]
            out.sensors[s][q] = {"mean": v.mean(0), "sd": v.std(0), "hdi90": _hdi(v)}
    out.field_total = {"mean": ft.mean(), "sd": ft.std(), "hdi90": _hdi(ft)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vars_ = ["offset_nT", "noise_nT", "scale"]
        rh = arviz.rhat(dt, var_names=vars_)
        eb = arviz.ess(dt, var_names=vars_, method="bulk")
        et = arviz.ess(dt, var_names=vars_, method="tail")
    rhat_max = max(float(np.nanmax(rh[v].values)) for v in vars_)
    out.diagnostics = {**cal.diagnostics, "method": "bayes", "converged": bool(converged),
                       "rhat_max": rhat_max,
                       "ess_bulk_min": min(float(np.nanmin(eb[v].values)) for v in vars_),
                       "ess_tail_min": min(float(np.nanmin(et[v].values)) for v in vars_),
                       "draws": D}
    if not converged:
        out.warnings = [*cal.warnings, f"convergence: R-hat {rhat_max:.3f} > 1.01"]
    return out, dt


def write_outdir(folder, cal, posterior=None):
    """Write a calibrate-style output folder; returns its path."""
    os.makedirs(folder, exist_ok=True)
    write_calibration(cal, os.path.join(folder, "calibration.json"))
    if posterior is not None:
        write_posterior(posterior, os.path.join(folder, "posterior.nc"))
    return str(folder)


def cross():
    """The demo cross array."""
    return read_array(CROSS)
