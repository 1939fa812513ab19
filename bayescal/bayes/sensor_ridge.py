"""Ridge coordinates of the one-sensor model: a turn about one axis made nearly Gaussian.

When a sensor is turned about one axis its readings lie about a plane, and
the posterior of :class:`~bayescal.bayes.sensor_model.SensorModel` is a
curved ridge in the model's own parameters: the circle fixes the in-plane
matrix up to its scale and the circle's centre, while the axial offset, the
axial scale and the tilt terms are left to the prior and to products of one
another (``v_xz (m_z - O_z)`` moves ``O_x``). :class:`RidgeCoordinates` is an
exact change of variables (with its Jacobian) in which that ridge is nearly
straight:

* the frame turned so the readings' plane normal is its z axis
  (:func:`turn_frame`) and the matrix re-triangularised in it
  (``T^T T = R U^T U R^T``, the same likelihood);
* the offset as ``gamma = (I + V) (m - O)`` in that frame (``m`` the mean
  reading, ``V`` the relative off-diagonals of ``T``): ``T (m - O) =
  diag(T) gamma``, the calibrated field at the mean reading, row by row;
* where the site field's prior is wider than the scale factors' (``anchor =
  "scale"``): the axial ``gamma_z`` times ``T_zz^2 / (T_xx T_yy)`` (what an
  out-of-plane wobble of the readings determines) and ``log F`` less the
  log rms of the calibrated readings (what the circle's size determines);
* where the field is known or its prior narrower (``anchor = "field"``): the
  axial field ``h``, the in-plane scale relative to ``B_h = sqrt(F^2 - h^2)``
  and ``T_zz |h| / B_h^2``.

:func:`ridge_laplace` fits the Laplace approximation in these coordinates;
:func:`bayescal.bayes.selection.sensor_posterior` checks it by PSIS against
the exact posterior like any other.
"""

from __future__ import annotations

import numpy as np

from bayescal.bayes.sensor_model import SensorModel

__all__ = ["PLANAR_RATIO", "RidgeCoordinates", "is_planar", "ridge_laplace", "turn_frame"]

#: Readings whose least principal sd is below this share of the middle one lie about a plane.
PLANAR_RATIO = 0.2

_OFF = [(0, 1), (0, 2), (1, 2)]
_W = np.array([3.0, 2.0, 1.0])   # exponents of the diagonal in the Jacobian of (log diag, v) -> G


def turn_frame(x):
    """A rotation (3, 3) whose third row is the raw readings' plane normal, nearest the identity."""
    c = np.cov(np.asarray(x, float).T)
    _, V = np.linalg.eigh(c)
    n = V[:, 0] * (1.0 if V[2, 0] >= 0 else -1.0)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, n)
    s, cth = np.linalg.norm(v), float(z @ n)
    if s < 1e-12:
        return np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    Rm = np.eye(3) + K + K @ K * ((1 - cth) / s**2)     # Rodrigues: Rm z = n
    return Rm.T                                          # rows: the frame's axes in raw coordinates


