"""The Bayesian calibration: seed, robust weights, sampling, and what is reported.

:func:`sample_posterior` takes the least-squares seed, builds the joint array
model of :mod:`bayescal.model`, finds its maximum and Laplace covariance,
samples it with emcee (:mod:`bayescal.sampler`) and returns a
:class:`~bayescal.calibfile.Calibration` whose every quantity has mean, sd and
90 % HDI, together with the ArviZ posterior (all draws, derived quantities
included).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from bayescal.bayes.anchored import anchored_fit
from bayescal.bayes.conflict import resolve_priors
from bayescal.bayes.direction import direction_density
from bayescal.bayes.exact import ExactModel
from bayescal.bayes.importance import importance_sample
from bayescal.bayes.mapseed import implausible_centre as _implausible_centre
from bayescal.bayes.mapseed import implausible_seed as _implausible_seed
from bayescal.bayes.mapseed import map_start as _map_start
from bayescal.bayes.mapseed import prior_seed as _prior_seed
from bayescal.bayes.marginal import MarginalModel
from bayescal.bayes.model import ArrayModel, epoch_residuals
from bayescal.bayes.ridge import importance as ridge_importance
from bayescal.bayes.ridge import planar_normal
from bayescal.bayes.ridgepath import ridge_mcmc
from bayescal.bayes.sampler import (
    LaplaceProposal,
    laplace,
    run_until_converged,
    unsettled_warnings,
)
from bayescal.calib.result import Calibration, derived_quantities
from bayescal.calib.tensor import TENSOR_COLUMNS, tensor_operator_or_none
from bayescal.calib.twostage import calibrate_ls

__all__ = ["PosteriorResult", "robust_weights", "sample_posterior"]

NU = 4.0            # Student-t degrees of freedom of the robust weights
OUTLIER_P = 1e-4    # an epoch is an outlier when its residual is this improbable
FAMILY_P = 0.01     # ... and, over the recording, at most this probable for some clean epoch


def robust_weights(e2, dof, nu=NU, p=None, max_fraction=0.2):
    """Student-t weights ``(nu + dof) / (nu + e2)`` for epochs beyond the chi2 quantile.

    ``e2`` is first scaled so that its median is chi2(``dof``)'s median when it
    is above it (a model that fits every epoch a little worse is misfit, not a
    spike). Epochs below the ``1 - p`` quantile keep weight 1, so clean data are
    left untouched (``p`` defaults to ``min(OUTLIER_P, FAMILY_P / N)``, a family-wise
    level over the N epochs); at most ``max_fraction`` of the epochs (the worst) are
    down-weighted.
    """
    e2 = np.asarray(e2, float)
    if p is None:  # family-wise 1 % over the epochs (Bonferroni): clean data keep every epoch
        p = min(OUTLIER_P, FAMILY_P / max(1, len(e2)))
    med = np.median(e2)
    ref = stats.chi2.median(dof)
    if med > ref:
        e2 = e2 * (ref / med)
    thr = stats.chi2.ppf(1.0 - p, dof)
    k = int(max_fraction * len(e2))
    if np.sum(e2 > thr) > k:
        thr = max(thr, np.partition(e2, len(e2) - k - 1)[len(e2) - k - 1])
    return np.where(e2 > thr, np.minimum(1.0, (nu + dof) / (nu + e2)), 1.0)


def _phi_scale(mm, sig):
    """Rough posterior sd of log noise sds and F."""
    sc = np.full(mm.ndim, 1.0 / np.sqrt(3.0 * mm.N))
    if mm.free_field:
        sc[-1] = min(mm.base.field_prior[1], float(np.mean(sig)) * 10)
    return sc


def _per_draw_residuals(model, x, F, off, M, sig, positions, mask, field=None):
    """Calibrated total-field RMS per sensor, tensor RMS and its noise floor, per draw.

    The total field is taken on a fixed subsample of the calibration recording's
    epochs (at most 2000), from quadratic forms of the centred readings (``|b|^2
    = y^T M^T M y + 2 e^T M y + |e|^2``, one matrix product per sensor); the
    tensor, linear in the readings, from their mean and covariance over every
    kept epoch. ``field`` (D,) is each draw's own total field when it is sampled:
    a draw's matrices scale with its field, so its total-field residual is taken
    against that field, not against the fixed site value (which would add
    |F_draw - F_site|, ~ the prior sd).
    """
    keep = np.flatnonzero(mask)
    idx = keep if len(keep) <= 2000 else keep[np.linspace(0, len(keep) - 1, 2000).astype(int)]
    xs, Fs = x[idx], F[idx]
    D, S = off.shape[0], model.S
    xbar = x[keep].mean(axis=0)                                   # (S, 3)
    y = xs - xbar[None]
    tmi = np.empty((D, S))
    iu = np.triu_indices(3)
    mult = np.where(iu[0] == iu[1], 1.0, 2.0)
    e = np.einsum("dsab,dsb->dsa", M, xbar[None] - off)          # M (xbar - O)
    for i in range(S):
        # [yy, y, 1] (n, 10) @ [M^T M, 2 M^T e, |e|^2] (10, D): |b|^2 in one product
        Y = np.hstack([y[:, i, iu[0]] * y[:, i, iu[1]] * mult, y[:, i], np.ones((len(y), 1))])
        Pq = np.hstack([np.einsum("dba,dbc->dac", M[:, i], M[:, i])[:, iu[0], iu[1]],
                        2.0 * np.einsum("dba,db->da", M[:, i], e[:, i]),
                        np.sum(e[:, i] ** 2, axis=1)[:, None]])
        for d0 in range(0, D, 2000):
            sl = slice(d0, min(D, d0 + 2000))
            r = np.sqrt(np.maximum(Y @ Pq[sl].T, 0.0))
            r -= Fs[:, None] if field is None else field[None, sl]
            tmi[sl, i] = np.sqrt(np.mean(r * r, axis=0))
    trms = np.full(D, np.nan)
    floor = np.full(D, np.nan)
    op, _ = tensor_operator_or_none(positions)
    if op is not None:
        # g_n = A vec(x_n) - k: mean |g|^2 = tr(A C A^T) + |A xbar - k|^2 over the kept epochs
        m6 = op.matrix6.reshape(6, S, 3)
        A = np.einsum("tsa,dsab->dtsb", m6, M).reshape(D, 6, 3 * S)
        xk = x[keep].reshape(len(keep), -1)
        C = np.cov(xk.T, bias=True)
        k = np.einsum("tsa,dsa->dt", m6, np.einsum("dsab,dsb->dsa", M, off))
        mean_g = A @ xbar.reshape(-1) - k
        ms = np.einsum("dti,ij,dtj->d", A, C, A) + np.sum(mean_g**2, axis=1)
        trms = np.sqrt(ms / 6.0)
        floor = op.noise_floor(sig)
    return tmi, trms, floor


SEED_EPOCHS = 20_000   # epochs of the seed's fits (the exact model's moments use all)


def _subsample(n, k=SEED_EPOCHS):
    """Indices of at most k of n epochs, evenly spread."""
    return np.arange(n) if n <= k else np.linspace(0, n - 1, k).astype(int)


def _centred(x, F, ref, start, free, fprior, priors, robust, iters=4):
    """Robust weights, centre calibration and Laplace fit of the collapsed marginal.

    The moments are re-centred at each estimate (the collapsed model is exact to
    second order about its centre). Returns a dict: ``mm`` (MarginalModel about
    the final centre), ``phi_map``, ``cov``, ``off``, ``M``, ``sig``, ``Fc``, ``weights``.
    Beyond ``SEED_EPOCHS`` epochs the first re-centrings use an even subsample and
    the last two (and the robust weights) every epoch: the cost of the moments is
    paid twice, not ``iters + 1`` times.
    """
    off, M = start.offsets, start.matrices
    sig = np.maximum(start.noise, 1e-6 * fprior[0])
    Fc = fprior[0] if free else float(np.mean(F))
    sub = _subsample(len(x))
    xs, Fs = (x, F) if len(sub) == len(x) else (x[sub], F[sub])
    weights = np.ones(len(xs))
    base = ArrayModel(xs, Fs, ref, (off, M), free, fprior, priors, mean_weights=1 / sig**2)
    last = None
    for it in range(iters + 1):
        final = it == iters
        try:
            fresh = it == iters - 1 and len(xs) < len(x)
            if fresh:    # from here on, every epoch
                weights = (robust_weights(*epoch_residuals(x, F, free, off, M, sig, Fc))
                           if robust else np.ones(len(x)))
                base = ArrayModel(x, F, ref, (off, M), free, fprior, priors,
                                  epoch_weights=weights, mean_weights=1 / sig**2)
            elif robust and it < iters - 1:
                e2, dof = base.epoch_residuals(off, M, sig, Fc)
                weights = robust_weights(e2, dof)
            if not fresh:
                base = base.recentred(off, M, epoch_weights=weights, mean_weights=1 / sig**2)
            mm = MarginalModel(base)
            phi0 = np.concatenate([np.log(sig), [Fc] if free else []])
            phi_map, cov = laplace(mm.log_prob, phi0, (np.sqrt(np.diag(last["cov"])) if final
                                                       else _phi_scale(mm, sig)))
            if not (np.all(np.isfinite(phi_map)) and np.all(np.isfinite(cov))
                    and np.isfinite(mm.log_prob(phi_map[None])[0])):
                raise ValueError("the collapsed posterior has no mode from this start")
            o, Mm = mm.conditional(phi_map[None])
            sv, Fv = mm.split(phi_map)
            if not (np.all(np.isfinite(o)) and np.all(np.isfinite(Mm))
                    and np.all(np.isfinite(sv))):
                raise ValueError("non-finite centre")
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            if last is None:
                raise
            if len(last["weights"]) != len(x):   # the subsample's: every epoch counts
                last = dict(last, weights=np.ones(len(x)))
            return last   # the last estimate that held (a later re-centring ran off)
        if final:   # the moments about the final estimate; the centre is where they were taken
            return {"mm": mm, "phi_map": phi_map, "cov": cov, "off": off, "M": M, "sig": sig,
                    "Fc": Fc, "weights": weights}
        off, M = o[0], Mm[0]
        sig, Fc = sv[0], float(Fv[0])
        last = {"mm": mm, "phi_map": phi_map, "cov": cov, "off": off, "M": M, "sig": sig,
                "Fc": Fc, "weights": weights}


def _expand_exact(exact, th):
    """Draws (C, D, ndim) of the exact model as [log noise, F, offsets, matrices] and parts."""
    C, D, _ = th.shape
    off, M, sig, F = exact.unpack(th.reshape(C * D, -1))
    parts = ([np.log(sig)] + ([F[:, None]] if exact.free_field else [])
             + [off.reshape(C * D, -1), M.reshape(C * D, -1)])
    return np.concatenate(parts, axis=1).reshape(C, D, -1), (off, M, sig, F)


def _regularised(cov):
    """A covariance made positive definite on the correlation scale.

    The parameters' units differ by 10 orders of magnitude, so clipping raw
    eigenvalues would not do.
    """
    cov = np.asarray(cov, float)
    cov = np.where(np.isfinite(cov), 0.5 * (cov + cov.T), 0.0)
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    try:
        w, v = np.linalg.eigh(cov / np.outer(sd, sd))
    except np.linalg.LinAlgError:
        return np.diag(sd**2)
    return np.outer(sd, sd) * ((v * np.maximum(w, 1e-9)) @ v.T)


def _full_posterior(exact, mm, phi_map, cov, pnames, seed, rng, path, n_importance, opts,
                    model=None):
    """PSIS-checked collapsed approximation, or emcee on the exact posterior.

    ``model`` is the exact model sampled (``exact`` with the sphere's field model
    checks the collapsed Gaussian; a planar turn's model, :mod:`bayescal.bayes.ridge`,
    is never the collapsed one). When the collapsed check fails (or the model is
    planar) the Laplace fit in ridge coordinates is checked by PSIS, and emcee runs in
    those coordinates when that fails too.

    Returns (SamplerResult with ``extra = (offsets, matrices, noise, field)``,
    ImportanceResult, the path taken: ``"psis"`` or ``"mcmc"``).
    """
    import time

    import emcee

    t0 = time.perf_counter()
    model = exact if model is None else model
    if mm is None:
        from bayescal.bayes.importance import ImportanceResult

        z = np.zeros(0)
        imp = ImportanceResult(np.zeros((0, exact.ndim)), z, z, z, np.inf, 0.7, 0.0, 0)
    else:
        imp = importance_sample(mm, exact, phi_map, cov, n=n_importance, rng=rng,
                                ess_min=opts["ess_min"], n_max=10 * n_importance)
    planar = getattr(model, "planar", False)
    use_collapsed = path != "mcmc" and imp.ok and imp.ess >= opts["ess_min"] and not planar
    rf = None
    if not use_collapsed:
        # the ridge coordinates (bayescal.bayes.ridge): the Laplace fit of the exact posterior
        # there, checked by PSIS; emcee in them when the check fails
        try:
            rf = anchored_fit(model, exact, imp, phi_map)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            rf = None
        if rf is not None:
            imp_c = imp
            for df in (30.0, 8.0):   # light tails first; heavier ones (many parameters, few
                # epochs) when the first fails: each is checked by PSIS on its own draws
                imp, zdraws = ridge_importance(rf, n_importance, rng, df=df,
                                               ess_min=opts["ess_min"], n_max=10 * n_importance)
                if path == "mcmc" or (imp.ok and imp.ess >= opts["ess_min"]):
                    break
            imp.collapsed = imp_c
            if path != "mcmc" and imp.ok and imp.ess >= opts["ess_min"]:
                use_collapsed = True
        exact = model if rf is None else rf.ridge.exact   # (recentred: the same density)
    def expand(th):
        return _expand_exact(exact, th)

    if use_collapsed:
        return imp.sampler_result(expand, pnames, rng, t0), imp, "psis"
    if rf is not None:
        # the walkers start from the weighted draws (dispersed as the posterior, not a ball)
        nw = opts.get("nwalkers") or max(64, 2 * exact.ndim + 2)
        nw += nw % 2
        fin = np.isfinite(imp.log_p)
        p0 = zdraws[imp.resample(nw, rng, replace=False)] if fin.sum() >= nw else None
        res, imp_w = ridge_mcmc(rf, exact, pnames, seed, opts, t0, _expand_exact, p0=p0,
                                rng=rng, n_importance=n_importance, adapt=path != "mcmc",
                                khat=imp.khat)
        if imp_w is None:
            return res, imp, "mcmc"
        # PSIS accepted a Student-t fitted to the walkers (bayescal.bayes.ridgepath)
        imp_w.collapsed = imp.collapsed
        out = imp_w.sampler_result(expand, pnames, rng, t0)
        out.steps = res.steps
        return out, imp_w, "psis"
    nd = exact.ndim
    nw = opts.get("nwalkers") or max(64, 2 * nd + 2)
    nw += nw % 2
    # (a planar model's draws are not the collapsed ones: those have no beta)
    good = np.isfinite(imp.log_p) & (imp.theta.shape[1] == nd)
    if imp.ess >= 2 * nd and good.sum() >= nw:
        mean, tcov = imp.moments()
        p0 = imp.theta[imp.resample(nw, rng, replace=False)]
    else:
        # the approximation has no usable draws: the exact posterior's own Laplace fit
        if mm is None:
            o, Mx = exact.Oc[None].copy(), exact.Mc[None].copy()
            sig = np.exp(phi_map[None, :exact.S])
            Fv = phi_map[None, exact.S] if exact.free_field else np.full(1, exact.F0)
        else:
            o, Mx = mm.conditional(phi_map[None])
            sig, Fv = mm.split(phi_map[None])
        # into the support: the Gaussian knows no sign of the reference's diagonal
        d = np.arange(3)
        Mx[:, exact.ref, d, d] = np.maximum(np.abs(Mx[:, exact.ref, d, d]), 1e-6)
        start = exact.pack(o, Mx, sig, Fv)[0]
        if good.any():
            start = imp.theta[int(np.argmax(np.where(good, imp.log_p, -np.inf)))]
        if not np.isfinite(exact.log_prob(start[None])[0]):
            # the Gaussian's mode lies outside the support (a sign, a singular matrix):
            # start from the centre calibration the moments were taken about
            centre = exact.pack(exact.Oc[None], exact.Mc[None], sig, Fv)[0]
            if np.isfinite(exact.log_prob(centre[None])[0]):
                start = centre
        scale = np.sqrt(np.diag(imp.moments()[1])) if good.sum() > nd else np.maximum(
            1e-6, 1e-4 * np.abs(start))
        try:
            with np.errstate(all="ignore"):
                mean, tcov = laplace(exact.log_prob, start, np.maximum(scale, 1e-12))
        except (np.linalg.LinAlgError, ValueError):
            mean, tcov = start, np.diag(np.maximum(scale, 1e-12) ** 2)
        p0 = None
    budget = dict(rhat_max=opts["rhat_max"], ess_min=opts["ess_min"],
                  progress=opts["progress"], max_kept=125,
                  expand=expand)
    res = None
    for rnd in range(4):
        # rounds 0-2 tune the independence proposal to the walkers (burn-in: their
        # draws are discarded); the last round keeps it fixed and runs to convergence
        tcov = _regularised(tcov)
        moves = [(emcee.moves.MHMove(LaplaceProposal(mean, tcov, df=30.0, inflate=1.1)), 0.5),
                 (emcee.moves.DEMove(), 0.3), (emcee.moves.StretchMove(), 0.2)]
        final = rnd == 3 or (res is not None and res.acceptance > 0.3)
        left = opts["max_seconds"] - (time.perf_counter() - t0)
        res = run_until_converged(exact.log_prob, mean, tcov, pnames, seed=seed + rnd,
                                  nwalkers=nw,
                                  max_steps=opts["max_steps"] if final else min(
                                      2000, opts["max_steps"]),
                                  max_seconds=max(left, 1.0) if final else max(left / 4, 1.0),
                                  p0=p0, moves=moves, **budget)
        if final or res.converged:   # each round is a valid chain with a fixed proposal
            break
        flat = res.phi[:, res.phi.shape[1] // 2:].reshape(-1, nd)
        flat = flat[np.all(np.isfinite(flat), axis=1)]
        if len(flat) > nd:
            mean, tcov = flat.mean(axis=0), np.cov(flat.T)
        p0 = res.phi[:, -1]
    C, D = res.draws.shape[:2]
    k = int(np.ceil(C * D / 4000))
    if k > 1:   # R-hat and ESS were judged on all kept draws; report at most ~4000
        res.draws, res.log_prob = res.draws[:, ::k], res.log_prob[:, ::k]
        res.extra = _expand_exact(exact, res.phi[:, ::k])[1]
    res.seconds = time.perf_counter() - t0
    return res, imp, "mcmc"


def _hdi(a, prob=0.9):
    """Highest-density interval over the first axis (draws) via ArviZ."""
    import arviz as az

    return np.asarray(az.hdi(np.moveaxis(np.asarray(a, float), 0, -1), prob=prob))


def _summary(draws):
    """mean, sd and hdi90 of draws (D, ...)."""
    return {"mean": draws.mean(axis=0), "sd": draws.std(axis=0, ddof=1), "hdi90": _hdi(draws)}


@dataclass
class PosteriorResult:
    """What :func:`sample_posterior` returns: data only, no file layout, no messages.

    Attributes
    ----------
    calibration : Calibration
        Means, sds and 90 % HDIs of every quantity; ``diagnostics`` filled.
    values : dict of str to ndarray
        Every posterior variable's draws, flattened over chains, ``(C * D, ...)``.
    chains : int
    log_prob : ndarray (C, D)
    attrs : dict
        What the posterior file records about the run.
    diagnostics : dict
    warnings : list of str
    pointwise : Pointwise or None
        Per-epoch log likelihoods of the draws (:mod:`bayescal.bayes.pointwise`), when made.
    """

    calibration: Calibration
    values: dict
    chains: int
    log_prob: np.ndarray
    attrs: dict
    diagnostics: dict
    warnings: list = field(default_factory=list)
    pointwise: object = None


def sample_posterior(x, F, array, ls, f_source="value", seed=0, progress=False, robust=True,
                     max_seconds=300.0, max_steps=200_000, nwalkers=None, ess_min=400,
                     rhat_max=1.01, path="auto", n_importance=4000, direction="auto"):
    """Sample the joint posterior of an array calibration.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        Raw readings (nT).
    F : ndarray (N,)
        Total field per epoch (``F_ref``) or the site value repeated.
    array : ArrayConfig
    ls : LSResult
        The least-squares seed.
    f_source : str
        ``"F_ref"`` makes F known per epoch; otherwise the total field is sampled
        with the array file's ``[field]`` value and sd as prior.
    seed : int
    progress : bool
    robust : bool
        Down-weight outlier epochs (spikes) with Student-t weights.
    max_seconds, max_steps : sampling budget.
    path : {"auto", "psis", "mcmc"}
        ``auto``: the importance-weighted draws of the collapsed approximation
        when PSIS trusts them (k-hat below its threshold, ESS >= ``ess_min``),
        emcee on the exact posterior otherwise; ``mcmc`` always samples the
        exact posterior (``psis`` is ``auto``: a failed check is never ignored).
    n_importance : int
        Draws S of the approximation checked by PSIS.
    direction : {"uniform", "auto", "conditional", "acg"}
        The field direction's density (:mod:`bayescal.bayes.direction`; method.md section
        12). ``auto`` is ``conditional`` (the likelihood given the epochs' directions) where
        the centre calibration's directions cover less than 90 % of the sphere, uniform
        otherwise (its ridge fit anchored by :mod:`bayescal.bayes.anchored`); the default
        (section 12 has the measurements).

    Returns
    -------
    PosteriorResult
    """
    names, ref = array.names, array.ref_index
    free = f_source != "F_ref"
    fprior = (array.field.total(), array.field.sd_nT)
    if robust:   # a seed: at most SEED_EPOCHS epochs, evenly spread (the moments use all)
        sub = _subsample(len(x))
        ls_r = calibrate_ls(x[sub], F[sub], ref, names, loss="soft_l1")
        ls = ls_r if np.all(np.isfinite(ls_r.noise)) else ls
    # the sensor type (from the data when the array file gives none) and priors widened
    # where the seed conflicts with them (bayescal.bayes.conflict)
    resolution = resolve_priors(array, ls, x, F)
    priors = resolution.priors
    seed_warn = list(resolution.warnings)
    cands, map_start = [], None
    for kind, start in (("ls", ls), ("prior", None)):
        if kind == "prior":
            if not _implausible_seed(ls, priors) and not (
                    cands and _implausible_centre(cands[0][1], ls, priors)):
                continue
            # each sensor's prior-regularised mode (bayescal.bayes.mapseed)
            map_start = _map_start(x, F, ref, priors, fprior, free)
            start = (map_start if map_start is not None and not _implausible_seed(
                map_start, priors) else _prior_seed(ls, priors))
        try:
            with np.errstate(all="ignore"):
                cands.append((kind, _centred(x, F, ref, start, free, fprior, priors, robust)))
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            continue   # this start leads nowhere; the other one may
    if len(cands) > 1:
        # a re-centring that ran off to an implausible calibration (matrices tens of times
        # the identity on a partial turn) is no candidate when the other start holds
        sane = [kc for kc in cands if not _implausible_centre(kc[1], ls, priors)]
        cands = sane or cands
    if (cands and all(_implausible_centre(c, ls, priors) for _, c in cands)
            and _implausible_seed(ls, priors)):
        cands = []     # every collapsed fit ran off: none is a fast path worth checking
    if not cands:
        # the collapsed model finds no plausible mode from either start (data far outside the
        # prior, or a partial turn): no fast path to check; the exact posterior is sampled
        # from the prior-regularised seed, else the least-squares one
        good = np.all(np.isfinite(ls.noise)) and np.all(np.isfinite(ls.offsets))
        st = ls if good else _prior_seed(ls, priors)
        ms = _map_start(x, F, ref, priors, fprior, free) if map_start is None else map_start
        what = "least-squares seed"
        if ms is not None and not _implausible_seed(ms, priors):
            st, good, what = ms, True, "prior-regularised seed of each sensor"
        sig0 = np.maximum(st.noise, 1e-6 * fprior[0])
        cands = [("ls" if good else "prior",
                  {"mm": None, "phi_map": np.concatenate([np.log(sig0), [fprior[0]] if free
                                                          else []]),
                   "cov": None, "off": st.offsets, "M": st.matrices, "sig": sig0,
                   "Fc": fprior[0] if free else float(np.mean(F)), "weights": np.ones(len(x))})]
        seed_warn.append("approximation: the collapsed Gaussian found no plausible mode (the "
                         "data lie far outside the prior, or the attitudes leave it degenerate: "
                         "check sensor_type and [priors], record more of the sphere); the exact "
                         f"posterior was sampled from the {what} without it")
    if len(cands) > 1:
        # the start whose mode the EXACT posterior prefers (the same epoch weights for both)
        w_common = np.minimum(cands[0][1]["weights"], cands[1][1]["weights"])
        lps = []
        for _, c in cands:
            ex = ExactModel(x, F, ref, (c["off"], c["M"]), free, fprior, priors,
                            epoch_weights=w_common)
            lps.append(ex.log_prob(ex.pack(c["off"], c["M"], c["sig"], c["Fc"])))
        cands = [cands[int(np.argmax(lps))]]
    kind, c = cands[0]
    if kind == "prior":
        # the two-stage fit breaks where the attitudes do not span the sphere (a planar
        # turn puts the ellipsoid's centre anywhere along the missing axis)
        seed_warn.append("seed: the least-squares calibration is implausible under the prior "
                         "(the attitudes do not determine it); the posterior was started from "
                         "each sensor's prior-regularised mode instead")
    mm, phi_map, cov, weights = c["mm"], c["phi_map"], c["cov"], c["weights"]
    off, M = c["off"], c["M"]
    rng = np.random.default_rng(seed)
    exact = ExactModel(x, F, ref, (off, M), free, fprior, priors, epoch_weights=weights,
                       direction=direction_density(direction, x, off, M, c["sig"]))
    normal = planar_normal(x, ref, weights)
    # a planar turn's field model, with the class's noise frame (raw: the column along each
    # sensor's plane normal is the prior's alone, as the data leave it; method.md section 9)
    model = exact if normal is None else ExactModel(x, F, ref, (off, M), free, fprior, priors,
                                                    epoch_weights=weights, planar_normal=normal)
    pnames = ([f"log_noise[{s}]" for s in names] + (["field"] if free else [])
              + [f"offset[{s},{a}]" for s in names for a in "xyz"]
              + [f"matrix[{s},{r}{c}]" for s in names for r in "xyz" for c in "xyz"])
    res, imp, path = _full_posterior(exact, mm, phi_map, cov, pnames, seed, rng, path,
                                     n_importance, dict(
                                         nwalkers=nwalkers, max_steps=max_steps,
                                         max_seconds=max_seconds, rhat_max=rhat_max,
                                         ess_min=ess_min, progress=progress), model=model)
    off, M, sig, Fd = res.extra
    C, Dr, _ = res.draws.shape
    der = derived_quantities(M)
    keep = weights >= 0.5
    if keep.sum() < 10:
        keep = np.ones(len(weights), bool)
    tmi, trms, floor = _per_draw_residuals(exact, x, F, off, M, sig, array.positions, keep,
                                           field=Fd if free else None)
    q = {"offset_nT": off, "matrix": M, "noise_nT": sig, "field_total_nT": Fd, **der,
         "tmi_rms_nT": tmi, "tensor_rms_nT_per_m": trms, "tensor_noise_floor_nT_per_m": floor}
    sensors = {}
    for i, s in enumerate(names):
        sensors[s] = {k: _summary(q[k][:, i]) for k in ("offset_nT", "matrix", "scale",
                                                         "nonorthogonality_deg",
                                                         "misalignment_deg", "noise_nT")}
    ftot = _summary(Fd) if free else {"mean": float(np.mean(F)), "sd": None, "hdi90": None}
    cal = Calibration(array=array.name, reference=array.reference, names=list(names),
                      positions=array.positions, offsets=off.mean(axis=0),
                      matrices=M.mean(axis=0), field_total=ftot, sensors=sensors)
    n_down = int(np.sum(weights < 0.5))
    diag = {
        "method": "bayes", "converged": res.converged, "rhat_max": round(res.rhat_max, 4),
        "ess_bulk_min": int(res.ess_bulk_min), "ess_tail_min": int(res.ess_tail_min),
        "mcse_rel_max": round(res.mcse_rel_max, 4), "autocorr_time_max": round(res.tau_max, 1),
        "worst_parameter": res.worst, "draws": int(C * Dr), "walkers": int(C),
        "steps": int(res.steps), "burn": int(res.burn), "thin": int(res.thin),
        "acceptance": round(res.acceptance, 3), "sampling_seconds": round(res.seconds, 2),
        "criteria": {"rhat_max": rhat_max, "ess_min": ess_min},
        "posterior_path": path, "psis_khat": (round(imp.khat, 3) if np.isfinite(imp.khat)
                                              else None),
        "psis_khat_threshold": round(imp.threshold, 3), "psis_ess": round(imp.ess, 1),
        "psis_draws": len(imp.theta),
        "psis_proposal": ("walkers" if imp.adapted is not None else
                          "collapsed" if imp.collapsed is None else "ridge"),
        "psis_khat_collapsed": (None if imp.collapsed is None or not np.isfinite(imp.collapsed.khat)
                                else round(imp.collapsed.khat, 3)),
        "field_model": "planar" if model.planar else "sphere",
        "direction_density": "circle" if model.planar else exact.direction,
        "noise_frame": model.noise_frame,
        "robust": {"enabled": bool(robust), "downweighted_epochs": n_down,
                   "student_t_nu": NU, "outlier_p": OUTLIER_P},
        "sensor_type_chosen": resolution.sensor_type_chosen,
        "prior_conflicts": resolution.conflicts,
    }
    warns = list(seed_warn)
    if n_down:
        warns.append(f"spikes: {n_down} of {len(x)} epochs were down-weighted as outliers "
                     "(robust likelihood); the residuals are computed without them")
    if not res.converged:
        warns.append(
            f"convergence: the posterior did NOT converge within the budget ({res.steps} steps, "
            f"{res.seconds:.0f} s): worst R-hat {res.rhat_max:.3f} ({res.worst}), bulk ESS "
            f"{res.ess_bulk_min:.0f}, tail ESS {res.ess_tail_min:.0f}; record more epochs or "
            "attitudes, or raise --max-seconds/--max-steps")
        warns += unsettled_warnings(res, pnames, model.planar)
    if np.isfinite(res.mode_gap):
        diag["mode_gap"] = round(res.mode_gap, 2)
    attrs = {"method": "bayes", "converged": int(res.converged), "reference": array.reference,
             "array": array.name, "tensor_columns": ",".join(TENSOR_COLUMNS)}
    cal.diagnostics = diag
    return PosteriorResult(calibration=cal, values=q, chains=int(C), log_prob=res.log_prob,
                           attrs=attrs, diagnostics=diag, warnings=warns)
