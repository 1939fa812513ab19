"""The joint posterior of the whole array, reduced to moments of the data.

Model (method.md sections 5 and 6). Every epoch k has one field vector B_k of
magnitude F_k that every sensor sees; sensor i reports it as
``b_ik = M_i (x_ik - O_i) = B_k + e_ik`` with white noise ``e_ik ~ N(0, s_i^2 I)``
in the output frame. Integrating B_k over its sphere factorises the
likelihood of an epoch into

- the *relative* term: the weighted scatter ``sum_i w_i |b_ik - bbar_k|^2``
  (w_i = 1/s_i^2) of the sensors about their mean: the relative calibration
  that the tensor needs;
- the *scalar* term: the radial residual of the mean vector,
  ``r_k = (|bbar_k|^2 - F_k^2) / 2F_k ~ N(0, sbar^2)``;
- the Jacobian ``sum_i log det M_i`` of the map from readings to fields.

Both terms are quadratic (relative) or quartic (scalar) in the stacked
readings ``z_k = [x_1k, ..., x_Sk, 1]``, so their sums over epochs are fixed
quadratic forms in moments of z computed once: a likelihood evaluation costs
the same for 1,000 or 1,000,000 epochs. Per-epoch weights (robust
down-weighting of spikes) enter the moments. :meth:`ArrayModel.log_prob_naive`
evaluates the same model epoch by epoch, for tests and the speed benchmark.

Parameters (one flat vector per walker, see :class:`Layout`): per sensor the
offset change from the seed (nT) and the log noise sd; the reference's six
upper-triangular entries of M, every other sensor's nine entries of M; the
total field F when it is not recorded per epoch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ArrayModel", "CentredModel", "Layout", "epoch_residuals"]

_IU = np.triu_indices(3)


@dataclass
class Layout:
    """Where each quantity sits in the flat parameter vector."""

    n_sensors: int
    ref: int
    free_field: bool

    def __post_init__(self):
        S = self.n_sensors
        names, self.offset, self.matrix, self.lognoise = [], [], [], []
        k = 0
        for i in range(S):
            self.offset.append(np.arange(k, k + 3))
            names += [f"offset[{i},{a}]" for a in "xyz"]
            k += 3
            n_m = 6 if i == self.ref else 9
            self.matrix.append(np.arange(k, k + n_m))
            names += ([f"matrix[{i},{r}{c}]" for r, c in zip(*_IU, strict=True)] if i == self.ref
                      else [f"matrix[{i},{r}{c}]" for r in range(3) for c in range(3)])
            k += n_m
            self.lognoise.append(k)
            names.append(f"log_noise[{i}]")
            k += 1
        self.field = None
        if self.free_field:
            self.field = k
            names.append("field")
            k += 1
        self.names = names
        self.ndim = k


class CentredModel:
    """What the array models share: the centre-calibrated epoch vectors, the maps, the prior.

    Subclasses set ``S``, ``ref``, ``F0``, ``Oc``, ``Mc``, ``Mc_inv``, ``others``,
    ``dim``, ``priors``, ``free_field`` and ``field_prior``.
    """

    def _u(self, x):
        """Centre-calibrated reference (n, 3) and the epoch vectors u (n, 3S + 1)."""
        xh = np.einsum("sab,nsb->nsa", self.Mc, x - self.Oc[None]) / self.F0
        xr = xh[:, self.ref]
        parts = [xr] + [xh[:, i] - xr for i in self.others] + [np.ones((len(x), 1))]
        return xr, np.hstack(parts)

    def _H(self, off, M):
        """Maps H_i (W, S, 3, 3S+1): ``b_ik / F0 = xh_ref,k + H_i u_k``."""
        W = M.shape[0]
        H = np.zeros((W, self.S, 3, self.dim))
        Eh = np.einsum("wsab,sbc->wsac", M, self.Mc_inv)
        c = np.einsum("wsab,wsb->wsa", M, self.Oc[None] - off) / self.F0
        eye = np.eye(3)
        for i in range(self.S):
            H[:, i, :, :3] = Eh[:, i] - eye
            if i != self.ref:
                j = 3 + 3 * self.others.index(i)
                H[:, i, :, j:j + 3] = Eh[:, i]
            H[:, i, :, -1] = c[:, i]
        return H

    def log_prior(self, off, M, sig, F):
        """Log prior density (up to a constant), per walker."""
        lp = np.zeros(M.shape[0])
        eye = np.eye(3)
        for i, p in enumerate(self.priors):
            lp -= 0.5 * np.sum((off[:, i] / p.offset_sd_nT) ** 2, axis=1)
            sd_d, sd_o = p.entry_sd()
            dm = M[:, i] - eye
            diag = np.einsum("wii->wi", dm)
            lp -= 0.5 * np.sum(diag**2, axis=1) / sd_d**2
            lp -= 0.5 * (np.sum(dm**2, axis=(1, 2)) - np.sum(diag**2, axis=1)) / sd_o**2
            z = (np.log(sig[:, i]) - np.log(p.noise_median_nT)) / p.noise_log_sd
            lp -= 0.5 * z**2
        if self.free_field:
            lp -= 0.5 * ((F - self.field_prior[0]) / self.field_prior[1]) ** 2
        return lp


class ArrayModel(CentredModel):
    """Log-posterior of an array calibration, from moments of the data.

    The moments are taken about a centre calibration (the seed), in which every
    sensor's reading is already nearly the field: ``xh_ik = Mc_i (x_ik - Oc_i) / F0``.
    Epoch vectors are ``u_k = [xh_ref,k, xh_ik - xh_ref,k (i != ref), 1]``, so every
    quantity summed is small where it should be (no cancellation of large
    numbers), and the scalar residual is linear in the parameters about the centre:
    ``2 f_k r_k = |xh_ref,k|^2 - f_k^2 + 2 xh_ref,k . gbar_k``, exact to second order
    in the distance from the centre (re-centre at the posterior mode to make it
    negligible, see :meth:`recentred`).

    Parameters
    ----------
    readings : ndarray (N, S, 3)
        Raw readings, nT.
    F : ndarray (N,)
        Total field per epoch (``F_ref``), or the site value repeated.
    ref : int
        Reference sensor.
    centre : (ndarray (S, 3), ndarray (S, 3, 3))
        Offsets and matrices of the centre calibration.
    free_field : bool
        Sample the total field (site value with prior ``field_prior``) instead
        of taking F per epoch as known.
    field_prior : (float, float)
        Mean and sd (nT) of the total field when free.
    priors : list of Priors
        Per sensor.
    epoch_weights : ndarray (N,), optional
        Robust weights in [0, 1]; 1 by default.
    mean_weights : ndarray (S,), optional
        Fixed weights of the mean vector in the scalar term (1/s_i^2 of the seed).
    """

    def __init__(self, readings, F, ref, centre, free_field, field_prior, priors,
                 epoch_weights=None, mean_weights=None, chunk=50000):
        x = np.asarray(readings, float)
        N, S, _ = x.shape
        self.N, self.S, self.ref = N, S, ref
        self.layout = Layout(S, ref, free_field)
        self.free_field = free_field
        self.field_prior = (float(field_prior[0]), float(field_prior[1]))
        self.F0 = self.field_prior[0] if free_field else float(np.mean(F))
        self.Oc = np.asarray(centre[0], float)
        self.Mc = np.asarray(centre[1], float)
        self.Mc_inv = np.linalg.inv(self.Mc)
        self.priors = priors
        w = np.ones(N) if epoch_weights is None else np.asarray(epoch_weights, float)
        self.epoch_weights = w
        a = np.ones(S) if mean_weights is None else np.asarray(mean_weights, float)
        self.a = a / a.sum()
        self.f = np.asarray(F, float) / self.F0
        self.others = [i for i in range(S) if i != ref]
        self.dim = 3 * S + 1
        d = self.dim
        Suu = np.zeros((d, d))
        A2 = np.zeros((3 * d, 3 * d))
        a1 = np.zeros(3 * d)
        sphi = np.zeros(3 * d)
        A0 = s0 = s1 = 0.0
        for c0 in range(0, N, chunk):
            sl = slice(c0, c0 + chunk)
            xr, u = self._u(x[sl])
            ww = w[sl]
            fk = np.ones(len(u)) if free_field else self.f[sl]
            Suu += (u * ww[:, None]).T @ u
            rho = np.sum(xr**2, axis=1) - fk**2
            phi = (xr[:, :, None] * u[:, None, :]).reshape(len(u), -1)
            q = ww / (4.0 * fk**2)
            A0 += float(np.sum(q * rho**2))
            a1 += (q * rho) @ phi
            A2 += (phi * q[:, None]).T @ phi
            s0 += float(q.sum())
            s1 += float(np.sum(q * rho))
            sphi += q @ phi
        self.Suu, self.A0, self.a1, self.A2 = Suu, A0, a1, A2
        self.s0, self.s1, self.sphi = s0, s1, sphi
        self._x = x
        self._F = np.asarray(F, float)

    def recentred(self, offsets, matrices, epoch_weights=None, mean_weights=None):
        """The same model with its moments taken about another centre calibration."""
        return ArrayModel(self._x, self._F, self.ref, (offsets, matrices), self.free_field,
                          self.field_prior, self.priors,
                          self.epoch_weights if epoch_weights is None else epoch_weights,
                          self.a if mean_weights is None else mean_weights)

    # ----------------------------------------------------------------- unpacking
    def unpack(self, theta):
        """Offsets (W, S, 3) nT, matrices (W, S, 3, 3), noise sd (W, S) nT, field (W,)."""
        th = np.atleast_2d(theta)
        W = th.shape[0]
        L = self.layout
        M = np.zeros((W, self.S, 3, 3))
        for i in range(self.S):
            if i == self.ref:
                M[:, i, _IU[0], _IU[1]] = th[:, L.matrix[i]]
            else:
                M[:, i] = th[:, L.matrix[i]].reshape(W, 3, 3)
        off = np.stack([th[:, L.offset[i]] for i in range(self.S)], axis=1)
        sig = np.exp(th[:, L.lognoise])
        F = th[:, L.field] if L.free_field else np.full(W, np.nan)
        return self.Oc[None] + off, M, sig, F

    def pack(self, offsets, matrices, noise, field=None):
        """The flat parameter vector of one calibration (inverse of :meth:`unpack`)."""
        L = self.layout
        th = np.zeros(L.ndim)
        for i in range(self.S):
            th[L.offset[i]] = np.asarray(offsets[i]) - self.Oc[i]
            th[L.matrix[i]] = (matrices[i][_IU] if i == self.ref else np.ravel(matrices[i]))
            th[L.lognoise[i]] = np.log(noise[i])
        if L.free_field:
            th[L.field] = self.F0 if field is None else field
        return th

    # ----------------------------------------------------------------- densities
    def log_likelihood(self, off, M, sig, F):
        """Log likelihood (up to a constant) from the moments, per walker."""
        N = self.N
        s = sig / self.F0                      # normalised noise sd (W, S)
        w = 1.0 / s**2
        Wt = w.sum(axis=1)
        H = self._H(off, M)
        HS = np.einsum("wsab,bc->wsac", H, self.Suu)
        t1 = np.einsum("ws,wsac,wsac->w", w, HS, H)
        Hw = np.einsum("ws,wsab->wab", w, H)
        t2 = np.einsum("wab,bc,wac->w", Hw, self.Suu, Hw, optimize=True) / Wt
        rel = -0.5 * (t1 - t2)
        h = 2.0 * np.einsum("s,wsab->wab", self.a, H).reshape(len(H), -1)
        quad = np.einsum("wi,ij,wj->w", h, self.A2, h, optimize=True) + 2.0 * h @ self.a1
        if self.free_field:
            # linearised about the centre scaled by f = F / F0 (where the calibration
            # sits for that field), so exact to second order for any f:
            # 2 r = (2 - f) rho - 2 (f - 1) + 2 xr . gbar, rho = |xr|^2 - 1
            fr = F / self.F0
            f2 = fr**2
            ssq = ((2.0 - fr) ** 2 * self.A0 - 4.0 * (2.0 - fr) * (fr - 1.0) * self.s1
                   + 4.0 * (fr - 1.0) ** 2 * self.s0 + 2.0 * (2.0 - fr) * (h @ self.a1)
                   - 4.0 * (fr - 1.0) * (h @ self.sphi)
                   + np.einsum("wi,ij,wj->w", h, self.A2, h, optimize=True))
        else:
            ssq = self.A0 + quad
        sbar2_s = np.einsum("s,ws->w", self.a**2, s**2)
        scal = -0.5 * ssq / sbar2_s - 0.5 * N * np.log(sbar2_s)
        if self.free_field:  # the field's sphere: density 1 / (4 pi F^2) of its direction
            scal = scal - N * np.log(f2)
        _, logdet = np.linalg.slogdet(M)
        norm = -3.0 * N * np.log(s).sum(axis=1) - 1.5 * N * np.log(Wt)
        return rel + scal + N * logdet.sum(axis=1) + norm

    def log_prob(self, theta):
        """Log posterior of walkers theta (W, ndim) or (ndim,); -inf outside the support."""
        th = np.atleast_2d(theta)
        off, M, sig, F = self.unpack(th)
        ref_diag = np.einsum("wii->wi", M[:, self.ref])
        ok = np.all(ref_diag > 0, axis=1) & np.all(np.isfinite(th), axis=1)
        det = np.linalg.det(M)
        ok &= np.all(det > 0, axis=1)
        if self.layout.free_field:
            ok &= F > 0
        out = np.full(th.shape[0], -np.inf)
        if ok.any():
            k = np.flatnonzero(ok)
            out[k] = (self.log_likelihood(off[k], M[k], sig[k], F[k])
                      + self.log_prior(off[k], M[k], sig[k], F[k]))
        out[~np.isfinite(out)] = -np.inf
        return out if np.ndim(theta) == 2 else float(out[0])

    def log_prob_naive(self, theta):
        """The same log posterior evaluated epoch by epoch (for tests and the benchmark).

        Every epoch's calibrated vectors are formed and the two terms summed over
        epochs, vectorised over walkers: the cost grows with the number of epochs.
        """
        th = np.atleast_2d(theta)
        off, M, sig, F = self.unpack(th)
        x, N = self._x, self.N
        ok = np.all(np.einsum("wii->wi", M[:, self.ref]) > 0, axis=1)
        ok &= np.all(np.linalg.det(M) > 0, axis=1)
        xr, u = self._u(x)
        H = self._H(off, M)
        g = np.einsum("wsab,nb->wnsa", H, u)          # (W, N, S, 3)
        s = sig / self.F0
        w = 1.0 / s**2
        Wt = w.sum(axis=1)
        gw = np.einsum("ws,wnsa->wna", w, g) / Wt[:, None, None]
        dev = np.sum((g - gw[:, :, None]) ** 2, axis=3)
        rel = -0.5 * np.einsum("n,ws,wns->w", self.epoch_weights, w, dev)
        gbar = np.einsum("s,wnsa->wna", self.a, g)
        f = (F / self.F0)[:, None] if self.free_field else self.f[None]
        xg = np.einsum("na,wna->wn", xr, gbar)
        if self.free_field:   # about the centre scaled by f (see log_likelihood)
            r = ((2.0 - f) * (np.sum(xr**2, axis=1)[None] - 1.0) - 2.0 * (f - 1.0)) / 2.0 + xg
        else:
            r = (np.sum(xr**2, axis=1)[None] - f**2 + 2.0 * xg) / (2 * f)
        sbar2_s = np.einsum("s,ws->w", self.a**2, s**2)
        scal = -0.5 * (r**2 @ self.epoch_weights) / sbar2_s - 0.5 * N * np.log(sbar2_s)
        if self.free_field:
            scal = scal - 2.0 * N * np.log(f[:, 0])
        _, logdet = np.linalg.slogdet(M)
        norm = -3.0 * N * np.log(s).sum(axis=1) - 1.5 * N * np.log(Wt)
        out = rel + scal + N * logdet.sum(axis=1) + norm + self.log_prior(off, M, sig, F)
        out = np.where(ok & np.isfinite(out), out, -np.inf)
        return out if np.ndim(theta) == 2 else float(out[0])

    # ----------------------------------------------------------------- per epoch
    def epoch_residuals(self, offsets, matrices, noise, field=None):
        """Standardised squared residual of every epoch (N,); see :func:`epoch_residuals`."""
        return epoch_residuals(self._x, self._F, self.free_field, offsets, matrices, noise, field)


def epoch_residuals(x, F, free_field, offsets, matrices, noise, field=None):
    """Standardised squared residual of every epoch (N,), ~chi2 with ``dof`` under the model.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        Raw readings.
    F : ndarray (N,)
        Total field per epoch (used unless the field is free and ``field`` given).
    free_field : bool
    offsets, matrices, noise : the calibration (S, 3), (S, 3, 3), (S,).
    field : float, optional

    Returns
    -------
    e2 : ndarray (N,)
    dof : int
    """
    b = np.einsum("sab,nsb->nsa", matrices, x - offsets[None])
    w = 1.0 / np.asarray(noise) ** 2
    bw = np.einsum("s,nsa->na", w, b) / w.sum()
    rel = np.einsum("s,ns->n", w, np.sum((b - bw[:, None]) ** 2, axis=2))
    F = F if (field is None or not free_field) else np.full(len(x), field)
    rad = (np.linalg.norm(bw, axis=1) - F) ** 2 * w.sum()
    return rel + rad, 3 * (x.shape[1] - 1) + 1
