"""The exact log posterior of every free parameter of the array, from moments of the data.

Model (method.md section 7). Epoch k has one field vector B_k of magnitude F_k
(``F_ref``, or the sampled site field F) and uniformly distributed direction;
sensor i reports ``b_ik = M_i (x_ik - O_i) = B_k + e_ik``, ``e_ik ~ N(0, s_i^2 I)``.
With ``w_i = 1 / s_i^2``, ``W = sum_i w_i`` and the noise-weighted mean
``bbar_k = sum_i w_i b_ik / W``, integrating B_k over its sphere leaves per epoch

- the *relative* term ``-1/2 sum_i w_i |b_ik - bbar_k|^2``, with the normaliser
  ``-3 sum_i log s_i - 3/2 log W`` of the 3(S - 1) deviations;
- the *scalar* term: the statistic ``r_k = (|bbar_k|^2 - F_k^2) / 2 F_k`` is
  ``N(0, 1/W)`` (it equals the radial residual ``|bbar_k| - F_k`` to a
  relative ``r_k / 2 F_k``, ~1e-5; the model is defined by this statistic),
  plus ``-2 log F`` for the density of the field's direction on its sphere
  when F is sampled;
- the Jacobian ``sum_i log det M_i`` of the map from readings to fields.

Nothing is linearised in the parameters. The moments are taken about a centre
calibration (Mc_i, Oc_i) only for numerical accuracy: with the centre-calibrated
epoch vectors ``u_k = [xh_ref,k, xh_ik - xh_ref,k (i != ref), 1]`` (d = 3S + 1,
``xh_ik = Mc_i (x_ik - Oc_i) / F0``) every sensor's field is *exactly*
``b_ik / F0 = xh_ref,k + H_i u_k`` with H_i an affine function of (M_i, O_i),
so ``bbar_k / F0 = xh_ref,k + G u_k`` with ``G = sum_i w_i H_i / W`` and

    2 f_k r_k = (|xh_ref,k|^2 - f_k^2) + u_k^T (J^T G + G^T J + G^T G) u_k,

(``J = [I_3, 0]``, ``f = F / F0``): a polynomial of degree 2 in u_k and 4 in the
parameters. The sum of ``r_k^2`` over epochs is then a fixed quadratic form
``c^T Psi c`` in the coefficient vector ``c = [-(f^2 - 1), 1, vech(B)]`` with
``Psi = sum_k q_k psi_k psi_k^T``, ``psi_k = [1, |xh_ref,k|^2 - f_k^2 or - 1,
vech(u_k u_k^T)]`` (moments of the data up to 4th order, computed once), and the
relative term is ``tr`` of the maps against ``Suu = sum_k u_k u_k^T``. Both are
exact for any parameter value; about a centre near the mode every term summed
is small, so there is no cancellation of large numbers. A log posterior
evaluation costs the same for 1,000 or 1,000,000 epochs.
:meth:`ExactModel.log_prob_naive` evaluates the same density epoch by epoch
from the raw readings (no centre, no moments), for tests and the benchmark.

The uniform direction density biases a partial turn (method.md section 12):
``direction="conditional"`` adds the likelihood's conditioning on each epoch's
field direction and ``"acg"`` a profiled angular central Gaussian density
(:mod:`bayescal.bayes.direction`); both are per-epoch sums (cost ~ N).

Parameters (one flat vector per walker, :class:`bayescal.bayes.model.Layout`
order): per sensor the offset as ``c_i = M_i O_i`` (nT; then every calibrated
field ``b_ik = M_i x_ik - c_i`` is linear in the parameters, so the ridges that
poor attitude coverage leaves, e.g. ``k_z (x_z - O_z)`` on a turntable, are
straight lines for the sampler, not hyperbolas), the matrix (reference: its
six upper-triangular entries with the three diagonal ones as logs; every other
sensor: nine entries), the log noise sd; the total field F (nT) when it is not
recorded per epoch; on a planar turn, last, the turning axis' tilt from the
reference's estimated plane normal (two angles) and the field's component beta along
the axis. Priors are those of :class:`bayescal.bayes.priors.Priors` on the physical
quantities (with the Jacobians of the log diagonal and of c_i).
"""

