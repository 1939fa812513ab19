"""Credible bands of calibrated fields, |B| and the tensor as quadratic forms in the reading.

Each posterior draw ``d`` is one calibration, ``b_s = M_s (x_s - O_s)``. Written
with the augmented reading ``z_s = [x_s, 1]`` and ``A_s = [M_s, -M_s O_s]``
(3 x 4), ``b_s = A_s z_s`` is linear in ``A_s``, and so is every tensor element
``g_j = sum_s W_js . b_s`` (``W`` the tensor operator, (6, S, 3)). Over the
draws, the mean of such a linear functional is ``z . mean(v)`` and its variance
is the quadratic form ``z^T Cov(v) z``: the draws' first and second moments are
computed once (:func:`band_model`) and each epoch costs a few hundred flops,
whatever the number of draws (:meth:`BandModel.evaluate`).

The band is ``mean +- z_q sd``, ``sd^2`` the calibration variance plus the
sensors' noise variance (white, per epoch). That is Gaussian: exact for the
noise, and for the calibration a mixture over the sampled noise levels and
field of the exactly Gaussian conditional posterior (method.md), close to
Gaussian. :func:`check_band` tests it every time it is used: at a few epochs
it computes the draw-by-draw band (every draw applied, noise sampled,
quantiles) and returns the largest difference in units of its Monte Carlo
standard error. ``|B|`` is linearised about the mean field (its curvature term,
``sd^2 / (2 |B|)``, is checked by the same test).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from bayescal.calib.tensor import six_elements

__all__ = ["BandCheck", "BandModel", "band_model", "check_band", "draw_by_draw"]


@dataclass
class BandModel:
    """First and second moments of the posterior draws, for bands at any epoch.

    Attributes
    ----------
    names : list of str
        Sensor order.
    mean_A : ndarray (S, 3, 4)
        Mean over draws of ``A_s = [M_s, -M_s O_s]``.
    cov_A : ndarray (S, 3, 3, 4, 4)
        ``cov_A[s, a, c]``: covariance over draws of rows ``a`` and ``c`` of ``A_s``.
    point_M, point_O : ndarray (S, 3, 3), (S, 3)
        The point calibration (posterior means), for the point columns.
    noise : ndarray (S,)
        Noise sd per sensor (nT, posterior mean).
    W : ndarray (6, 3S) or None
        The six tensor elements as rows of a map of the stacked fields.
    mean_V : ndarray (6, 4S) or None
        Mean over draws of ``V_j``: element ``j`` is ``V_j . z`` (z stacked).
    cov_V : ndarray (6, 4S, 4S) or None
    noise_sd_G : ndarray (6,) or None
        Noise part of each tensor element (nT/m).
    level : float
        Credible level in percent.
    draws : int
        Number of draws (0: no posterior, the band is the noise part alone).
    method : str or None
        The tensor operator's method.
    """

    names: list
    mean_A: np.ndarray
    cov_A: np.ndarray
    point_M: np.ndarray
    point_O: np.ndarray
    noise: np.ndarray
    W: np.ndarray | None
    mean_V: np.ndarray | None
    cov_V: np.ndarray | None
    noise_sd_G: np.ndarray | None
    level: float
    draws: int
    method: str | None = None
    factor_G: np.ndarray | None = None     # square roots of cov_V (from the draws)
    cache: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def z(self):
        """The standard normal quantile of the band's upper edge."""
        return _upper_quantile(self.level)

    def evaluate(self, readings, tensor=True, extra_var=None):
        """Point values, bands and sd parts of one block of raw readings.

        Parameters
        ----------
        readings : ndarray (n, S, 3)
        tensor : bool
            Also the tensor (needs ``W``).
        extra_var : ndarray (n, S, 3) or None
            A further variance of each reading, independent per axis and of the
            draws (the uncertainty of correction terms already subtracted from
            ``readings``): taken through the point matrix into the calibration
            part of every band (``M diag(v) M^T``).

        Returns
        -------
        dict of str to ndarray
            ``fields`` (n, S, 3) point-calibrated; ``field_lo``, ``field_hi``
            (n, S, 3); ``F``, ``F_lo``, ``F_hi`` (n, S) the magnitude |B| and its
            band; with the tensor, ``G`` (n, 6) from the point calibration,
            ``G_lo``, ``G_hi``, ``G_cal_sd`` (n, 6).
        """
        x = np.asarray(readings, float)
        n, S, _ = x.shape
        fields = np.empty((n, S, 3))
        for s in range(S):
            fields[:, s] = (x[:, s] - self.point_O[s]) @ self.point_M[s].T
        # the bands in the layout (S, ., n): every product below is of contiguous rows
        xt = np.ascontiguousarray(x.transpose(1, 2, 0))               # (S, 3, n)
        mb = self.mean_A[:, :, :3] @ xt + self.mean_A[:, :, 3:]       # draws' mean field
        # z^T C z, z = [x, 1], over the 10 distinct products z_k z_l, for the 6 distinct (a, c)
        k4, l4, a3, c3, Cr, nMMt, _ = self._constants()
        zz = np.empty((S, 10, n))
        for r, (k, l) in enumerate(zip(k4, l4, strict=True)):
            if l == 3:
                zz[:, r] = 1.0 if k == 3 else xt[:, k]
            else:
                np.multiply(xt[:, k], xt[:, l], out=zz[:, r])
        c6 = Cr @ zz + nMMt                                            # (S, 6, n) + noise
        if extra_var is not None:
            vt = np.ascontiguousarray(np.asarray(extra_var, float).transpose(1, 2, 0))
            c6 += self._mm() @ vt                                      # (S, 6, 3) @ (S, 3, n)
        zq = self.z
        sd_f = np.sqrt(np.maximum(c6[:, [0, 3, 5]], 0.0))             # (a, a) in triu order
        T3 = (2, 0, 1)                                                 # (S, 3, n) -> (n, S, 3)
        out = {"fields": fields, "field_lo": (mb - zq * sd_f).transpose(T3),
               "field_hi": (mb + zq * sd_f).transpose(T3)}
        F = np.sqrt(np.einsum("nsa,nsa->ns", fields, fields))
        mF = np.sqrt(np.einsum("san,san->sn", mb, mb))
        u = mb / np.where(mF > 0, mF, 1.0)[:, None]
        var_F = sum((1.0 if a == c else 2.0) * u[:, a] * u[:, c] * c6[:, k]
                    for k, (a, c) in enumerate(zip(a3, c3, strict=True)))
        sd_F = np.sqrt(np.maximum(var_F, 0.0))
        out.update(F=F, F_lo=(mF - zq * sd_F).T, F_hi=(mF + zq * sd_F).T)
        if tensor and self.W is not None:
            y = np.empty((n, 3 * S + 1))                               # [x, 1]
            y[:, :-1] = x.reshape(n, 3 * S)
            y[:, -1] = 1.0
            G = fields.reshape(n, 3 * S) @ self.W.T
            mG = y @ self._constants()[6]
            var_G = self._var_G(y)
            if extra_var is not None:
                var_G = var_G + np.asarray(extra_var, float).reshape(n, 3 * S) @ self._wm2()
            cal_sd = np.sqrt(np.maximum(var_G, 0.0))
            sd = np.sqrt(var_G + self.noise_sd_G[None] ** 2)
            out.update(G=G, G_lo=mG - zq * sd, G_hi=mG + zq * sd,
                       G_cal_sd=cal_sd if self.draws else None)
        return out

    def _constants(self):
        """Index sets and the moments rearranged for :meth:`evaluate` (made once)."""
        if self.cache is None:
            S = len(self.names)
            k4, l4 = np.triu_indices(4)
            w4 = np.where(k4 == l4, 1.0, 2.0)
            a3, c3 = np.triu_indices(3)
            C = self.cov_A[:, a3, c3]                                  # (S, 6, 4, 4)
            Cr = 0.5 * (C + C.transpose(0, 1, 3, 2))[:, :, k4, l4] * w4  # (S, 6, 10)
            MMt = np.einsum("sab,scb->sac", self.point_M, self.point_M)  # noise of M e
            nMMt = ((self.noise**2)[:, None, None] * MMt)[:, a3, c3][:, :, None]
            mV = None
            if self.mean_V is not None:                               # over y = [x, 1]
                xs = [4 * s + a for s in range(S) for a in range(3)]
                ones = [4 * s + 3 for s in range(S)]
                mV = np.concatenate([self.mean_V[:, xs], self.mean_V[:, ones].sum(axis=1,
                                     keepdims=True)], axis=1).T      # (3S + 1, 6)
            self.cache = (k4, l4, a3, c3, Cr, nMMt, mV)
        return self.cache

    def _mm(self):
        """``M[a, b] M[c, b]`` per sensor over the distinct ``(a, c)``: (S, 6, 3)."""
        a3, c3 = np.triu_indices(3)
        return self.point_M[:, a3, :] * self.point_M[:, c3, :]

    def _wm2(self):
        """``(W_j M_s)[b]^2``: the tensor's variance per unit variance of each reading, (3S, 6)."""
        S = len(self.names)
        WM = np.einsum("jsa,sab->jsb", self.W.reshape(6, S, 3), self.point_M)
        return (WM**2).reshape(6, 3 * S).T

    def _var_G(self, y):
        """Calibration variance of the six tensor elements at ``y = [x, 1]`` (n, 3S + 1).

        With :attr:`factor_G` (from the draws), ``|R_j y|^2``: one product of
        (n, 3S + 1) by (3S + 1, 6 (3S + 1)), squared, summed by another; else the
        quadratic form over the distinct products of ``z``.
        """
        n = len(y)
        L = self.factor_G
        if L is None:
            S = len(self.names)
            zf = np.concatenate([y[:, :-1].reshape(n, S, 3), np.ones((n, S, 1))], axis=2)
            zf = zf.reshape(n, 4 * S)
            kk, ll = np.triu_indices(4 * S)
            Vr = self.cov_V[:, kk, ll] * np.where(kk == ll, 1.0, 2.0)  # (6, K)
            return (zf[:, kk] * zf[:, ll]) @ Vr.T
        k = L.shape[0]
        P = y @ L.reshape(k, 6 * k)
        P *= P
        return P @ np.repeat(np.eye(6), k, axis=0)                    # sum over each j's k


