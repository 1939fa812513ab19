"""The ``--spec`` mode of the guidance: the requirement closest to failing, and a forecast.

From a :class:`~bayescal.acquire.guidance.FastPosterior`, :func:`forecast_spec`
draws calibrations from each sensor's Laplace Gaussian and gives, per
requirement of an acceptance spec (:mod:`bayescal.qa.accept`), the probability
that it holds for every sensor at once, as ``bayescal accept`` will judge it on
the posterior:

================================ ===========================================
``offset_abs_max_nT``            from the draws of O (attitude decides it)
``scale_error_max``              from the draws of U (attitude decides it)
``nonorthogonality_max_deg``     from the draws of U (attitude decides it)
``noise_nT_max``                 normal, sd ``sigma / sqrt(2 n)``
``tmi_rms_nT_max``               the live fit's residual RMS (point)
``misalignment_max_deg``         the live rotation onto the reference (point)
``tensor_rms_nT_per_m_max``      not forecast (needs the whole calibration)
================================ ===========================================

The *target* is the component (sensor and axis) with the smallest margin
``(limit - |value|) / sd`` in the attitude-dependent requirement with the lowest
probability, leaving out components beyond their limit by more than
:data:`DECIDED` sd (they fail whatever comes, which the summary says); its
sd is a linear function of that sensor's parameters (by finite differences),
which :func:`bayescal.acquire.guidance.predict_sd` can forecast for every
candidate attitude. The spec is *predicted to pass* when every
forecast requirement has at least the spec's probability, the fit is good
(residual RMS within 1.5 x the noise) and the data, not the prior, decide every
parameter (no sd above :data:`bayescal.calib.coverage.POOR` times what as many
epochs over the whole sphere would give: the coverage ``calibrate`` asks for).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from bayescal.calib.coverage import POOR
from bayescal.calib.geometry import rotation_vector_deg, scale_nonorth

__all__ = ["RequirementForecast", "SpecForecast", "Target", "forecast_spec"]

ATTITUDE = ("offset_abs_max_nT", "scale_error_max", "nonorthogonality_max_deg")
_IU = np.triu_indices(3)
_DISPLAY = {"offset_abs_max_nT": (1.0, "nT", "offset", "xyz"),
            "scale_error_max": (1e6, "ppm", "scale", "xyz"),
            "nonorthogonality_max_deg": (1.0, "deg", "nonorth", ("psi", "theta", "phi"))}
SHORT = {"offset_abs_max_nT": "offset", "scale_error_max": "scale",
         "nonorthogonality_max_deg": "nonorth", "noise_nT_max": "noise",
         "tmi_rms_nT_max": "tmi", "misalignment_max_deg": "misalign",
         "tensor_rms_nT_per_m_max": "tensor"}
FIT_OK = 1.5
DECIDED = 3.0  # a component more than this many sd beyond its limit fails whatever comes


@dataclass
class Target:
    """What the guidance tries to pin down.

    Attributes
    ----------
    sensor : int
    name : str
        E.g. ``"s3 scale_z (U_zz)"`` or ``"s2 offset_x [offset_abs_max_nT]"``.
    a : ndarray (9,)
        The linear function of the sensor's parameters (in display units).
    sd : float
        Its posterior sd now (display units).
    unit : str
    requirement : str or None
        The spec's key, in ``--spec`` mode.
    """

    sensor: int
    name: str
    a: np.ndarray
    sd: float
    unit: str
    requirement: str | None = None


@dataclass
class RequirementForecast:
    """One requirement's forecast.

    Attributes
    ----------
    key : str
    probability : float or None
        That it holds for every sensor at once (None: not forecast).
    worst : float
        The worst value of the point estimate.
    where : str
    margin : float
        The smallest ``(limit - |value|) / sd`` over sensors and components.
    note : str
    """

    key: str
    probability: float | None
    worst: float = float("nan")
    where: str = ""
    margin: float = float("inf")
    note: str = ""


@dataclass
class SpecForecast:
    """The forecast of a spec from the fast posterior (see :func:`forecast_spec`)."""

    spec: object
    requirements: list
    target: object
    passes: bool
    fit_ok: bool
    covered: bool = True

    def summary(self):
        """One line: each requirement's probability, and whether the spec is predicted to pass."""
        parts = []
        for r in self.requirements:
            p = "-" if r.probability is None else f"{np.floor(r.probability * 100) / 100:.2f}"
            parts.append(f"{SHORT.get(r.key, r.key)} {p}")
        verdict = ("predicted to PASS" if self.passes else
                   "not yet: coverage" if not self.covered else
                   "not yet: fit" if not self.fit_ok else
                   f"not yet: P < {self.spec.probability:g}")
        return "P " + " ".join(parts) + f"  {verdict}"


