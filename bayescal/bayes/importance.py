"""The collapsed Gaussian approximation, checked against the exact posterior by PSIS.

The fast path (:mod:`bayescal.bayes.marginal`) integrates the calibration out
as a Gaussian given the noise sds and F. Here it becomes a proposal density q
over the full parameter vector of :class:`bayescal.bayes.exact.ExactModel`:
(log noise sds, F) from a multivariate Student-t about the Laplace fit of their
marginal, and the calibration from its Gaussian conditional, mapped to the
exact model's parameters with the map's Jacobian. Independent draws from q,
importance ratios ``log p(theta) - log q(theta)`` against the exact posterior,
and Pareto smoothing (Vehtari et al. 2024, ArviZ ``psislw``) give the k-hat
diagnostic: below ``min(1 - 1 / log10 S, 0.7)`` the (resampled) weighted draws
are the posterior; above it the approximation is not trusted and the engine
runs MCMC on the exact posterior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

__all__ = ["ImportanceResult", "importance_sample", "khat_threshold", "psis"]

_REF_DIAG = np.array([0, 3, 5])


def khat_threshold(n):
    """Pareto k-hat above which PSIS with ``n`` draws is unreliable: min(1 - 1/log10 n, 0.7)."""
    return float(min(1.0 - 1.0 / np.log10(n), 0.7))


def psis(log_ratio):
    """Pareto-smoothed normalised log weights, k-hat and the importance ESS.

    Parameters
    ----------
    log_ratio : ndarray (n,)
        ``log p - log q`` per draw; -inf where p is zero.

    Returns
    -------
    log_w : ndarray (n,)
        Normalised (``logsumexp(log_w) = 0``); -inf where the ratio is.
    khat : float
    ess : float
        ``1 / sum(w^2)``.
    """
    from arviz_stats.base import array_stats

    lr = np.asarray(log_ratio, float)
    fin = np.isfinite(lr)
    log_w = np.full(len(lr), -np.inf)
    if fin.sum() < 10:
        return log_w, np.inf, 0.0
    # ArviZ 1.x's psislw takes log-likelihood values (LOO) and smooths their negatives:
    # pass minus the log ratios to smooth the ratios themselves
    lw, khat = array_stats.psislw(-(lr[fin] - lr[fin].max()))
    lw = np.asarray(lw, float)
    log_w[fin] = lw - logsumexp(lw)
    w = np.exp(log_w[fin])
    khat = float(khat)
    return log_w, (khat if np.isfinite(khat) else np.inf), float(1.0 / np.sum(w**2))


@dataclass
class ImportanceResult:
    """Draws from the collapsed approximation and their PSIS weights.

    Attributes
    ----------
    theta : ndarray (n, ndim)
        Exact-model parameter vectors of the draws.
    log_p, log_q : ndarray (n,)
        Exact log posterior and approximate log density (both up to constants).
    log_w : ndarray (n,)
        Pareto-smoothed normalised log weights.
    khat, threshold, ess : float
    n_failed : int
        Draws of the noise sds whose conditional was not defined (dropped).
    collapsed : ImportanceResult or None
        When these are the ridge fit's draws: the collapsed Gaussian's check that failed.
    adapted : SamplerResult or None
        When the proposal is a Student-t fitted to emcee's walkers
        (:func:`bayescal.bayes.ridgepath.walkers_fit`): the run that placed it.
    """

    theta: np.ndarray
    log_p: np.ndarray
    log_q: np.ndarray
    log_w: np.ndarray
    khat: float
    threshold: float
    ess: float
    n_failed: int
    collapsed: object = None
    adapted: object = None

    @property
    def ok(self):
        """True when k-hat is below the threshold."""
        return bool(np.isfinite(self.khat) and self.khat < self.threshold)

    def moments(self):
        """Weighted mean and covariance of the draws (unweighted if the weights degenerate)."""
        fin = np.all(np.isfinite(self.theta), axis=1) & np.isfinite(self.log_p)
        th = self.theta[fin]
        w = np.exp(self.log_w[fin])
        if not np.all(np.isfinite(w)) or self.ess < 2 * self.theta.shape[1] or w.sum() <= 0:
            w = np.ones(len(th))
        w = w / w.sum()
        mean = w @ th
        d = th - mean
        cov = (d * w[:, None]).T @ d
        return mean, cov

    def sampler_result(self, expand, names, rng, t0, n=4000):
        """The posterior's draws as a converged run: at most ``n`` resampled, as 4 chains.

        ``expand`` maps the draws (4, n / 4, ndim) to (full draws, extra), as the
        sampler's; R-hat, ESS and MCSE are the resampled draws' (the ESS at most the
        importance ESS). ``t0`` is when the posterior's computation started.
        """
        import time

        from bayescal.bayes.sampler import SamplerResult, _diagnostics

        n_out = 4 * (min(n, len(self.theta)) // 4)
        idx = self.resample(n_out, rng)
        draws, extra = expand(self.theta[idx].reshape(4, n_out // 4, -1))
        rhat, ess_b, ess_t, mrel = _diagnostics(draws)
        return SamplerResult(
            draws=draws, log_prob=self.log_p[idx].reshape(4, -1), converged=True,
            rhat_max=float(np.nanmax(rhat)),
            ess_bulk_min=min(self.ess, float(np.nanmin(ess_b))),
            ess_tail_min=min(self.ess, float(np.nanmin(ess_t))),
            mcse_rel_max=float(max(np.nanmax(mrel), 1.0 / np.sqrt(self.ess))), tau_max=1.0,
            steps=0, burn=0, thin=1, acceptance=float("nan"),
            seconds=time.perf_counter() - t0, worst=names[int(np.nanargmax(rhat))],
            extra=extra)

    def resample(self, n, rng, replace=True):
        """Indices of ``n`` draws resampled with the weights (systematic when with replacement)."""
        w = np.exp(self.log_w)
        w = w / w.sum()
        if not replace:
            p = 0.8 * w + 0.2 * np.isfinite(self.log_p) / np.isfinite(self.log_p).sum()
            return rng.choice(len(w), size=min(n, int(np.sum(p > 0))), replace=False, p=p)
        pos = (rng.random() + np.arange(n)) / n
        idx = np.searchsorted(np.cumsum(w), pos)
        return rng.permutation(np.minimum(idx, len(w) - 1))


def _draw_phi(mean, cov, n, df, rng):
    """Student-t draws about the Laplace fit of the marginal, and their log density."""
    k = len(mean)
    L = np.linalg.cholesky(cov + 1e-300 * np.eye(k))
    z = rng.standard_normal((n, k))
    g = rng.chisquare(df, n) / df
    y = z / np.sqrt(g)[:, None]
    d2 = np.sum(y**2, axis=1)
    log_q = -0.5 * (df + k) * np.log1p(d2 / df) - np.sum(np.log(np.diag(L)))
    return mean + y @ L.T, log_q


def _conditional(mm, phi):
    """Precision Cholesky L, mean mu and validity of the calibration's Gaussian given phi."""
    sig, F = mm.split(phi)
    Q, beta, _ = mm._system(sig, F)
    Q = 0.5 * (Q + Q.transpose(0, 2, 1))
    good = np.all(np.isfinite(Q), axis=(1, 2)) & np.all(np.isfinite(beta), axis=1)
    L = np.zeros_like(Q)
    mu = np.zeros(beta.shape)
    try:
        L[good] = np.linalg.cholesky(Q[good])
    except np.linalg.LinAlgError:
        for k in np.flatnonzero(good):
            try:
                L[k] = np.linalg.cholesky(Q[k])
            except np.linalg.LinAlgError:
                good[k] = False
    if good.any():
        Lg = L[good]
        y = np.linalg.solve(Lg, beta[good][..., None])
        mu[good] = np.linalg.solve(Lg.transpose(0, 2, 1), y)[..., 0]
    return sig, F, L, mu, good


