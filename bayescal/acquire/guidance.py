"""Guidance while acquiring: how good the calibration is so far and which way to turn next.

Pure functions of arrays; :mod:`bayescal.acquire.session` calls :func:`guide`
about once a second on the readings so far and shows the result.

The fast posterior
------------------
Per sensor, the scalar model of method.md section 2 with the site field F
held fixed: ``r_k = |U (x_k - O)| - F`` with noise sd sigma, parameters
``p = (O_x, O_y, O_z, U_xx, U_xy, U_xz, U_yy, U_yz, U_zz)`` (the names of
:data:`bayescal.calib.coverage.PARAMETER_NAMES`). :func:`fast_posterior`
finds the maximum a posteriori ``p`` (a few damped Gauss-Newton steps on at
most ``max_fit`` epochs, warm-started from the previous update, under the
array file's priors on O and on the matrix entries) and its Laplace covariance
``(J^T J / sigma^2 + P)^-1`` from *every* epoch (J: the residual's Jacobian,
P: the prior precision). sigma is the residuals' robust sd; epochs beyond 5
sigma (spikes) are left out. The noise's own sd is ``sigma / sqrt(2 n)``.
F's uncertainty (the ``[field]`` sd) sets the common scale and no attitude can
reduce it, so it is left out here; so is the sensors' small misalignment when
predicting what a sensor sees (a rotation of a few degrees does not change
which attitude helps). It knows less than the joint model of the whole array
(:mod:`bayescal.bayes`), which also uses the sensors' agreement epoch by epoch:
on a 12-s guided recording of the demo cross its offset sds were about 1.8 x
the final posterior's, with the means within 0.15 nT, so its forecasts are
conservative.

Where to turn
-------------
Holding the array at an attitude where the field has the unit direction d in
the array frame (the reference sensor's calibrated frame) adds, per epoch, one
row ``j(d)`` to a sensor's Jacobian; ``k`` epochs there change the variance of a
linear function ``a . p`` of its parameters to (Sherman-Morrison)::

    a' S a - (k / sigma^2) (a' S j)^2 / (1 + (k / sigma^2) j' S j)

:func:`predict_sd` evaluates that over a grid of candidate directions
(:func:`sphere_grid`) and the best one is where it is smallest. The *target*
``a`` is by default the worst-determined parameter: the largest ratio of its sd
to the sd that the same epochs spread uniformly over the sphere would give
(:func:`sphere_sd`); with an acceptance spec it is the component of the
requirement closest to failing (:mod:`bayescal.acquire.guidespec`).

In words
--------
Magnetometers cannot tell "down"; the field can. :func:`instruction` says
"down" for the direction of the field (at the site's inclination; north at an
inclination under 45 deg), which is what an operator can act on: "tilt the
+x arm down ~40 deg", "turn the array over (+z down)", "hold still here".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bayescal.acquire.guidespec import Target, forecast_spec
from bayescal.calib.coverage import PARAMETER_NAMES, _sphere_information
from bayescal.calib.misalignment import procrustes_rotation

__all__ = ["FastPosterior", "Guidance", "Target", "default_target", "direction_label",
           "fast_posterior", "guide", "instruction", "jacobian_rows", "predict_sd",
           "sphere_grid", "sphere_sd"]

_IU = np.triu_indices(3)
_U0 = np.eye(3)[_IU]
UNITS = ("nT",) * 3 + ("ppm",) * 6
DISPLAY = (1.0,) * 3 + (1e6,) * 6
ENTRY = ("O_x", "O_y", "O_z", "U_xx", "U_xy", "U_xz", "U_yy", "U_yz", "U_zz")
SPIKE = 5.0


def sphere_grid(m=200):
    """``m`` nearly evenly spread unit directions (a Fibonacci sphere), shape (m, 3)."""
    i = np.arange(m) + 0.5
    z = 1.0 - 2.0 * i / m
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _unpack(p):
    U = np.zeros((3, 3))
    U[_IU] = p[3:]
    return p[:3], U


def jacobian_rows(x, offset, upper, F):
    """Residuals ``|U (x - O)| - F`` (N,) and their Jacobian (N, 9) w.r.t. ``p``."""
    d = np.asarray(x, float) - offset
    b = d @ upper.T
    nb = np.linalg.norm(b, axis=1)
    n = b / nb[:, None]
    J = np.empty((len(d), 9))
    J[:, :3] = -n @ upper
    for c, (i, j) in enumerate(zip(*_IU, strict=True)):
        J[:, 3 + c] = n[:, i] * d[:, j]
    return nb - F, J


def sphere_sd(n, noise, F):
    """The sd of each parameter from ``n`` epochs spread uniformly over the sphere, (S, 9)."""
    ref = np.sqrt(np.diag(np.linalg.inv(_sphere_information())))
    scale = np.concatenate([np.ones(3), np.full(6, 1.0 / F)])
    return np.asarray(noise, float)[:, None] * (ref * scale)[None] / np.sqrt(max(n, 1))


@dataclass
class FastPosterior:
    """A Laplace approximation of each sensor's scalar calibration from the epochs so far.

    Attributes
    ----------
    n : int
        Epochs used.
    F : float
        The site field (held fixed).
    mean : ndarray (S, 9)
        The MAP parameters (``O``, then the upper triangle of ``U``).
    cov : ndarray (S, 9, 9)
        Their Laplace covariance.
    noise, rms : ndarray (S,)
        Robust sd and RMS of the scalar residual (nT).
    rotations : ndarray (S, 3, 3)
        Each sensor's calibrated frame onto the reference's (``b_ref = R b``).
    fitted : bool
        False while there are too few epochs for a fit (the prior alone).
    prior_sd : ndarray (9,)
    """

    n: int
    F: float
    mean: np.ndarray
    cov: np.ndarray
    noise: np.ndarray
    rms: np.ndarray
    rotations: np.ndarray
    fitted: bool
    prior_sd: np.ndarray

    @property
    def sd(self):
        """Posterior sd of each parameter, (S, 9)."""
        return np.sqrt(np.diagonal(self.cov, axis1=1, axis2=2))

    @property
    def noise_sd(self):
        """Posterior sd of each sensor's noise sd (nT)."""
        return self.noise / np.sqrt(2.0 * max(self.n, 1))

    def inflation(self):
        """Each parameter's sd over the uniform-sphere sd of as many epochs, (S, 9)."""
        return self.sd / sphere_sd(self.n, self.noise, self.F)

    def offsets_uppers(self):
        """``(O (S, 3), U (S, 3, 3))`` of the MAP."""
        parts = [_unpack(p) for p in self.mean]
        return np.array([o for o, _ in parts]), np.array([u for _, u in parts])


