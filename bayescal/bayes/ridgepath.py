"""The engine's ridge path: the Laplace fit in ridge coordinates from robust starts, and emcee.

:func:`ridge_start_fit` finds the mode of the exact posterior in the ridge
coordinates of :mod:`bayescal.bayes.ridge` from the best of several starts
(moments re-taken about the start and the mode), :func:`ridge_mcmc` runs emcee
in the whitened coordinates when PSIS does not accept the fit (first in rounds whose
walkers place a Student-t that PSIS checks in turn).
"""

from __future__ import annotations

import numpy as np

from bayescal.bayes.planarseed import planar_map_seed
from bayescal.bayes.ridge import RidgeModel, fit
from bayescal.bayes.sampler import LaplaceProposal, run_until_converged

__all__ = ["along_scale_symmetry", "ridge_mcmc", "ridge_start_fit", "walkers_fit"]


def ridge_start_fit(model, exact, imp, phi_map, rounds=10):
    """The Laplace fit in ridge coordinates, from the best of three starts.

    The collapsed draws' best, the collapsed centre, and on a planar turn the
    circles' seed (:func:`bayescal.bayes.planarseed.planar_map_seed`).
    """
    S, F0 = exact.S, exact.F0
    good = np.isfinite(imp.log_p) & np.all(np.isfinite(imp.theta), axis=1)
    cov = imp.moments()[1] if good.any() else None
    sig = np.clip(np.exp(phi_map[:S]), 1e-6 * F0, 0.1 * F0)
    Fv = phi_map[S] if exact.free_field else F0
    eye = np.repeat(np.eye(3)[None], S, axis=0)
    starts = [(exact.Oc, exact.Mc, sig, Fv),       # and the prior's centre, always inside
              (np.zeros((S, 3)), eye, np.array([p.noise_median_nT for p in exact.priors]), Fv)]
    if good.any():
        starts.append(exact.unpack(imp.theta[int(np.argmax(np.where(good, imp.log_p, -np.inf)))]
                                   [None]))
    if model.planar:
        # what the circles determine, the rest at the prior's mode (bayescal.bayes.planarseed)
        try:
            o, Ms, sg, _ = planar_map_seed(model._x, model.epoch_weights, model.ref, exact.priors,
                                           float(np.ravel(Fv)[0]))
            starts.append((o, Ms, np.maximum(sg, 1e-6 * F0), Fv))
        except (np.linalg.LinAlgError, ValueError):
            pass   # not an ellipse (too short an arc): the other starts
    cands = [model.pack(*(np.asarray(v, float).reshape(-1) if k == 3 else v
                          for k, v in enumerate(st)))
             for st in starts]
    cands = [c[0] if c.ndim == 2 else c for c in cands]
    best, best_lp, k_best = None, -np.inf, -1
    for k, c in enumerate(cands):
        with np.errstate(all="ignore"):
            r = RidgeModel(model, c)
            lp = r.log_prob(r.from_exact(c[None]))[0]
        if lp > best_lp:
            best, best_lp, k_best = c, lp, k
    if best is None:
        raise ValueError("no start of the ridge fit is inside the support")
    if k_best != 0:   # the moments about the start (far from a poor centre they round badly)
        o, Mb, _, _ = model.unpack(best[None])
        model = model.recentred(o[0], Mb[0])
    extra = model.ndim - exact.ndim      # a planar model's axis tilt and beta
    if cov is None or cov.shape[0] != exact.ndim or not np.all(np.isfinite(cov)):
        cov = np.diag(np.maximum(1e-6, 1e-4 * np.abs(best[:exact.ndim])) ** 2)
    if extra:
        cov = np.pad(cov, ((0, extra), (0, extra)))
        cov[-1, -1] = float(np.mean(sig)) ** 2
        # the tilt: about the noise over the circle's radius, per epoch
        t = model.tilt_index
        cov[t[:, None], t] = np.eye(2) * 10.0 * float(np.mean(sig) / F0) ** 2 / model.n_eff
    with np.errstate(all="ignore"):
        rf = fit(RidgeModel(model, best), best, cov)
        lp = rf.log_prob(rf.z_mode[None])[0]
        for _ in range(rounds):
            # again with the moments about the mode (the Hessian's rounding is the mode's),
            # until the mode stops moving
            mode = rf.exact_mode()
            o, Mb, _, _ = model.unpack(mode[None])
            if not (np.all(np.isfinite(o)) and np.all(np.isfinite(Mb))):
                break
            model = model.recentred(o[0], Mb[0])
            rf2 = fit(RidgeModel(model, mode), mode, _exact_cov(rf))
            lp2 = rf2.log_prob(rf2.z_mode[None])[0]
            if not np.isfinite(lp2):
                break
            rf, gain, lp = rf2, lp2 - lp, lp2
            if gain < 0.5:
                break
        if model.planar:
            rf = _polished(model, rf)
            cands = [rf]
            for r in range(2):   # the second on draws of the first's fit
                c = quadratic_refit(cands[-1], np.random.default_rng(len(rf.z_mode) + r))
                if c is not cands[-1]:
                    cands.append(c)
            cands += [_rescaled(c) for c in cands]
            rf = best_by_psis(cands, np.random.default_rng(len(rf.z_mode)))
        if not np.isfinite(rf.log_prob(rf.z_mode[None])[0]):
            raise ValueError("the ridge fit left the support")
    return rf