def _jacobian(M, ref):
    """Log |d lin / d theta| of the map to the exact model's parameters.

    (E_i, c_i) -> (M_i, M_i O_i) is linear (constant Jacobian); the reference's
    diagonal is sampled as logs.
    """
    return np.sum(np.log(np.abs(np.einsum("wii->wi", M[:, ref]))), axis=1)


def collapsed_exact_marginal(mm, exact):
    """Log marginal of (log noise sds, F) of the EXACT posterior, by Laplace over the calibration.

    At each phi the calibration's conditional is the collapsed model's Gaussian
    (mean mu, precision Q); the exact log posterior at its mean, minus half the
    log determinant of Q and the parameter map's Jacobian, is the exact
    marginal to the accuracy of that Gaussian. Vectorised over rows of phi.
    """
    def log_marg(phi):
        phi = np.atleast_2d(phi)
        out = np.full(len(phi), -np.inf)
        ok = np.all(np.isfinite(phi), axis=1) & np.all(np.abs(phi[:, :mm.S]) < 50, axis=1)
        if mm.free_field:
            ok &= phi[:, mm.S] > 0
        if not ok.any():
            return out
        with np.errstate(all="ignore"):
            sig, F, L, mu, good = _conditional(mm, phi[ok])
            if not good.any():
                return out
            O, M = mm.to_physical(mu[good])
            th = exact.pack(O, M, sig[good], F[good])
            val = (exact.log_prob(th) - np.sum(np.log(np.einsum("wii->wi", L[good])), axis=1)
                   - _jacobian(M, exact.ref))
        idx = np.flatnonzero(ok)[good]
        out[idx] = np.where(np.isfinite(val), val, -np.inf)
        return out

    return log_marg


