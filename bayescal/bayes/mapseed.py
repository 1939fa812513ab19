"""A seed for the array engine where least squares fails: each sensor's prior-regularised mode.

The two-stage least-squares fit (:func:`bayescal.calib.twostage.calibrate_ls`)
is the seed paper's method and needs readings over most of the sphere: on a
partial turn with MEMS-sized errors (offsets of 10,000s of nT, noise of 100s)
its ellipsoid degenerates (offsets of millions of nT, scale factors of 0.01)
and so does the collapsed Gaussian re-centred from it. :func:`map_seed` fits
each sensor's exact scalar model (:class:`bayescal.bayes.sensor_model.SensorModel`,
the seed paper's model) to its posterior mode under that sensor's prior, from
the prior's centre, then aligns the sensors to the reference as the second
stage of the two-stage method does (a weighted Procrustes rotation). The prior
keeps what the attitudes do not determine at its centre, so the seed is
plausible whatever the coverage; the engine then samples the exact posterior
from it.
"""

from __future__ import annotations

import numpy as np

from bayescal.bayes.sensor_model import ModelSpec, SensorModel
from bayescal.bayes.terms import SensorData
from bayescal.calib.misalignment import procrustes_rotation
from bayescal.calib.twostage import LSResult

__all__ = ["implausible_centre", "implausible_seed", "map_seed", "map_start", "prior_seed"]


def map_seed(x, F, ref, priors, field_prior, f_known, noise=None):
    """Each sensor's prior-regularised mode, aligned to the reference.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        Raw readings, nT.
    F : ndarray (N,)
        Total field per epoch (``F_ref`` or the site value repeated), nT.
    ref : int
        The reference sensor.
    priors : list of Priors
        Each sensor's priors.
    field_prior : (float, float)
        Mean and sd of the site field, nT.
    f_known : bool
        ``F`` is measured per epoch.
    noise : ndarray (S,), optional
        Starting noise sds (default: each prior's median).

    Returns
    -------
    LSResult
        Offsets, upper-triangular corrections, matrices and noise sds.
    """
    x = np.asarray(x, float)
    N, S = x.shape[:2]
    F = np.broadcast_to(np.asarray(F, float), (N,))
    offsets, uppers, sig = np.zeros((S, 3)), np.zeros((S, 3, 3)), np.zeros(S)
    for i in range(S):
        p = priors[i]
        data = SensorData(x=x[:, i], t=np.arange(N, dtype=float), F=F, f_known=f_known,
                          field_sd=float(field_prior[1]))
        model = SensorModel(ModelSpec(), data, p, tuple(field_prior))
        s0 = p.noise_median_nT if noise is None or not np.isfinite(noise[i]) else noise[i]
        theta, _ = model.fit_map(model.pack(np.zeros(3), np.eye(3), noise=float(s0)))
        u = model.unpack(theta)
        offsets[i], uppers[i] = u["offset"][0], u["upper"][0]
        sig[i] = float(np.exp(np.mean(u["log_noise"][0])))
    b = np.einsum("sij,nsj->nsi", uppers, x - offsets[None])
    matrices = uppers.copy()
    for i in range(S):
        if i != ref:
            matrices[i] = procrustes_rotation(b[:, i], b[:, ref]) @ uppers[i]
    return LSResult(offsets, uppers, matrices, sig)


def implausible_seed(ls, priors, k=10.0):
    """True when a least-squares seed lies more than ``k`` prior sds from the prior's centre."""
    if not (np.all(np.isfinite(ls.offsets)) and np.all(np.isfinite(ls.matrices))
            and np.all(np.isfinite(ls.noise))):
        return True
    for i, p in enumerate(priors):
        sd_d, sd_o = p.entry_sd()
        dm = ls.matrices[i] - np.eye(3)
        off_diag = dm - np.diag(np.diag(dm))
        if (np.any(np.abs(ls.offsets[i]) > k * p.offset_sd_nT)
                or np.any(np.abs(np.diag(dm)) > k * sd_d) or np.any(np.abs(off_diag) > k * sd_o)
                or np.linalg.det(ls.matrices[i]) <= 0):
            return True
    return False


def implausible_centre(c, ls, priors, k=10.0):
    """True when a collapsed fit's centre (``_centred``'s dict) is implausible under the prior."""
    return implausible_seed(type(ls)(c["off"], c["M"], c["M"], np.asarray(c["sig"], float)),
                             priors, k)


def map_start(x, F, ref, priors, fprior, free):
    """Each sensor's prior-regularised mode (:func:`bayescal.bayes.mapseed.map_seed`) or None."""
    try:
        with np.errstate(all="ignore"):
            return map_seed(x, F, ref, priors, fprior, not free)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):
        return None


def prior_seed(ls, priors):
    """A seed at the prior's centre (no offset, identity matrices), the noise kept if sane."""
    S = len(priors)
    eye = np.repeat(np.eye(3)[None], S, axis=0)
    # an implausible fit's noise is no better than its offsets (a degenerate ellipsoid
    # fits the readings that did not turn): never start below the prior's median
    noise = np.array([max(n, p.noise_median_nT) if np.isfinite(n) and n > 0
                      else p.noise_median_nT for n, p in zip(ls.noise, priors, strict=True)])
    return type(ls)(np.zeros((S, 3)), eye.copy(), eye.copy(), noise)
