"""The joint posterior with its linear part integrated out exactly.

Given every sensor's noise sd and the total field, the model of
:mod:`bayescal.model` is Gaussian in the calibration itself: the relative and
scalar terms are quadratic forms in the maps ``H_i = [E_i - I, E_i, c_i]``
(``E_i = M_i Mc_i^{-1}`` and ``c_i = M_i (Oc_i - O_i) / F0`` about the centre
calibration Mc, Oc), the priors on M and O are normal, and the Jacobian is
linear over the posterior's width. So

    p(noise, F | data) = integral of p(calibration, noise, F | data) d(calibration)

is available in closed form, emcee samples only the S noise sds and F (a
handful of dimensions, where it mixes in a few steps), and for every draw of
those the calibration is drawn exactly from its Gaussian conditional. Every
draw is one complete calibration of the array: the offsets, matrices and
misalignments of all sensors, jointly.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MarginalModel"]

_IU = np.triu_indices(3)


class MarginalModel:
    """Closed-form marginal posterior of (log noise sds, F) and the conditional calibration.

    Parameters
    ----------
    base : ArrayModel
        Holds the moments of the data about a centre calibration, the priors
        and the field prior.
    """

    def __init__(self, base):
        self.base = b = base
        S, ref, d = b.S, b.ref, b.dim
        self.S, self.ref, self.N, self.F0 = S, ref, b.N, b.F0
        self.free_field = b.free_field
        # layout of the linear parameters: per sensor the entries of E_i, then c_i
        self.sl_E, self.sl_c = [], []
        k = 0
        for i in range(S):
            nE = 6 if i == ref else 9
            self.sl_E.append(np.arange(k, k + nE))
            k += nE
            self.sl_c.append(np.arange(k, k + 3))
            k += 3
        n = self.n_lin = k
        # vec(H_i) = h0_i + J_i theta, row-major (3, d); theta is then taken relative
        # to the centre theta_c (see below)
        J = np.zeros((S, 3 * d, n))
        h0 = np.zeros((S, 3 * d))
        for i in range(S):
            E_entries = (list(zip(*_IU, strict=True)) if i == ref
                         else [(r, c) for r in range(3) for c in range(3)])
            for p, (r, c) in zip(self.sl_E[i], E_entries, strict=True):
                J[i, r * d + c, p] = 1.0
                if i != ref:
                    j = 3 + 3 * b.others.index(i)
                    J[i, r * d + j + c, p] = 1.0
            for r in range(3):
                J[i, r * d + d - 1, self.sl_c[i][r]] = 1.0
                h0[i, r * d + r] = -1.0
        # Expand about the centre calibration (E_i = I, c_i = 0), not about theta = 0:
        # there H_i u_k is the small difference of sensor i from the reference, so the
        # constant and linear terms below are small. About theta = 0 they are of order
        # N w (w = F0^2 / s^2, ~1e15 for 1e5 epochs) and cancel against the quadratic
        # form, leaving rounding noise of order 0.1-1 in the log density that ruins the
        # Laplace fit and the sampler's mixing for large recordings.
        theta_c = np.zeros(n)
        for i in range(S):
            theta_c[self.sl_E[i][[0, 3, 5] if i == ref else [0, 4, 8]]] = 1.0
        self.theta_c = theta_c
        h0 = h0 + np.einsum("ian,n->ia", J, theta_c)
        Sh = np.kron(np.eye(3), b.Suu)
        JS = np.einsum("iab,bc->iac", J.transpose(0, 2, 1), Sh)       # (S, n, 3d)
        self.K = np.einsum("ian,jnb->ijab", JS, J.transpose(0, 2, 1).transpose(0, 2, 1))
        self.k = np.einsum("ian,jn->ija", JS, h0)                       # k_ij = J_i^T S h0_j
        self.g = np.einsum("in,nm,jm->ij", h0, Sh, h0)
        # The scalar term's mean vector is the noise-weighted one, bbar = sum_i a_i b_i
        # with a = w / W (given phi a constant): its pieces per pair of sensors, contracted
        # with a a^T per walker in _system.
        J2 = 2.0 * J                                                    # (S, 3d, n)
        h2 = 2.0 * h0                                                   # (S, 3d)
        AJ = np.einsum("ab,jbn->jan", b.A2, J2)                         # (S, 3d, n)
        Ah = h2 @ b.A2                                                  # (S, 3d)
        self.KsP = np.einsum("ian,jam->ijnm", J2, AJ)                   # J2_i' A2 J2_j
        self.ksAP = np.einsum("ian,ja->ijn", J2, Ah)                    # J2_i' A2 h2_j
        self.ksaP = np.einsum("ian,a->in", J2, b.a1)
        self.ksphiP = np.einsum("ian,a->in", J2, b.sphi)
        self.gsAP = h2 @ Ah.T                                           # h2_i' A2 h2_j
        self.gsaP = h2 @ b.a1
        self.gsphiP = h2 @ b.sphi
        # Jacobian N sum log det E_i ~ N sum tr(E_i - I): linear in the diagonal entries
        self.jac = np.zeros(n)
        for i in range(S):
            diag = [0, 3, 5] if i == ref else [0, 4, 8]
            self.jac[self.sl_E[i][diag]] = self.N
        self._prior()

    def _prior(self):
        """Normal prior on the linear parameters: precision P0 and mean m0."""
        b, n = self.base, self.n_lin
        P0 = np.zeros((n, n))
        m0 = np.zeros(n)
        for i, pr in enumerate(b.priors):
            Mc = b.Mc[i]
            sd_d, sd_o = pr.entry_sd()
            # vec(M) = T vec(E) with M = E Mc (row-major): M[r, c] = sum_k E[r, k] Mc[k, c]
            ent = (list(zip(*_IU, strict=True)) if i == self.ref
                   else [(r, c) for r in range(3) for c in range(3)])
            T = np.zeros((len(ent), len(ent)))
            for row, (r, c) in enumerate(ent):
                for col, (r2, k2) in enumerate(ent):
                    if r2 == r:
                        T[row, col] = Mc[k2, c]
            prec = np.array([1 / sd_d**2 if r == c else 1 / sd_o**2 for r, c in ent])
            target = np.array([1.0 if r == c else 0.0 for r, c in ent])  # prior mean of M
            sE = self.sl_E[i]
            P0[np.ix_(sE, sE)] = T.T @ (prec[:, None] * T)
            m0[sE] = np.linalg.solve(T, target)
            # c_i = Mc_i (Oc_i - O_i) / F0 with O_i ~ N(0, sd^2)
            sc = self.sl_c[i]
            cov_c = (pr.offset_sd_nT / self.F0) ** 2 * Mc @ Mc.T
            P0[np.ix_(sc, sc)] = np.linalg.inv(cov_c)
            m0[sc] = Mc @ b.Oc[i] / self.F0
        m0 = m0 - self.theta_c   # relative to the centre, like the linear parameters
        self.P0, self.m0 = P0, m0
        self.P0m0 = P0 @ m0
        self.m0P0m0 = float(m0 @ P0 @ m0)

    # ---------------------------------------------------------------- the sampled space
    @property
    def ndim(self):
        """Log noise sd per sensor, and F when it is free."""
        return self.S + (1 if self.free_field else 0)

    def split(self, phi):
        """Noise sds (W, S) in nT and F (W,) in nT from walkers phi (W, ndim)."""
        phi = np.atleast_2d(phi)
        sig = np.exp(phi[:, :self.S])
        F = phi[:, self.S] if self.free_field else np.full(len(phi), self.F0)
        return sig, F

    def _system(self, sig, F):
        """Precision Q (W, n, n), linear term beta (W, n) and the constant, per walker."""
        b = self.base
        s = sig / self.F0
        w = 1.0 / s**2
        Wt = w.sum(axis=1)
        ww = (w[:, :, None] * w[:, None, :] / Wt[:, None, None]).reshape(len(w), -1)
        # the sums over sensor pairs as matrix products (BLAS), not einsum loops
        S, n = self.S, self.n_lin
        if not hasattr(self, "_Kd"):
            ii = np.arange(S)
            self._Kd = self.K[ii, ii].reshape(S, n * n)
            self._Kf = self.K.reshape(S * S, n * n)
            self._kd = 2.0 * self.k[ii, ii]
            self._kk = (self.k + self.k.transpose(1, 0, 2)).reshape(S * S, n)
            self._gd = np.diag(self.g).copy()
            self._gf = self.g.reshape(-1)
        Q = (w @ self._Kd - ww @ self._Kf).reshape(len(w), n, n)
        beta_R = w @ self._kd - ww @ self._kk
        gam_R = w @ self._gd - ww @ self._gf
        Q = 0.5 * (Q + Q.transpose(0, 2, 1))
        a = w / Wt[:, None]
        aa = (a[:, :, None] * a[:, None, :]).reshape(len(w), -1)
        Ks = (aa @ self.KsP.reshape(S * S, n * n)).reshape(len(w), n, n)
        Ks = 0.5 * (Ks + Ks.transpose(0, 2, 1))
        ksA = aa @ self.ksAP.reshape(S * S, n)
        ksa = a @ self.ksaP
        ksphi = a @ self.ksphiP
        gsA = aa @ self.gsAP.reshape(-1)
        gsa = a @ self.gsaP
        gsphi = a @ self.gsphiP
        sbar2 = 1.0 / Wt          # variance of the noise-weighted mean, sum a_i^2 s_i^2
        qs = 1.0 / sbar2
        if self.free_field:
            # the scalar residual linearised about the centre scaled by f = F / F0
            # (see ArrayModel.log_likelihood): sum r^2 = t Ks t + 2 t . lin_s + gam_s
            fr = F / self.F0
            f2 = fr**2
            lin_s = ksA + (2.0 - fr)[:, None] * ksa - 2.0 * (fr - 1.0)[:, None] * ksphi
            gam_s = (gsA + 2.0 * (2.0 - fr) * gsa - 4.0 * (fr - 1.0) * gsphi
                     + (2.0 - fr) ** 2 * b.A0 - 4.0 * (2.0 - fr) * (fr - 1.0) * b.s1
                     + 4.0 * (fr - 1.0) ** 2 * b.s0)
        else:
            f2 = np.ones(len(F))
            lin_s = ksA + ksa
            gam_s = b.A0 + gsA + 2.0 * gsa
        Q = Q + qs[:, None, None] * Ks + self.P0[None]
        # Jacobian N sum_i log det E_i, linearised about E_i = f I (f = F / F0): the
        # calibration scales with the field, so that is where the conditional sits.
        # (About E_i = I instead, the log det's curvature along the scale is lost
        # and, for one sensor with a wide field prior, the marginal of F turned
        # convex: 3N(f - 1) in place of 3N log f.)
        f = np.sqrt(f2)
        beta = (-0.5 * beta_R - qs[:, None] * lin_s + self.jac[None] / f[:, None]
                + self.P0m0[None])
        N = self.N
        const = (-0.5 * gam_R - 0.5 * qs * gam_s - 0.5 * self.m0P0m0
                 - 3.0 * N * np.log(s).sum(axis=1) - 1.5 * N * np.log(Wt)
                 - 0.5 * N * np.log(sbar2) - N * np.log(f2)
                 + 3.0 * self.S * N * (np.log(f) + 1.0 / f - 1.0))
        return Q, beta, const

    def log_prior_phi(self, sig, F):
        """Log prior of the noise sds (log-normal) and of F (normal, when free)."""
        lp = np.zeros(len(sig))
        for i, pr in enumerate(self.base.priors):
            lp -= 0.5 * ((np.log(sig[:, i]) - np.log(pr.noise_median_nT)) / pr.noise_log_sd) ** 2
        if self.free_field:
            m, sd = self.base.field_prior
            lp -= 0.5 * ((F - m) / sd) ** 2
        return lp

    def log_prob(self, phi):
        """Log marginal posterior of walkers phi (W, ndim), up to a constant."""
        phi = np.atleast_2d(phi)
        out = np.full(len(phi), -np.inf)
        ok = np.all(np.isfinite(phi), axis=1) & np.all(np.abs(phi[:, :self.S]) < 50, axis=1)
        if self.free_field:
            ok &= phi[:, self.S] > 0
        if not ok.any():
            return out
        sig, F = self.split(phi[ok])
        Q, beta, const = self._system(sig, F)
        idx = np.flatnonzero(ok)
        try:
            L = np.linalg.cholesky(Q)
        except np.linalg.LinAlgError:
            # a walker whose precision is not positive definite is outside the
            # support; it must not take the others with it
            good = np.array([np.all(np.linalg.eigvalsh(q) > 0) for q in Q])
            if not good.any():
                return out
            idx, Q, beta, const = idx[good], Q[good], beta[good], const[good]
            sig, F = sig[good], F[good]
            L = np.linalg.cholesky(Q)
        y = np.linalg.solve(L, beta[..., None])[..., 0]
        logdet = 2.0 * np.sum(np.log(np.einsum("wii->wi", L)), axis=1)
        val = const + 0.5 * np.sum(y**2, axis=1) - 0.5 * logdet + self.log_prior_phi(sig, F)
        out[idx] = np.where(np.isfinite(val), val, -np.inf)
        return out

    def conditional(self, phi, rng=None):
        """The calibration given phi: its mean, or a draw when ``rng`` is given.

        Returns
        -------
        offsets : ndarray (W, S, 3)
        matrices : ndarray (W, S, 3, 3)
        """
        sig, F = self.split(phi)
        Q, beta, _ = self._system(sig, F)
        L = np.linalg.cholesky(Q)
        y = np.linalg.solve(L, beta[..., None])
        mu = np.linalg.solve(L.transpose(0, 2, 1), y)[..., 0]
        theta = mu
        if rng is not None:
            z = rng.standard_normal(mu.shape)[..., None]
            theta = mu + np.linalg.solve(L.transpose(0, 2, 1), z)[..., 0]
        return self.to_physical(theta)

    def to_physical(self, theta):
        """Offsets (W, S, 3) nT and matrices (W, S, 3, 3) of linear parameters (W, n)."""
        b = self.base
        theta = np.asarray(theta, float) + self.theta_c   # absolute linear parameters
        W = theta.shape[0]
        E = np.zeros((W, self.S, 3, 3))
        c = np.zeros((W, self.S, 3))
        for i in range(self.S):
            if i == self.ref:
                E[:, i, _IU[0], _IU[1]] = theta[:, self.sl_E[i]]
            else:
                E[:, i] = theta[:, self.sl_E[i]].reshape(W, 3, 3)
            c[:, i] = theta[:, self.sl_c[i]]
        M = np.einsum("wsab,sbc->wsac", E, b.Mc)
        O = b.Oc[None] - self.F0 * np.linalg.solve(M, c[..., None])[..., 0]
        return O, M
