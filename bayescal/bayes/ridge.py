"""Coordinates in which the array posterior's planar ridge is a straight line.

When the attitudes turn about one axis only (turntable, ship, car), the field's
component along that axis, beta, is the same at every epoch, and the data fix
only ``|B_h|^2 + beta^2 = F^2``: the calibrations

    b  ->  h P_a b + a (a . b + beta - beta0),   h = sqrt(F^2 - beta^2) / sqrt(F0^2 - beta0^2)

(``a`` the turning axis, ``P_a`` the projection across it) fit the data alike.
In the exact model's coordinates (:mod:`bayescal.bayes.exact`) this family is
a curve (``h`` is a square root of ``beta``), whose bend is hundreds of
posterior sds across it: no Gaussian fits it and emcee crawls along it.

:class:`RidgeModel` reparameterises the same posterior so that the family is
a straight line: (1) an internal frame turned so the axis is its z axis (the
reference's matrix ``U V``, U upper triangular, V the fixed rotation taking the
reference's raw plane normal to z); (2) beta (the reference's mean calibrated
z) in place of its z offset; (3) every sensor's x and y rows of the matrix and
offset divided by ``h`` (the reference's diagonal as ``log U_jj - log h``);
(4) the other sensors' z offsets as ``gamma_i``, their mean calibrated z minus
beta. Every step is an explicit bijection; ``log |det d theta / d theta'|``
is exact and analytic (the only non-triangular step, the reference's ``U V =
Q R`` back to the upper-triangular convention, has the Jacobian of two Cholesky
maps, ``prod U_jj^(4-j) / R_jj^(4-j)``). The density is the exact model's
(:meth:`log_prob` = ``exact.log_prob(to_exact(theta')) + log J``), so nothing
is approximated; only the ridge is straight, and a Laplace fit about its mode
(:func:`fit`) is a proposal that PSIS can check (:func:`importance`).

The exact model sampled on a planar turn is the planar field model of
:class:`~bayescal.bayes.exact.ExactModel` (``planar_normal``; chosen by
:func:`planar_normal`); its extra parameter, the field's axial component, is
kept in ridge coordinates as its difference from the calibrated mean. Off a
planar turn (the sphere's field model) the coordinates straighten the
scale-with-F ridge instead: every row and offset divided by ``h = F / F0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bayescal.bayes.sampler import _curvature_corrected, _grad, _hessian

__all__ = [
    "RidgeFit",
    "RidgeModel",
    "fit",
    "importance",
    "planar_normal",
    "plane_noise",
]

_IU = np.triu_indices(3)
_REF_DIAG = np.array([0, 3, 5])
_POW = np.array([4.0, 3.0, 2.0])     # Jacobian powers of the Cholesky maps (see module doc)


def _rotation_to_z(n):
    """The rotation V (3, 3) of least angle with ``V n = e_z`` (n a unit vector, n_z > -1)."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(n, z)
    c = float(n @ z)
    if np.linalg.norm(v) < 1e-15:
        return np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


