"""The site's total field from the IGRF for a place and date (through ``ppigrf``)."""

from __future__ import annotations

import datetime as _dt

import numpy as np

from .errors import InputError, MissingDependencyError

__all__ = ["igrf_total_field"]


def igrf_total_field(latitude_deg, longitude_deg, altitude_m, date):
    """Total field (nT) of the IGRF at a geodetic place and a date.

    Parameters
    ----------
    latitude_deg, longitude_deg : float
        Geodetic latitude and longitude in degrees.
    altitude_m : float
        Height above the WGS84 ellipsoid in metres.
    date : datetime.date or str
        The date (``YYYY-MM-DD``); the IGRF is valid from 1900 to its last epoch + 5 years.

    Returns
    -------
    float
        ``|B|`` in nT.
    """
    try:
        import ppigrf
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise MissingDependencyError(
            "the IGRF needs the 'ppigrf' package: pip install ppigrf"
        ) from exc
    if isinstance(date, str):
        try:
            date = _dt.date.fromisoformat(date)
        except ValueError:
            raise InputError(f"date {date!r} is not YYYY-MM-DD") from None
    if not -90.0 <= float(latitude_deg) <= 90.0:
        raise InputError(f"latitude_deg {latitude_deg} is outside -90..90")
    when = _dt.datetime(date.year, date.month, date.day)
    if not 1900 <= when.year <= 2030:
        raise InputError(f"date {date} is outside the IGRF's validity (1900-2030)")
    be, bn, bu = ppigrf.igrf(float(longitude_deg), float(latitude_deg),
                             float(altitude_m) / 1000.0, when)
    return float(np.sqrt(np.ravel(be)[0] ** 2 + np.ravel(bn)[0] ** 2 + np.ravel(bu)[0] ** 2))