def quadratic_refit(rf, rng, max_dim=64):
    """The Laplace fit re-fitted to the exact log density at draws from it (planar turns).

    The finite-difference Hessian at the mode is 10-20 % off the density's curvature over
    its typical set in many directions at once (cross4, 3000 epochs of a planar turn: the
    z rows, beta and the z offsets), which adds up to a log-weight sd of ~3.5 over 51
    dimensions and a PSIS k-hat above 1. Least squares of the exact log density at
    ``3 (k + 1) (k + 2) / 2`` Gaussian draws about the fit on ``[1, d, vech(d d^T)]``
    gives the quadratic that fits it there; its maximum and inverse curvature (made
    negative definite) replace the fit's when the maximum's log density is not lower.
    Skipped above ``max_dim`` parameters (the regression's cost grows as k^6).
    """
    k = len(rf.z_mode)
    if k > max_dim:
        return rf
    iu = np.triu_indices(k)
    n = 3 * (k + 1) * (k + 2) // 2
    L = np.linalg.cholesky(rf.cov_z)
    d = rng.standard_normal((n, k)) @ L.T
    lp = rf.log_prob(rf.z_mode + d)
    ok = np.isfinite(lp)
    if ok.sum() < 0.9 * n:
        return rf
    d, lp = d[ok], lp[ok]
    mult = np.where(iu[0] == iu[1], 0.5, 1.0)
    X = np.hstack([np.ones((len(d), 1)), d, d[:, iu[0]] * d[:, iu[1]] * mult])
    c = np.linalg.lstsq(X, lp - lp.max(), rcond=None)[0]
    g = c[1:k + 1]
    H = np.zeros((k, k))
    H[iu] = c[k + 1:]
    H = H + np.triu(H, 1).T
    w, v = np.linalg.eigh(-H)
    if not np.all(np.isfinite(w)) or w.max() <= 0:
        return rf
    w = np.maximum(w, 1e-3 * w.max())
    cov = (v / w) @ v.T
    zm = rf.z_mode + cov @ g
    lp0 = rf.log_prob(rf.z_mode[None])[0]
    lp1 = rf.log_prob(zm[None])[0]
    if not np.isfinite(lp1):
        return rf
    import dataclasses

    return dataclasses.replace(rf, z_mode=zm if lp1 >= lp0 else rf.z_mode,
                               cov_z=0.5 * (cov + cov.T))


def _rescaled(rf):
    """The fit with its covariance rescaled along its eigenvectors to the exact curvature."""
    import dataclasses

    from bayescal.bayes.sampler import _curvature_corrected

    with np.errstate(all="ignore"):
        cov = _curvature_corrected(rf.log_prob, rf.z_mode, rf.cov_z, rounds=8)
    return dataclasses.replace(rf, cov_z=0.5 * (cov + cov.T))


def best_by_psis(cands, rng, n=1000):
    """The candidate Laplace fit whose Student-t draws PSIS finds closest to the posterior.

    Each candidate (same mode, other covariances: the finite-difference one, its quadratic
    refits, each rescaled to the exact curvature along its eigenvectors) is scored by
    the Pareto k-hat of ``n`` draws (lowest wins; the importance ESS breaks ties). This only
    chooses the proposal: the engine's own PSIS check of the chosen one, on fresh draws,
    decides whether it is used.
    """
    from bayescal.bayes.ridge import importance

    best, key = cands[0], (np.inf, 0.0)
    for c in cands:
        try:
            with np.errstate(all="ignore"):
                res, _ = importance(c, n, rng, df=30.0)
        except (np.linalg.LinAlgError, ValueError):
            continue
        k = (round(float(res.khat), 2), -float(res.ess))
        if np.isfinite(res.khat) and k < key:
            best, key = c, k
    return best


