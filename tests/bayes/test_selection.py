"""Richer sensor models chosen by PSIS-LOO: recovery, no false alarms, checked approximations."""

import numpy as np
import pytest

from bayescal.bayes.priors import priors_for
from bayescal.bayes.selection import khat_threshold, psis_loo, select_model, sensor_posterior
from bayescal.bayes.sensor_model import ModelSpec, SensorModel
from bayescal.bayes.terms import SensorData
from bayescal.calib.ellipsoid import fit_ellipsoid

F0 = 50000.0


def one_sensor(n=1500, noise=2.0, nonlin=0.0, rho=0.0, seed=0):
    """A fluxgate turned through the sphere, with known offset and matrix (own frame)."""
    rng = np.random.default_rng(seed)
    z = np.linspace(-0.99, 0.99, n)               # a smooth spiral over the sphere, as by hand
    phi = 0.2 * np.arange(n) + rng.uniform(0, 2 * np.pi)
    u = np.column_stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z])
    C = np.triu(np.eye(3) + rng.normal(scale=0.01, size=(3, 3)))
    O = rng.normal(scale=200.0, size=3)
    x = F0 * u @ C.T + O
    if nonlin:
        c, h = 0.5 * (x.max(0) + x.min(0)), 0.5 * (x.max(0) - x.min(0))
        z = (x - c) / h
        x = x + nonlin * (z**2 - np.mean(z**2, axis=0))
    e = rng.normal(scale=noise, size=(n, 3))
    if rho:
        for k in range(1, n):
            e[k] = rho * e[k - 1] + np.sqrt(1 - rho**2) * e[k]
    x = x + e
    data = SensorData(x=x, t=0.1 * np.arange(n), F=np.full(n, F0), f_known=True)
    return data, O, np.linalg.inv(C)


def _start(data):
    ls = fit_ellipsoid(data.x, data.F)
    return ls.offset, ls.upper, ls.noise


@pytest.fixture(scope="module")
def nonlinear_case():
    data, O, U = one_sensor(nonlin=50.0, seed=3)
    sel = select_model(data, priors_for("fluxgate"), (F0, 20.0), _start(data), seed=1,
                       max_terms=2)
    return data, O, U, sel


def test_nonlinearity_is_found(nonlinear_case):
    _, _, _, sel = nonlinear_case
    assert "nonlinearity" in sel.chosen.terms
    base = next(r for r in sel.table if r["model"] == "base")
    assert -base["delta"] > 4 * base["delta_se"]


def test_nonlinearity_model_intervals_hold_the_truth(nonlinear_case):
    _, O, U, sel = nonlinear_case
    p = sel.posterior.model.unpack(sel.posterior.draws)
    z = (p["offset"].mean(0) - O) / p["offset"].std(0)
    assert np.all(np.abs(z) < 3.5), z
    zu = (p["upper"].mean(0) - U)[np.triu_indices(3)] / p["upper"].std(0)[np.triu_indices(3)]
    assert np.all(np.abs(zu) < 3.5), zu
    assert sel.posterior.path == "psis" and sel.posterior.khat < khat_threshold(2000)


def test_clean_data_keep_the_base_model():
    data, _, _ = one_sensor(n=1200, seed=5)
    sel = select_model(data, priors_for("fluxgate"), (F0, 20.0), _start(data), seed=2,
                       max_terms=1, candidates=["nonlinearity", "ar1", "drift"])
    assert sel.chosen.name == "base"


def test_ar1_residuals_are_found_and_rho_recovered():
    data, _, _ = one_sensor(n=1500, rho=0.7, seed=7)
    sel = select_model(data, priors_for("fluxgate"), (F0, 20.0), _start(data), seed=3,
                       max_terms=1, candidates=["ar1", "nonlinearity"])
    assert sel.chosen.ar1
    rho = np.tanh(sel.posterior.draws[:, sel.posterior.model.names.index("atanh_rho")])
    assert abs(rho.mean() - 0.7) < 0.06


def test_laplace_checked_by_psis_matches_emcee_on_the_exact_posterior():
    """The importance-weighted Laplace draws and emcee on the same exact density agree."""
    import emcee

    data, _, _ = one_sensor(n=300, noise=5.0, seed=11)
    model = SensorModel(ModelSpec(), data, priors_for("fluxgate"), (F0, 20.0))
    o, u, s = _start(data)
    post = sensor_posterior(model, model.pack(o, u, noise=s), seed=0, draws=2000)
    assert post.path == "psis"
    nw = 2 * model.dim + 2
    rng = np.random.default_rng(1)
    cov = np.cov(post.draws.T)
    p0 = rng.multivariate_normal(post.mode, cov, size=nw)
    samp = emcee.EnsembleSampler(nw, model.dim, model.log_prob, vectorize=True)
    samp.random_state = np.random.RandomState(2).get_state()
    samp.run_mcmc(p0, 3000)
    chain = samp.get_chain(discard=1000, thin=10, flat=True)
    tau = np.max(samp.get_autocorr_time(discard=1000, quiet=True))
    ess_chain = len(chain) * 10 / max(tau, 10.0)
    from scipy import stats

    for j in range(model.dim):
        sd = post.draws[:, j].std()
        for q in (10, 50, 90):
            a, b = np.percentile(post.draws[:, j], q), np.percentile(chain[:, j], q)
            # Monte Carlo sd of a quantile: sqrt(q (1 - q) / ESS) / pdf(z_q), both estimates
            f = np.sqrt(q / 100 * (1 - q / 100)) / stats.norm.pdf(stats.norm.ppf(q / 100))
            mc = f * sd * np.sqrt(1 / post.ess + 1 / ess_chain)
            assert abs(a - b) < 4 * mc, (model.names[j], q, a, b, sd, mc)


def test_psis_loo_agrees_with_arviz_loo():
    import arviz as az

    rng = np.random.default_rng(0)
    ll = rng.normal(-1.0, 0.3, size=(1, 500, 40))
    elpd_i, _ = psis_loo(ll[0])
    tree = az.from_dict({"posterior": {"mu": rng.normal(size=(1, 500))},
                         "log_likelihood": {"y": ll}})
    ref = az.loo(tree, pointwise=True)
    assert abs(float(np.sum(elpd_i)) - float(ref.elpd)) < 1e-6 * abs(float(ref.elpd)) + 1e-6
