"""A field-direction density learnt from the data: the profiled angular central Gaussian.

The exact array likelihood (:mod:`bayescal.bayes.exact`) integrates each epoch's
field over its sphere. With a *uniform* direction density the Jacobian
``N sum_i log det M_i`` rewards a calibration that stretches the observed cap of
directions over more of the sphere, and on a partial turn only the radial term
resists (precision ~ 1/noise^2), so the fit is biased by ~noise^2 along the weakly
determined directions, by more posterior sds the more epochs (method.md section 12).

Here the directions ``n_k = bbar_k / |bbar_k|`` of the epochs' noise-weighted mean
fields instead have the angular central Gaussian density

    p(n | L) = |L|^(-1/2) (n^T L^-1 n)^(-3/2) / 4 pi,      det L = 1,

with L (5 free parameters) at its maximum for the calibration evaluated
(profiled; Tyler's fixed point). The family is closed under linear maps
(``A m / |A m|`` with ``m ~ ACG(L)`` is ``ACG(A L A^T)``), so a change of the
matrices moves L along with the directions and the direction part carries no
information about the matrices, which are determined by the radial and relative
terms alone: how the user turned the array says nothing about the sensors. For
the L of a calibration the fixed point starts from the centre's L carried by the
calibration's linear map, ``A L_c A^T``, and needs a few iterations only.

The per-epoch sum makes the cost grow with N (``u_k`` are kept), so the density
is used only where the calibrated directions cover less than
:data:`COVERAGE_FULL` of the sphere (there the uniform density is right).
"""

from __future__ import annotations

import numpy as np

from bayescal.bayes.biascheck import calibrated_directions
from bayescal.calib.coverage import coverage_fraction

__all__ = ["COVERAGE_FULL", "ACGDirections", "ConditionalDirections", "acg_profile",
           "calibrated_directions", "direction_density", "partial_coverage"]

#: Field-direction coverage (fraction of the sphere's cells) at or above which the uniform
#: direction density is kept (the same gate as the bias check's).
COVERAGE_FULL = 0.9
#: Fixed-point iterations from the carried warm start (the profile's error is second
#: order in L's and is checked against a converged fit in the tests).
WARM_ITERS = 4
#: Walker-epoch products per block (bounds memory).
BLOCK = 2_000_000


def _normalised(L):
    """L scaled to determinant 1 (W, 3, 3)."""
    return L / np.cbrt(np.linalg.det(L))[:, None, None]


def acg_profile(v, weights, L0=None, iters=200, tol=1e-12):
    """Profile log density of vectors' directions under the ACG (Tyler's fixed point).

    Parameters
    ----------
    v : ndarray (W, N, 3)
        Vectors (any length; only their directions matter), per walker.
    weights : ndarray (N,)
        Epoch weights.
    L0 : ndarray (W, 3, 3), optional
        Start of the fixed point (the identity by default).
    iters : int
        Most iterations.
    tol : float
        Stop when no entry of L moves more than this.

    Returns
    -------
    logp : ndarray (W,)
        ``sum_k w_k log p(n_k | L)`` at the profiled L, less ``log 1/4 pi`` per epoch
        (zero for a uniform density).
    L : ndarray (W, 3, 3)
    """
    v = np.asarray(v, float)
    w = np.asarray(weights, float)
    n2 = np.sum(v * v, axis=2)
    L = (np.broadcast_to(np.eye(3), (v.shape[0], 3, 3)).copy() if L0 is None
         else _normalised(np.asarray(L0, float)))
    for _ in range(iters):
        q = np.sum((v @ np.linalg.inv(L)) * v, axis=2) / n2
        vs = v * (w / (q * n2))[:, :, None]
        Ln = _normalised(3.0 * (np.swapaxes(vs, 1, 2) @ v) / w.sum())
        done = np.max(np.abs(Ln - L)) < tol
        L = Ln
        if done:
            break
    q = np.sum((v @ np.linalg.inv(L)) * v, axis=2) / n2
    return -1.5 * (np.log(q) @ w), L