def _factor(V, S):
    """Square roots of the tensor elements' covariances over the draws, from the draws.

    ``V`` (D, 6, 4S): element ``j`` of draw ``d`` is ``V[d, j] . z``, ``z = [x_1, 1,
    ..., x_S, 1]``. In the coordinates ``y = [x (3S), 1]`` (the S ones merged) the
    centred draws are factored ``Q R`` (Householder: backward stable, so
    ``|R y|`` keeps the accuracy of the draws themselves where the quadratic form
    would lose it to cancellation between large terms).

    Returns
    -------
    ndarray (3S + 1, 6, 3S + 1)
        ``L[:, j, :] = R_j^T / sqrt(D - 1)``: ``Var_j(y) = |y L_j|^2``.
    """
    D = V.shape[0]
    k = 3 * S + 1
    xs = [4 * s + a for s in range(S) for a in range(3)]
    ones = [4 * s + 3 for s in range(S)]
    Y = np.concatenate([V[:, :, xs], V[:, :, ones].sum(axis=2, keepdims=True)], axis=2)
    Y = Y - Y.mean(axis=0)
    out = np.zeros((k, 6, k))
    for j in range(6):
        R = np.linalg.qr(Y[:, j, :], mode="r")                       # (min(D, k), k)
        out[:, j, :R.shape[0]] = R.T / np.sqrt(max(D - 1, 1))
    return out