class RidgeModel:
    """The exact posterior of :class:`~bayescal.bayes.exact.ExactModel` in ridge coordinates.

    Parameters
    ----------
    exact : ExactModel
    centre : ndarray (ndim,)
        Exact-model parameters near the posterior (sets beta0 and h's unit only).
    """

    def __init__(self, exact, centre):
        self.exact = exact
        self.S, self.ref, self.ndim = exact.S, exact.ref, exact.ndim
        self.layout = L = exact.layout
        self.free_field = exact.free_field
        x, w = exact._x, exact.epoch_weights
        w = w / w.sum()
        self.xbar = np.einsum("n,nsa->sa", w, x)                     # (S, 3) raw means
        d = x[:, self.ref] - self.xbar[self.ref]
        C = (d * w[:, None]).T @ d
        n = np.linalg.eigh(C)[1][:, 0]                               # least-variance direction
        n = n if n[2] >= 0 else -n
        self.V = _rotation_to_z(n)
        self.ybar_z = float(self.V[2] @ self.xbar[self.ref])
        self.others = [i for i in range(self.S) if i != self.ref]
        self.h0 = 1.0
        th0 = np.asarray(centre, float)[None]
        beta0 = self._internal_from_exact(th0)["beta"][0]
        F0 = th0[0, L.field] if self.free_field else exact.F0
        if not F0**2 > beta0**2:
            beta0 = 0.0
        self.beta0 = float(beta0)
        self.h0 = float(np.sqrt(F0**2 - beta0**2))
        # a planar turn straightens the axial ridge; otherwise the overall scale's ridge with F
        # (every row scaled by h = F / F0, as the one-sensor model's log F)
        self.axial = bool(exact.planar)
        self.rows = 2 if self.axial else 3
        self.n_scaled = (5 + 8 * (self.S - 1)) if self.axial else (6 + 12 * (self.S - 1))
        names = list(exact.names)
        r = self.ref
        if not self.axial:
            self.names = names
            return
        names[L.offset[r][0]], names[L.offset[r][1]] = f"c~[{r},x]/h", f"c~[{r},y]/h"
        names[L.offset[r][2]] = "mean calibrated z along the turning axis"
        for i in self.others:
            names[L.offset[i][0]], names[L.offset[i][1]] = f"c~[{i},x]/h", f"c~[{i},y]/h"
            names[L.offset[i][2]] = f"gamma[{i}] (mean z minus beta)"
        if exact.planar:
            names[-1] = "beta minus the calibrated mean z"
        self.names = names

    # ----------------------------------------------------------------- maps
    def _h(self, F, beta):
        """The scale h of the ridge: sqrt(F^2 - beta^2) / h0 (planar), F / F0 otherwise."""
        with np.errstate(all="ignore"):
            if self.axial:
                return np.sqrt(F**2 - beta**2) / self.h0
            return F / self.exact.F0

    def _field(self, th):
        return th[:, self.layout.field] if self.free_field else np.full(len(th), self.exact.F0)

    def _internal_from_exact(self, th):
        """Internal-frame quantities of exact-model parameters (W, ndim)."""
        ex, L = self.exact, self.layout
        _, M, _, _ = ex.unpack(th)
        c = np.stack([th[:, L.offset[i]] for i in range(self.S)], axis=1)     # M O, output frame
        R = M[:, self.ref]
        A = np.einsum("wba,wbc->wac", R, R)                                    # R^T R
        Ut = np.linalg.cholesky(self.V @ A @ self.V.T).transpose(0, 2, 1)      # upper, U^T U
        K = Ut @ self.V
        Q = K @ np.linalg.inv(R)                                               # K = Q R
        ct = np.einsum("wab,wsb->wsa", Q, c)
        Mt = np.einsum("wab,wsbc->wsac", Q, M)
        beta = Ut[:, 2, 2] * self.ybar_z - ct[:, self.ref, 2]
        return {"U": Ut, "ct": ct, "Mt": Mt, "beta": beta}

    def from_exact(self, theta):
        """Ridge coordinates (W, ndim) of exact-model parameters (inverse of :meth:`to_exact`)."""
        th = np.atleast_2d(np.asarray(theta, float))
        L, r = self.layout, self.ref
        q = self._internal_from_exact(th)
        U, ct, Mt, beta = q["U"], q["ct"], q["Mt"], q["beta"]
        F = self._field(th)
        h = self._h(F, beta)
        hz = 1.0 if self.axial else h
        out = th.copy()
        out[:, L.offset[r]] = np.column_stack([ct[:, r, 0] / h, ct[:, r, 1] / h,
                                               beta if self.axial else ct[:, r, 2] / h])
        out[:, L.matrix[r]] = np.column_stack([
            np.log(U[:, 0, 0] / h), U[:, 0, 1] / h, U[:, 0, 2] / h, np.log(U[:, 1, 1] / h),
            U[:, 1, 2] / h, np.log(U[:, 2, 2] / hz)])
        for i in self.others:
            m = Mt[:, i].copy()
            m[:, :self.rows] /= h[:, None, None]
            z = (Mt[:, i, 2] @ self.xbar[i] - beta - ct[:, i, 2]) if self.axial else ct[:, i, 2] / h
            out[:, L.offset[i]] = np.column_stack([ct[:, i, 0] / h, ct[:, i, 1] / h, z])
            out[:, L.matrix[i]] = m.reshape(-1, 9)
        if self.exact.planar:   # the field along the axis, relative to the calibrated mean
            out[:, -1] = th[:, -1] - beta
        return out if np.ndim(theta) == 2 else out[0]

    def to_exact(self, theta):
        """Exact-model parameters (W, ndim) and ``log |det d theta / d theta'|`` (W,).

        Rows outside the support (``beta^2 >= F^2``, non-finite) give NaN.
        """
        th = np.atleast_2d(np.asarray(theta, float))
        L, r, W = self.layout, self.ref, th.shape[0]
        F = self._field(th)
        beta = th[:, L.offset[r][2]]
        h = self._h(F, beta)
        with np.errstate(all="ignore"):
            logh = np.log(h)
            hz = 1.0 if self.axial else h
            p = th[:, L.matrix[r]]
            U = np.zeros((W, 3, 3))
            U[:, 0, 0] = np.exp(np.clip(p[:, 0] + logh, -50, 50))
            U[:, 0, 1], U[:, 0, 2] = p[:, 1] * h, p[:, 2] * h
            U[:, 1, 1] = np.exp(np.clip(p[:, 3] + logh, -50, 50))
            U[:, 1, 2] = p[:, 4] * h
            U[:, 2, 2] = np.exp(np.clip(p[:, 5] + (0.0 if self.axial else logh), -50, 50))
            ct = np.zeros((W, self.S, 3))
            Mt = np.zeros((W, self.S, 3, 3))
            ct[:, r, 0] = th[:, L.offset[r][0]] * h
            ct[:, r, 1] = th[:, L.offset[r][1]] * h
            ct[:, r, 2] = (U[:, 2, 2] * self.ybar_z - beta) if self.axial else beta * hz
            for i in self.others:
                m = th[:, L.matrix[i]].reshape(W, 3, 3).copy()
                m[:, :self.rows] *= h[:, None, None]
                Mt[:, i] = m
                o = th[:, L.offset[i]]
                ct[:, i, 0], ct[:, i, 1] = o[:, 0] * h, o[:, 1] * h
                ct[:, i, 2] = ((m[:, 2] @ self.xbar[i] - beta - o[:, 2]) if self.axial
                               else o[:, 2] * h)
            K = U @ self.V
            good = np.all(np.isfinite(K), axis=(1, 2)) & np.isfinite(h) & (h > 0)
            K[~good] = np.eye(3)
            Qm, R = np.linalg.qr(K)
            sgn = np.sign(np.einsum("wii->wi", R))
            sgn[sgn == 0] = 1.0
            R = R * sgn[:, :, None]                 # positive diagonal: K = (Q D)(D R)
            Qm = Qm * sgn[:, None, :]
            Mt[:, r] = K
            M = np.einsum("wba,wsbc->wsac", Qm, Mt)     # Q^T M~
            M[:, r] = np.triu(R)
            c = np.einsum("wba,wsb->wsa", Qm, ct)
            out = th.copy()
            for i in range(self.S):
                out[:, L.offset[i]] = c[:, i]
                if i == r:
                    e = M[:, i, _IU[0], _IU[1]].copy()
                    e[:, _REF_DIAG] = np.log(e[:, _REF_DIAG])
                    out[:, L.matrix[i]] = e
                else:
                    out[:, L.matrix[i]] = M[:, i].reshape(W, 9)
            if self.exact.planar:
                out[:, -1] = th[:, -1] + beta
            ud = np.log(np.einsum("wii->wi", U))
            rd = np.log(np.einsum("wii->wi", M[:, r]))
            logj = self.n_scaled * logh + (ud - rd) @ _POW
        out[~good] = np.nan
        logj = np.where(good, logj, np.nan)
        return out, logj

    # ----------------------------------------------------------------- density
    def log_prob(self, theta):
        """Log posterior in ridge coordinates (W,) or scalar; -inf outside the support."""
        th = np.atleast_2d(np.asarray(theta, float))
        ex, logj = self.to_exact(th)
        out = np.full(len(th), -np.inf)
        ok = np.all(np.isfinite(ex), axis=1) & np.isfinite(logj)
        if ok.any():
            with np.errstate(all="ignore"):
                v = self.exact.log_prob(ex[ok]) + logj[ok]
            out[ok] = np.where(np.isfinite(v), v, -np.inf)
        return out if np.ndim(theta) == 2 else float(out[0])


