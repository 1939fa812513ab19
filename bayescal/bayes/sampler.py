"""Sampling the posterior with emcee until ArviZ says it converged, or a budget is spent.

The ensemble starts from a ball around the maximum a posteriori point shaped
by the Laplace covariance (finite-difference Hessian of the log posterior).
It runs in chunks; after each, the burn-in (a few autocorrelation times) is
dropped, the chains are thinned to about one draw per half autocorrelation
time, and ArviZ's rank-normalised split R-hat and bulk and tail ESS are
computed with the walkers as chains. Sampling stops when every parameter has
R-hat <= ``rhat_max``, both ESS >= ``ess_min`` and the chain is at least
``tau_factor`` autocorrelation times long; otherwise at the budget, and then
the result says it did not converge.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy import optimize

__all__ = ["SamplerResult", "laplace", "run_until_converged", "unsettled",
           "unsettled_warnings"]

#: R-hat above which a parameter's walkers are said to disagree (not merely short of 1.01)
RHAT_UNSETTLED = 1.1


@dataclass
class SamplerResult:
    """Thinned posterior draws and the convergence diagnostics.

    Attributes
    ----------
    draws : ndarray (chains, draws, ndim)
        Walkers as chains, after burn-in and thinning.
    log_prob : ndarray (chains, draws)
    converged : bool
    rhat_max, ess_bulk_min, ess_tail_min, mcse_rel_max : float
        Worst over parameters (MCSE of the mean relative to the posterior sd).
    tau_max : float
        emcee's integrated autocorrelation time, worst parameter (steps).
    steps, burn, thin : int
    acceptance : float
        Mean acceptance fraction.
    seconds : float
    worst : str
        Name of the parameter with the worst R-hat.
    mode_gap : float
        The highest log density the walkers reached less the Laplace fit's at its mode
        (NaN when not measured): well above 0, the fit did not find the mode.
    """

    draws: np.ndarray
    log_prob: np.ndarray
    converged: bool
    rhat_max: float
    ess_bulk_min: float
    ess_tail_min: float
    mcse_rel_max: float
    tau_max: float
    steps: int
    burn: int
    thin: int
    acceptance: float
    seconds: float
    worst: str
    phi: np.ndarray = None
    extra: object = None
    mode_gap: float = float("nan")


def _grad(f, x, h):
    """Central-difference gradient, all points in one vectorised call."""
    n = len(x)
    pts = np.vstack([x + np.diag(h), x - np.diag(h)])
    v = f(pts)
    return (v[:n] - v[n:]) / (2 * h)


def _hessian(f, x, h):
    """Finite-difference Hessian of f at x with steps h, one vectorised call."""
    n = len(x)
    I = np.diag(h)
    i, j = np.triu_indices(n)
    pp = x + I[i] + I[j]
    pm = x + I[i] - I[j]
    mp = x - I[i] + I[j]
    mm = x - I[i] - I[j]
    v = f(np.vstack([pp, pm, mp, mm]))
    m = len(i)
    H = np.zeros((n, n))
    H[i, j] = (v[:m] - v[m:2 * m] - v[2 * m:3 * m] + v[3 * m:]) / (4 * h[i] * h[j])
    return H + np.triu(H, 1).T


def laplace(log_prob, x0, scale, max_iter=3):
    """Maximum a posteriori point and Laplace covariance.

    Parameters
    ----------
    log_prob : callable
        Vectorised log density, (W, n) -> (W,).
    x0 : ndarray (n,)
        Start (the least-squares seed).
    scale : ndarray (n,)
        Rough posterior sd of each parameter (sets the problem's units).

    Returns
    -------
    x_map : ndarray (n,)
    cov : ndarray (n, n)
    """
    scale = np.asarray(scale, float)

    def nlp(u):
        return -log_prob((x0 + u * scale)[None])[0]

    def ngrad(u):
        g = _grad(log_prob, x0 + u * scale, 1e-2 * scale)
        return -g * scale

    sol = optimize.minimize(nlp, np.zeros_like(x0), jac=ngrad, method="BFGS",
                            options={"gtol": 1e-3, "maxiter": 2000})
    x = x0 + sol.x * scale
    h = scale.copy()
    cov = np.diag(scale**2)
    for _ in range(max_iter):
        H = _hessian(log_prob, x, h)
        w, v = np.linalg.eigh(-H)
        w = np.maximum(w, 1e-12 * w.max())
        cov = (v / w) @ v.T
        new_h = np.sqrt(np.diag(cov))
        if np.allclose(new_h, h, rtol=0.3):
            break
        h = new_h
    return x, _curvature_corrected(log_prob, x, cov)


def _curvature_corrected(log_prob, x, cov, rounds=4):
    """Rescale the covariance along its eigenvectors to the log density's own curvature.

    A finite-difference Hessian is poor along directions the data hardly
    constrain (the overall scale, set by the field's prior); a step of one sd
    along each eigenvector must lower the log density by 1/2.
    """
    lp0 = log_prob(x[None])[0]
    w, v = np.linalg.eigh(cov)
    w = np.maximum(w, 1e-300)
    for _ in range(rounds):
        d = v * np.sqrt(w)
        vals = log_prob(np.vstack([x + d.T, x - d.T]))
        n = len(x)
        c = -(vals[:n] + vals[n:] - 2 * lp0)
        c = np.where(np.isfinite(c), c, 1e3)
        c = np.clip(c, 1e-4, 1e4)
        if np.all(np.abs(c - 1) < 0.05):
            break
        w = w / c
    return (v * w) @ v.T


class LaplaceProposal:
    """An independence proposal for emcee: multivariate Student-t around the Laplace fit.

    Used as ``emcee.moves.MHMove(LaplaceProposal(...))``. Its tails are heavier
    than the Gaussian the posterior is close to, so the Metropolis-Hastings
    chain is valid for any posterior and nearly independent draw to draw when
    the Laplace approximation is good; when it is not, the acceptance drops, the
    autocorrelation time grows and the convergence check says so.
    """

    def __init__(self, mean, cov, df=8.0, inflate=1.15):
        self.mean = np.asarray(mean, float)
        self.L = np.linalg.cholesky(np.asarray(cov, float) * inflate**2)
        self.df = float(df)

    def log_q(self, x):
        """Log density of the proposal (up to a constant)."""
        z = np.linalg.solve(self.L, (np.atleast_2d(x) - self.mean).T)
        d2 = np.sum(z**2, axis=0)
        return -0.5 * (self.df + len(self.mean)) * np.log1p(d2 / self.df)

    def __call__(self, coords, random):
        n, d = coords.shape
        z = random.randn(n, d)
        g = random.chisquare(self.df, n) / self.df
        new = self.mean + (z / np.sqrt(g)[:, None]) @ self.L.T
        return new, self.log_q(coords) - self.log_q(new)


def _diagnostics(draws):
    """R-hat, bulk and tail ESS and relative MCSE per parameter (NaN for constants)."""
    import warnings

    import arviz as az

    warnings.filterwarnings("ignore", message="Found chain dimension to be longer")
    sd = draws.reshape(-1, draws.shape[-1]).std(axis=0)
    var = sd > 1e-300
    out = np.full((4, draws.shape[-1]), np.nan)
    d = draws[..., var]
    out[0, var] = np.asarray(az.rhat(d, chain_axis=0, draw_axis=1))
    out[1, var] = np.asarray(az.ess(d, chain_axis=0, draw_axis=1))
    out[2, var] = np.asarray(az.ess(d, method="tail", prob=0.05, chain_axis=0, draw_axis=1))
    out[3, var] = np.asarray(az.mcse(d, chain_axis=0, draw_axis=1)) / sd[var]
    return out


def unsettled(draws, names, rhat_max=RHAT_UNSETTLED):
    """The parameters whose chains disagree, grouped: ``(count, "offset[*,z] (8), ...")``.

    ``draws`` (chains, draws, n) with ``names`` (n); a parameter is unsettled when its
    rank-normalised R-hat exceeds ``rhat_max``. Names ``kind[sensor,entry]`` are grouped
    by kind and entry over the sensors.
    """
    rhat = _diagnostics(np.asarray(draws, float))[0] if np.shape(draws)[1] >= 4 else np.full(
        len(names), np.inf)
    bad = [names[i] for i in np.flatnonzero(~(rhat <= rhat_max) & ~np.isnan(rhat))]
    groups = {}
    for nm in bad:
        kind, _, rest = nm.partition("[")
        parts = rest.rstrip("]").split(",")
        key = f"{kind}[*,{parts[1]}]" if len(parts) == 2 else (f"{kind}[*]" if rest else kind)
        groups[key] = groups.get(key, 0) + 1
    return len(bad), ", ".join(f"{k} ({v})" if v > 1 or "*" in k else k
                               for k, v in groups.items())


MODE_GAP = 10.0   # log-density units above the Laplace mode that the walkers may not reach


def unsettled_warnings(res, pnames, planar):
    """What an unconverged run's intervals cannot be trusted for (``undetermined`` warnings).

    Parameters
    ----------
    res : SamplerResult
    pnames : list of str
        Names of the parameters of ``res.draws``.
    planar : bool
        The field model of a planar turn (names what its start gets wrong).

    Returns
    -------
    list of str
    """
    out = []
    n_bad, groups = unsettled(res.draws, pnames)
    if res.mode_gap > MODE_GAP:
        out.append(f"undetermined: the walkers reached a log density {res.mode_gap:.0f} above "
                   "the Laplace fit's mode, so the fit did not find the posterior's mode and the "
                   "draws have not found it either: the intervals are narrow and may be far "
                   "from the truth" + ("; on a planar turn the scale of the turning plane (the "
                                       "x and y rows of every matrix, with the noise sds and the "
                                       "z offsets) is what the start got wrong" if planar else ""))
    if n_bad:
        out.append(f"undetermined: the walkers disagree (R-hat > 1.1) on {n_bad} of "
                   f"{len(pnames)} parameters: {groups}; their intervals are not a posterior "
                   "(too narrow, possibly wrong): do not use them")
    return out


def run_until_converged(log_prob, x_map, cov, names, seed=0, nwalkers=None, chunk=200,
                        max_steps=200_000, max_seconds=300.0, rhat_max=1.01, ess_min=400,
                        tau_factor=30.0, max_kept=125, progress=False, init_scale=0.5,
                        expand=None, p0=None, moves=None, thin_max=None):
    """Run emcee from a Laplace ball until converged or the budget is spent.

    Parameters
    ----------
    log_prob : callable
        Vectorised log density (W, n) -> (W,).
    x_map, cov : ndarray
        Centre and covariance of the starting ball (scaled by ``init_scale``).
    names : list of str
        Parameter names, for the report of the worst one.
    seed : int
    nwalkers : int, optional
        Default 32 (the independence proposal does not need 2 per dimension).
    chunk : int
        Steps between convergence checks.
    max_steps, max_seconds : budget.
    rhat_max, ess_min, tau_factor : convergence criteria.
    max_kept : int
        At most this many thinned draws per walker are kept.
    thin_max : int, optional
        Thin by at most this many steps (default: by the autocorrelation time). Denser
        draws estimate a covariance better (a proposal fitted to the walkers); R-hat and
        ESS account for their autocorrelation either way.
    progress : bool or bayescal._status.Progress
        Report each convergence check (steps, tau, R-hat, ESS, seconds): True
        draws it on stderr through :class:`bayescal._status.Progress` (a
        status line on a terminal, one line per check otherwise); a
        ``Progress`` given is used as it is.
    expand : callable, optional
        Maps the sampled draws (chains, draws, n) to the full parameter draws
        (chains, draws, m) and an extra object kept in the result; the
        convergence check is made on the full draws.
    p0 : ndarray (nwalkers, n), optional
        Starting walkers (e.g. draws of an approximation); a Laplace ball otherwise.
    moves : list of (emcee.moves.Move, float), optional
        Default: a Student-t independence move from (x_map, cov) and the stretch move.

    Returns
    -------
    SamplerResult
    """
    import emcee

    from bayescal._status import Progress

    t0 = time.perf_counter()
    bar = progress if isinstance(progress, Progress) else Progress(
        "sampling", unit="steps", enabled=bool(progress))
    n = len(x_map)
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(cov + 1e-300 * np.eye(n))
    if p0 is None:
        nw = nwalkers or max(32, 2 * n + 2)
        nw += nw % 2
        p0 = x_map + init_scale * rng.standard_normal((nw, n)) @ L.T
    else:
        p0 = np.array(p0, float)
        nw = len(p0)
    bad = ~np.isfinite(log_prob(p0))
    shrink = 0.1
    for _ in range(60):  # keep every walker inside the support (bounded: never hang)
        if not bad.any():
            break
        p0[bad] = x_map + shrink * init_scale * rng.standard_normal((bad.sum(), n)) @ L.T
        bad = ~np.isfinite(log_prob(p0))
        shrink *= 0.7
    if bad.any():
        from bayescal.errors import CalibrationError

        if not np.isfinite(log_prob(x_map[None])[0]):
            raise CalibrationError("the posterior is zero at its starting point (the least-"
                                   "squares seed); the data cannot define this calibration")
        p0[bad] = x_map
    if moves is None:
        moves = [(emcee.moves.MHMove(LaplaceProposal(x_map, cov, df=5.0, inflate=1.2)), 0.5),
                 (emcee.moves.StretchMove(), 0.5)]
    sampler = emcee.EnsembleSampler(nw, n, log_prob, vectorize=True, moves=moves)
    # the raw function, not emcee's wrapper: the wrapper prints a traceback for any exception
    # in the density, Ctrl-C included, where the command line must say one line
    sampler.log_prob_fn = log_prob
    # emcee's public seeding: every move draws from the sampler's RandomState
    sampler.random_state = np.random.RandomState(int(rng.integers(2**31))).get_state()
    state = p0
    steps = 0
    chunk = max(1, min(chunk, max_steps))   # the budget is a budget, even below one chunk
    result = None
    tau_max = 1.0
    while True:
        state = sampler.run_mcmc(state, chunk, progress=False, skip_initial_state_check=True)
        steps += chunk
        chain = sampler.get_chain()
        k = max(1, int(tau_max // 4))
        with np.errstate(all="ignore"):
            tau = emcee.autocorr.integrated_time(chain[steps // 3::k], tol=0, quiet=True) * k
        tau = np.where(np.isfinite(tau), tau, np.nan)
        tau_max = float(np.nanmax(tau)) if np.any(np.isfinite(tau)) else float(steps)
        burn = int(min(max(3 * tau_max, steps // 5), steps // 2))
        thin = max(1, int(np.ceil(tau_max)))
        if thin_max is not None:
            thin = min(thin, int(thin_max))
        kept = chain[burn::thin]
        if kept.shape[0] > max_kept:
            kept = kept[-max_kept:]
        phi = np.swapaxes(kept, 0, 1)
        draws, extra = expand(phi) if expand is not None else (phi, None)
        if draws.shape[1] >= 4:
            rhat, ess_b, ess_t, mrel = _diagnostics(draws)
        else:
            rhat = np.full(draws.shape[-1], np.nan)
        if not np.any(np.isfinite(rhat)):   # too few draws to judge: not converged
            rhat, ess_b, ess_t, mrel = (np.full(draws.shape[-1], v) for v in (np.inf, 0, 0, np.inf))
        var = ~np.isnan(rhat)
        converged = bool(var.any() and np.all(rhat[var] <= rhat_max)
                         and np.all(ess_b[var] >= ess_min) and np.all(ess_t[var] >= ess_min)
                         and steps - burn >= tau_factor * tau_max)
        elapsed = time.perf_counter() - t0
        bar.step(chunk, note=f"{nw} walkers, tau {tau_max:.0f}, R-hat {np.nanmax(rhat):.3f}, "
                             f"ESS {np.nanmin(ess_b):.0f}, {elapsed:.0f} s")
        lp = sampler.get_log_prob()[burn::thin]
        if lp.shape[0] > max_kept:
            lp = lp[-max_kept:]
        result = SamplerResult(
            draws=draws, log_prob=lp.T, converged=converged, rhat_max=float(np.nanmax(rhat)),
            ess_bulk_min=float(np.nanmin(ess_b)), ess_tail_min=float(np.nanmin(ess_t)),
            mcse_rel_max=float(np.nanmax(mrel)), tau_max=tau_max, steps=steps, burn=burn,
            thin=thin, acceptance=float(np.mean(sampler.acceptance_fraction)),
            seconds=elapsed, worst=names[int(np.nanargmax(rhat))], phi=phi, extra=extra,
        )
        if converged or steps + chunk > max_steps or elapsed > max_seconds:
            break
        # grow the chunk so checks stay a small part of the cost
        chunk = int(min(max(chunk, steps // 4), 5000))
    bar.close()
    return result