def _prior(priors):
    diag, off = priors.entry_sd()
    sd = np.array([priors.offset_sd_nT] * 3 + [diag if i == j else off
                                                 for i, j in zip(*_IU, strict=True)])
    return np.concatenate([np.zeros(3), _U0]), sd


def fast_posterior(readings, F, priors, previous=None, ref_index=0, max_fit=3000, iterations=4,
                   min_epochs=20, max_info=200_000, n_total=None):
    """The MAP and Laplace covariance of every sensor's scalar calibration.

    Parameters
    ----------
    readings : ndarray (N, S, 3)
        Raw readings so far (nT).
    F : float
        The site's total field (nT).
    priors : Priors
        The array's priors (:func:`bayescal.bayes.priors.priors_for`).
    previous : FastPosterior, optional
        The last update: its MAP is the starting point.
    ref_index : int
        The reference sensor (its calibrated frame is the array frame).
    max_fit : int
        At most this many epochs (evenly strided) enter the Gauss-Newton steps;
        the covariance uses all of them (up to ``max_info``).
    iterations : int
        Damped Gauss-Newton steps per update.
    min_epochs : int
        Below this the posterior is the prior (``fitted`` False).
    max_info : int
        Beyond this many epochs the information is that of an evenly strided
        subset scaled up to all of them (a sum of similar terms; it keeps a long
        session at kHz rates cheap).
    n_total : int, optional
        How many epochs ``readings`` stand for, when they are an even
        decimation of more (the live session keeps a few hundred a second).

    Returns
    -------
    FastPosterior
    """
    x = np.asarray(readings, float).reshape(len(readings), -1, 3)
    N, S = x.shape[:2]
    n_eff = max(int(n_total or N), N)
    F = float(F)
    p0, psd = _prior(priors)
    P = np.diag(1.0 / psd**2)
    if previous is not None and previous.mean.shape[0] == S:
        mean = previous.mean.copy()
        noise = previous.noise.copy()
    else:
        mean = np.tile(p0, (S, 1))
        if N:  # the midrange centre once the array has turned through more than the field
            span = x.max(axis=0) - x.min(axis=0)
            turned = np.all(span > F, axis=1)
            mean[turned, :3] = ((x.max(axis=0) + x.min(axis=0)) / 2.0)[turned]
        noise = np.full(S, max(priors.noise_median_nT, 1e-9))
    if N < min_epochs:
        cov = np.tile(np.linalg.inv(P), (S, 1, 1))
        return FastPosterior(n_eff, F, mean, cov, noise, np.full(S, np.nan),
                             np.tile(np.eye(3), (S, 1, 1)), False, psd)
    stride = max(1, -(-N // max_fit))
    info_stride = max(1, -(-N // max_info))  # a long session: an evenly strided subset
    info_scale = n_eff / len(range(0, N, info_stride))
    cov = np.empty((S, 9, 9))
    rms = np.empty(S)
    for s in range(S):
        xs = x[::stride, s]
        p = mean[s]
        sig = noise[s]
        lam = 1e-3
        for it in range(iterations):
            r, J = jacobian_rows(xs, *_unpack(p), F)
            sig = max(1.4826 * np.median(np.abs(r - np.median(r))), 1e-9 * F)
            w = (np.abs(r) <= SPIKE * sig) | (it == 0)  # spikes are judged after one step
            scale = n_eff / max(w.sum(), 1)  # the strided epochs stand for all of them
            H = scale * (J[w].T @ J[w]) / sig**2 + P
            g = scale * (J[w].T @ r[w]) / sig**2 + P @ (p - p0)
            obj = scale * np.sum(r[w] ** 2) / sig**2 + np.sum(((p - p0) / psd) ** 2)
            while True:
                step = np.linalg.solve(H + lam * np.diag(np.diag(H)), -g)
                q = p + step
                rq = jacobian_rows(xs, *_unpack(q), F)[0]
                new = scale * np.sum(rq[w] ** 2) / sig**2 + np.sum(((q - p0) / psd) ** 2)
                if new <= obj or lam > 1e6:
                    break
                lam *= 10.0
            if new <= obj:
                p, lam = q, max(lam / 10.0, 1e-6)
        if not np.all(np.isfinite(p)):
            p = p0.copy()
        r, J = jacobian_rows(x[::info_stride, s], *_unpack(p), F)
        sig = max(1.4826 * np.median(np.abs(r - np.median(r))), 1e-9 * F)
        w = np.abs(r) <= SPIKE * sig
        if not w.any():
            w[:] = True
        cov[s] = np.linalg.inv(info_scale * (J[w].T @ J[w]) / sig**2 + P)
        mean[s], noise[s] = p, sig
        rms[s] = np.sqrt(np.mean(r[w] ** 2)) if w.any() else np.nan
    post = FastPosterior(n_eff, F, mean, cov, noise, rms, np.tile(np.eye(3), (S, 1, 1)), True, psd)
    O, U = post.offsets_uppers()
    xs = x[::stride]
    b = np.einsum("sij,nsj->nsi", U, xs - O[None])
    for s in range(S):
        if s != ref_index:
            post.rotations[s] = procrustes_rotation(b[:, s], b[:, ref_index])
    return post


def predict_sd(post, sensor, a, directions, k):
    """The sd of ``a . p`` of one sensor after ``k`` more epochs at each candidate direction.

    Parameters
    ----------
    post : FastPosterior
    sensor : int
    a : ndarray (9,)
        The target: a linear function of the sensor's parameters.
    directions : ndarray (M, 3)
        Unit field directions in the array frame.
    k : int

    Returns
    -------
    ndarray (M,)
    """
    O, U = _unpack(post.mean[sensor])
    b = post.F * np.asarray(directions, float) @ post.rotations[sensor]  # R^T d, as rows
    x = O + np.linalg.solve(U, b.T).T
    _, J = jacobian_rows(x, O, U, post.F)
    Sg = post.cov[sensor]
    Sa = Sg @ a
    lam = k / post.noise[sensor] ** 2
    v = a @ Sa - lam * (J @ Sa) ** 2 / (1.0 + lam * np.einsum("mi,ij,mj->m", J, Sg, J))
    return np.sqrt(np.maximum(v, 0.0))


def _sd_at(post, target, reading, k):
    """The target's sd after ``k`` more epochs exactly like ``reading`` (3,) of its sensor."""
    s = target.sensor
    if not post.fitted:
        return target.sd
    _, J = jacobian_rows(np.asarray(reading, float)[None], *_unpack(post.mean[s]), post.F)
    Sg, lam = post.cov[s], k / post.noise[s] ** 2
    Sa = Sg @ target.a
    v = target.a @ Sa - lam * float(J[0] @ Sa) ** 2 / (1.0 + lam * float(J[0] @ Sg @ J[0]))
    return float(np.sqrt(max(v, 0.0)))


def default_target(post, names):
    """The worst-determined parameter (largest sd relative to a uniform sphere's)."""
    infl = post.inflation()
    s, j = np.unravel_index(int(np.argmax(infl)), infl.shape)
    a = np.zeros(9)
    a[j] = DISPLAY[j]
    return Target(sensor=int(s), name=f"{names[s]} {PARAMETER_NAMES[j]} ({ENTRY[j]})", a=a,
                  sd=float(post.sd[s, j] * DISPLAY[j]), unit=UNITS[j])


def _labels():
    out = []
    for v in np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T:
        if np.any(v):
            lab = "".join(("+" if c > 0 else "-") + a for c, a in zip(v, "xyz", strict=True) if c)
            out.append((lab, v / np.linalg.norm(v)))
    return out


_LABELS = _labels()


def direction_label(v):
    """The nearest of the 26 axis, edge and corner directions, as ``+x``, ``+x-z``, ``-x+y+z``."""
    v = np.asarray(v, float)
    return max(_LABELS, key=lambda lv: float(lv[1] @ v))[0]


def instruction(current, best, inclination_deg=60.0, hold_deg=15.0):
    """What the operator should do to bring the field from ``current`` to ``best``.

    Parameters
    ----------
    current, best : ndarray (3,)
        Unit field directions in the array frame, now and wanted.
    inclination_deg : float
        The site's inclination: "down" is along the field where it dips 45 deg
        or more (north where it dips less; "up" in the south, where it points up).
    hold_deg : float
        Closer than this: hold still.

    Returns
    -------
    str
    """
    c = np.asarray(current, float) / np.linalg.norm(current)
    d = np.asarray(best, float) / np.linalg.norm(best)
    angle = float(np.degrees(np.arccos(np.clip(c @ d, -1.0, 1.0))))
    down = ("down" if inclination_deg >= 45.0 else "up" if inclination_deg <= -45.0
            else "towards magnetic north")
    if angle < hold_deg:
        return "hold still here"
    if angle > 135.0:
        lab = direction_label(d)
        if lab in ("+z", "-z"):
            return f"turn the array upside down ({lab} {down})"
        return f"turn the array over ({lab} {down})"
    t = d - (c @ d) * c  # the array-frame direction that has to come round to the field
    lab = direction_label(t)
    part = "arm" if len(lab) == 2 else "corner" if len(lab) == 6 else "side"
    return f"tilt the {lab} {part} {down} ~{5 * round(angle / 5):.0f} deg"


@dataclass
class Guidance:
    """One update of the guidance.

    Attributes
    ----------
    posterior : FastPosterior
    target : Target
    current : ndarray (3,)
        The field's direction in the array frame now (last epochs, reference sensor).
    best : ndarray (3,)
        The field direction to turn to.
    sd_now, sd_best : float
        The target's sd now and predicted after ``k`` epochs at ``best`` (display units).
    sd_here : float
        Predicted after ``k`` epochs where the array is now.
    k : int
    instruction : str
    fit_ratio : float
        The worst sensor's residual RMS over its noise sd (about 1 when the model fits).
    spec : object or None
        :class:`bayescal.acquire.guidespec.SpecForecast` in ``--spec`` mode.
    """

    posterior: FastPosterior
    target: Target
    current: np.ndarray
    best: np.ndarray
    sd_now: float
    sd_best: float
    sd_here: float
    k: int
    instruction: str
    fit_ratio: float
    spec: object = None
    notes: list = field(default_factory=list)

    def lines(self):
        """The guidance as a few lines of text (fit, target, instruction)."""
        post = self.posterior
        if not post.fitted:
            return ["fit      waiting for epochs", "target   -",
                    "next     turn the array slowly through many attitudes"]
        i = int(np.argmax(np.nan_to_num(post.rms / post.noise, nan=np.inf)))
        fit = (f"fit      rms {post.rms[i]:.3g} nT vs noise {post.noise[i]:.3g} nT "
               f"(x{self.fit_ratio:.2f}, worst sensor)")
        tgt = (f"target   {self.target.name}  sd {self.target.sd:.3g} {self.target.unit}"
               f" -> {self.sd_best:.3g} after {self.k} epochs there")
        out = [fit, tgt]
        if self.spec is not None:
            out.append("spec     " + self.spec.summary())
        out.append(f"next     {self.instruction}")
        return out


def guide(readings, F, priors, names=None, ref_index=0, previous=None, k=100, directions=None,
          inclination_deg=60.0, spec=None, seed=0, hold_deg=15.0, near_tol=0.1, n_total=None):
    """One guidance update from the readings so far.

    Parameters
    ----------
    readings : ndarray (N, S, 3)
        Raw readings (nT).
    F : float
        The site field (nT).
    priors : Priors
    names : list of str, optional
    ref_index : int
        The reference sensor: its calibrated frame is the array frame.
    previous : Guidance, optional
        The last update (warm start).
    k : int
        Epochs the operator would hold at the next attitude.
    directions : ndarray (M, 3), optional
        Candidate field directions (array frame); :func:`sphere_grid` by default.
    inclination_deg : float
        For the words (:func:`instruction`).
    spec : Spec, optional
        Target the requirement closest to failing (:mod:`bayescal.acquire.guidespec`).
    seed : int
        For the spec's Monte Carlo probabilities.
    hold_deg : float
        Closer than this to the best attitude: "hold still here".
    near_tol : float
        Of the candidates whose forecast sd is within this fraction of the
        smallest, the one nearest to the present attitude is advised.
    n_total : int, optional
        The epochs that ``readings`` stand for (see :func:`fast_posterior`).

    Returns
    -------
    Guidance
    """
    x = np.asarray(readings, float)
    S = x.shape[1]
    names = names or [f"sensor {i + 1}" for i in range(S)]
    post = fast_posterior(x, F, priors, previous.posterior if previous is not None else None,
                          ref_index, n_total=n_total)
    directions = sphere_grid() if directions is None else np.asarray(directions, float)
    forecast = None
    if spec is not None and post.fitted:
        forecast = forecast_spec(post, spec, names, seed=seed)
        target = forecast.target or default_target(post, names)
    else:
        target = default_target(post, names)
    O, U = post.offsets_uppers()
    if post.fitted:
        cur = U[ref_index] @ (x[-1, ref_index] - O[ref_index])
    else:
        cur = x[-1, ref_index] - O[ref_index] if len(x) else None
    cur = np.array([0.0, 0.0, 1.0]) if cur is None or not np.linalg.norm(cur) > 0 else cur
    cur = cur / np.linalg.norm(cur)
    sd = predict_sd(post, target.sensor, target.a, directions, k)
    # of the directions nearly as good as the best, the nearest: less turning, more epochs there
    # holding still is forecast from the target sensor's own last reading (exact, not predicted)
    sd_here = _sd_at(post, target, x[-1, target.sensor], k) if len(x) else target.sd
    good = sd <= sd.min() * (1.0 + near_tol)
    if sd_here > sd.min() * (1.0 + near_tol):  # staying is not good enough: really turn
        good &= directions @ cur < np.cos(np.radians(hold_deg))
    near = np.flatnonzero(good) if good.any() else np.array([int(np.argmin(sd))])
    ib = near[int(np.argmax(directions[near] @ cur))]
    best = directions[ib]
    words = instruction(cur, best, inclination_deg, hold_deg)
    ratio = float(np.max(post.rms / post.noise)) if post.fitted else float("nan")
    return Guidance(posterior=post, target=target, current=cur, best=best,
                    sd_now=target.sd, sd_best=float(sd[ib]), sd_here=sd_here, k=int(k),
                    instruction=words, fit_ratio=ratio, spec=forecast)