def _local_hessian(f, z, rounds=4):
    """Finite-difference Hessian at z, steps matched to the conditional sds (1/sqrt(-H_jj))."""
    h = np.full(len(z), 0.3)
    H = None
    for _ in range(rounds):
        H = _hessian(f, z, h)
        d = np.abs(np.diag(H))
        new = np.clip(0.3 / np.sqrt(np.maximum(d, 1e-300)), 1e-6, 3.0)
        new = np.where(np.isfinite(new), new, h)
        if np.allclose(new, h, rtol=0.3):
            break
        h = new
    return 0.5 * (H + H.T)


def _basis(H):
    """Whitening basis (columns) of a Hessian: ``|H|^-1/2`` on its eigenvectors."""
    w, v = np.linalg.eigh(-H)
    w = np.abs(w)
    w = np.maximum(w, 1e-10 * w.max())
    return v / np.sqrt(w)


def _ascend(f, z0, max_iter=30, tol=1e-2):
    """Gradient ascent of f in coordinates where its Hessian is about -I (so a Newton step).

    Trust-region steps; returns (z, f(z), converged): converged when the
    predicted gain of a further step is below ``tol``.
    """
    z = np.asarray(z0, float).copy()
    fz = f(z[None])[0]
    radius = 3.0
    step = np.full(len(z), 0.3)
    for _ in range(max_iter):
        g = _grad(f, z, step)
        if not np.all(np.isfinite(g)):
            return z, fz, False
        gain = 0.5 * float(g @ g)
        if gain < tol:
            return z, fz, True
        dz = g if np.linalg.norm(g) <= radius else g * (radius / np.linalg.norm(g))
        fn = f((z + dz)[None])[0]
        if np.isfinite(fn) and fn > fz:
            z, fz = z + dz, fn
            radius = min(radius * 2.0, 100.0)
        else:
            radius /= 4.0
            if radius < 1e-3:
                return z, fz, False
    return z, fz, False