def importance_sample(mm, exact, phi_map, cov, n=4000, rng=None, df=20.0, batch=1000,
                      ess_min=0.0, n_max=None):
    """Independent draws of the collapsed approximation, weighted against the exact posterior.

    Parameters
    ----------
    mm : MarginalModel
        The collapsed model (noise sds and F sampled, the calibration Gaussian given them).
    exact : ExactModel
        The exact posterior of every parameter.
    phi_map, cov : ndarray
        Laplace fit of ``mm.log_prob`` (log noise sds, then F when free); the
        start of the Laplace fit of :func:`collapsed_exact_marginal`, about
        which the draws are made.
    n : int
        Number of draws S.
    rng : numpy Generator
    df : float
        Degrees of freedom of the Student-t over (log noise sds, F).
    ess_min, n_max : float, int
        While k-hat is below its threshold but the importance ESS below
        ``ess_min``, ``n`` more draws are made, up to ``n_max`` in all.

    Returns
    -------
    ImportanceResult
    """
    from bayescal.bayes.sampler import laplace

    rng = np.random.default_rng(rng)
    phi_map, cov = np.asarray(phi_map, float), np.asarray(cov, float)
    # re-centre (log noise sds, F) on the exact posterior's own marginal
    lm = collapsed_exact_marginal(mm, exact)
    if np.isfinite(lm(phi_map[None])[0]):
        try:
            with np.errstate(all="ignore"):
                pm2, cov2 = laplace(lm, phi_map, np.sqrt(np.diag(cov)))
            if np.all(np.isfinite(pm2)) and np.all(np.isfinite(cov2)) and np.isfinite(
                    lm(pm2[None])[0]):
                phi_map, cov = pm2, cov2
        except (np.linalg.LinAlgError, ValueError):
            pass
    n_max = n if n_max is None else max(n, int(n_max))
    thetas, lqs = [], []
    failed = 0
    res = None
    while True:
        th, lq, fl = _draws(mm, exact, phi_map, cov, n, df, rng, batch)
        thetas.append(th)
        lqs.append(lq)
        failed += fl
        res = _weigh(exact, np.vstack(thetas), np.concatenate(lqs), failed)
        total = sum(len(t) for t in thetas) + failed
        if not res.ok or res.ess >= ess_min or total + n > n_max:
            return res


def _weigh(exact, theta, log_q, failed):
    """PSIS of draws theta with approximate log density log_q against the exact posterior."""
    if len(theta) == 0:
        return ImportanceResult(theta, np.zeros(0), np.zeros(0), np.zeros(0), np.inf,
                                khat_threshold(max(failed, 10)), 0.0, failed)
    log_p = exact.log_prob(theta)
    lr = np.where(np.isfinite(log_q), log_p - log_q, -np.inf)
    log_w, khat, ess = psis(lr)
    return ImportanceResult(theta, log_p, log_q, log_w, khat, khat_threshold(len(theta)), ess,
                            failed)


def _draws(mm, exact, phi_map, cov, n, df, rng, batch):
    """N draws of the approximation: exact-model parameters, their log q, and failures."""
    phi, log_q_phi = _draw_phi(np.asarray(phi_map, float), np.asarray(cov, float), n, df, rng)
    if mm.free_field:
        bad = phi[:, mm.S] <= 0
        phi[bad, mm.S] = phi_map[mm.S]
    ref = exact.ref
    thetas, lqs = [], []
    failed = 0
    for b0 in range(0, n, batch):
        ph, lq = phi[b0:b0 + batch], log_q_phi[b0:b0 + batch]
        with np.errstate(all="ignore"):
            sig, F, L, mu, good = _conditional(mm, ph)
        failed += int(np.sum(~good))
        if not good.any():
            continue
        L, mu, lq, sig, F = L[good], mu[good], lq[good], sig[good], F[good]
        z = rng.standard_normal(mu.shape)
        lin = mu + np.linalg.solve(L.transpose(0, 2, 1), z[..., None])[..., 0]
        # log N(lin; mu, Q^-1) = sum log diag L - |z|^2 / 2 (constants dropped)
        lq_lin = np.sum(np.log(np.einsum("wii->wi", L)), axis=1) - 0.5 * np.sum(z**2, axis=1)
        O, M = mm.to_physical(lin)
        with np.errstate(all="ignore"):
            jac = _jacobian(M, ref)
        thetas.append(exact.pack(O, M, sig, F))
        lqs.append(lq + lq_lin + jac)
    if not thetas:
        return np.zeros((0, exact.ndim)), np.zeros(0), failed
    return np.vstack(thetas), np.concatenate(lqs), failed
