"""Richer sensor models where the data ask for them, chosen by PSIS-LOO.

For each sensor, :func:`select_model` starts from the seed paper's model
(isotropic white noise, no extra term) and adds, one at a time, whichever of
per-axis noise, AR(1) correlated residuals and the applicable terms of
:mod:`bayescal.bayes.terms` (offset drift, axis nonlinearity, temperature,
eddy currents) raises the expected log predictive density most, while the
gain is larger than ``min(4, 2 se)`` of the difference (Vehtari, Gelman and
Gabry 2017; Sivula et al. 2022: differences under ~4 are noise). Every
candidate's posterior is the Laplace approximation checked by Pareto-smoothed
importance sampling against the exact posterior (:func:`sensor_posterior`);
the chosen model's posterior falls back to emcee when the check fails.

PSIS-LOO is computed on a seeded random subsample of epochs when the
recording is long (all models on the same epochs, so the differences are
paired), with the subsampling error added to the standard error. With AR(1)
residuals each epoch's density is its one-step-ahead density: the comparison
is then of one-step predictions, which is what a correlated-noise model
changes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import special

from bayescal.bayes.sensor_model import ModelSpec, SensorModel
from bayescal.bayes.terms import applicable_terms

__all__ = ["ModelSelection", "SensorPosterior", "khat_threshold", "psis_loo", "psislw",
           "select_model", "sensor_posterior"]

MIN_GAIN = 4.0


def khat_threshold(S):
    """The sample-size dependent Pareto k-hat threshold, min(1 - 1/log10 S, 0.7)."""
    return float(min(1.0 - 1.0 / np.log10(S), 0.7))


def psislw(log_ratios, axis=-1):
    """Pareto-smoothed log weights and k-hat of importance log ratios (ArviZ's PSIS).

    arviz-stats' ``psislw`` takes the *negative* log ratios (its LOO passes the
    log likelihood, whose negative is each epoch's ratio); this takes the
    ratios themselves.
    """
    from arviz_stats.base.array import array_stats

    return array_stats.psislw(-np.asarray(log_ratios, float), axis=axis)


@dataclass
class SensorPosterior:
    """Draws of one sensor model's posterior and how they were obtained.

    Attributes
    ----------
    model : SensorModel
    mode : ndarray (P,)
    draws : ndarray (D, P)
        Equally weighted draws.
    path : {"psis", "mcmc"}
        Importance-resampled Laplace draws (k-hat below the threshold) or emcee.
    khat : float
        Pareto k-hat of the Laplace approximation against the exact posterior.
    ess : float
        Effective sample size (importance sampling, or the sampler's minimum bulk ESS).
    converged : bool
    """

    model: SensorModel
    mode: np.ndarray
    draws: np.ndarray
    path: str
    khat: float
    ess: float
    converged: bool
    diagnostics: dict = field(default_factory=dict)
    weighted: tuple = None  # (draws (S, P), log ratios (S,)) before resampling, for PSIS-LOO

    def loo_draws(self):
        """Draws and their log importance ratios for PSIS-LOO (distinct draws, no duplicates)."""
        if self.weighted is not None:
            return self.weighted
        return self.draws, np.zeros(len(self.draws))


def _t_draws(rng, mean, cov, S, df=10.0):
    """Student-t proposals about ``mean`` with scale ``cov``, and their log density (+ const).

    The square root is symmetric (eigen-decomposition, negative or non-finite parts
    dropped), so a covariance that is only semi-definite still gives proposals.
    """
    c = np.where(np.isfinite(cov), 0.5 * (cov + cov.T), 0.0)
    w, V = np.linalg.eigh(c)
    w = np.where(w > 1e-300, w, 0.0)
    z = rng.standard_normal((S, len(mean)))
    u = rng.chisquare(df, S) / df
    x = mean + ((z * np.sqrt(w)) @ V.T) / np.sqrt(u)[:, None]
    dz = ((x - mean) @ V) / np.sqrt(np.where(w > 0, w, np.inf))
    q = np.sum(dz**2, axis=1)
    logq = -0.5 * (df + len(mean)) * np.log1p(q / df)
    return x, logq

def _importance(log_prob, mode, cov, rng, S):
    """Student-t proposals about a Laplace fit, checked by PSIS; one adaptive step if it fails.

    While k-hat is fine but the importance ESS small, more proposals (up to
    16 S). When the check fails, one wider Student-t fitted to the weighted
    draws (a curved or skewed ridge) is checked in its own right.

    Returns
    -------
    dict
        ``x`` (S, P) proposals, ``lr`` log ratios, ``lw`` smoothed log
        weights, ``ok`` finite, ``w`` normalised weights, ``khat``, ``ess``,
        ``thr`` (the k-hat threshold), ``passed`` and ``diag``.
    """
    S0 = S
    xs, lqs = [], []
    while True:
        x1, lq1 = _t_draws(rng, mode, cov, S if not xs else sum(len(v) for v in xs))
        xs.append(x1)
        lqs.append(lq1)
        x, logq = np.concatenate(xs), np.concatenate(lqs)
        lp = log_prob(x)
        ok = np.isfinite(lp)
        lr = np.where(ok, lp - logq, -np.inf)
        lr = lr - np.max(lr[ok]) if ok.any() else lr
        lw, khat = psislw(np.where(ok, lr, -1e300))
        khat = float(khat)
        w = np.exp(lw - special.logsumexp(lw))
        ess = float(1.0 / np.sum(w**2))
        if not (np.all(np.isfinite(w)) and np.isfinite(khat)):  # the approximation is unusable
            w = ok / max(int(ok.sum()), 1) if ok.any() else np.full(len(x), 1.0 / len(x))
            khat, ess = np.inf, 0.0
        thr = khat_threshold(len(x))
        if not (khat <= thr and ess < 400 and len(x) < 16 * S0):
            break
    S = len(x)
    diag = {"khat_threshold": round(thr, 3), "proposals": int(S)}
    if not (khat <= thr and ess >= 100) and ess >= 20:
        m2 = w @ x
        d = x - m2
        c2 = (d.T * w) @ d
        x2, lq2 = _t_draws(rng, m2, 2.25 * 0.5 * (c2 + c2.T), max(S, 4000), df=5.0)
        lp2 = log_prob(x2)
        ok2 = np.isfinite(lp2)
        if ok2.any():
            lr2 = np.where(ok2, lp2 - lq2, -np.inf)
            lr2 = lr2 - np.max(lr2[ok2])
            lw2, k2 = psislw(np.where(ok2, lr2, -1e300))
            w2 = np.exp(lw2 - special.logsumexp(lw2))
            if np.all(np.isfinite(w2)) and np.isfinite(float(k2)):
                thr2 = khat_threshold(len(x2))
                diag["adapted"] = {"khat_laplace": round(khat, 3), "khat": round(float(k2), 3)}
                if float(k2) <= thr2 and 1.0 / np.sum(w2**2) >= 100:
                    x, lr, lw, ok, w, thr = x2, lr2, lw2, ok2, w2, thr2
                    khat, ess = float(k2), float(1.0 / np.sum(w2**2))
                    diag.update(khat_threshold=round(thr, 3), proposals=len(x2))
    return {"x": x, "lr": lr, "lw": lw, "ok": ok, "w": w, "khat": khat, "ess": ess, "thr": thr,
            "passed": bool(khat <= thr and ess >= 100), "diag": diag}


def sensor_posterior(model, theta0, seed=0, S=2000, draws=1000, mcmc=True, max_seconds=60.0,
                     exact_hessian=True):
    """The posterior of a :class:`SensorModel`: Laplace, checked by PSIS, else emcee.

    The Laplace fit is made in the model's own parameters and, where its check
    fails or the readings lie in a plane (a turn about one axis), in the ridge
    coordinates of :mod:`bayescal.bayes.sensor_ridge` (the frame turned to the
    readings' plane, the offset as the calibrated field at the mean reading,
    the site field relative to the calibrated readings' rms), where the
    posterior of a poor coverage is nearly Gaussian; each is checked by PSIS
    against the exact posterior. When neither passes, emcee samples the exact
    posterior (in the ridge coordinates on a planar turn, else in the model's own).

    Parameters
    ----------
    model : SensorModel
    theta0 : ndarray (P,)
        Starting point of the mode search.
    seed : int
    S : int
        Laplace (Student-t) proposals for the importance-sampling check.
    draws : int
        Equally weighted draws returned.
    mcmc : bool
        Run emcee when the check fails (else the draws are the resampled
        proposals, flagged ``converged=False``).
    max_seconds : float
        emcee's budget.
    exact_hessian : bool
        Laplace covariance from the exact Hessian (else Gauss-Newton).

    Returns
    -------
    SensorPosterior
        ``diagnostics["coordinates"]`` says which coordinates the accepted
        approximation (or the sampler) used: ``"model"`` or ``"ridge"``.
    """
    from bayescal.bayes.sensor_ridge import is_planar, ridge_laplace

    rng = np.random.default_rng(seed)
    mode, jac = model.fit_map(theta0)
    cov = model.laplace_cov(mode, jac)
    if exact_hessian:
        mode, cov = model.newton(mode, cov)
    planar = is_planar(model.data.x)
    order = ["ridge", "model"] if planar else ["model", "ridge"]
    tried, ridge = {}, None
    for kind in order:
        if kind == "model":
            res = _importance(model.log_prob, mode, cov, rng, S)
            back = None
        else:
            ridge = ridge_laplace(model, mode, cov)
            if ridge is None:
                continue
            rc, pmode, pcov = ridge
            res = _importance(rc.log_prob, pmode, pcov, rng, S)
            back = rc.to_theta
        tried[kind] = res
        if res["passed"]:
            break
    kind = next((k for k in tried if tried[k]["passed"]), None)
    best = kind or min(tried, key=lambda k: (tried[k]["khat"], -tried[k]["ess"]))
    res = tried[best]
    back = ridge[0].to_theta if best == "ridge" else None
    x, lr, lw, ok, w = res["x"], res["lr"], res["lw"], res["ok"], res["w"]
    khat, ess = res["khat"], res["ess"]
    diag = dict(res["diag"], coordinates=best)
    for k, r in tried.items():
        if k != best:
            diag[f"khat_{k}"] = round(r["khat"], 3)
    xt = x if back is None else np.where(ok[:, None], back(np.where(ok[:, None], x, 0.0)), x)
    keep = ok & (lw > -np.inf)
    weighted = (xt[keep], lr[keep])
    if kind is not None or not mcmc:
        idx = rng.choice(len(x), size=draws, p=w)
        return SensorPosterior(model, mode, xt[idx], "psis", khat, ess, kind is not None, diag,
                               weighted)
    from bayescal.bayes.sampler import run_until_converged

    t0 = time.perf_counter()
    if ridge is not None and planar:   # the sampler in ridge coordinates, draws mapped back
        rc, pmode, pcov = ridge
        res = run_until_converged(rc.log_prob, pmode, pcov, model.names, seed=seed,
                                  max_seconds=max_seconds,
                                  expand=lambda d: (rc.to_theta(d.reshape(-1, d.shape[-1]))
                                                    .reshape(d.shape), None))
        diag["coordinates"] = "ridge"
    else:
        res = run_until_converged(model.log_prob, mode, cov, model.names, seed=seed,
                                  max_seconds=max_seconds)
        diag["coordinates"] = "model"
    d = res.draws.reshape(-1, res.draws.shape[-1])
    idx = rng.choice(len(d), size=min(draws, len(d)), replace=False)
    diag.update({"rhat_max": round(float(res.rhat_max), 4), "ess_bulk_min": int(res.ess_bulk_min),
                 "sampling_seconds": round(time.perf_counter() - t0, 2)})
    return SensorPosterior(model, mode, d[idx], "mcmc", khat, float(res.ess_bulk_min),
                           bool(res.converged), diag)


def psis_loo(loglik, log_ratios=None):
    """PSIS-LOO of pointwise log likelihoods (D, n): per-epoch elpd (n,) and Pareto k (n,).

    ``log_ratios`` (D,) are the draws' own importance log ratios (posterior over
    proposal) when they are weighted draws; each epoch's leave-one-out ratio is
    then ``log_ratios - loglik[:, i]``, smoothed as one.
    """
    lr = np.zeros(len(loglik)) if log_ratios is None else np.asarray(log_ratios, float)
    lw, k = psislw(lr[:, None] - loglik, axis=0)    # (n, D), normalised per epoch
    elpd = special.logsumexp(lw + loglik.T, axis=1)
    return elpd, np.asarray(k)


@dataclass
class ModelSelection:
    """The outcome of :func:`select_model` for one sensor.

    Attributes
    ----------
    chosen : ModelSpec
    posterior : SensorPosterior
        The chosen model's posterior.
    table : list of dict
        Every model tried: ``model``, ``elpd``, ``se``, ``delta`` and ``delta_se``
        (against the chosen model), ``p_loo``, ``khat`` (approximation check),
        ``loo_khat_bad`` (share of epochs with Pareto k > 0.7), ``noise_nT``, ``rho``;
        ``unreliable`` when the model's Laplace approximation failed its PSIS check
        (such a model is never chosen).
    epochs_used : int
        Epochs in the LOO subsample.
    fit_epochs : int
        Epochs the candidates were fitted on; every ``elpd`` is scaled to them.
    """

    chosen: ModelSpec
    posterior: SensorPosterior
    table: list
    epochs_used: int
    seconds: float = 0.0
    fit_epochs: int = 0


def _summary_row(name, elpd_i, N, post, kk):
    m = len(elpd_i)
    elpd = N * float(np.mean(elpd_i))
    se = float(np.sqrt(N * np.var(elpd_i, ddof=1) * (1 + (N - m) / max(m, 1)))) if m > 1 else 0.0
    p = post.model.unpack(post.draws)
    return {"model": name, "elpd": elpd, "se": se, "khat": round(post.khat, 3),
            "path": post.path, "loo_khat_bad": float(np.mean(kk > 0.7)),
            "noise_nT": [float(v) for v in np.exp(np.median(p["log_noise"], axis=0))],
            "rho": float(np.median(p["rho"]))}


def _blocks(N, n_max, rng, block=100):
    """Indices of whole contiguous blocks (time structure kept), about ``n_max`` of ``N``."""
    if N <= n_max:
        return np.arange(N)
    starts = np.arange(0, N, block)
    pick = np.sort(rng.choice(len(starts), size=max(1, n_max // block), replace=False))
    return np.concatenate([np.arange(starts[i], min(starts[i] + block, N)) for i in pick])


def _subset(data, idx):
    from dataclasses import replace

    return replace(data, x=data.x[idx], t=data.t[idx], F=data.F[idx],
                   temperature=None if data.temperature is None else data.temperature[idx])


def select_model(data, priors, field_prior, start, seed=0, max_terms=3, loo_epochs=400,
                 candidates=None, draws=400, fit_epochs=3000, loo_draws=400, max_seconds=60.0):
    """Choose one sensor's model by PSIS-LOO (greedy forward selection).

    Parameters
    ----------
    data : SensorData
    priors : Priors
    field_prior : (float, float)
    start : (offset (3,), upper (3, 3), noise float)
        The seed calibration of this sensor (its own frame).
    seed : int
    max_terms : int
        At most this many features are added.
    loo_epochs : int
        Size of the epoch subsample for PSIS-LOO (all epochs when fewer).
    candidates : list of str, optional
        Features to try (default: ``axis-noise``, ``ar1`` and every applicable term).
    draws : int
        Posterior draws per candidate.
    fit_epochs : int
        Candidates are fitted on about this many epochs (whole blocks of 100,
        so correlated residuals stay correlated); the chosen model is then
        fitted on all of them (:attr:`ModelSelection.posterior`).
    loo_draws : int
        Draws per epoch in PSIS-LOO.
    max_seconds : float
        emcee's budget for the chosen model's posterior, when its Laplace
        approximation fails the PSIS check.

    Returns
    -------
    ModelSelection
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    full = data
    data = _subset(full, _blocks(full.n, fit_epochs, rng))
    N = data.n
    sub = np.sort(rng.choice(N, size=min(N, loo_epochs), replace=False))
    feats = list(candidates) if candidates is not None else (
        ["axis-noise", "ar1", *(["fref-offset"] if data.f_known else []),
         *applicable_terms(data)])
    off0, U0, s0 = start

    def fit(spec, k, parent=None):
        model = SensorModel(spec, data, priors, field_prior)
        if parent is None:
            # the least-squares seed, or the prior's centre where that is better: with
            # narrow coverage the seed can be a far-away giant ellipsoid through the patch
            starts = [model.pack(off0, U0, noise=s0, field_nT=field_prior[0]),
                      model.pack(np.zeros(3), np.eye(3), noise=s0, field_nT=field_prior[0])]
            modes = [model.fit_map(t0)[0] for t0 in starts]
            th0 = modes[int(np.argmax(model.log_prob(np.array(modes))))]
        else:  # nested models: start from the parent's mode, the new feature at zero
            q = parent.model.unpack(parent.mode[None])
            bet = dict(zip(parent.model.spec.terms, q["betas"], strict=True))
            noise = np.exp(q["log_noise"][0])
            th0 = model.pack(q["offset"][0], q["upper"][0],
                             [bet[t][0] if t in bet else None for t in spec.terms],
                             q["field"][0] if "field" in q else None,
                             noise if spec.noise == parent.model.spec.noise else noise.mean(),
                             float(q["rho"][0]))
            if "fref_offset" in q:
                th0[model.names.index("fref_offset_nT")] = q["fref_offset"][0]
        post = sensor_posterior(model, th0, seed=seed + k, S=1000, draws=draws, mcmc=False)
        xs, lr = post.loo_draws()
        if len(xs) > loo_draws:
            j = rng.choice(len(xs), size=loo_draws, replace=False)
            xs, lr = xs[j], lr[j]
        ll = model.loglik_pointwise(xs)[:, sub]
        elpd_i, kk = psis_loo(ll, lr)
        return post, elpd_i, kk

    current = ModelSpec()
    post, elpd_cur, kk = fit(current, 0)
    rows = {current.name: (_summary_row(current.name, elpd_cur, N, post, kk), elpd_cur)}
    best_post = post
    k = 1
    for _ in range(max_terms):
        trials = []
        for f in feats:
            spec = current.plus(f)
            if spec.name in rows or (f in current.terms):
                continue
            p2, e2, kk2 = fit(spec, k, best_post)
            k += 1
            rows[spec.name] = (_summary_row(spec.name, e2, N, p2, kk2), e2)
            if not p2.converged:  # its approximation failed the PSIS check: its LOO is not sound
                rows[spec.name][0]["unreliable"] = True
                continue
            d = e2 - elpd_cur
            gain = N * float(np.mean(d))
            se = float(np.sqrt(N * np.var(d, ddof=1) * (1 + (N - len(d)) / len(d))))
            trials.append((gain, se, spec, p2, e2))
        if not trials:
            break
        gain, se, spec, p2, e2 = max(trials, key=lambda r: r[0])
        if gain <= max(MIN_GAIN, 2.0 * se):
            break
        current, best_post, elpd_cur = spec, p2, e2
        feats = [f for f in feats if current.plus(f).name != current.name]
    table = []
    for name, (row, e) in rows.items():
        d = e - elpd_cur
        row = dict(row)
        row["delta"] = N * float(np.mean(d))
        row["delta_se"] = float(np.sqrt(N * np.var(d, ddof=1) * (1 + (N - len(d)) / len(d))))
        row["chosen"] = name == current.name
        table.append(row)
    table.sort(key=lambda r: -r["elpd"])
    # the chosen model on every epoch, from its mode on the subsample
    model = SensorModel(current, full, priors, field_prior)
    post = sensor_posterior(model, best_post.mode, seed=seed, draws=1000, max_seconds=max_seconds)
    return ModelSelection(current, post, table, len(sub), time.perf_counter() - t0, N)