def along_scale_symmetry(model, theta, log_h):
    """Planar-model parameters moved along the turn's exact scale symmetry (method.md 9).

    ``b -> h b + delta a``: every matrix and calibrated offset times ``h``, every noise
    sd times ``h``, the calibrated offsets moved along the axis ``a`` so that the field's
    axial component becomes ``beta'`` with ``(h B_h)^2 + beta'^2 = F^2``. The likelihood
    is unchanged; only the prior (offsets, scales) and its Jacobians move.
    Returns (len(log_h), ndim); NaN where ``h B_h > F``.
    """
    off, M, sig, F = model.unpack(theta[None])
    beta = float(theta[-1])
    tilt = model.tilt(theta)
    a = model.axis(M, tilt)[0]
    Bh2 = float(F[0] ** 2 - beta**2)
    out = []
    for lh in np.atleast_1d(log_h):
        h = float(np.exp(lh))
        rest = float(F[0] ** 2) - h * h * Bh2
        if not rest > 0:
            out.append(np.full(len(theta), np.nan))
            continue
        b2 = np.copysign(np.sqrt(rest), beta)
        d = b2 - h * beta
        da = np.linalg.solve(M[0], np.broadcast_to(a, off[0].shape)[..., None])[..., 0]
        o2 = off[0] - (d / h) * da        # M^-1 a per sensor
        out.append(model.pack(o2, h * M[0], h * sig[0], F[0], beta=b2, tilt=tilt))
    return np.array(out)


def _polished(model, rf):
    """The ridge fit polished along the planar scale symmetry, refitted when it gains.

    The trust-region fit crawls along this direction (the likelihood is flat along it, the
    prior's curvature small and bent in the ridge coordinates); a one-dimensional search
    of the exact log posterior along it from the mode, then one more fit from the best
    point, kept when its log density is higher.
    """
    from scipy.optimize import minimize_scalar

    mode = rf.exact_mode()
    lp = model.log_prob(mode[None])[0]

    def neg(lh):
        th = along_scale_symmetry(model, mode, lh)
        v = model.log_prob(th)[0] if np.all(np.isfinite(th)) else -np.inf
        return -v if np.isfinite(v) else np.inf

    res = minimize_scalar(neg, bounds=(-0.1, 0.1), method="bounded",
                          options={"xatol": 1e-7})
    if not (np.isfinite(res.fun) and -res.fun > lp + 0.05):
        return rf
    start = along_scale_symmetry(model, mode, res.x)[0]
    o, Mb, _, _ = model.unpack(start[None])
    m2 = model.recentred(o[0], Mb[0])
    rf2 = fit(RidgeModel(m2, start), start, _exact_cov(rf))
    lp2 = model.log_prob(rf2.exact_mode()[None])[0]
    return rf2 if np.isfinite(lp2) and lp2 > lp else rf


def _exact_cov(rf):
    """The ridge fit's covariance in exact-model coordinates (the map's Jacobian at the mode)."""
    n = len(rf.z_mode)
    z = rf.z_mode
    th = rf.ridge.to_exact(rf.theta(np.vstack([z + 1e-4 * np.eye(n), z - 1e-4 * np.eye(n)])))[0]
    J = (th[:n] - th[n:]).T / 2e-4           # d theta / d z
    return J @ rf.cov_z @ J.T


#: Rounds of emcee whose walkers are fitted by a Student-t that PSIS checks, before the last
#: round runs emcee to convergence with that fit as its independence proposal.
ADAPT_ROUNDS = 2
#: The fitted Student-t's scale over the walkers' covariance (tails a little wider than the
#: draws': on tilt10/3000/mems/ring8 1.1 gave k-hat 0.50-0.56 where 1.0 gave 0.69-0.79).
ADAPT_INFLATE = 1.1


def walkers_fit(rf, phi, inflate=ADAPT_INFLATE):
    """The ridge fit with its Gaussian replaced by the walkers' mean and covariance.

    ``phi`` (walkers, draws, n) are whitened draws of an emcee run (after its burn-in).
    Returns a :class:`~bayescal.bayes.ridge.RidgeFit` whose ``z_mode`` and ``cov_z`` are
    the draws' mean and covariance (times ``inflate**2``, eigenvalues floored), or None
    with fewer finite draws than twice the dimension. Its ``z_mode`` is a proposal's
    centre, not a mode.
    """
    import dataclasses

    n = phi.shape[-1]
    flat = np.asarray(phi, float).reshape(-1, n)
    flat = flat[np.all(np.isfinite(flat), axis=1)]
    if len(flat) < 2 * n:
        return None
    cov = np.cov(flat.T) * inflate**2
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    if not np.all(np.isfinite(w)) or w.max() <= 0:
        return None
    cov = (v * np.maximum(w, 1e-6 * w.max())) @ v.T
    return dataclasses.replace(rf, z_mode=flat.mean(axis=0), cov_z=0.5 * (cov + cov.T))


