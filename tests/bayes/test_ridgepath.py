"""The planar Laplace fit's proposal is chosen by PSIS among its covariances."""

from __future__ import annotations

import numpy as np

from bayescal.bayes.ridge import RidgeFit
from bayescal.bayes.ridgepath import _rescaled, best_by_psis


class _Gauss:
    """A stand-in ridge model: a correlated Gaussian posterior, coordinates = parameters."""

    def __init__(self, cov):
        self.P = np.linalg.inv(cov)

    def log_prob(self, th):
        th = np.atleast_2d(th)
        return -0.5 * np.einsum("wi,ij,wj->w", th, self.P, th)

    def to_exact(self, th):
        th = np.atleast_2d(th)
        return th, np.zeros(len(th))


def _fit(cov_true, cov_fit):
    n = len(cov_true)
    return RidgeFit(_Gauss(cov_true), np.zeros(n), np.eye(n), np.zeros(n), cov_fit)


def test_best_by_psis_prefers_the_covariance_of_the_posterior():
    """Of a 40-dimensional posterior's own covariance and one 10x too narrow in five
    directions (the planar fit's failure), PSIS picks the right one in either order; the
    narrow one rescaled to the exact curvature along its eigenvectors is the posterior's."""
    rng = np.random.default_rng(0)
    n = 40
    A = rng.standard_normal((n, n))
    C = A @ A.T / n + np.eye(n)
    w, V = np.linalg.eigh(C)
    w_bad = w.copy()
    w_bad[:5] /= 100.0
    bad = _fit(C, (V * w_bad) @ V.T)
    good = _fit(C, C)
    for order in ([bad, good], [good, bad]):
        assert best_by_psis(order, np.random.default_rng(1)) is good
    fixed = _rescaled(bad)
    np.testing.assert_allclose(fixed.cov_z, C, rtol=1e-6, atol=1e-8)
