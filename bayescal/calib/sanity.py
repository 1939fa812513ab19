"""Inputs that make no sense: wrong units, an array that never turned, coincident sensors.

Pure functions of arrays; each returns :class:`Finding` objects (or none) and
the caller decides what to do with them: :mod:`bayescal.pipeline` refuses a
``"refuse"`` finding (exit status 2) and turns a ``"warn"`` into a warning.

- :func:`units_check`: a typical magnitude (sensor readings, or ``F_ref``)
  against the field it should be (the array's ``[field]`` value or the IGRF):
  a factor of 1000 off is a recording in uT (or mG x 100, gauss x 1e5);
  anything more than :data:`REFUSE_FACTOR` off is refused, more than
  :data:`WARN_FACTOR` warned. Another check (real hardware's scale per
  count) can call it with its own thresholds.
- :func:`rotation_spread`: how far the field direction turned in the sensor
  frame, from the raw readings (independent of any fit: the covariance of the
  readings does not depend on the offset). An ellipsoid fit to readings that
  never turned fits the noise and looks perfect, so the fitted directions
  cannot tell; this can.
- :func:`coincident_positions`: pairs of sensors at the same position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["REFUSE_FACTOR", "UNROTATED_DEG", "WARN_FACTOR", "Finding", "coincident_positions",
           "rotation_spread", "unit_guess", "units_check"]

#: A magnitude this many times off (either way) is refused.
REFUSE_FACTOR = 10.0
#: A magnitude this many times off (either way) is warned about.
WARN_FACTOR = 1.5
#: Below this rms turn (deg) of the field direction the array is taken as never turned.
UNROTATED_DEG = 5.0
#: Coincident sensor positions: closer than this (m).
COINCIDENT_M = 1e-6

_UNITS = ((1e-3, "uT (x 1000 to get nT)"), (1e-5, "gauss or oersted (x 100000 to get nT)"),
          (1e-2, "mG (x 100 to get nT)"), (1e-9, "T (x 1e9 to get nT)"),
          (1e3, "pT (/ 1000 to get nT)"))


@dataclass
class Finding:
    """One thing that makes no sense.

    Attributes
    ----------
    level : str
        ``"refuse"`` or ``"warn"``.
    what : str
        What was checked (``"sensor s1"``, ``"F_ref"``).
    ratio : float
        Measured over expected (1 = as expected); NaN when not a ratio.
    message : str
        One line, in words.
    """

    level: str
    what: str
    ratio: float
    message: str


def unit_guess(ratio):
    """The unit that a magnitude ``ratio`` times the expected one suggests, or ``""``."""
    if not np.isfinite(ratio) or ratio <= 0:
        return ""
    for factor, text in _UNITS:
        if abs(np.log10(ratio / factor)) < 0.3:
            return text
    return ""


def units_check(magnitude, expected, what, refuse_factor=REFUSE_FACTOR,
                warn_factor=WARN_FACTOR, expected_what="the site's total field"):
    """Compare a typical magnitude with the field it should be.

    Parameters
    ----------
    magnitude : array_like
        Magnitudes (nT) per epoch (e.g. ``|B|`` of one sensor, or ``F_ref``);
        the median is compared.
    expected : float
        The expected total field (nT).
    what : str
        Its name in the message (``"sensor s1"``, ``"F_ref"``).
    refuse_factor, warn_factor : float
        Factors off (either way) that are refused or warned.
    expected_what : str
        The name of ``expected`` in the message.

    Returns
    -------
    Finding or None
    """
    m = np.asarray(magnitude, float)
    m = m[np.isfinite(m)]
    if not len(m) or not np.isfinite(expected) or expected <= 0:
        return None
    med = float(np.median(m))
    ratio = med / float(expected)
    off = max(ratio, 1.0 / ratio) if ratio > 0 else np.inf
    if off < warn_factor:
        return None
    guess = unit_guess(ratio)
    msg = (f"{what} has a median field of {med:.4g} nT against {expected_what} of "
           f"{expected:.5g} nT ({ratio:.3g} times it)"
           + (f": is it in {guess}?" if guess else
              ": wrong units or scale, or an offset (hard iron) of the field's size?"))
    return Finding("refuse" if off >= refuse_factor else "warn", what, ratio, msg)


def rotation_spread(readings, field_nT):
    """The rms angle (deg) by which the field direction turned, per sensor and axis.

    Parameters
    ----------
    readings : ndarray (N, S, 3) or (N, 3)
        Raw readings (nT).
    field_nT : float
        The total field (sets the radius of the sphere the readings lie on).

    Returns
    -------
    ndarray (S, 3) or (3,)
        Ascending; ``sqrt(eig(cov(x))) / F`` in degrees. A full-sphere turn
        gives about 33 deg on every axis (``sqrt(1/3)`` rad), a planar turn
        one near 0, an array that never turned only the noise (far below
        :data:`UNROTATED_DEG`).
    """
    x = np.asarray(readings, float)
    one = x.ndim == 2
    if one:
        x = x[:, None]
    out = np.zeros((x.shape[1], 3))
    if len(x) > 1 and field_nT > 0:
        for i in range(x.shape[1]):
            ev = np.clip(np.linalg.eigvalsh(np.cov(x[:, i].T)), 0.0, None)
            out[i] = np.degrees(np.sqrt(ev) / float(field_nT))
    return out[0] if one else out


def coincident_positions(positions, names, tol=COINCIDENT_M):
    """Pairs ``(a, b)`` of sensor names closer than ``tol`` (m), in order."""
    p = np.asarray(positions, float)
    out = []
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            if np.linalg.norm(p[i] - p[j]) < tol:
                out.append((names[i], names[j]))
    return out
