"""Eddy currents of a moving platform: the Tolles-Lawson term proportional to dB/dt.

Airborne magnetometry splits a platform's interference into permanent (the
offset), induced (the soft-iron matrix) and eddy-current fields; the last are
proportional to the rate of change of the field in the platform's frame,
``delta = E dx/dt`` with E a 3 x 3 matrix (s).
"""

import numpy as np

from bayescal.bayes.terms.base import Term

__all__ = ["EDDY"]


def _features(data):
    x = np.asarray(data.x, float)
    t = np.asarray(data.t, float)
    dx = np.gradient(x, t, axis=0)         # nT / s
    f = np.zeros((len(x), 9, 3))
    for a in range(3):
        for b in range(3):
            f[:, 3 * a + b, a] = dx[:, b]
    return f


def _prior_sd(data, priors):
    return np.full(9, 0.05)               # s


def _applicable(data):
    t = np.asarray(data.t, float)
    return data.n >= 100 and bool(np.all(np.diff(t) > 0))


EDDY = Term(
    name="eddy", about="eddy currents (Tolles-Lawson): E dx/dt, E a 3 x 3 matrix in s",
    n_params=9, features=_features, prior_sd=_prior_sd, applicable=_applicable,
    labels=tuple(f"E_{a}{b}" for a in "xyz" for b in "xyz"))