class RidgeCoordinates:
    """Ridge coordinates ``phi`` of a :class:`~bayescal.bayes.sensor_model.SensorModel`.

    The first nine parameters (offset, log diagonal, relative off-diagonals)
    and, with ``anchor="scale"`` and a free site field, ``log F`` are
    replaced (module docstring); every other parameter (terms, noise, rho) is
    kept. :meth:`log_prob` is the model's exact log posterior in ``phi``
    (Jacobian included); :meth:`to_theta` and :meth:`from_theta` map draws.

    Parameters
    ----------
    model : SensorModel
    anchor : {"scale", "field"}, optional
        Default: ``"field"`` when the field is known per epoch or its prior's
        relative sd is below the scale factors' prior sd, else ``"scale"``.
    """

    def __init__(self, model, anchor=None):
        self.model = model
        x = np.asarray(model.data.x, float)
        self.R = turn_frame(x)
        xr = x @ self.R.T
        self.m = xr.mean(axis=0)
        self.free_field = not model.data.f_known
        self.k_field = model.names.index("log_field_nT") if self.free_field else None
        self.F = float(np.sqrt(np.mean(np.asarray(model.data.F, float) ** 2)))
        self.cov = np.cov(xr.T, bias=True)
        rel = model.field_prior[1] / model.field_prior[0] if self.free_field else 0.0
        self.anchor = anchor or ("field" if rel < model.priors.entry_sd()[0] else "scale")
        names = list(model.names)
        if self.anchor == "field":
            names[0:6] = ["gamma_x", "gamma_y", "axial_field_nT", "log_T_xx/B_h",
                          "log_T_yy/T_xx", "log_T_zz|axial|/B_h^2"]
        else:
            names[0:6] = ["gamma_x", "gamma_y", "gamma_z*T_zz^2/(T_xx T_yy)", "log_T_xx",
                          "log_T_yy", "log_T_zz"]
            if self.free_field:
                names[self.k_field] = "log_field/rms"
        names[6:9] = ["T_xy/T_xx", "T_xz/T_xx", "T_yz/T_yy"]
        self.names = names
        self.dim = len(names)

    @staticmethod
    def _upper(lv):
        """Upper-triangular matrices (D, 3, 3) of (log diagonal, relative off-diagonals) (D, 6)."""
        D = len(lv)
        U = np.zeros((D, 3, 3))
        U[:, [0, 1, 2], [0, 1, 2]] = np.exp(lv[:, 0:3])
        for j, (a, b) in enumerate(_OFF):
            U[:, a, b] = U[:, a, a] * lv[:, 3 + j]
        return U

    @staticmethod
    def _pack_upper(U):
        d = np.diagonal(U, axis1=1, axis2=2)
        return np.column_stack([np.log(d), U[:, 0, 1] / d[:, 0], U[:, 0, 2] / d[:, 0],
                                U[:, 1, 2] / d[:, 1]])

    @staticmethod
    def _turn(U, R):
        """The upper-triangular U' with U'^T U' = R U^T U R^T (D, 3, 3)."""
        G = np.einsum("ij,dkj,dkl,ml->dim", R, U, U, R)
        G = 0.5 * (G + np.transpose(G, (0, 2, 1)))
        bad = ~np.all(np.isfinite(G), axis=(1, 2))
        G[bad] = np.eye(3)
        w = np.linalg.eigvalsh(G)
        bad |= ~(w[:, 0] > 1e-12 * np.abs(w[:, 2]))
        G[bad] = np.eye(3)          # outside the support: NaN out (the density is zero there)
        out = np.transpose(np.linalg.cholesky(G), (0, 2, 1))
        out[bad] = np.nan
        return out

    def _field(self, th):
        return np.exp(th[:, self.k_field]) if self.free_field else np.full(len(th), self.F)

    def _log_rms(self, T, gam):
        """Half the log mean square of ``U (x - O)`` (D,), from the turned frame's parts."""
        b = np.diagonal(T, axis1=1, axis2=2) * gam
        tr = np.einsum("dij,jk,dik->d", T, self.cov, T)
        return 0.5 * np.log(tr + np.sum(b * b, axis=1))

    def _parts(self, ph):
        """Turned-frame (log diagonal, off-diagonals) (D, 6), gamma (D, 3), axial log Jacobian."""
        lv = np.empty((len(ph), 6))
        lv[:, 3:6] = ph[:, 6:9]
        if self.anchor == "scale":
            lv[:, 0:3] = ph[:, 3:6]
            ax = 2.0 * lv[:, 2] - lv[:, 0] - lv[:, 1]
            gam = np.column_stack([ph[:, 0], ph[:, 1], ph[:, 2] * np.exp(-ax)])
            return lv, gam, -ax
        h = ph[:, 2]
        B2 = self._field(ph) ** 2 - h**2
        lB2 = np.log(np.where(B2 > 0, B2, np.nan))
        lv[:, 0] = ph[:, 3] + 0.5 * lB2
        lv[:, 1] = lv[:, 0] + ph[:, 4]
        lv[:, 2] = ph[:, 5] + lB2 - np.log(np.abs(h))
        gam = np.column_stack([ph[:, 0], ph[:, 1], h * np.exp(-lv[:, 2])])
        return lv, gam, -lv[:, 2]

    def to_theta(self, phi):
        """The model's parameters (D, P) of ridge coordinates ``phi`` (D, P)."""
        ph = np.array(np.atleast_2d(phi), float)
        lv, gam, _ = self._parts(ph)
        T = self._upper(lv)
        Vi = T / np.diagonal(T, axis1=1, axis2=2)[:, :, None]
        dO = np.linalg.solve(Vi, gam[:, :, None])[..., 0]
        th = ph.copy()
        th[:, 0:3] = (self.m - dO) @ self.R          # O = R^T O''
        th[:, 3:9] = self._pack_upper(self._turn(T, self.R.T))
        if self.anchor == "scale" and self.free_field:
            th[:, self.k_field] = ph[:, self.k_field] + self._log_rms(T, gam)
        return th

    def from_theta(self, theta):
        """Ridge coordinates (D, P) of the model's parameters ``theta`` (D, P)."""
        th = np.array(np.atleast_2d(theta), float)
        T = self._turn(self._upper(th[:, 3:9]), self.R)
        lv = self._pack_upper(T)
        Vi = T / np.diagonal(T, axis1=1, axis2=2)[:, :, None]
        gam = np.einsum("dij,dj->di", Vi, self.m - th[:, 0:3] @ self.R.T)
        ph = th.copy()
        ph[:, 6:9] = lv[:, 3:6]
        if self.anchor == "scale":
            ph[:, 0:3] = gam
            ph[:, 2] *= np.exp(2.0 * lv[:, 2] - lv[:, 0] - lv[:, 1])
            ph[:, 3:6] = lv[:, 0:3]
            if self.free_field:
                ph[:, self.k_field] = th[:, self.k_field] - self._log_rms(T, gam)
            return ph
        h = np.exp(lv[:, 2]) * gam[:, 2]
        lB2 = np.log(self._field(th) ** 2 - h**2)
        ph[:, 0:3] = np.column_stack([gam[:, 0], gam[:, 1], h])
        ph[:, 3] = lv[:, 0] - 0.5 * lB2
        ph[:, 4] = lv[:, 1] - lv[:, 0]
        ph[:, 5] = lv[:, 2] + np.log(np.abs(h)) - lB2
        return ph

    def log_jacobian(self, phi, theta):
        """Log |d theta / d phi| (D,): the axial coordinates and the re-triangularisation."""
        lv, _, lj = self._parts(np.atleast_2d(phi))
        return 2.0 * (lv[:, 0:3] @ _W - np.atleast_2d(theta)[:, 3:6] @ _W) + lj

    def log_prob(self, phi):
        """The model's exact log posterior (D,) in ridge coordinates (with the Jacobian)."""
        with np.errstate(all="ignore"):
            th = self.to_theta(phi)
            v = self.model.log_prob(th) + self.log_jacobian(phi, th)
        return np.where(np.isfinite(v), v, -np.inf)

    def jacobian(self, phi, h=1e-6):
        """The Jacobian d theta / d phi at one point (P, P), by central differences."""
        phi = np.asarray(phi, float)
        P = len(phi)
        scale = np.maximum(np.abs(phi), 1.0) * h
        pts = np.vstack([phi + np.diag(scale), phi - np.diag(scale)])
        t = self.to_theta(pts)
        return ((t[:P] - t[P:]) / (2 * scale[:, None])).T

    _hessian = SensorModel._hessian
    newton = SensorModel.newton