@functools.lru_cache(maxsize=16)
def _upper_quantile(level):
    return float(stats.norm.ppf(0.5 + level / 200.0))


def _augmented(offsets, matrices):
    """``A = [M, -M O]`` per draw and sensor: (D, S, 3, 4)."""
    MO = np.einsum("dsab,dsb->dsa", matrices, offsets)
    return np.concatenate([matrices, -MO[..., None]], axis=3)


def band_model(cal, draws=None, n_draws=None, seed=0, level=90.0, operator=None):
    """The moments of the posterior draws that every epoch's band needs.

    Parameters
    ----------
    cal : Calibration
        Point calibration (posterior means), sensor order and noise.
    draws : Draws or None
        Posterior draws (``offset_nT``, ``matrix``, optionally ``noise_nT``);
        None or not ``sampled``: the band is the noise part alone.
    n_draws : int or None
        At most this many draws (chosen with ``seed``); None: all of them.
    seed : int
    level : float
        Credible level in percent.
    operator : TensorOperator or None
        The tensor operator; None: no tensor.

    Returns
    -------
    BandModel
    """
    names = list(cal.names)
    S = len(names)
    noise = np.asarray(cal.noise, float)
    sampled = draws is not None and draws.sampled and draws.has("offset_nT")
    if sampled and draws.has("noise_nT"):
        noise = draws["noise_nT"].mean(axis=0)
    noise = np.where(np.isfinite(noise), noise, 0.0)
    if sampled:
        idx = np.arange(draws.n) if n_draws is None else draws.subsample(n_draws, seed)
        A = _augmented(draws["offset_nT"][idx], draws["matrix"][idx])    # (D, S, 3, 4)
        D = len(idx)
    else:
        A = _augmented(cal.offsets[None], cal.matrices[None])
        D = 0
    mean_A = A.mean(axis=0)
    dA = A - mean_A[None]
    ddof = 1 if D > 1 else 0
    cov_A = (np.einsum("dsak,dscl->sackl", dA, dA) / max(len(A) - ddof, 1)
             if D else np.zeros((S, 3, 3, 4, 4)))
    W = mean_V = cov_V = noise_sd = factor = None
    method = None
    if operator is not None:
        W = six_elements(operator.matrix.T).T                             # (6, 3S)
        Ws = W.reshape(6, S, 3)
        V = np.einsum("jsa,dsak->djsk", Ws, A).reshape(len(A), 6, 4 * S)
        mean_V = V.mean(axis=0)
        dV = V - mean_V[None]
        cov_V = (np.einsum("djk,djl->jkl", dV, dV) / max(len(A) - ddof, 1)
                 if D else np.zeros((6, 4 * S, 4 * S)))
        noise_sd = operator.noise_sd(noise)
        method = operator.method
        factor = _factor(V, S) if D > 1 else None
    return BandModel(names=names, mean_A=mean_A, cov_A=cov_A,
                     point_M=np.asarray(cal.matrices, float),
                     point_O=np.asarray(cal.offsets, float), noise=noise, W=W,
                     mean_V=mean_V, cov_V=cov_V, noise_sd_G=noise_sd, level=float(level),
                     draws=D, method=method, factor_G=factor)


