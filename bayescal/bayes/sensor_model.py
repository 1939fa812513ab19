"""One sensor's exact scalar model, with optional richer terms and noise models.

The model of a reading (method.md 1-2, 5) with the corrections of
:mod:`bayescal.bayes.terms`::

    b_k = U (x_k - O - sum_j delta_j,k(beta_j))        |b_k| = F_k + noise

U is upper triangular with a positive diagonal (the sensor's own frame). The
noise is in the raw reading, so the residual ``r_k = |b_k| - F_k`` is seen
through ``g_k = U^T n_k`` (``n_k`` the unit vector of ``b_k``), and the datum
whose density every model gives is the *raw* normal displacement
``d_k = r_k / |g_k|`` (nT of the reading itself): models with different
matrices and terms are compared on the same data. Its sd is ``s`` (isotropic
noise) or ``sqrt(sum_a s_a^2 g_a^2 / |g|^2)`` (per-axis noise); with
``ar1`` the standardised displacements follow an AR(1) process of
coefficient ``rho`` (correlated residuals: timing, slow misfit), and each
epoch's density is its one-step-ahead density given the epoch before.

Everything is exact in the parameters (no linearisation) and vectorised over
draws. :func:`fit_map` finds the mode (Gauss-Newton on the whitened residuals,
the noise levels and rho updated in closed form), :func:`laplace_cov` the
Laplace covariance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from bayescal.bayes.terms import TERMS

__all__ = ["ModelSpec", "SensorModel"]

_IU = np.triu_indices(3)
_OFF = [(0, 1), (0, 2), (1, 2)]
_CHUNK = 2_000_000
#: Prior sd of the constant between an F_ref column and the field at the sensor (nT).
FREF_OFFSET_SD_NT = 1000.0  # draws x epochs per block of the vectorised likelihood


@dataclass(frozen=True)
class ModelSpec:
    """Which sensor model: the extra terms, the noise model, correlated residuals.

    Attributes
    ----------
    terms : tuple of str
        Names from :data:`bayescal.bayes.terms.TERMS`.
    noise : {"iso", "axis"}
        One noise sd for the three axes, or one per axis.
    ar1 : bool
        AR(1) correlated residuals.
    fref_offset : bool
        A constant between the ``F_ref`` column and the field at the sensor (a
        scalar reference mounted elsewhere on the platform sees another field).
    """

    terms: tuple = ()
    noise: str = "iso"
    ar1: bool = False
    fref_offset: bool = False

    @property
    def name(self):
        """A short label, e.g. ``"base"`` or ``"axis-noise+ar1+nonlinearity"``."""
        parts = (["axis-noise"] if self.noise == "axis" else []) + (["ar1"] if self.ar1 else [])
        parts += (["fref-offset"] if self.fref_offset else []) + list(self.terms)
        return "+".join(parts) if parts else "base"

    def plus(self, feature):
        """The spec plus one feature: a term name, ``axis-noise``, ``ar1`` or ``fref-offset``."""
        from dataclasses import replace

        if feature == "axis-noise":
            return replace(self, noise="axis")
        if feature == "ar1":
            return replace(self, ar1=True)
        if feature == "fref-offset":
            return replace(self, fref_offset=True)
        return replace(self, terms=(*self.terms, feature))


@dataclass
class SensorModel:
    """The exact log posterior of one sensor under a :class:`ModelSpec`.

    Parameters
    ----------
    spec : ModelSpec
    data : SensorData
    priors : Priors
        The sensor's priors (:mod:`bayescal.bayes.priors`).
    field_prior : (float, float)
        Mean and sd of the site field (used when ``data.f_known`` is False).
    """

    spec: ModelSpec
    data: object
    priors: object
    field_prior: tuple = (50000.0, 20.0)
    feats: list = field(init=False)
    names: list = field(init=False)

    def __post_init__(self):
        # each term's features per axis, (3, k, N): a block of draws costs 3 matrix products
        self.feats = [np.ascontiguousarray(np.transpose(TERMS[t].features(self.data), (2, 1, 0)))
                      for t in self.spec.terms]
        self.xc = np.ascontiguousarray(np.asarray(self.data.x, float).T)   # (3, N)
        names = [f"offset_{a}" for a in "xyz"] + ["log_U_xx", "log_U_yy", "log_U_zz",
                                                  "U_xy/U_xx", "U_xz/U_xx", "U_yz/U_yy"]
        for t in self.spec.terms:
            names += [f"{t}.{lab}" for lab in TERMS[t].labels]
        if not self.data.f_known:
            names.append("log_field_nT")
        elif self.spec.fref_offset:
            names.append("fref_offset_nT")
        names += ([f"log_noise_{a}" for a in "xyz"] if self.spec.noise == "axis"
                  else ["log_noise"])
        if self.spec.ar1:
            names.append("atanh_rho")
        self.names = names
        self.n_cal = len(names) - self.n_noise - (1 if self.spec.ar1 else 0)

    # ------------------------------------------------------------ layout
    @property
    def n_noise(self):
        """Number of noise parameters."""
        return 3 if self.spec.noise == "axis" else 1

    @property
    def dim(self):
        """Number of parameters."""
        return len(self.names)

    def unpack(self, theta):
        """Parameters of draws ``theta`` (D, P) as a dict of arrays."""
        th = np.atleast_2d(theta)
        D = len(th)
        out = {"offset": th[:, 0:3]}
        U = np.zeros((D, 3, 3))
        U[:, [0, 1, 2], [0, 1, 2]] = np.exp(th[:, 3:6])
        for j, (a, b) in enumerate(_OFF):      # off-diagonals relative to their row's diagonal
            U[:, a, b] = U[:, a, a] * th[:, 6 + j]
        out["upper"] = U
        k = 9
        betas = []
        for t in self.spec.terms:
            n = TERMS[t].n_params
            betas.append(th[:, k:k + n])
            k += n
        out["betas"] = betas
        if not self.data.f_known:
            out["field"] = np.exp(th[:, k])
            k += 1
        elif self.spec.fref_offset:
            out["fref_offset"] = th[:, k]
            k += 1
        out["log_noise"] = th[:, k:k + self.n_noise]
        k += self.n_noise
        out["rho"] = np.tanh(th[:, k]) if self.spec.ar1 else np.zeros(D)
        return out

    def pack(self, offset, upper, betas=None, field_nT=None, noise=None, rho=0.0):
        """One parameter vector from its parts (noise: scalar or 3 sds in nT)."""
        parts = [np.asarray(offset, float), np.log(np.diag(upper)),
                 [upper[a, b] / upper[a, a] for a, b in _OFF]]
        for j, t in enumerate(self.spec.terms):
            b = None if betas is None else betas[j]
            parts.append(np.zeros(TERMS[t].n_params) if b is None else b)
        if not self.data.f_known:
            parts.append([np.log(self.field_prior[0] if field_nT is None else field_nT)])
        elif self.spec.fref_offset:
            parts.append([0.0])
        s = np.broadcast_to(np.asarray(1.0 if noise is None else noise, float), (self.n_noise,))
        parts.append(np.log(s))
        if self.spec.ar1:
            parts.append([np.arctanh(np.clip(rho, -0.999, 0.999))])
        return np.concatenate([np.ravel(p) for p in parts])

    # ------------------------------------------------------------ the model
    def corrected(self, p, sl=slice(None)):
        """``x - O - sum delta`` per axis for draws: 3 arrays (D, N) over epochs ``sl``."""
        ys = []
        for a in range(3):
            y = self.xc[a, sl][None, :] - p["offset"][:, a:a + 1]
            for f, beta in zip(self.feats, p["betas"], strict=True):
                y = y - beta @ f[a][:, sl]
            ys.append(y)
        return ys

    def displacement(self, p, sl=slice(None)):
        """Raw normal displacement ``d`` (D, N) and the variance weights ``w`` (3, D, N)."""
        y0, y1, y2 = self.corrected(p, sl)
        U = p["upper"]
        u = {(i, j): U[:, i, j][:, None] for i in range(3) for j in range(i, 3)}
        b0 = u[0, 0] * y0 + u[0, 1] * y1 + u[0, 2] * y2          # b = U y
        b1 = u[1, 1] * y1 + u[1, 2] * y2
        b2 = u[2, 2] * y2
        nb = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        inv = 1.0 / np.maximum(nb, 1e-300)
        n0, n1, n2 = b0 * inv, b1 * inv, b2 * inv
        g0 = u[0, 0] * n0                                          # g = U^T n
        g1 = u[0, 1] * n0 + u[1, 1] * n1
        g2 = u[0, 2] * n0 + u[1, 2] * n1 + u[2, 2] * n2
        gn2 = g0 * g0 + g1 * g1 + g2 * g2
        F = p["field"][:, None] if "field" in p else np.asarray(self.data.F)[sl][None]
        if "fref_offset" in p:
            F = F + p["fref_offset"][:, None]
        d = (nb - F) / np.sqrt(gn2)
        if self.spec.noise != "axis":
            return d, None
        return d, np.stack([g0 * g0 / gn2, g1 * g1 / gn2, g2 * g2 / gn2])

    def _sd(self, p, w):
        s2 = np.exp(2 * p["log_noise"])                   # (D, 1) or (D, 3)
        if w is None:
            return np.sqrt(s2)                            # (D, 1), broadcasts over epochs
        return np.sqrt(s2[:, 0:1] * w[0] + s2[:, 1:2] * w[1] + s2[:, 2:3] * w[2])

    def loglik_pointwise(self, theta):
        """Per-epoch log density of the data, (D, N): the quantity PSIS-LOO uses."""
        th = np.atleast_2d(theta)
        N = self.data.n
        out = np.empty((len(th), N))
        step = max(1, _CHUNK // max(N, 1))
        for a in range(0, len(th), step):
            p = self.unpack(th[a:a + step])
            d, w = self.displacement(p)
            sd = self._sd(p, w)
            e = d / sd
            rho = p["rho"][:, None]
            if self.spec.ar1:
                innov = np.empty_like(e)
                innov[:, 0] = e[:, 0]
                innov[:, 1:] = (e[:, 1:] - rho * e[:, :-1]) / np.sqrt(1 - rho**2)
                lj = np.zeros_like(e)
                lj[:, 1:] = 0.5 * np.log(1 - rho**2)
            else:
                innov, lj = e, 0.0
            out[a:a + step] = -0.5 * innov**2 - np.log(sd) - lj - 0.5 * np.log(2 * np.pi)
        return out

    def log_prior(self, theta):
        """Log prior density of draws (D,), up to a constant."""
        p = self.unpack(theta)
        pr = self.priors
        lp = -0.5 * np.sum((p["offset"] / pr.offset_sd_nT) ** 2, axis=1)
        dsd, osd = pr.entry_sd()
        U = p["upper"]
        diag = U[:, [0, 1, 2], [0, 1, 2]]
        lp += -0.5 * np.sum((np.log(diag) / dsd) ** 2, axis=1)     # log-normal diagonal
        lp += -0.5 * np.sum((np.atleast_2d(theta)[:, 6:9] / osd) ** 2, axis=1)
        for t, beta in zip(self.spec.terms, p["betas"], strict=True):
            sd = TERMS[t].prior_sd(self.data, pr)
            lp += -0.5 * np.sum((beta / sd) ** 2, axis=1)
        if "field" in p:
            mu, sd = np.log(self.field_prior[0]), self.field_prior[1] / self.field_prior[0]
            lp += -0.5 * ((np.log(p["field"]) - mu) / sd) ** 2    # log-normal site field
        if "fref_offset" in p:
            lp += -0.5 * (p["fref_offset"] / FREF_OFFSET_SD_NT) ** 2
        mu = np.log(pr.noise_median_nT)
        lp += -0.5 * np.sum(((p["log_noise"] - mu) / pr.noise_log_sd) ** 2, axis=1)
        if self.spec.ar1:
            z = np.arctanh(p["rho"])
            lp += -0.5 * (z / 1.5) ** 2
        return lp

    def log_prob(self, theta):
        """Exact log posterior (D,), up to a constant; -inf where undefined."""
        th = np.atleast_2d(theta)
        with np.errstate(all="ignore"):
            v = self.loglik_pointwise(th).sum(axis=1) + self.log_prior(th)
        return np.where(np.isfinite(v), v, -np.inf)

    # ------------------------------------------------------------ the mode
    def _whitened(self, theta_cal, fixed):
        th = np.concatenate([theta_cal, fixed])[None]
        p = self.unpack(th)
        d, w = self.displacement(p)
        sd = self._sd(p, w)
        e = (d / sd)[0]
        if self.spec.ar1:
            rho = float(p["rho"][0])
            e = np.concatenate([e[:1], (e[1:] - rho * e[:-1]) / np.sqrt(1 - rho**2)])
        return e, p

    def _prior_residuals(self, theta_cal):
        pr = self.priors
        dsd, osd = pr.entry_sd()
        res = [theta_cal[0:3] / pr.offset_sd_nT, theta_cal[3:6] / dsd,
               theta_cal[6:9] / osd]
        k = 9
        for t in self.spec.terms:
            n = TERMS[t].n_params
            res.append(theta_cal[k:k + n] / TERMS[t].prior_sd(self.data, pr))
            k += n
        if not self.data.f_known:
            mu, sd = np.log(self.field_prior[0]), self.field_prior[1] / self.field_prior[0]
            res.append([(theta_cal[k] - mu) / sd])
        elif self.spec.fref_offset:
            res.append([theta_cal[k] / FREF_OFFSET_SD_NT])
        return np.concatenate([np.ravel(r) for r in res])

    def fit_map(self, theta0, iterations=4):
        """The posterior mode from ``theta0`` (P,): Gauss-Newton with noise and rho updates.

        Returns
        -------
        theta : ndarray (P,)
        jac : ndarray (N + R, n_cal)
            Jacobian of the whitened residuals at the mode (for :meth:`laplace_cov`).
        """
        theta = np.array(theta0, float)
        nc = self.n_cal
        jac = None
        for _ in range(iterations):
            fixed = theta[nc:].copy()

            def fun(tc, fixed=fixed):
                with np.errstate(all="ignore"):
                    e, _ = self._whitened(tc, fixed)
                r = np.concatenate([e, self._prior_residuals(tc)])
                return np.where(np.isfinite(r), r, 1e6)

            def jac_fn(tc, fixed=fixed):
                with np.errstate(all="ignore"):
                    J = self._jac_whitened(tc, fixed)
                return np.where(np.isfinite(J), J, 0.0)

            sol = optimize.least_squares(fun, theta[:nc], jac=jac_fn, method="trf",
                                         x_scale="jac", max_nfev=100)
            theta[:nc] = sol.x
            jac = sol.jac
            theta = self._update_noise(theta)
        return theta, jac

    def _jac_whitened(self, theta_cal, fixed):
        """Jacobian of the whitened residuals and prior residuals in the calibration parameters.

        Exact, the variation of ``|g|`` included: a change ``db`` of ``b = U y``
        (and ``dU``) changes ``d = (|b| - F) / |g|`` by
        ``(n.db - dF) / |g| - d (n.dU g + db.(G - n |g|^2) / |b|) / |g|^2``
        with ``G = U g``. (Without the second term the exact ridge of a free
        site field, along which U and F scale together, would look curved.)
        """
        th = np.concatenate([theta_cal, fixed])[None]
        p = self.unpack(th)
        y = np.array([v[0] for v in self.corrected(p)])            # (3, N)
        U = p["upper"][0]
        b = U @ y
        nb = np.linalg.norm(b, axis=0)
        n = b / nb
        g = U.T @ n
        gn = np.linalg.norm(g, axis=0)
        G = U @ g
        Fk = p["field"][0] if "field" in p else np.asarray(self.data.F)
        if "fref_offset" in p:
            Fk = Fk + p["fref_offset"][0]
        d = (nb - Fk) / gn
        Q = (G - n * gn**2) / nb                                   # (3, N)

        def col(db, ndUg=0.0, dF=0.0):
            return (np.sum(n * db, axis=0) - dF) / gn - d * (ndUg + np.sum(db * Q, axis=0)) / gn**2

        cols = [col(-U[:, a][:, None] * np.ones_like(nb)) for a in range(3)]
        for i in range(3):                                         # log U_ii scales row i
            db = np.zeros_like(b)
            db[i] = b[i]
            cols.append(col(db, n[i] * G[i]))
        for i, j in _OFF:                                          # U_ij = U_ii v_ij
            db = np.zeros_like(b)
            db[i] = U[i, i] * y[j]
            cols.append(col(db, U[i, i] * n[i] * g[j]))
        for f in self.feats:                                       # f: (3, k, N)
            for q in range(f.shape[1]):
                cols.append(col(-(U @ f[:, q, :])))
        if not self.data.f_known:
            cols.append(col(np.zeros_like(b), 0.0, Fk * np.ones_like(nb)))
        elif self.spec.fref_offset:
            cols.append(col(np.zeros_like(b), 0.0, np.ones_like(nb)))
        J = np.column_stack(cols)
        _, w = self.displacement(p)
        sd = np.broadcast_to(self._sd(p, w)[0], (len(J),))
        J = J / sd[:, None]
        if self.spec.ar1:
            rho = float(p["rho"][0])
            J = np.vstack([J[:1], (J[1:] - rho * J[:-1]) / np.sqrt(1 - rho**2)])
        pr = self.priors
        dsd, osd = pr.entry_sd()
        dp = [np.full(3, 1 / pr.offset_sd_nT), np.full(3, 1 / dsd), np.full(3, 1 / osd)]
        for t in self.spec.terms:
            dp.append(1.0 / TERMS[t].prior_sd(self.data, pr))
        if not self.data.f_known:
            dp.append([self.field_prior[0] / self.field_prior[1]])
        elif self.spec.fref_offset:
            dp.append([1.0 / FREF_OFFSET_SD_NT])
        return np.vstack([J, np.diag(np.concatenate([np.ravel(v) for v in dp]))])

    def _update_noise(self, theta):
        p = self.unpack(theta[None])
        d, w = self.displacement(p)
        d = d[0]
        nc = self.n_cal
        floor = 1e-6 * self.data.F0
        if self.spec.noise == "axis":
            s2, *_ = np.linalg.lstsq(w[:, 0].T, d**2, rcond=None)
            s2 = np.maximum(s2, floor**2)
            theta[nc:nc + 3] = 0.5 * np.log(s2)
        else:
            theta[nc] = np.log(max(np.sqrt(np.mean(d**2)), floor))
        if self.spec.ar1:
            sd = self._sd(self.unpack(theta[None]), w)[0]
            e = d / sd
            rho = float(np.sum(e[1:] * e[:-1]) / max(np.sum(e[:-1] ** 2), 1e-300))
            theta[-1] = np.arctanh(np.clip(rho, -0.99, 0.99))
        return theta

    def laplace_cov(self, theta, jac, exact=False):
        """Laplace covariance (P, P) at the mode.

        With ``exact=False`` the Gauss-Newton covariance (:meth:`gauss_newton_cov`);
        with ``exact=True`` the inverse Hessian of the exact log posterior
        (:meth:`newton`, whose refined mode is dropped here).
        """
        gn = self.gauss_newton_cov(theta, jac)
        if not exact:
            return gn
        return self.newton(theta, gn, steps=0)[1]

    def _hessian(self, theta, scale):
        """Gradient and Hessian of :meth:`log_prob` by central differences (one call)."""
        h = 0.5 * scale
        P = len(theta)
        I = np.eye(P) * h
        pts = [theta]
        for i in range(P):
            for j in range(i, P):
                pts += [theta + I[i] + I[j], theta + I[i] - I[j], theta - I[i] + I[j],
                        theta - I[i] - I[j]]
        f = self.log_prob(np.array(pts))
        H = np.zeros((P, P))
        g = np.zeros(P)
        k = 1
        for i in range(P):
            for j in range(i, P):
                fpp, fpm, fmp, fmm = f[k:k + 4]
                k += 4
                H[i, j] = H[j, i] = (fpp - fpm - fmp + fmm) / (4 * h[i] * h[j])
                if i == j:
                    g[i] = (fpp - fmm) / (4 * h[i])
        return g, H

    def newton(self, theta, cov, steps=3):
        """Refine the mode by Newton steps on the exact log posterior; returns (mode, cov).

        The Hessian is taken by central differences of :meth:`log_prob` (one
        vectorised call over 2 P^2 + 1 points) with steps of half the
        conditional sds of ``cov``; where it is not negative definite ``cov`` is kept.
        """
        theta = np.array(theta, float)
        out = cov
        for it in range(steps + 1):
            prec = np.diag(np.linalg.pinv(out))        # conditional sds set the steps
            g, H = self._hessian(theta, 1.0 / np.sqrt(np.maximum(prec, 1e-300)))
            if not (np.all(np.isfinite(H)) and np.all(np.isfinite(g))):
                return theta, out
            w, v = np.linalg.eigh(-0.5 * (H + H.T))
            if np.any(w <= 0):
                return theta, out
            out = (v / w) @ v.T
            if it == steps:
                break
            step = out @ g
            new = theta + step
            f0, f1 = self.log_prob(np.array([theta, new]))
            if not f1 > f0:
                break
            theta = new
        return theta, out

    def gauss_newton_cov(self, theta, jac):
        """Gauss-Newton covariance (P, P) for the calibration, Fisher for the noise."""
        nc = self.n_cal
        P = self.dim
        cov = np.zeros((P, P))
        H = jac.T @ jac
        try:
            cov[:nc, :nc] = np.linalg.inv(H + 1e-12 * np.trace(H) / nc * np.eye(nc))
        except np.linalg.LinAlgError:
            cov[:nc, :nc] = np.linalg.pinv(H)
        N = self.data.n
        k = nc
        if self.spec.noise == "axis":
            p = self.unpack(theta[None])
            _, w = self.displacement(p)
            s2 = np.exp(2 * p["log_noise"][0])
            wk = w[:, 0].T                                # (N, 3)
            v = wk @ s2
            # Fisher of log s_a: 2 sum_k q_ka q_kb, q_ka = w_ka s_a^2 / v_k
            q = wk * s2[None] / v[:, None]
            Fi = 2.0 * q.T @ q
            cov[k:k + 3, k:k + 3] = np.linalg.pinv(Fi)
            k += 3
        else:
            cov[k, k] = 1.0 / (2.0 * N)
            k += 1
        if self.spec.ar1:
            rho = np.tanh(theta[-1])
            cov[k, k] = 1.0 / max(N * (1 - rho**2), 1.0)
        return 0.5 * (cov + cov.T)
