"""Eddy currents of a moving platform: the Tolles-Lawson term proportional to dB/dt.

Airborne magnetometry splits a platform's interference into permanent (the
offset), induced (the soft-iron matrix) and eddy-current fields; the last are
proportional to the rate of change of the field in the platform's frame,
``delta = E dx/dt`` with E a 3 x 3 matrix (s).
"""

import numpy as np

from bayescal.bayes.terms.base import Term

__all__ = ["EDDY", "time_derivative"]


def time_derivative(x, t):
    """``dx/dt`` per epoch: second-order central differences, one-sided at the two ends.

    The formula of :func:`numpy.gradient` for unevenly spaced ``t`` (``edge_order=1``),
    used whatever the spacing, so an epoch's derivative depends on its two
    neighbours alone and a survey cut into blocks (each with its neighbour
    epochs) gets the same numbers as in one piece.

    Parameters
    ----------
    x : ndarray (N, ...)
    t : ndarray (N,)
        Strictly increasing.

    Returns
    -------
    ndarray (N, ...)
    """
    x = np.asarray(x, float)
    t = np.asarray(t, float)
    out = np.empty_like(x)
    if len(x) < 2:
        out[...] = 0.0
        return out
    h = np.diff(t).reshape((-1,) + (1,) * (x.ndim - 1))
    if len(x) > 2:
        h1, h2 = h[:-1], h[1:]
        a = -h2 / (h1 * (h1 + h2))
        b = (h2 - h1) / (h1 * h2)
        c = h1 / (h2 * (h1 + h2))
        out[1:-1] = a * x[:-2] + b * x[1:-1] + c * x[2:]
    out[0] = (x[1] - x[0]) / h[0]
    out[-1] = (x[-1] - x[-2]) / h[-1]
    return out


def _features_at(data, constants=None):
    dx = time_derivative(data.x, data.t)   # nT / s
    f = np.zeros((len(dx), 9, 3))
    for a in range(3):
        f[:, 3 * a:3 * a + 3, a] = dx
    return f


def _prior_sd(data, priors):
    return np.full(9, 0.05)               # s


def _applicable(data):
    t = np.asarray(data.t, float)
    return data.n >= 100 and bool(np.all(np.diff(t) > 0))


EDDY = Term(
    name="eddy", about="eddy currents (Tolles-Lawson): E dx/dt, E a 3 x 3 matrix in s",
    n_params=9, constants=lambda data: {}, features_at=_features_at, prior_sd=_prior_sd,
    applicable=_applicable, labels=tuple(f"E_{a}{b}" for a in "xyz" for b in "xyz"))
