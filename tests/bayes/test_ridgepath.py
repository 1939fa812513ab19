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


class _Banana:
    """A curved posterior with known moments: ``x2 = y2 + a (y1^2 - 1)``, y standard normal.

    The Laplace fit at its mode (x1 = 0, x2 = -a) is the identity, while x2 has mean 0 and
    variance 1 + 2 a^2: the shape of a common offset on a partial turn of a MEMS array
    (the other parameters move as the square of the distance along the ridge).
    """

    def __init__(self, a):
        self.a = a

    def log_prob(self, th):
        th = np.atleast_2d(th)
        r = th[:, 1] - self.a * (th[:, 0] ** 2 - 1.0)
        return -0.5 * (th[:, 0] ** 2 + r**2 + np.sum(th[:, 2:] ** 2, axis=1))

    def to_exact(self, th):
        th = np.atleast_2d(th)
        return th, np.zeros(len(th))


def test_walkers_place_a_proposal_that_psis_accepts_where_the_laplace_fit_failed():
    """On a 12-dimensional banana the Laplace fit fails PSIS (k-hat above 0.7); one round
    of emcee's walkers places a Student-t that PSIS accepts, and its weighted draws have
    the curved coordinate's true mean (0), 5 % quantile (-2.23) and variance (1 + 2 a^2 = 3,
    its skewed tail's Monte Carlo error is ~0.3 at this ESS) where the Laplace fit says
    -1, -2.64 and 1. Without adaptation the same call returns emcee's run only."""
    from bayescal.bayes.ridge import importance
    from bayescal.bayes.ridgepath import ridge_mcmc

    n, a = 12, 1.0
    mode = np.zeros(n)
    mode[1] = -a
    rf = RidgeFit(_Banana(a), np.zeros(n), np.eye(n), mode, np.eye(n))
    lap, _ = importance(rf, 4000, np.random.default_rng(0), df=30.0)
    assert lap.khat > 0.7
    opts = dict(nwalkers=None, max_steps=3000, max_seconds=60.0, rhat_max=1.01, ess_min=400,
                progress=False)
    pn = [f"p{i}" for i in range(n)]
    res, imp = ridge_mcmc(rf, None, pn, 0, opts, __import__("time").perf_counter(),
                          lambda exact, th: (th, None), rng=np.random.default_rng(2))
    assert imp is not None and imp.ok and imp.ess >= 400 and imp.adapted is res
    w = np.exp(imp.log_w)
    x2 = imp.theta[:, 1]
    mean = float(w @ x2)
    var = float(w @ (x2 - mean) ** 2)
    assert abs(mean) < 4 * np.sqrt(3.0 / imp.ess), mean
    assert 2.0 < var < 4.0, var
    o = np.argsort(x2)
    q05 = np.interp(0.05, np.cumsum(w[o]) / w.sum(), x2[o])
    assert abs(q05 + 2.226) < 0.2, q05
    res2, imp2 = ridge_mcmc(rf, None, pn, 0, dict(opts, max_steps=400), 0.0,
                            lambda exact, th: (th, None), rng=np.random.default_rng(2),
                            adapt=False)
    assert imp2 is None and res2.steps >= 200