from __future__ import annotations

import numpy as np

from bayescal.bayes.direction import ACGDirections, ConditionalDirections, acg_profile
from bayescal.bayes.model import CentredModel, Layout

__all__ = ["ExactModel"]

_IU = np.triu_indices(3)
_REF_DIAG = np.array([0, 3, 5])   # positions of the diagonal in the upper-triangular entries
TILT_SD_RAD = 0.01   # prior sd of the turning axis' tilt from the reference's plane normal


def _singular_guard(M):
    """Zero, except the identity where a matrix is singular (outside the support anyway)."""
    with np.errstate(all="ignore"):
        bad = ~(np.abs(np.linalg.det(np.where(np.isfinite(M), M, 0.0))) > 0)
    return bad[..., None, None] * np.eye(3)


def raw_precisions(M, s):
    """Raw-axis noise: each sensor's calibrated noise precision ``(s^2 A A^T)^-1`` (..., 3, 3).

    ``A = M / det(M)^(1/3)``: the noise isotropic per raw axis, ``s`` its calibrated sd
    for a conformal M (where the model is the calibrated-frame one exactly); ``s`` in any
    unit, the precision in its inverse square.
    """
    Mi = np.linalg.inv(M)
    d23 = np.abs(np.linalg.det(M)) ** (2.0 / 3.0) / s**2
    return d23[..., None, None] * np.einsum("...ba,...bc->...ac", Mi, Mi)


def radial_precision(Ptot, directions):
    """``1 / tr(Sigma D)``: the radial residual's precision over the recording's directions.

    ``Sigma = Ptot^-1`` (W, 3, 3) is the noise-weighted mean field's covariance,
    ``D = mean_k n_k n_k^T`` (:func:`direction_scatter`).
    """
    return 1.0 / np.einsum("wab,ba->w", np.linalg.inv(Ptot), directions)


def direction_scatter(x_ref, offset, matrix, weights=None):
    """``mean_k n_k n_k^T`` (3, 3) of the reference's calibrated field directions ``n_k``."""
    b = (np.asarray(x_ref, float) - offset) @ np.asarray(matrix, float).T
    nh = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-300)
    w = np.ones(len(nh)) if weights is None else np.asarray(weights, float)
    return (nh * w[:, None]).T @ nh / max(float(w.sum()), 1e-300)