def _derived(U):
    """``|k - 1|`` and the angles (deg) of U (..., 3, 3)."""
    k, ang = scale_nonorth(U)
    return np.abs(k - 1.0), ang


def _gradient(key, p, comp):
    """The gradient (9,) w.r.t. ``p`` of one component of an attitude-dependent requirement."""
    g = np.zeros(9)
    if key == "offset_abs_max_nT":
        g[comp] = np.sign(p[comp]) or 1.0
        return g
    h = 1e-7
    for c in range(6):
        vals = []
        for sgn in (1.0, -1.0):
            q = p.copy()
            q[3 + c] += sgn * h
            U = np.zeros((3, 3))
            U[_IU] = q[3:]
            k, ang = scale_nonorth(U)
            vals.append((k - 1.0)[comp] if key == "scale_error_max" else ang[comp])
        g[3 + c] = (vals[0] - vals[1]) / (2 * h)
    return g


def forecast_spec(post, spec, names, seed=0, draws=1000):
    """Forecast each requirement of ``spec`` and pick the target.

    Parameters
    ----------
    post : FastPosterior
    spec : Spec
        From :func:`bayescal.qa.accept.read_spec`.
    names : list of str
    seed : int
        For the Monte Carlo draws.
    draws : int

    Returns
    -------
    SpecForecast
    """
    rng = np.random.default_rng(seed)
    S = post.mean.shape[0]
    # a symmetric square root, robust where the covariance is only semi-definite
    # (a planar turn leaves directions the prior alone bounds, at rounding level)
    w, V = np.linalg.eigh(0.5 * (post.cov + np.swapaxes(post.cov, -1, -2)))
    L = V * np.sqrt(np.clip(w, 0.0, None))[..., None, :]
    p = post.mean[:, None, :] + np.einsum("sij,sdj->sdi", L, rng.normal(size=(S, draws, 9)))
    U = np.zeros((S, draws, 3, 3))
    U[..., _IU[0], _IU[1]] = p[..., 3:]
    O0, U0 = post.offsets_uppers()
    values = {"offset_abs_max_nT": (np.abs(p[..., :3]), np.abs(O0))}
    dk, dang = _derived(U)
    pk, pang = _derived(U0)
    values["scale_error_max"] = (dk, pk)
    values["nonorthogonality_max_deg"] = (np.abs(dang), np.abs(pang))
    out, cands = [], []
    for key, limit in spec.requirements.items():
        if key in values:
            v, point = values[key]
            holds = np.all(v <= limit, axis=(0, 2))
            sd = np.std(v, axis=1)
            margin = (limit - point) / np.maximum(sd, 1e-300)
            s, c = np.unravel_index(int(np.argmin(margin)), margin.shape)
            comps = _DISPLAY[key][3]
            r = RequirementForecast(key, float(np.mean(holds)), float(point.max()),
                                    f"{names[s]} {comps[c]}", float(margin[s, c]))
            if margin[s, c] > -DECIDED:
                cands.append((r.probability, r.margin, key, int(s), int(c)))
            else:  # it must hold for every sensor and component at once
                r.note = f"fails for sure ({r.where}): more turning cannot help"
        elif key == "noise_nT_max":
            prob = float(np.prod(ndtr((limit - post.noise) / post.noise_sd)))
            i = int(np.argmax(post.noise))
            r = RequirementForecast(key, prob, float(post.noise[i]), names[i])
        elif key == "tmi_rms_nT_max":
            i = int(np.nanargmax(post.rms))
            r = RequirementForecast(key, float(np.all(post.rms <= limit)), float(post.rms[i]),
                                    names[i], note="point estimate")
        elif key == "misalignment_max_deg":
            ang = np.linalg.norm(rotation_vector_deg(post.rotations), axis=-1)
            i = int(np.argmax(ang))
            r = RequirementForecast(key, float(np.all(ang <= limit)), float(ang[i]), names[i],
                                    note="point estimate")
        else:
            r = RequirementForecast(key, None, note="not forecast live (checked by accept)")
        out.append(r)
    target = None
    if cands:
        _, _, key, s, c = min(cands)
        scale, unit, short, comps = _DISPLAY[key]
        a = _gradient(key, post.mean[s], c) * scale
        sd = float(np.sqrt(a @ post.cov[s] @ a))
        target = Target(sensor=s, name=f"{names[s]} {short}_{comps[c]} [{key}]", a=a, sd=sd,
                        unit=unit, requirement=key)
    fit_ok = bool(np.all(post.rms <= FIT_OK * post.noise))
    covered = bool(np.all(post.inflation() <= POOR))
    passes = fit_ok and covered and all(r.probability is None or r.probability >= spec.probability
                            for r in out)
    return SpecForecast(spec=spec, requirements=out, target=target, passes=passes,
                        fit_ok=fit_ok, covered=covered)
