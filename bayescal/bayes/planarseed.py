"""A seed for a planar turn: what the circles determine, and the prior for the rest.

On a turn about one axis every sensor's raw readings lie on an ellipse in a plane. The
reference's ellipse (a conic fitted in its plane) maps its readings onto a unit circle,
``hhat_k``: the field's direction across the axis at epoch k, the same for every sensor.
Every sensor's readings are then affine in it, ``x_ik = cen_i + A_i hhat_k`` (least
squares, 3 x 3 numbers per sensor), so the calibration must satisfy

    M_i A_i = B_h E,    M_i (cen_i - O_i) = beta a,

with ``E`` the plane's basis and ``a`` the axis in the output frame, ``beta`` the
field's axial component and ``B_h = sqrt(F^2 - beta^2)``. This fixes the in-plane
columns of every matrix and the in-plane offsets; it leaves each matrix's out-of-plane
column ``g_i = M_i n_i`` (``n_i`` the sensor's raw plane normal) and the one number
beta (with it the scale ``B_h``: the planar turn's exact scale symmetry, method.md
section 9). :func:`planar_map_seed` takes ``g_i`` as the matrix nearest the prior's
centre (the identity, in the reference's raw frame), the noise sd from the scatter
across the plane (the likelihood's isotropic noise), and beta where the prior of the
offsets and matrices is highest; the output frame is then turned so that the
reference's matrix is upper triangular. Nothing here fits the sphere's field model,
whose bias on a planar turn grows with the number of sensors.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from bayescal.calib.geometry import split_rotation_upper

__all__ = ["circle_coordinates", "planar_family", "planar_map_seed", "seed_at"]


def circle_coordinates(x_ref, weights):
    """The reference's readings as unit-circle coordinates of a conic fitted in its plane.

    Parameters
    ----------
    x_ref : ndarray (N, 3)
        The reference's raw readings on a planar turn.
    weights : ndarray (N,)
        Epoch weights.

    Returns
    -------
    hhat : ndarray (N, 2)
        ``L (p_k - q)`` with ``p_k`` the readings in the plane's basis, ``q`` the
        ellipse's centre and ``L`` the symmetric root of its shape: ``|hhat_k| = 1``
        up to noise.
    basis : ndarray (3, 3)
        Columns: the plane's two in-plane directions and its normal (right-handed).

    Raises
    ------
    ValueError
        When the fitted conic is not an ellipse (too short an arc).
    """
    w = np.asarray(weights, float)
    w = w / w.sum()
    m = w @ x_ref
    d = x_ref - m
    _, vec = np.linalg.eigh((d * w[:, None]).T @ d)
    n = vec[:, 0]
    u = vec[:, 2]
    v = np.cross(n, u)
    basis = np.column_stack([u, v, n])
    p = d @ basis[:, :2]
    sc = np.sqrt(np.mean(np.sum(p**2, axis=1)))
    p = p / sc
    A = np.column_stack([p[:, 0] ** 2, 2 * p[:, 0] * p[:, 1], p[:, 1] ** 2, 2 * p[:, 0],
                         2 * p[:, 1]])
    sw = np.sqrt(w)
    th = np.linalg.lstsq(A * sw[:, None], sw, rcond=None)[0]
    G = np.array([[th[0], th[1]], [th[1], th[2]]])
    ev, ew = np.linalg.eigh(G)
    if not ev[0] > 0:
        raise ValueError("the reference's readings are not an ellipse in their plane")
    q = -np.linalg.solve(G, th[3:])
    kappa = 1.0 + q @ G @ q
    L = (ew * np.sqrt(ev / kappa)) @ ew.T
    return (p - q) @ L.T, basis


def planar_family(x, weights, ref):
    """What the circles determine: each sensor's ``cen_i``, ``A_i``, normal and scatter.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        Raw readings on a planar turn.
    weights : ndarray (N,)
    ref : int

    Returns
    -------
    dict
        ``basis`` (3, 3) the reference's plane (columns u, v, n), ``cen`` (S, 3),
        ``A`` (S, 3, 2), ``normal`` (S, 3) each sensor's unit raw plane normal,
        ``scatter`` (S,) its rms residual along that normal (nT), ``hhat`` (N, 2).
    """
    x = np.asarray(x, float)
    w = np.asarray(weights, float)
    w = w / w.sum()
    hhat, basis = circle_coordinates(x[:, ref], w)
    D = np.column_stack([np.ones(len(hhat)), hhat])
    sw = np.sqrt(w)[:, None]
    S = x.shape[1]
    cen, A, nrm, scat = np.zeros((S, 3)), np.zeros((S, 3, 2)), np.zeros((S, 3)), np.zeros(S)
    for i in range(S):
        coef = np.linalg.lstsq(D * sw, x[:, i] * sw, rcond=None)[0]      # (3, 3)
        cen[i], A[i] = coef[0], coef[1:].T
        ni = np.cross(A[i][:, 0], A[i][:, 1])
        ni /= np.linalg.norm(ni)
        if ni @ basis[:, 2] < 0:
            ni = -ni
        r = x[:, i] - cen[i] - hhat @ A[i].T
        nrm[i] = ni
        scat[i] = np.sqrt(max(float(w @ (r @ ni) ** 2), 1e-24))
    return {"basis": basis, "cen": cen, "A": A, "normal": nrm, "scatter": scat, "hhat": hhat}


def seed_at(fam, beta, F, g=None):
    """The calibration of the family at the field's axial component ``beta``.

    ``g`` (S, 3) are the matrices' out-of-plane columns ``M_i n_i``; by default each
    the one that puts its matrix nearest the identity (Frobenius) in the reference's
    raw frame. Returns (offsets (S, 3), matrices (S, 3, 3) in the reference's raw
    frame, noise sds (S,), default ``g`` (S, 3)).
    """
    E, a = fam["basis"][:, :2], fam["basis"][:, 2]
    Bh = np.sqrt(max(F**2 - beta**2, 0.0))
    S = len(fam["cen"])
    M = np.zeros((S, 3, 3))
    off = np.zeros((S, 3))
    sig = np.zeros(S)
    g0 = np.zeros((S, 3))
    for i in range(S):
        P = np.column_stack([fam["A"][i], fam["normal"][i]])
        Pi = np.linalg.inv(P)
        R, r = Pi[:2], Pi[2]
        M0 = Bh * E @ R
        g0[i] = (np.eye(3) - M0) @ r / (r @ r)
        M[i] = M0 + np.outer(g0[i] if g is None else g[i], r)
        off[i] = fam["cen"][i] - beta * np.linalg.solve(M[i], a)
        # isotropic calibrated noise s: its raw component along n_i is s |M^-T n_i|
        sig[i] = fam["scatter"][i] / np.linalg.norm(np.linalg.solve(M[i].T, fam["normal"][i]))
    return off, M, sig, g0


def _upper_frame(M, ref):
    """Matrices turned by the one rotation that makes the reference's upper triangular."""
    Q, _ = split_rotation_upper(M[ref])
    return np.einsum("ba,sbc->sac", Q, M)