def draw_by_draw(offsets, matrices, noise, readings, W=None, level=90.0, n_noise=1, seed=0):
    """The band by brute force: every draw applied to every epoch, noise sampled, quantiles.

    Parameters
    ----------
    offsets, matrices : ndarray (D, S, 3), (D, S, 3, 3)
    noise : ndarray (S,)
    readings : ndarray (n, S, 3)
    W : ndarray (6, 3S) or None
        Tensor rows; None: fields and |B| only.
    level : float
    n_noise : int
        Noise samples per draw.
    seed : int

    Returns
    -------
    dict of str to (lo, hi)
        ``field`` (n, S, 3), ``F`` (n, S) and, with ``W``, ``G`` (n, 6).
    """
    rng = np.random.default_rng(seed)
    x = np.asarray(readings, float)
    q = (1.0 - level / 100.0) / 2.0
    b = np.einsum("dsab,dnsb->dnsa", matrices, x[None] - offsets[:, None])   # (D, n, S, 3)
    b = np.repeat(b, n_noise, axis=0)
    Mr = np.repeat(matrices, n_noise, axis=0)
    e = rng.standard_normal(b.shape) * np.asarray(noise, float)[None, None, :, None]
    bt = b + np.einsum("dsab,dnsb->dnsa", Mr, e)
    out = {"field": tuple(np.quantile(bt, [q, 1 - q], axis=0)),
           "F": tuple(np.quantile(np.linalg.norm(bt, axis=3), [q, 1 - q], axis=0))}
    if W is not None:
        # the tensor's noise is that of the raw readings through the point operator, as
        # TensorOperator.noise_sd has it (the matrices are within ppm of the identity)
        g = b.reshape(*b.shape[:2], -1) @ W.T
        eg = (e.reshape(*e.shape[:2], -1)) @ W.T
        out["G"] = tuple(np.quantile(g + eg, [q, 1 - q], axis=0))
    return out


