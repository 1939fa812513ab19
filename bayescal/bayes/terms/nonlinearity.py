"""Axis nonlinearity: a quadratic and a cubic term of each axis's own reading."""

import numpy as np

from bayescal.bayes.terms.base import Term

__all__ = ["NONLINEARITY"]


def _constants(data):
    """Each axis's centre and half range, and the mean of its squared normalised reading."""
    x = np.asarray(data.x, float)
    c = 0.5 * (x.max(axis=0) + x.min(axis=0))
    h = np.maximum(0.5 * (x.max(axis=0) - x.min(axis=0)), 1e-9)
    z = (x - c) / h
    return {"centre": c.tolist(), "half_range": h.tolist(),
            "mean_z2": [float(np.mean(z[:, a] ** 2)) for a in range(3)]}


def _features_at(data, k):
    x = np.asarray(data.x, float)
    c, h = np.asarray(k["centre"], float), np.asarray(k["half_range"], float)
    m = np.asarray(k["mean_z2"], float)
    z = (x - c) / h                        # -1 .. 1 on each axis of the calibration recording
    z2 = z * z
    f = np.zeros((len(x), 6, 3))
    axes = np.arange(3)
    f[:, axes, axes] = h * (z2 - m)
    f[:, 3 + axes, axes] = h * (z2 * z)    # (z * z * z: numpy's z ** 3 is 9 times slower)
    return f


def _prior_sd(data, priors):
    return np.full(6, 0.01)               # 1 % of the axis's half range


NONLINEARITY = Term(
    name="nonlinearity",
    about="axis nonlinearity: quadratic and cubic in each axis's reading (fraction of its range)",
    n_params=6, constants=_constants, features_at=_features_at, prior_sd=_prior_sd,
    applicable=lambda data: data.n >= 100,
    labels=tuple(f"{k}_{a}" for k in ("quadratic", "cubic") for a in "xyz"))
