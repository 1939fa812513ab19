"""PSIS-accepted importance draws become the posterior's draws (``ImportanceResult``)."""

from __future__ import annotations

import numpy as np

from bayescal.bayes.importance import ImportanceResult, khat_threshold, psis


def test_accepted_draws_become_a_converged_run_with_the_weighted_moments():
    """Student-t draws weighted to a standard normal: the resampled run has 4 chains of the
    posterior's moments, is marked converged, and claims no more ESS than the weights have;
    ``expand`` sees (4, n / 4, ndim) and its extra is kept."""
    rng = np.random.default_rng(0)
    n, d, df = 8000, 3, 5.0
    y = rng.standard_normal((n, d)) / np.sqrt(rng.chisquare(df, n) / df)[:, None]
    log_q = -0.5 * (df + d) * np.log1p(np.sum(y**2, axis=1) / df)
    log_p = -0.5 * np.sum(y**2, axis=1)
    log_w, khat, ess = psis(log_p - log_q)
    imp = ImportanceResult(y, log_p, log_q, log_w, khat, khat_threshold(n), ess, 0)
    assert imp.ok
    seen = {}

    def expand(th):
        seen["shape"] = th.shape
        return th * 2.0, "extra"

    res = imp.sampler_result(expand, ["a", "b", "c"], rng, t0=0.0)
    assert seen["shape"] == (4, 1000, d)
    assert res.converged and res.extra == "extra" and res.draws.shape == (4, 1000, d)
    assert res.ess_bulk_min <= ess + 1e-9 and res.mcse_rel_max >= 1.0 / np.sqrt(ess)
    flat = res.draws.reshape(-1, d) / 2.0
    np.testing.assert_allclose(flat.mean(axis=0), 0.0, atol=0.1)
    np.testing.assert_allclose(flat.std(axis=0), 1.0, atol=0.07)   # q's sd is 1.29
    assert res.worst in ("a", "b", "c")
