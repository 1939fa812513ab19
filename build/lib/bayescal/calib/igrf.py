"""The site's total field from the IGRF for a place and date (through ``ppigrf``)."""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import math

import numpy as np

from bayescal.errors import InputError, MissingDependencyError

__all__ = ["IGRF_FIRST", "IGRF_LAST", "check_igrf_place_date", "igrf_total_field"]

#: Dates the coefficient file shipped with ppigrf 2.x (IGRF-14) covers.
IGRF_FIRST = _dt.date(1900, 1, 1)
IGRF_LAST = _dt.date(2030, 1, 1)


def _finite(value, key):
    if isinstance(value, bool):
        raise InputError(f"{key} must be a number, got {value!r}", column=key)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{key} must be a number, got {value!r}", column=key) from None
    if not math.isfinite(v):
        raise InputError(f"{key} must be finite, got {value!r}", column=key)
    return v


def check_igrf_place_date(latitude_deg, longitude_deg, altitude_m, date):
    """Check a place and date for the IGRF without computing it.

    Parameters
    ----------
    latitude_deg, longitude_deg, altitude_m : float
    date : datetime.date or str
        ``YYYY-MM-DD``.

    Returns
    -------
    datetime.date

    Raises
    ------
    InputError
        Whose ``column`` attribute is the offending key (``latitude_deg``,
        ``longitude_deg``, ``altitude_m`` or ``date``).
    """
    lat = _finite(latitude_deg, "latitude_deg")
    lon = _finite(longitude_deg, "longitude_deg")
    alt = _finite(altitude_m, "altitude_m")
    if not -90.0 <= lat <= 90.0:
        raise InputError(f"latitude_deg {lat:g} is outside -90..90", column="latitude_deg")
    if not -180.0 <= lon <= 360.0:
        raise InputError(f"longitude_deg {lon:g} is outside -180..360", column="longitude_deg")
    if not -12_000.0 <= alt <= 1_000_000.0:
        raise InputError(f"altitude_m {alt:g} is outside -12000..1000000 m", column="altitude_m")
    if isinstance(date, _dt.datetime):
        date = date.date()
    if not isinstance(date, _dt.date):
        try:
            date = _dt.date.fromisoformat(str(date))
        except ValueError:
            raise InputError(f"date {date!r} is not YYYY-MM-DD", column="date") from None
    if not IGRF_FIRST <= date <= IGRF_LAST:
        raise InputError(f"date {date} is outside the IGRF's validity ({IGRF_FIRST} to "
                         f"{IGRF_LAST})", column="date")
    return date


def igrf_total_field(latitude_deg, longitude_deg, altitude_m, date):
    """Total field (nT) of the IGRF at a geodetic place and a date.

    Parameters
    ----------
    latitude_deg, longitude_deg : float
        Geodetic latitude and longitude in degrees.
    altitude_m : float
        Height above the WGS84 ellipsoid in metres.
    date : datetime.date or str
        The date (``YYYY-MM-DD``), within :data:`IGRF_FIRST` .. :data:`IGRF_LAST`.

    Returns
    -------
    float
        ``|B|`` in nT.

    Raises
    ------
    InputError
        For a place or date the IGRF does not cover.
    """
    date = check_igrf_place_date(latitude_deg, longitude_deg, altitude_m, date)
    try:
        import ppigrf
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise MissingDependencyError(
            "the IGRF needs the 'ppigrf' package: pip install ppigrf"
        ) from exc
    when = _dt.datetime(date.year, date.month, date.day)
    with contextlib.redirect_stdout(io.StringIO()):  # ppigrf prints its warnings
        be, bn, bu = ppigrf.igrf(float(longitude_deg), float(latitude_deg),
                                 float(altitude_m) / 1000.0, when)
    total = float(np.sqrt(np.ravel(be)[0] ** 2 + np.ravel(bn)[0] ** 2 + np.ravel(bu)[0] ** 2))
    if not math.isfinite(total):  # pragma: no cover - guarded by the checks above
        raise InputError(f"the IGRF has no value for {date} at ({latitude_deg}, "
                         f"{longitude_deg})")
    return total