@dataclass
class BandCheck:
    """How far the Gaussian bands are from the draw-by-draw ones, at a few epochs.

    Attributes
    ----------
    worst : float
        Largest |difference| of a band edge in units of its Monte Carlo standard error.
    epochs : int
        Epochs checked.
    samples : int
        Draw-by-draw samples per epoch.
    """

    worst: float
    epochs: int
    samples: int

    @property
    def ok(self):
        """True when every edge agrees within 5 Monte Carlo standard errors."""
        return bool(self.worst <= 5.0)


def _edge_se(width_sd, level, n):
    """Monte Carlo sd of an empirical quantile at the band's edge (Gaussian density)."""
    q = (1.0 - level / 100.0) / 2.0
    zq = stats.norm.ppf(q)
    return width_sd * np.sqrt(q * (1 - q) / n) / stats.norm.pdf(zq)


def check_band(model, draws, readings, n_draws=None, seed=0, n_noise=4, max_draws=None):
    """Compare :meth:`BandModel.evaluate` with :func:`draw_by_draw` at the given epochs.

    Parameters
    ----------
    model : BandModel
    draws : Draws
        The draws the model was built from (the same subsample is taken).
    readings : ndarray (k, S, 3)
        A few epochs (a handful per chunk is enough).
    n_draws, seed : as given to :func:`band_model`.
    n_noise : int
        Noise samples per draw in the brute-force band.
    max_draws : int or None
        Use at most this many of those draws (seeded) in the brute-force band.

    Returns
    -------
    BandCheck
        ``worst`` is 0 for a model without draws (nothing to check: the noise band is exact).
    """
    x = np.asarray(readings, float)
    if not model.draws or draws is None:
        return BandCheck(0.0, len(x), 0)
    idx = np.arange(draws.n) if n_draws is None else draws.subsample(n_draws, seed)
    if max_draws is not None and len(idx) > max_draws:
        idx = np.sort(np.random.default_rng(seed + 7).choice(idx, max_draws, replace=False))
    O, M = draws["offset_nT"][idx], draws["matrix"][idx]
    ev = model.evaluate(x, tensor=model.W is not None)
    ref = draw_by_draw(O, M, model.noise, x, model.W, model.level, n_noise, seed + 1)
    n = len(idx) * n_noise
    worst = 0.0
    pairs = [("field", "field_lo", "field_hi"), ("F", "F_lo", "F_hi")]
    if model.W is not None:
        pairs.append(("G", "G_lo", "G_hi"))
    for key, lo_k, hi_k in pairs:
        lo, hi = ev[lo_k], ev[hi_k]
        sd = (hi - lo) / (2 * model.z)
        se = np.maximum(_edge_se(sd, model.level, n), 1e-12)
        for mine, theirs in ((lo, ref[key][0]), (hi, ref[key][1])):
            worst = max(worst, float(np.max(np.abs(mine - theirs) / se)))
    return BandCheck(worst, len(x), n)