def _polish(f, z0, gtol=0.05, max_iter=400, h=1e-3):
    """BFGS to the mode of f from z0, in coordinates whitened so its Hessian is about -I.

    :func:`_ascend` stops when one step's predicted gain is small, which on a curved
    posterior (the conditional direction density of a tilted turn) leaves it many sds
    short of the mode. Here the gradient is central differences of step ``h`` (whitened
    units, one vectorised call) and convergence is judged by its norm: in these
    coordinates ``|g|`` is about the distance to the mode in posterior sds. Returns
    ``(z, |g| at z)``; never a point below the start.
    """
    from scipy.optimize import minimize

    n = len(z0)
    E = np.eye(n) * h
    best = {"z": np.asarray(z0, float), "f": -np.inf, "g": np.inf}

    def fg(z):
        v = f(np.vstack([z[None], z + E, z - E]))
        if not np.isfinite(v[0]):
            return 1e300, np.zeros(n)
        g = (v[1:n + 1] - v[n + 1:]) / (2 * h)
        g = np.where(np.isfinite(g), g, 0.0)
        if v[0] > best["f"]:
            best.update(z=z.copy(), f=float(v[0]), g=float(np.linalg.norm(g)))
        return -v[0], -g

    with np.errstate(all="ignore"):
        fg(best["z"])
        if np.isfinite(best["f"]):
            minimize(fg, best["z"], jac=True, method="BFGS",
                     options={"gtol": gtol / np.sqrt(n), "maxiter": max_iter})
    return best["z"], best["g"]