def _prior_residuals(off, M, priors):
    """The prior's Gaussian terms of offsets and matrix entries as standardised residuals."""
    out = []
    eye = np.eye(3)
    for i, p in enumerate(priors):
        sd_d, sd_o = p.entry_sd()
        sd = np.where(eye > 0, sd_d, sd_o)
        out += [off[i] / p.offset_sd_nT, ((M[i] - eye) / sd).ravel()]
    return np.concatenate(out)


def planar_map_seed(x, weights, ref, priors, F, grid=201):
    """The planar turn's seed: the circles' calibration at the prior's mode.

    The circles fix every matrix's in-plane columns and the calibrated offsets
    ``M_i O_i`` up to beta; beta and the out-of-plane columns ``g_i`` (3 S + 1
    numbers) are then the mode of the prior's Gaussian terms of offsets and matrix
    entries (the offsets ``O_i = cen_i - beta M_i^-1 a`` depend on ``g_i``: with
    beta ~ F, a prior sd of 300 nT on an offset is one of ~0.006 on ``M_i^-1 a``),
    found by least squares from the best of a grid over beta with the Frobenius
    columns of :func:`seed_at`.

    Parameters
    ----------
    x : ndarray (N, S, 3)
        Raw readings on a planar turn.
    weights : ndarray (N,)
        Epoch weights.
    ref : int
    priors : list of Priors
    F : float
        The total field (nT).
    grid : int
        Points of the first search over beta in (-F, F).

    Returns
    -------
    (offsets (S, 3), matrices (S, 3, 3), noise (S,), beta)
        The reference's matrix upper triangular.
    """
    fam = planar_family(x, weights, ref)
    S = len(priors)

    def resid(p):
        b = float(np.tanh(p[0])) * F
        off, M, _, _ = seed_at(fam, b, F, p[1:].reshape(S, 3))
        r = _prior_residuals(off, _upper_frame(M, ref), priors)
        return np.where(np.isfinite(r), r, 1e6)

    best = None
    for b in np.linspace(-0.99, 0.99, grid) * F:
        g0 = seed_at(fam, b, F)[3]
        p = np.concatenate([[np.arctanh(b / F)], g0.ravel()])
        c = float(np.sum(resid(p) ** 2))
        if best is None or c < best[0]:
            best = (c, p)
    sol = least_squares(resid, best[1], method="lm", xtol=1e-12, ftol=1e-12)
    p = sol.x if sol.cost * 2 <= best[0] else best[1]
    beta = float(np.tanh(p[0])) * F
    off, M, sig, _ = seed_at(fam, beta, F, p[1:].reshape(S, 3))
    return off, _upper_frame(M, ref), sig, beta
