"""Array descriptions: the TOML file of interfaces.md section 2."""

from __future__ import annotations

import datetime as _dt
import os
import tomllib
from dataclasses import dataclass
from dataclasses import field as dc_field

import numpy as np

from .errors import InputError

__all__ = ["ArrayConfig", "FieldSpec", "SensorSpec", "read_array", "array_from_dict"]

SENSOR_TYPES = ("fluxgate", "mems")
_TOP_KEYS = {"name", "reference", "field", "sensors", "sensor_type", "priors", "acquisition",
             "description"}
_FIELD_KEYS = {"total_nT", "sd_nT", "latitude_deg", "longitude_deg", "altitude_m", "date",
               "inclination_deg", "declination_deg"}
_SENSOR_KEYS = {"name", "position_m", "sensor_type", "description"}


@dataclass
class SensorSpec:
    """One sensor of the array: its name and position (m) in the platform frame."""

    name: str
    position_m: np.ndarray
    sensor_type: str = "fluxgate"


@dataclass
class FieldSpec:
    """The site's total field: a value, or a place and date for the IGRF.

    ``inclination_deg`` and ``declination_deg`` are used only by the simulator
    (the direction of the simulated geomagnetic field).
    """

    total_nT: float | None = None
    sd_nT: float = 20.0
    latitude_deg: float | None = None
    longitude_deg: float | None = None
    altitude_m: float = 0.0
    date: str | None = None
    inclination_deg: float = 60.0
    declination_deg: float = 0.0

    def total(self):
        """The total field in nT (through the IGRF when given by place and date)."""
        if self.total_nT is not None:
            return float(self.total_nT)
        from .igrf import igrf_total_field

        return igrf_total_field(self.latitude_deg, self.longitude_deg, self.altitude_m, self.date)


@dataclass
class ArrayConfig:
    """A parsed array file.

    Attributes
    ----------
    name : str
    reference : str
        The sensor whose frame is the output frame.
    sensors : list of SensorSpec
    field : FieldSpec
    sensor_type : str
        ``"fluxgate"`` or ``"mems"``: chooses the default priors.
    priors : dict
        Overrides of the default priors (see :mod:`bayescal.priors`).
    acquisition : dict or None
        The ``[acquisition]`` table (wire columns and ``scale_nT``).
    path : str or None
    """

    name: str
    reference: str
    sensors: list
    field: FieldSpec = dc_field(default_factory=FieldSpec)
    sensor_type: str = "fluxgate"
    priors: dict = dc_field(default_factory=dict)
    acquisition: dict | None = None
    path: str | None = None

    @property
    def names(self):
        """Sensor names in file order."""
        return [s.name for s in self.sensors]

    @property
    def positions(self):
        """Sensor positions, shape (S, 3), in m."""
        return np.array([s.position_m for s in self.sensors], dtype=float).reshape(-1, 3)

    @property
    def ref_index(self):
        """Index of the reference sensor."""
        return self.names.index(self.reference)


def _num(value, what, path):
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{what} must be a number, got {value!r}", path)
    if not np.isfinite(value):
        raise InputError(f"{what} must be finite, got {value!r}", path)
    return float(value)


def _unknown(keys, allowed, where, path):
    extra = sorted(set(keys) - allowed)
    if extra:
        raise InputError(f"unknown key {extra[0]!r} in {where} (allowed: {', '.join(sorted(allowed))})",
                         path)


def array_from_dict(doc, path=None):
    """Build an :class:`ArrayConfig` from a parsed TOML document, validating it."""
    _unknown(doc, _TOP_KEYS, "the array file", path)
    sensors_doc = doc.get("sensors")
    if not isinstance(sensors_doc, list) or not sensors_doc:
        raise InputError("needs at least one [[sensors]] table", path)
    default_type = doc.get("sensor_type", "fluxgate")
    if default_type not in SENSOR_TYPES:
        raise InputError(f"sensor_type must be one of {SENSOR_TYPES}, got {default_type!r}", path)
    sensors = []
    for k, s in enumerate(sensors_doc, start=1):
        if not isinstance(s, dict):
            raise InputError(f"sensor {k} is not a table", path)
        _unknown(s, _SENSOR_KEYS, f"sensor {k}", path)
        name = s.get("name")
        if not isinstance(name, str) or not name or any(c in name for c in ", \t"):
            raise InputError(f"sensor {k} needs a name without commas or spaces, got {name!r}", path)
        if name in [x.name for x in sensors]:
            raise InputError(f"sensor name {name!r} appears twice", path)
        pos = s.get("position_m", [0.0, 0.0, 0.0])
        if not isinstance(pos, list) or len(pos) != 3:
            raise InputError(f"sensor {name!r}: position_m must be [x, y, z] in m, got {pos!r}", path)
        pos = np.array([_num(p, f"sensor {name!r} position_m", path) for p in pos])
        stype = s.get("sensor_type", default_type)
        if stype not in SENSOR_TYPES:
            raise InputError(f"sensor {name!r}: sensor_type must be one of {SENSOR_TYPES}", path)
        sensors.append(SensorSpec(name=name, position_m=pos, sensor_type=stype))
    names = [s.name for s in sensors]
    ref = doc.get("reference", names[0])
    if ref not in names:
        raise InputError(f"reference {ref!r} is not one of the sensors ({', '.join(names)})", path)
    fdoc = doc.get("field", {})
    if not isinstance(fdoc, dict):
        raise InputError("[field] must be a table", path)
    _unknown(fdoc, _FIELD_KEYS, "[field]", path)
    fs = FieldSpec()
    for key in ("total_nT", "sd_nT", "latitude_deg", "longitude_deg", "altitude_m",
                "inclination_deg", "declination_deg"):
        if key in fdoc:
            setattr(fs, key, _num(fdoc[key], f"[field] {key}", path))
    if fs.sd_nT <= 0:
        raise InputError("[field] sd_nT must be > 0", path)
    if "date" in fdoc:
        d = fdoc["date"]
        if isinstance(d, _dt.date):
            d = d.isoformat()
        fs.date = str(d)
    if fs.total_nT is None:
        place = (fs.latitude_deg, fs.longitude_deg, fs.date)
        if any(p is None for p in place) and fdoc:
            raise InputError("[field] needs total_nT, or latitude_deg, longitude_deg and date", path)
        if not fdoc:
            fs.total_nT = 50000.0
    elif fs.total_nT <= 0:
        raise InputError("[field] total_nT must be > 0", path)
    priors = doc.get("priors", {})
    if not isinstance(priors, dict):
        raise InputError("[priors] must be a table", path)
    acq = doc.get("acquisition")
    if acq is not None and not isinstance(acq, dict):
        raise InputError("[acquisition] must be a table", path)
    name = doc.get("name", os.path.splitext(os.path.basename(path))[0] if path else "array")
    return ArrayConfig(name=str(name), reference=ref, sensors=sensors, field=fs,
                       sensor_type=default_type, priors=priors, acquisition=acq, path=path)


def read_array(path):
    """Read and validate an array TOML file.

    Raises
    ------
    InputError
        Naming the file and what is wrong.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", path) from None
    return array_from_dict(doc, path)