def partial_coverage(directions, full=COVERAGE_FULL):
    """Whether unit directions (N, 3) cover less than ``full`` of the sphere's cells."""
    d = np.asarray(directions, float)
    return coverage_fraction(d[np.all(np.isfinite(d), axis=1)]) < full


def direction_density(direction, x, offsets, matrices, noise):
    """The density an engine run uses: ``auto`` is conditional on partial coverage.

    The coverage is that of the calibration's field directions over at most 20,000
    evenly spread epochs (the cells need no more); any other value is returned as is.
    """
    if direction != "auto":
        return direction
    ev = slice(None, None, max(1, len(x) // 20000))
    return ("conditional" if partial_coverage(calibrated_directions(x[ev], offsets, matrices,
                                                                    noise))
            else "uniform")


class ACGDirections:
    """The profiled ACG direction term of an :class:`~bayescal.bayes.exact.ExactModel`.

    Parameters
    ----------
    u : ndarray (N, d)
        Centre-calibrated epoch vectors; the mean field is ``bbar_k / F0 = (J + G) u_k``.
    weights : ndarray (N,)
        Epoch weights.
    """

    def __init__(self, u, weights):
        self.u = np.asarray(u, float)
        self.w = np.asarray(weights, float)
        _, self.Lc = acg_profile(self.u[None, :, :3], self.w)

    def log_density(self, G):
        """Profile log density of the epochs' mean-field directions, per walker (W,).

        ``G`` (W, 3, d) maps the centre-calibrated epoch vectors to the mean field
        less the reference's centre-calibrated field (``bbar / F0 = xh_ref + G u``).
        """
        G = np.asarray(G, float)
        Wn, N = G.shape[0], len(self.u)
        out = np.empty(Wn)
        step = max(1, BLOCK // max(N, 1))
        for b0 in range(0, Wn, step):
            g = G[b0:b0 + step].copy()
            g[:, :, :3] += np.eye(3)
            v = self.u @ np.swapaxes(g, 1, 2)     # (W, N, 3)
            A = g[:, :, :3]
            L0 = A @ self.Lc @ np.swapaxes(A, 1, 2)
            out[b0:b0 + step] = acg_profile(v, self.w, L0=L0, iters=WARM_ITERS, tol=0.0)[0]
        return out



class ConditionalDirections:
    """The direction part dropped with its Jacobian: the likelihood given the epochs' directions.

    With a direction density free to take any shape, its profile is the likelihood of
    the data *given* the directions of a fixed statistic of each epoch, here the mean
    ``v_k`` of the sensors' anchor-calibrated readings ``Ma_i (x_ik - Oa_i) / F0``: the
    uniform model's log likelihood less ``sum_k w_k log J_k``, ``J_k`` the Jacobian of
    the map from the direction of ``v_k`` to the direction of the field the calibration
    gives it, ``f_k = K^-1 (v_k - d)`` (``K = mean_i Ma_i M_i^-1``,
    ``d = mean_i Ma_i (O_i - Oa_i) / F0``; affine, so on the sphere through ``v_k``)::

        J_k = |v_k|^2 (|v_k| - vhat_k . d) / (det K |f_k|^3).

    Parameters
    ----------
    x : ndarray (N, S, 3)
        Raw readings, nT.
    anchor : (ndarray (S, 3), ndarray (S, 3, 3))
        Offsets and matrices of the anchor calibration (fixed data, not a parameter).
    F0 : float
        Field scale (nT).
    weights : ndarray (N,)
    """

    def __init__(self, x, anchor, F0, weights):
        self.Oa = np.asarray(anchor[0], float)
        self.Ma = np.asarray(anchor[1], float)
        self.F0 = float(F0)
        xa = np.einsum("sab,nsb->nsa", self.Ma, np.asarray(x, float) - self.Oa[None]) / F0
        self.v = xa.mean(axis=1)
        self.vn = np.linalg.norm(self.v, axis=1)
        self.w = np.asarray(weights, float)
        # per-epoch monomials: |K^-1 (v - d)|^2 and vhat . d are then one matrix product
        # per walker block (the quadratic form's coefficients times these)
        iu = np.triu_indices(3)
        self._iu, self._mult = iu, np.where(iu[0] == iu[1], 1.0, 2.0)
        self._quad = np.hstack([self.v[:, iu[0]] * self.v[:, iu[1]], self.v,
                                np.ones((len(self.v), 1))])           # (N, 10)
        self._vhat = self.v / self.vn[:, None]

    def maps(self, off, M):
        """``K`` (W, 3, 3) and ``d`` (W, 3) of calibrations (W, S, 3), (W, S, 3, 3)."""
        K = np.mean(self.Ma[None] @ np.linalg.inv(M), axis=1)
        d = np.einsum("sab,wsb->wa", self.Ma, off - self.Oa[None]) / (len(self.Oa) * self.F0)
        return K, d

    def log_density(self, off, M):
        """``-sum_k w_k log J_k`` per walker (W,), up to a constant.

        ``|f_k|^2 = (v_k - d)^T P (v_k - d)`` with ``P = K^-T K^-1`` is expanded in the
        epochs' monomials (``v v^T``, ``v``, 1), so each walker's per-epoch terms come
        from two matrix products (agrees with the direct form to rounding: the tests).
        """
        K, d = self.maps(off, M)
        Wn, N = K.shape[0], len(self.v)
        Ki = np.linalg.inv(K)
        P = np.swapaxes(Ki, 1, 2) @ Ki                                  # (W, 3, 3)
        Pd = np.einsum("wab,wb->wa", P, d)
        coef = np.hstack([P[:, self._iu[0], self._iu[1]] * self._mult, -2.0 * Pd,
                          np.einsum("wa,wa->w", d, Pd)[:, None]])       # (W, 10)
        _, ld = np.linalg.slogdet(K)
        out = np.empty(Wn)
        step = max(1, BLOCK // max(N, 1))
        for b0 in range(0, Wn, step):
            sl = slice(b0, b0 + step)
            q = coef[sl] @ self._quad.T                                 # |f_k|^2 (W, N)
            lin = self.vn[None] - d[sl] @ self._vhat.T                  # |v_k| - vhat_k . d
            with np.errstate(all="ignore"):
                logj = np.log(lin) - 1.5 * np.log(q)
            out[sl] = ld[sl] * self.w.sum() - logj @ self.w
        return out


def whitened_mode(log_prob, th0, C, rounds=2):
    """The mode of a density near ``th0``, by BFGS in coordinates whitened by ``C``.

    Used to compare the modes that different direction densities give
    (``scripts/direction_bias.py`` and the tests): the gradient is central
    differences of step 1e-4 whitened sds, one vectorised call per gradient.

    Parameters
    ----------
    log_prob : callable
        ``log_prob(thetas (k, D)) -> (k,)``.
    th0 : ndarray (D,)
        The start (e.g. the truth).
    C : ndarray (D, D)
        A covariance whose Cholesky factor whitens the problem (the Laplace one at ``th0``).
    rounds : int
        BFGS restarts from the last point.

    Returns
    -------
    ndarray (D,)
    """
    from scipy.optimize import minimize

    D = len(th0)
    Lc = np.linalg.cholesky(C)
    e = np.eye(D) * 1e-4

    def fg(z):
        v = -log_prob(th0 + np.vstack([z + e, z - e, z[None]]) @ Lc.T)
        return v[-1], (v[:D] - v[D:2 * D]) / 2e-4

    z = np.zeros(D)
    for _ in range(rounds):
        z = minimize(fg, z, jac=True, method="BFGS", options={"gtol": 1e-4}).x
    return th0 + Lc @ z
