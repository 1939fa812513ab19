"""Temperature coefficients of each axis's offset and scale (needs a temperature column)."""

import numpy as np

from bayescal.bayes.terms.base import Term

__all__ = ["TEMPERATURE"]


def _constants(data):
    """The recording's mean temperature (deg C) and mean reading per axis (nT)."""
    x = np.asarray(data.x, float)
    T = np.asarray(data.temperature, float)
    return {"T_mean": float(T.mean()), "x_mean": x.mean(axis=0).tolist()}


def _features_at(data, k):
    x = np.asarray(data.x, float)
    T = np.asarray(data.temperature, float)
    dT = T - k["T_mean"]
    c = np.asarray(k["x_mean"], float)
    f = np.zeros((len(x), 6, 3))
    for a in range(3):
        f[:, a, a] = dT                          # offset coefficient, nT / deg C
        f[:, 3 + a, a] = dT * (x[:, a] - c[a])   # scale coefficient, 1 / deg C
    return f


def _prior_sd(data, priors):
    return np.concatenate([np.full(3, priors.offset_sd_nT / 10.0), np.full(3, 1e-3)])


def _applicable(data):
    T = data.temperature
    return T is not None and data.n >= 50 and float(np.ptp(T)) >= 0.5


TEMPERATURE = Term(
    name="temperature",
    about="temperature coefficients of offset (nT/degC) and scale (1/degC) per axis",
    n_params=6, constants=_constants, features_at=_features_at, prior_sd=_prior_sd,
    applicable=_applicable,
    labels=tuple(f"{k}_{a}" for k in ("offset_per_degC", "scale_per_degC") for a in "xyz"))
