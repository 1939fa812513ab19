"""Default priors of the sensor errors, for fluxgate and MEMS sensors.

The defaults are set to *contain real hardware* (docs/method.md section 7
gives the sources): a fluxgate on a platform has offsets (bias plus the
platform's hard iron) of hundreds of nT, scale errors of ~2 %, axes ~0.5 deg
off orthogonal, ~1 % soft iron and ~0.5-1 deg mounting misalignment; a MEMS
(AMR) sensor on a board, such as the HMC5883L or QMC5883L, has offsets of
tens of thousands of nT, scale errors of ~5 % and noise of hundreds of nT.

The simulator does NOT draw from these priors: by default it draws a good
build (:data:`bayescal.simulate.GOOD_BUILD`), and for honesty studies from its
own table of hardware ranges (:data:`bayescal.simulate.HARDWARE_RANGES`), so
that a study checks the calibration against hardware, not against what the
model assumes. Every value can be overridden in the array file's ``[priors]``
table, e.g.::

    [priors]
    offset_sd_nT = 300.0
    noise_median_nT = 2.0
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

from bayescal.errors import InputError

__all__ = ["SENSOR_TYPES", "Priors", "default_priors", "priors_for", "widened"]


@dataclass(frozen=True)
class Priors:
    """Prior scales of one sensor's errors (all sds of zero-mean normals).

    Attributes
    ----------
    offset_sd_nT : float
        Total offset O = C_SF C_NO B_HI + B_m0 (bias and hard iron), per axis.
    scale_sd : float
        Scale factor error k - 1.
    nonorth_sd_deg : float
        Each of psi, theta, phi.
    soft_iron_sd : float
        Each independent entry of the symmetric soft-iron matrix K.
    misalignment_sd_deg : float
        Each component of the mounting rotation vector (non-reference sensors).
    noise_median_nT, noise_log_sd : float
        Log-normal prior of the noise sd per axis.
    matrix_sd_scale : float
        How many times wider than the physical errors the Bayesian model's
        normal prior on matrix entries is (weakly informative by default).
    """

    offset_sd_nT: float
    scale_sd: float
    nonorth_sd_deg: float
    soft_iron_sd: float
    misalignment_sd_deg: float
    noise_median_nT: float
    noise_log_sd: float = 1.0
    matrix_sd_scale: float = 3.0

    def entry_sd(self):
        """Prior sd of the off-diagonal and diagonal entries of M - I (dimensionless)."""
        import math

        rad = math.pi / 180.0
        off = math.sqrt((self.nonorth_sd_deg * rad) ** 2 + (self.misalignment_sd_deg * rad) ** 2
                        + self.soft_iron_sd ** 2)
        diag = math.sqrt(self.scale_sd ** 2 + self.soft_iron_sd ** 2)
        return diag * self.matrix_sd_scale, off * self.matrix_sd_scale


#: The documented defaults (docs/method.md section 7). Each sd is chosen so that the
#: hardware ranges of the sources sit within about 2 prior sds.
_DEFAULTS = {
    # offsets: sensor bias (few nT to ~50 nT) plus platform hard iron (100s of nT);
    # scale 2 %, non-orthogonality 0.5 deg, soft iron 1 %, misalignment 1 deg
    "fluxgate": Priors(offset_sd_nT=300.0, scale_sd=0.02, nonorth_sd_deg=0.5, soft_iron_sd=0.01,
                       misalignment_sd_deg=1.0, noise_median_nT=1.0, matrix_sd_scale=1.5),
    # offsets: AMR bridge offset plus board hard iron, 10,000s of nT (up to ~100,000);
    # gain tolerance 5 %, non-orthogonality ~1 deg, soft iron ~3 %, noise 100s of nT
    "mems": Priors(offset_sd_nT=30000.0, scale_sd=0.05, nonorth_sd_deg=1.0, soft_iron_sd=0.03,
                   misalignment_sd_deg=2.0, noise_median_nT=200.0, matrix_sd_scale=1.5),
}

SENSOR_TYPES = tuple(_DEFAULTS)


def default_priors(sensor_type="fluxgate"):
    """The documented default :class:`Priors` of a sensor type (``fluxgate`` or ``mems``)."""
    try:
        return _DEFAULTS[sensor_type]
    except KeyError:
        raise InputError(f"unknown sensor_type {sensor_type!r} (fluxgate or mems)") from None


def priors_for(sensor_type="fluxgate", overrides=None, path=None):
    """Default priors with the array file's ``[priors]`` overrides applied."""
    base = default_priors(sensor_type)
    overrides = dict(overrides or {})
    known = {f.name for f in fields(Priors)}
    for k, v in overrides.items():
        if k not in known:
            raise InputError(f"unknown key {k!r} in [priors] (allowed: {', '.join(sorted(known))})",
                             path)
        if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
            raise InputError(f"[priors] {k} must be a positive number, got {v!r}", path)
    return replace(base, **{k: float(v) for k, v in overrides.items()})


def as_dict(p):
    """The priors as a plain dict (for reports and diagnostics)."""
    return asdict(p)


def widened(p, **factors):
    """A copy of ``p`` with some sds multiplied by factors (``offset_sd_nT=3.0``, ...)."""
    return replace(p, **{k: getattr(p, k) * float(f) for k, f in factors.items()})