def ridge_mcmc(rf, exact, pnames, seed, opts, t0, expand_exact, p0=None, rng=None,
               n_importance=4000, adapt=True, khat=np.inf):
    """Emcee in the whitened ridge coordinates, a Student-t independence move from the fit.

    With ``adapt`` (and ``rng``), up to :data:`ADAPT_ROUNDS` shorter rounds first (a
    quarter of the budget left and at most 2000 steps each; a round that converges is the
    result): each
    fits a Student-t to its walkers' draws (:func:`walkers_fit`) and checks it by PSIS on
    fresh draws (:func:`bayescal.bayes.ridge.importance`, as the ridge fit itself was
    checked). When the check passes, those weighted draws are the posterior (the walkers
    only placed the proposal, as Pathfinder's approximation does for its PSIS: Zhang et al.
    2022); when it fails the fit becomes the next round's independence proposal, and the
    rounds' draws are discarded as burn-in. The last round runs to convergence with a
    fixed proposal, so its chain is a valid MCMC chain. A fit replaces the proposal only
    when its k-hat is below the proposal's (``khat``: the ridge fit's check), and no round
    is tuned when the budget is already spent (the fit took it).

    Returns
    -------
    res : SamplerResult
        The last round's run (``extra`` the exact-model quantities).
    imp : ImportanceResult or None
        The walkers' fit's draws when PSIS accepted them (k-hat below its threshold, ESS
        at least ``opts["ess_min"]``); ``imp.adapted`` is the run that placed it.
    """
    import time

    import emcee

    from bayescal.bayes.ridge import importance

    nd = len(rf.z_mode)

    def expand(z):
        th = rf.ridge.to_exact(rf.theta(z.reshape(-1, nd)))[0]
        return expand_exact(exact, th.reshape((*z.shape[:2], nd)))

    nw = opts.get("nwalkers") or max(64, 2 * nd + 2)
    nw += nw % 2
    prop = rf
    spent = opts["max_seconds"] - (time.perf_counter() - t0) <= 0
    rounds = ADAPT_ROUNDS if adapt and rng is not None and not spent else 0
    for rnd in range(rounds + 1):
        final = rnd == rounds
        left = opts["max_seconds"] - (time.perf_counter() - t0)
        moves = [(emcee.moves.MHMove(LaplaceProposal(prop.z_mode, prop.cov_z, df=30.0,
                                                     inflate=1.1)), 0.5),
                 (emcee.moves.DEMove(), 0.3), (emcee.moves.StretchMove(), 0.2)]
        res = run_until_converged(
            rf.log_prob, prop.z_mode, prop.cov_z, pnames, seed=seed + rnd, nwalkers=nw,
            max_steps=opts["max_steps"] if final else min(2000, opts["max_steps"]),
            # each tuning round a quarter of the budget left at the start: the last, half
            max_seconds=max(1.0, left if final else left / (rounds + 2 - rnd)),
            rhat_max=opts["rhat_max"], ess_min=opts["ess_min"], progress=opts["progress"],
            max_kept=125 if final else 400, expand=expand, moves=moves, p0=p0,
            thin_max=None if final else 5)
        if final or res.converged:
            break
        fitted = walkers_fit(rf, res.phi)
        if fitted is None:
            p0 = res.phi[:, -1]
            continue
        with np.errstate(all="ignore"):
            imp, _ = importance(fitted, n_importance, rng, df=30.0, ess_min=opts["ess_min"],
                                n_max=10 * n_importance)
        if imp.ok and imp.ess >= opts["ess_min"]:
            imp.adapted = res
            return res, imp
        if np.isfinite(imp.khat) and imp.khat < khat:   # a better proposal than the last
            prop, khat = fitted, float(imp.khat)
        p0 = res.phi[:, -1]
    # the walkers' highest log density against the fit's at its mode (the same coordinates):
    # far above it, the Newton fit stopped short of the mode (seen on planar turns of many
    # sensors started from a biased seed), and its Laplace fit is no guide to the posterior
    top = float(np.max(res.log_prob)) if np.size(res.log_prob) else np.nan
    res.mode_gap = top - float(rf.log_prob(rf.z_mode[None])[0])
    C, D = res.draws.shape[:2]
    k = int(np.ceil(C * D / 4000))
    if k > 1:   # R-hat and ESS were judged on all kept draws; report at most ~4000
        res.draws, res.log_prob = res.draws[:, ::k], res.log_prob[:, ::k]
        res.extra = expand(res.phi[:, ::k])[1]
    res.seconds = time.perf_counter() - t0
    return res, None