@dataclass
class RidgeFit:
    """The Laplace fit of the ridge posterior, in whitened coordinates.

    Ridge coordinates are ``theta' = origin + z @ basis.T``; in z the Laplace
    fit is ``N(z_mode, cov_z)`` with ``cov_z`` near the identity (the
    parameters' scales differ by 10 orders of magnitude, so a covariance of
    theta' itself would not survive rounding).
    """

    ridge: RidgeModel
    origin: np.ndarray
    basis: np.ndarray
    z_mode: np.ndarray
    cov_z: np.ndarray
    grad_norm: float = float("nan")   # |gradient| at the mode, whitened units (~ sds to go)

    def theta(self, z):
        """Ridge coordinates of whitened points z (W, n)."""
        return self.origin + np.atleast_2d(z) @ self.basis.T

    def log_prob(self, z):
        """The ridge posterior at whitened points (W,) (the basis' Jacobian is constant)."""
        return self.ridge.log_prob(self.theta(z))

    def exact_mode(self):
        """The mode in the exact model's coordinates (ndim,)."""
        return self.ridge.to_exact(self.theta(self.z_mode[None]))[0][0]

    def z_of(self, theta):
        """Whitened coordinates of ridge coordinates theta' (W, n)."""
        return np.linalg.solve(self.basis, (np.atleast_2d(theta) - self.origin).T).T


def _whiten(C):
    w, v = np.linalg.eigh(0.5 * (C + C.T))
    w = np.maximum(w, 1e-12 * w.max())
    return v * np.sqrt(w)


def fit(ridge, start, cov, rounds=8, polish=3, gtol=0.05):
    """Mode and Laplace covariance of the ridge posterior, from an exact-model start.

    Parameters
    ----------
    ridge : RidgeModel
    start : ndarray (ndim,)
        Exact-model parameters near the posterior (e.g. the collapsed fit's centre).
    cov : ndarray (ndim, ndim)
        A covariance of the exact-model parameters there (e.g. of the collapsed
        approximation); mapped to ridge coordinates by the map's Jacobian, it
        whitens the problem for the first Newton steps.
    rounds : int
        Newton ascents, each in coordinates whitened by the previous Hessian.
    polish : int
        Then at most this many BFGS polishes (:func:`_polish`), each followed by a
        Hessian re-taken at its end, until a polish moves less than half a
        whitened unit; the fit's ``grad_norm`` is the gradient's norm at the mode.
    gtol : float
        The gradient norm (whitened units) the polish stops at.

    Returns
    -------
    RidgeFit
    """
    t0 = ridge.from_exact(start)
    n = len(t0)
    # Jacobian of the map exact -> ridge at the start, by central differences
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    hstep = np.maximum(1e-3 * sd, 1e-10 * np.maximum(np.abs(start), 1.0))
    pts = np.vstack([start + np.diag(hstep), start - np.diag(hstep)])
    tp = ridge.from_exact(pts)
    J = ((tp[:n] - tp[n:]) / (2 * hstep[:, None])).T
    sc = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", J, cov, J), 1e-300))
    Jn = J / sc[:, None]
    B = sc[:, None] * _whiten(Jn @ cov @ Jn.T)
    origin = t0
    for _ in range(rounds):
        rf = RidgeFit(ridge, origin, B, np.zeros(n), np.eye(n))
        B = B @ _basis(_local_hessian(rf.log_prob, np.zeros(n)))    # Hessian -I at origin
        rf = RidgeFit(ridge, origin, B, np.zeros(n), np.eye(n))
        z, _, done = _ascend(rf.log_prob, np.zeros(n))
        origin = rf.theta(z)[0]
        if done and np.linalg.norm(z) < 1.0:
            break
    g = np.inf
    for _ in range(polish):
        rf = RidgeFit(ridge, origin, B, np.zeros(n), np.eye(n))
        z, g = _polish(rf.log_prob, np.zeros(n), gtol=gtol)
        origin = rf.theta(z)[0]
        H = _local_hessian(RidgeFit(ridge, origin, B, np.zeros(n), np.eye(n)).log_prob,
                           np.zeros(n))
        if np.all(np.isfinite(H)):
            B = B @ _basis(H)
        if np.linalg.norm(z) < 0.5:
            break
    rf = RidgeFit(ridge, origin, B, np.zeros(n), np.eye(n), grad_norm=float(g))
    rf.cov_z = _curvature_corrected(rf.log_prob, np.zeros(n), np.eye(n))
    return rf