class ExactModel(CentredModel):
    """Exact log posterior of the full parameter vector, vectorised over walkers.

    Parameters
    ----------
    readings : ndarray (N, S, 3)
        Raw readings, nT.
    F : ndarray (N,)
        Total field per epoch (``F_ref``), or the site value repeated.
    ref : int
        Reference sensor.
    centre : (ndarray (S, 3), ndarray (S, 3, 3))
        Offsets and matrices about which the moments are taken (any calibration
        near the posterior; it changes rounding only, not the density).
    free_field : bool
        Sample the total field F with prior ``field_prior``.
    field_prior : (float, float)
        Mean and sd (nT) of the total field.
    priors : list of Priors
    epoch_weights : ndarray (N,), optional
        Fixed weights of the epochs' log likelihoods (robust down-weighting).
    chunk : int
        Epochs per block when forming the moments (bounds memory).
    planar_normal : ndarray (3,), optional
        The reference's raw plane normal: the field model of a planar turn with three
        more parameters (last): the turning axis' tilt from this normal (two angles,
        rad, prior sd :data:`TILT_SD_RAD`; a normal estimated from the readings is off
        by about the noise over the circle's radius, as much as the other sensors'
        tilts are determined, so it is sampled, not plugged in) and the field's
        component beta along the axis; the sphere otherwise.
    direction : {"uniform", "acg"}
        The field direction's density on the sphere: uniform, or the profiled angular
        central Gaussian learnt from the data (:mod:`bayescal.bayes.direction`; its
        per-epoch sum makes the cost grow with N). Ignored on a planar turn.
    noise_frame : {"calibrated", "raw"}, optional
        Where each sensor's noise is isotropic: in the calibrated frame (``s_i^2 I``), or per
        raw axis (``s_i^2 A_i A_i^T``, ``A_i = M_i / det(M_i)^(1/3)``, so ``s_i`` keeps its
        meaning for a conformal M); the class attribute ``NOISE_FRAME`` by default
        (method.md section 9, "The noise frame").
    """

    NOISE_FRAME = "raw"

    def __init__(self, readings, F, ref, centre, free_field, field_prior, priors,
                 epoch_weights=None, chunk=20000, planar_normal=None, direction="uniform",
                 anchor=None, noise_frame=None):
        x = np.asarray(readings, float)
        self.noise_frame = self.NOISE_FRAME if noise_frame is None else noise_frame
        if self.noise_frame not in ("calibrated", "raw"):
            raise ValueError(f"noise_frame {self.noise_frame!r}: not 'calibrated' or 'raw'")
        N, S, _ = x.shape
        self.N, self.S, self.ref = N, S, ref
        self.layout = Layout(S, ref, free_field)
        self.ndim = self.layout.ndim
        self.names = list(self.layout.names)
        self.planar = planar_normal is not None
        if self.planar:
            self.normal = np.asarray(planar_normal, float) / np.linalg.norm(planar_normal)
            # two unit vectors across the normal: the tilt's directions
            self._tb = np.linalg.svd(self.normal[None])[2][1:]
            self.tilt_index = np.arange(self.ndim, self.ndim + 2)   # then beta, last
            self.ndim += 3
            self.names += ["axis tilt 1 (rad)", "axis tilt 2 (rad)",
                           "beta_nT (field along the turning axis)"]
        for p in self.layout.matrix[ref][_REF_DIAG]:
            self.names[p] = f"log {self.names[p]}"
        for i in range(S):
            for a, p in zip("xyz", self.layout.offset[i], strict=True):
                self.names[p] = f"(M O)[{i},{a}]"
        self.free_field = free_field
        self.field_prior = (float(field_prior[0]), float(field_prior[1]))
        self.F0 = self.field_prior[0] if free_field else float(np.mean(F))
        self.Oc = np.asarray(centre[0], float)
        self.Mc = np.asarray(centre[1], float)
        self.Mc_inv = np.linalg.inv(self.Mc)
        self.priors = list(priors)
        w = np.ones(N) if epoch_weights is None else np.asarray(epoch_weights, float)
        self.epoch_weights = w
        self.n_eff = float(w.sum())
        self.others = [i for i in range(S) if i != ref]
        d = self.dim = 3 * S + 1
        self._iu = np.triu_indices(d)
        self._mult = np.where(self._iu[0] == self._iu[1], 1.0, 2.0)
        m = len(self._iu[0])
        f = np.asarray(F, float) / self.F0
        Suu = np.zeros((d, d))
        Psi = np.zeros((m + 2, m + 2))
        self.direction = direction if not self.planar else "uniform"
        self.anchor = (self.Oc, self.Mc) if anchor is None else anchor
        us = []
        if self.planar:
            # the centre's axis a0 and axial field b0: the planar terms are taken about them
            # (see _planar_centre), so no O(1) quantities cancel in the moments' forms
            self._a0 = self.axis(self.Mc[None])[0]
            xbar = w @ x[:, ref] / w.sum()
            self._b0 = float(self._a0 @ (self.Mc[ref] @ (xbar - self.Oc[ref]))) / self.F0
            sA, vA = 0.0, np.zeros(d)
        for c0 in range(0, N, chunk):
            sl = slice(c0, c0 + chunk)
            xr, u = self._u(x[sl])
            ww = w[sl]
            Suu += (u * ww[:, None]).T @ u
            if self.direction == "acg":
                us.append(u)
            n = len(u)
            psi = np.empty((n, m + 2))
            psi[:, 0] = 1.0
            if free_field:
                psi[:, 1] = np.sum(xr**2, axis=1) - 1.0
                q = ww / 4.0
            else:
                psi[:, 1] = np.sum(xr**2, axis=1) - f[sl] ** 2
                q = ww / (4.0 * f[sl] ** 2)
            psi[:, 2:] = u[:, self._iu[0]] * u[:, self._iu[1]]
            if self.planar:
                A = xr @ self._a0 - self._b0          # the axial residual at the centre
                psi[:, 1] -= A * (A + 2.0 * self._b0)   # |xr|^2 - (a0.xr)^2 + b0^2 - f^2
                sA += float(ww @ A**2)
                vA += (A * ww) @ u
            Psi += (psi * q[:, None]).T @ psi
        self.Suu, self.Psi = Suu, Psi
        # the field directions' scatter that weights the raw-axis radial residual (sphere)
        self._dirs = (direction_scatter(x[:, ref], self.Oc[ref], self.Mc[ref], w)
                      if self.noise_frame == "raw" and not self.planar else None)
        if self.planar:
            self._sA, self._vA = sA, vA
        self.directions = ACGDirections(np.vstack(us), w) if us else None
        if self.direction == "conditional":
            self.directions = ConditionalDirections(x, self.anchor, self.F0, w)
        self._x = x
        self._F = np.asarray(F, float)
        self._f = f

    # ----------------------------------------------------------------- geometry
    def replaced(self, centre=None, direction=None, anchor=None):
        """The same data and priors with another moments' centre, direction density or anchor.

        The one place a model is rebuilt from another, so every other setting
        (planar normal, epoch weights, noise frame) is carried over.
        """
        return ExactModel(self._x, self._F, self.ref, (self.Oc, self.Mc) if centre is None
                          else centre, self.free_field, self.field_prior, self.priors,
                          epoch_weights=self.epoch_weights,
                          planar_normal=self.normal if self.planar else None,
                          direction=self.direction if direction is None else direction,
                          anchor=self.anchor if anchor is None else anchor,
                          noise_frame=self.noise_frame)

    def recentred(self, offsets, matrices):
        """The same posterior with its moments about another centre (rounding only changes)."""
        return self.replaced(centre=(offsets, matrices))

    # ----------------------------------------------------------------- parameters
    def unpack(self, theta):
        """Offsets (W, S, 3) nT, matrices (W, S, 3, 3), noise sds (W, S) nT, field (W,)."""
        th = np.atleast_2d(np.asarray(theta, float))
        W = th.shape[0]
        L = self.layout
        M = np.zeros((W, self.S, 3, 3))
        for i in range(self.S):
            if i == self.ref:
                e = th[:, L.matrix[i]].copy()
                e[:, _REF_DIAG] = np.exp(np.clip(e[:, _REF_DIAG], -50, 50))
                M[:, i, _IU[0], _IU[1]] = e
            else:
                M[:, i] = th[:, L.matrix[i]].reshape(W, 3, 3)
        c = np.stack([th[:, L.offset[i]] for i in range(self.S)], axis=1)
        with np.errstate(all="ignore"):
            off = np.linalg.solve(np.where(np.isfinite(M), M, 0.0) + _singular_guard(M),
                                  c[..., None])[..., 0]
        sig = np.exp(np.clip(th[:, L.lognoise], -100, 100))
        F = th[:, L.field] if L.free_field else np.full(W, self.F0)
        return off, M, sig, F

    def pack(self, offsets, matrices, noise, field=None, beta=None, tilt=None):
        """Flat parameter vectors (W, ndim) of calibrations (inverse of :meth:`unpack`).

        ``offsets`` (W, S, 3), ``matrices`` (W, S, 3, 3), ``noise`` (W, S) and
        ``field`` (W,); one calibration without the leading axis gives (ndim,). A planar
        model's ``tilt`` (W, 2) defaults to none, its ``beta`` to the calibrated mean
        field along the axis.
        """
        single = np.ndim(noise) == 1
        off = np.asarray(offsets, float).reshape(-1, self.S, 3)
        M = np.asarray(matrices, float).reshape(-1, self.S, 3, 3)
        sig = np.asarray(noise, float).reshape(-1, self.S)
        W = len(sig)
        L = self.layout
        th = np.zeros((W, self.ndim))
        c = np.einsum("wsab,wsb->wsa", M, off)
        for i in range(self.S):
            th[:, L.offset[i]] = c[:, i]
            if i == self.ref:
                e = M[:, i, _IU[0], _IU[1]].copy()
                with np.errstate(all="ignore"):
                    e[:, _REF_DIAG] = np.log(e[:, _REF_DIAG])
                th[:, L.matrix[i]] = e
            else:
                th[:, L.matrix[i]] = M[:, i].reshape(W, 9)
            th[:, L.lognoise[i]] = np.log(sig[:, i])
        if L.free_field:
            th[:, L.field] = self.F0 if field is None else np.asarray(field, float).reshape(-1)
        if self.planar:   # (inside the support |beta| < F)
            t = np.zeros((W, 2)) if tilt is None else np.asarray(tilt, float).reshape(-1, 2)
            th[:, self.tilt_index] = t
            b = (self.mean_axis_field(off, M, sig, t) if beta is None
                 else np.asarray(beta, float).reshape(-1))
            Fw = th[:, L.field] if L.free_field else self.F0
            th[:, -1] = np.clip(b, -0.999 * Fw, 0.999 * Fw)
        return th[0] if single else th

    def tilt(self, theta):
        """The turning axis' tilt (W, 2) of parameter vectors (W, ndim)."""
        return np.atleast_2d(theta)[:, self.tilt_index]

    def _tilt_log_prior(self, th):
        """The tilt's log prior (W,) of a planar model's parameter vectors; 0 otherwise."""
        if not self.planar:
            return 0.0
        return -0.5 * np.sum((self.tilt(th) / TILT_SD_RAD) ** 2, axis=1)

    def axis(self, M, tilt=None):
        """The turning axis in the output frame, ``M_ref^-T n / |.|`` (W, 3).

        ``n`` is the reference's raw plane normal tilted by ``tilt`` (W, 2) rad (none).
        """
        n = np.broadcast_to(self.normal, (*M.shape[:1], 3))
        if tilt is not None:
            n = n + np.asarray(tilt, float).reshape(-1, 2) @ self._tb
        a = np.linalg.solve(np.swapaxes(M[:, self.ref], 1, 2), n[..., None])[..., 0]
        return a / np.linalg.norm(a, axis=1, keepdims=True)

    def mean_axis_field(self, off, M, sig, tilt=None):
        """The noise-weighted mean calibrated field along the turning axis (W,) nT."""
        w = 1.0 / sig**2
        xm = np.einsum("n,nsa->sa", self.epoch_weights, self._x) / self.n_eff
        b = np.einsum("wsab,wsb->wsa", M, xm[None] - off)
        bbar = np.einsum("ws,wsa->wa", w, b) / w.sum(axis=1, keepdims=True)
        return np.einsum("wa,wa->w", self.axis(M, tilt), bbar)

    # ----------------------------------------------------------------- densities
    def log_prior(self, off, M, sig, F):
        """Log prior density in the sampled parameterisation (up to a constant)."""
        lp = super().log_prior(off, M, sig, F)
        # the reference's diagonal is sampled as logs: Jacobian d M_jj / d log M_jj; the
        # offsets as c_i = M_i O_i: Jacobian |d O_i / d c_i| = 1 / det M_i
        lp += np.sum(np.log(np.einsum("wii->wi", M[:, self.ref])), axis=1)
        lp -= np.sum(np.log(np.abs(np.linalg.det(M))), axis=1)
        if self.free_field and self.planar:   # beta uniform on (-F, F), as the axial cosine
            lp -= np.log(F)
        return lp

    def _norm(self, s, Wt, F, fh=None, prec=None):
        """Normalisers and Jacobian that do not depend on the epochs' values, per walker.

        Sphere: the mean's radial dimension (``W^1/2``) and the direction's density
        ``1 / 4 pi F^2``; planar: the mean's axial and radial dimensions (``W``)
        and the azimuth's density on its circle ``1 / 2 pi B_h`` (``fh = B_h / F0``).
        ``prec`` (raw-axis noise): log det of the mean's precision and the precisions of
        the radial and axial residuals, in place of ``3 log W``, W and W.
        """
        n = self.n_eff
        ld, wr, wa = (3.0 * np.log(Wt), Wt, Wt) if prec is None else prec
        out = -3.0 * n * np.log(s).sum(axis=1) - 0.5 * n * ld
        if fh is not None:
            return out + 0.5 * n * (np.log(wr) + np.log(wa)) - n * np.log(fh)
        out = out + 0.5 * n * np.log(wr)
        if self.free_field:
            out = out - 2.0 * n * np.log(F / self.F0)
        return out

    _precisions = staticmethod(raw_precisions)

    def _scalar_precisions(self, Ptot, a=None):
        """Log det of the mean's precision and the precisions of its radial and axial residuals.

        The mean's covariance is ``Sigma = Ptot^-1``; the radial residual's variance, which is
        ``n_k^T Sigma n_k`` at epoch k, is taken as its mean over the recording's directions:
        ``tr(Sigma D)`` with ``D = mean_k n_k n_k^T`` of the centre-calibrated reference's
        directions (``tr Sigma / 3`` on a full sphere; on a tilt it is not: the directions the
        attitudes never visit do not count), ``(tr Sigma - a^T Sigma a) / 2`` across the axis a
        of a planar turn (whose axial residual has ``a^T Sigma a`` exactly).
        """
        ld = np.linalg.slogdet(Ptot)[1]
        if a is None:
            wr = radial_precision(Ptot, self._dirs)
            return ld, wr, wr
        Sig = np.linalg.inv(Ptot)
        tr = np.einsum("wii->w", Sig)
        va = np.einsum("wa,wab,wb->w", a, Sig, a)
        return ld, 2.0 / (tr - va), 1.0 / va

    def _fh2(self, F, beta):
        """(B_h / F0)^2 = (F^2 - beta^2) / F0^2 of a planar turn."""
        f = F / self.F0 if self.free_field else np.ones(len(beta))
        return f**2 - (beta / self.F0) ** 2

    def log_likelihood(self, off, M, sig, F, beta=None, tilt=None):
        """Exact log likelihood (up to a constant) from the moments, per walker.

        Planar (``beta`` given; ``tilt`` the axis' (W, 2), none by default): the mean
        field's component along the axis is
        ``N(beta, 1/W)`` and its radial residual across the axis,
        ``(|bbar_h|^2 - B_h^2) / 2 B_h`` (``F_k / Fbar`` times it with ``F_ref``),
        ``N(0, 1/W)``; both are quadratic forms in the same moments.
        """
        s = sig / self.F0
        w = 1.0 / s**2
        Wt = w.sum(axis=1)
        H = self._H(off, M)
        if self.noise_frame == "raw":
            P = self._precisions(M, s)                              # (W, S, 3, 3)
            K = np.einsum("wsad,wsbd->wsab", H @ self.Suu, H)
            t1 = np.einsum("wsab,wsab->w", P, K)
            Hw = np.einsum("wsab,wsbd->wad", P, H)                  # Ptot G
            Ptot = P.sum(axis=1)
            G = np.linalg.solve(Ptot, Hw)
            rel = -0.5 * (t1 - np.sum((Hw @ self.Suu) * G, axis=(1, 2)))
        else:
            t1 = np.einsum("ws,wsa->w", w, np.sum((H @ self.Suu) * H, axis=3))
            Hw = np.einsum("ws,wsab->wab", w, H)
            t2 = np.sum((Hw @ self.Suu) * Hw, axis=(1, 2)) / Wt
            rel = -0.5 * (t1 - t2)
            G = Hw / Wt[:, None, None]                              # (W, 3, d)
        B = np.einsum("wab,wac->wbc", G, G)
        B[:, :3, :] += G
        B[:, :, :3] += G.transpose(0, 2, 1)
        nW = len(w)
        c = np.empty((nW, self.Psi.shape[0]))
        c[:, 1] = 1.0
        if self.free_field:
            f = F / self.F0
            c[:, 0] = -(f**2 - 1.0)
        else:
            f = np.ones(nW)
            c[:, 0] = 0.0
        fh = None
        ax = 0.0
        a = self.axis(M, tilt) if beta is not None else None
        prec = None if self.noise_frame != "raw" else self._scalar_precisions(Ptot, a)
        if beta is not None:
            JG = G.copy()
            JG[:, :, :3] += np.eye(3)
            g = np.einsum("wa,wad->wd", a, JG)                     # a . bbar / F0 = g . u
            bb = beta / self.F0
            # about the centre (g0 = [a0, 0...], b0): a . bbar / F0 - bb = A_k + h . u_k
            dg = g.copy()
            dg[:, :3] -= self._a0
            h = dg.copy()
            h[:, -1] -= bb - self._b0
            ax = self._sA + 2.0 * (h @ self._vA) + np.einsum("wd,de,we->w", h, self.Suu, h)
            # - (g g^T - g0 g0^T): the psi's second entry holds - (a0 . xr)^2 + b0^2
            B -= (dg[:, :, None] * g[:, None, :] + g[:, :, None] * dg[:, None, :]
                  - dg[:, :, None] * dg[:, None, :])
            fh2 = self._fh2(F, beta)
            c[:, 0] = c[:, 0] + (bb - self._b0) * (bb + self._b0)
            f = np.sqrt(fh2)
            fh = f
        c[:, 2:] = B[:, self._iu[0], self._iu[1]] * self._mult
        ssq = np.sum((c @ self.Psi) * c, axis=1) / f**2
        wr, wa = (Wt, Wt) if prec is None else prec[1:]
        scal = -0.5 * (wr * ssq + wa * ax)
        _, logdet = np.linalg.slogdet(M)
        out = rel + scal + self.n_eff * logdet.sum(axis=1) + self._norm(s, Wt, F, fh, prec)
        if self.direction == "acg":
            out = out + self.directions.log_density(G)
        elif self.direction == "conditional":
            out = out + self.directions.log_density(off, M)
        return out

    def _support(self, th, M, sig, F):
        ok = np.all(np.isfinite(th), axis=1)
        with np.errstate(all="ignore"):
            ok &= np.all(np.linalg.det(np.where(np.isfinite(M), M, 0.0)) > 0, axis=1)
        ok &= np.all((sig > 1e-9 * self.F0) & (sig < self.F0), axis=1)
        if self.free_field:
            ok &= F > 0
        if self.planar:
            ok &= self._fh2(F, th[:, -1]) > 0
        return ok

    def log_prob(self, theta):
        """Log posterior of walkers theta (W, ndim) or (ndim,); -inf outside the support."""
        th = np.atleast_2d(np.asarray(theta, float))
        off, M, sig, F = self.unpack(th)
        ok = self._support(th, M, sig, F)
        out = np.full(th.shape[0], -np.inf)
        if ok.any():
            k = np.flatnonzero(ok)
            beta = th[k, -1] if self.planar else None
            tilt = self.tilt(th[k]) if self.planar else None
            with np.errstate(all="ignore"):
                out[k] = (self.log_likelihood(off[k], M[k], sig[k], F[k], beta, tilt)
                          + self.log_prior(off[k], M[k], sig[k], F[k])
                          + self._tilt_log_prior(th[k]))
        out[~np.isfinite(out)] = -np.inf
        return out if np.ndim(theta) == 2 else float(out[0])

    def _conditional_naive(self, x, off, M, om):
        """``-sum_k w_k log J_k`` of :class:`ConditionalDirections`, epoch by epoch."""
        Oa, Ma = self.anchor
        v = np.einsum("sab,nsb->na", Ma, x - Oa[None]) / (self.S * self.F0)
        g = np.einsum("sab,wnsb->wna", Ma, x[None] - off[:, None]) / (self.S * self.F0)
        K = np.mean(Ma[None] @ np.linalg.inv(M), axis=1)
        f = np.linalg.solve(K[:, None], g[..., None])[..., 0]   # the field of the mean reading
        vn = np.linalg.norm(v, axis=1)
        proj = np.einsum("wna,na->wn", np.einsum("wab,wnb->wna", K, f), v) / vn
        _, ld = np.linalg.slogdet(K)
        logj = np.log(proj) - ld[:, None] - 1.5 * np.log(np.sum(f * f, axis=2))
        return -(logj @ om)

    def log_prob_naive(self, theta, block=8):
        """The same log posterior evaluated epoch by epoch from the raw readings.

        Every epoch's calibrated vectors ``M_i (x_ik - O_i)`` are formed, their
        noise-weighted mean, the relative and scalar terms summed over the
        epochs; vectorised over blocks of walkers (the cost grows with N).
        """
        th = np.atleast_2d(np.asarray(theta, float))
        out = np.full(th.shape[0], -np.inf)
        x, om = self._x, self.epoch_weights
        for b0 in range(0, th.shape[0], block):
            sl = slice(b0, b0 + block)
            off, M, sig, F = self.unpack(th[sl])
            ok = self._support(th[sl], M, sig, F)
            s = sig / self.F0
            w = 1.0 / s**2
            Wt = w.sum(axis=1)
            a = self.axis(M, self.tilt(th[sl])) if self.planar else None
            b = np.einsum("wsab,wnsb->wnsa", M, x[None] - off[:, None]) / self.F0
            prec = None
            if self.noise_frame == "raw":
                with np.errstate(all="ignore"):
                    P = self._precisions(np.where(ok[:, None, None, None], M, np.eye(3)), s)
                Ptot = P.sum(axis=1)
                bbar = np.linalg.solve(Ptot[:, None], np.einsum("wsab,wnsb->wna", P, b)[
                    ..., None])[..., 0]
                dv = b - bbar[:, :, None]
                rel = -0.5 * np.einsum("n,wnsa,wsab,wnsb->w", om, dv, P, dv)
                prec = self._scalar_precisions(Ptot, a)
            else:
                bbar = np.einsum("ws,wnsa->wna", w, b) / Wt[:, None, None]
                dev = np.sum((b - bbar[:, :, None]) ** 2, axis=3)
                rel = -0.5 * np.einsum("n,ws,wns->w", om, w, dev)
            wr, wa = (Wt, Wt) if prec is None else prec[1:]
            fk = (F / self.F0)[:, None] if self.free_field else self._f[None]
            fh = None
            with np.errstate(all="ignore"):
                if self.planar:
                    bb = th[sl, -1][:, None] / self.F0
                    z = np.einsum("wa,wna->wn", a, bbar)
                    fh = np.sqrt(self._fh2(F, th[sl, -1]))
                    rho2 = np.sum(bbar**2, axis=2) - z**2
                    den = 2.0 * fh[:, None] * (1.0 if self.free_field else fk)
                    r2 = (wr[:, None] * ((rho2 - (fk**2 - bb**2)) / den) ** 2
                          + wa[:, None] * (z - bb) ** 2)
                else:
                    r2 = wr[:, None] * ((np.sum(bbar**2, axis=2) - fk**2) / (2.0 * fk)) ** 2
            scal = -0.5 * (r2 @ om)
            _, logdet = np.linalg.slogdet(M)
            with np.errstate(all="ignore"):
                v = (rel + scal + self.n_eff * logdet.sum(axis=1) + self._norm(s, Wt, F, fh, prec)
                     + self.log_prior(off, M, sig, F) + self._tilt_log_prior(th[sl]))
                if self.direction == "acg":
                    v = v + acg_profile(bbar, om, iters=1000, tol=1e-13)[0]
                elif self.direction == "conditional":
                    v = v + self._conditional_naive(x, off, M, om)
            out[sl] = np.where(ok & np.isfinite(v), v, -np.inf)
        return out if np.ndim(theta) == 2 else float(out[0])