def is_planar(x, ratio=PLANAR_RATIO):
    """Whether raw readings (N, 3) lie about a plane: the least sd below ``ratio`` of the middle."""
    w = np.linalg.eigvalsh(np.cov(np.asarray(x, float).T))
    return bool(np.sqrt(max(w[0], 0.0)) < ratio * np.sqrt(max(w[1], 1e-300)))


def ridge_laplace(model, mode, cov, anchor=None):
    """The Laplace fit of a model's posterior in ridge coordinates.

    From the model's mode and covariance: the covariance carried over by the
    Jacobian, then Newton steps on the exact log posterior in the ridge
    coordinates (the mode moves: the Jacobian's determinant is not constant).

    Returns
    -------
    (RidgeCoordinates, mode (P,), cov (P, P)) or None
        None when the coordinates are not defined at the mode.
    """
    rc = RidgeCoordinates(model, anchor)
    with np.errstate(all="ignore"):
        pm = rc.from_theta(mode[None])[0]
        if not (np.all(np.isfinite(pm)) and np.isfinite(rc.log_prob(pm[None])[0])):
            return None
        J = rc.jacobian(pm)
    if not np.all(np.isfinite(J)):
        return None
    Ji = np.linalg.inv(J)
    pc = Ji @ cov @ Ji.T
    pm, pc = rc.newton(pm, 0.5 * (pc + pc.T))
    # a finite-difference Hessian is poor along directions the data hardly constrain: each
    # eigen-direction rescaled to the density's own fall over one sd (secant curvature)
    from bayescal.bayes.sampler import _curvature_corrected

    pc = _curvature_corrected(rc.log_prob, pm, pc)
    return rc, pm, pc