def planar_normal(x, ref, weights, max_corr=0.5):
    """The reference's raw plane normal when the attitudes turn about one axis, else None.

    On a turn about one axis (a turntable, a ship, a car) every sensor's raw
    readings lie in a plane; across it they vary by their own noise only, so the
    sensors' out-of-plane components are uncorrelated. Any tilt moves them
    together. Planar when the out-of-plane spread is small against the circle
    (< 10 %) and its correlation between the reference and every other sensor is
    below ``max_corr`` in magnitude (noise knows no sensor's calibration, so no
    noise estimate is needed).
    """
    w = np.asarray(weights, float)
    w = w / w.sum()
    proj = []
    n_ref = None
    for i in [ref] + [k for k in range(x.shape[1]) if k != ref]:
        d = x[:, i] - w @ x[:, i]
        ev, vec = np.linalg.eigh((d * w[:, None]).T @ d)
        if not ev[0] < 0.01 * (ev[1] + ev[2]):
            return None
        if n_ref is None:
            n_ref = vec[:, 0]
        proj.append(d @ vec[:, 0])
    p = np.array(proj)
    c = (p * w) @ p.T
    sd = np.sqrt(np.diag(c))
    corr = c[0, 1:] / (sd[0] * sd[1:])
    if len(corr) and not np.max(np.abs(corr)) < max_corr:
        return None
    return n_ref if n_ref[2] >= 0 else -n_ref


def plane_noise(x):
    """Each sensor's rms scatter across its readings' plane (S,): its noise on a planar turn."""
    out = []
    for i in range(x.shape[1]):
        d = x[:, i] - x[:, i].mean(axis=0)
        out.append(np.sqrt(max(np.linalg.eigvalsh(d.T @ d / len(d))[0], 0.0)))
    return np.array(out)


def importance(rf, n, rng, df=30.0, ess_min=0.0, n_max=None):
    """PSIS of Student-t draws about the ridge fit, against the exact posterior.

    Draws ``n`` at a time (up to ``n_max``) while k-hat is below its threshold
    and the importance ESS below ``ess_min``. Returns an ImportanceResult whose
    ``theta`` are exact-model parameters.
    """
    from bayescal.bayes.importance import ImportanceResult, khat_threshold, psis

    k = len(rf.z_mode)
    L = np.linalg.cholesky(rf.cov_z)
    n_max = n if n_max is None else max(n, int(n_max))
    zs, lqs = [], []
    while True:
        y = rng.standard_normal((n, k)) / np.sqrt(rng.chisquare(df, n) / df)[:, None]
        zs.append(rf.z_mode + y @ L.T)
        lqs.append(-0.5 * (df + k) * np.log1p(np.sum(y**2, axis=1) / df))
        z, lq = np.vstack(zs), np.concatenate(lqs)
        th, logj = rf.ridge.to_exact(rf.theta(z))
        lp_r = rf.log_prob(z)
        log_w, khat, ess = psis(np.where(np.isfinite(lp_r), lp_r - lq, -np.inf))
        good = np.isfinite(lp_r)
        # the exact model's own density at the draws (for the result's log_prob)
        lp = np.where(good, lp_r - np.where(np.isfinite(logj), logj, 0.0), -np.inf)
        th = np.where(good[:, None], th, np.nan)
        res = ImportanceResult(th, lp, lq, log_w, khat, khat_threshold(len(z)), ess, 0)
        if not res.ok or ess >= ess_min or len(z) + n > n_max:
            return res, z
