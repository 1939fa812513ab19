"""Offset drift: a linear change of each axis's offset over the recording."""

import numpy as np

from bayescal.bayes.terms.base import Term

__all__ = ["DRIFT"]


def _constants(data):
    """The recording's mean time and span (s): time runs -1/2 .. 1/2 over it."""
    t = np.asarray(data.t, float)
    return {"t_mean": float(t.mean()), "t_span": max(float(t.max() - t.min()), 1e-9)}


def _features_at(data, c):
    t = np.asarray(data.t, float)
    tau = (t - c["t_mean"]) / c["t_span"]   # -1/2 .. 1/2 over the calibration recording
    f = np.zeros((len(t), 3, 3))
    for a in range(3):
        f[:, a, a] = tau
    return f


def _prior_sd(data, priors):
    return np.full(3, priors.offset_sd_nT)


DRIFT = Term(
    name="drift", about="offset drift, linear in time (nT over the recording, per axis)",
    n_params=3, constants=_constants, features_at=_features_at, prior_sd=_prior_sd,
    applicable=lambda data: data.n >= 50 and float(np.ptp(data.t)) > 0,
    labels=("drift_x_nT", "drift_y_nT", "drift_z_nT"))
