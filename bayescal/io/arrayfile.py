"""Array descriptions: the TOML file of interfaces.md section 2.

:func:`read_array` validates everything it reads and names the file, line and
column of the first problem: bad TOML, an unknown key, a sensor name given
twice, a position that is not three numbers, a reference that is not one of
the sensors, a ``[field]`` given neither by ``total_nT`` nor by
``latitude_deg``, ``longitude_deg`` and ``date`` (for the IGRF).
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import re
from dataclasses import dataclass
from dataclasses import field as dc_field
from dataclasses import fields as dc_fields

import numpy as np

from bayescal.calib.sanity import coincident_positions
from bayescal.errors import InputError
from bayescal.io.textio import TomlLocator, read_toml

__all__ = ["ACQUISITION_KEYS", "ArrayConfig", "FieldSpec", "SensorSpec", "array_from_dict",
           "read_array"]

SENSOR_TYPES = ("fluxgate", "mems")
_TOP_KEYS = {"name", "reference", "field", "sensors", "sensor_type", "priors", "acquisition",
             "description"}
_FIELD_KEYS = {"total_nT", "sd_nT", "latitude_deg", "longitude_deg", "altitude_m", "date",
               "inclination_deg", "declination_deg"}
_SENSOR_KEYS = {"name", "position_m", "sensor_type", "description", "serial"}
#: Keys of the ``[acquisition]`` table (interfaces.md section 4).
ACQUISITION_KEYS = {"columns", "scale_nT"}
_NAME_OK = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]*")


@dataclass
class SensorSpec:
    """One sensor of the array: its name and position (m) in the platform frame.

    ``sensor_type_given`` is False when the array file gave no ``sensor_type``
    (neither for the sensor nor at the top) and ``"fluxgate"`` was defaulted:
    the calibration may then choose the type from the data.
    """

    name: str
    position_m: np.ndarray
    sensor_type: str = "fluxgate"
    serial: str | None = None      # the sensor's serial number (for the archive's history)
    sensor_type_given: bool = True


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
        from bayescal.calib.igrf import igrf_total_field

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


def _where(loc, table=None, index=None, key=None):
    return loc.at(table, index, key) if loc is not None else (None, None)


def _err(msg, path, loc, table=None, index=None, key=None):
    line, col = _where(loc, table, index, key)
    return InputError(msg, path, line, col)


def _num(value, what, path, loc, table=None, index=None, key=None):
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _err(f"{what} must be a number, got {value!r}", path, loc, table, index, key)
    if not math.isfinite(value):
        raise _err(f"{what} must be finite, got {value!r}", path, loc, table, index, key)
    return float(value)


def _unknown(keys, allowed, where, path, loc, table=None, index=None):
    extra = sorted(set(keys) - allowed)
    if extra:
        raise _err(f"unknown key {extra[0]!r} in {where} (allowed: {', '.join(sorted(allowed))})",
                   path, loc, table, index, extra[0])


def _sensors(doc, default_type, path, loc, type_given=True):
    sensors_doc = doc.get("sensors")
    if not isinstance(sensors_doc, list) or not sensors_doc:
        raise _err("needs at least one [[sensors]] table with a name and position_m",
                   path, loc, key="sensors")
    sensors = []
    for k, s in enumerate(sensors_doc):
        where = ("sensors", k)
        if not isinstance(s, dict):
            raise _err(f"sensor {k + 1} is not a table", path, loc, *where)
        _unknown(s, _SENSOR_KEYS, f"sensor {k + 1}", path, loc, *where)
        name = s.get("name")
        if not isinstance(name, str) or not _NAME_OK.fullmatch(name):
            raise _err(f"sensor {k + 1} needs a name of letters, digits, '_', '.' or '-' "
                       f"(it names the CSV columns), got {name!r}", path, loc, *where, "name")
        if name in [x.name for x in sensors]:
            raise _err(f"sensor name {name!r} appears twice", path, loc, *where, "name")
        pos = s.get("position_m", [0.0, 0.0, 0.0])
        if not isinstance(pos, list) or len(pos) != 3:
            n = len(pos) if isinstance(pos, list) else "not a list"
            raise _err(f"sensor {name!r}: position_m must be [x, y, z] in m ({n} given: "
                       f"{pos!r})", path, loc, *where, "position_m")
        pos = np.array([_num(p, f"sensor {name!r} position_m", path, loc, *where, "position_m")
                        for p in pos])
        given = "sensor_type" in s or type_given
        stype = s.get("sensor_type", default_type)
        if stype not in SENSOR_TYPES:
            raise _err(f"sensor {name!r}: sensor_type must be one of {SENSOR_TYPES}, got "
                       f"{stype!r}", path, loc, *where, "sensor_type")
        serial = s.get("serial")
        if serial is not None and not (isinstance(serial, str | int) and str(serial).strip()):
            raise _err(f"sensor {name!r}: serial must be a non-empty string, got {serial!r}",
                       path, loc, *where, "serial")
        sensors.append(SensorSpec(name=name, position_m=pos, sensor_type=stype,
                                  serial=None if serial is None else str(serial).strip(),
                                  sensor_type_given=given))
    placed = [k for k, s in enumerate(sensors_doc) if "position_m" in s]
    for a, b in coincident_positions([sensors[k].position_m for k in placed],
                                     [sensors[k].name for k in placed]):
        k = next(i for i in placed if sensors[i].name == b)
        raise _err(f"sensors {a!r} and {b!r} are at the same position "
                   f"{sensors[k].position_m.tolist()} m: two sensors cannot share a point "
                   "(the gradient tensor needs their separations)", path, loc, "sensors", k,
                   "position_m")
    return sensors


def _field(doc, path, loc):
    from bayescal.calib.igrf import check_igrf_place_date

    hint = ("give total_nT (nT), or latitude_deg, longitude_deg and date = \"YYYY-MM-DD\" "
            "for the IGRF")
    if "field" not in doc:
        raise _err(f"no [field] table: the site's total field is needed; {hint}", path, loc)
    fdoc = doc["field"]
    if not isinstance(fdoc, dict):
        raise _err("field must be a [field] table", path, loc, key="field")
    _unknown(fdoc, _FIELD_KEYS, "[field]", path, loc, "field")
    fs = FieldSpec()
    for key in ("total_nT", "sd_nT", "latitude_deg", "longitude_deg", "altitude_m",
                "inclination_deg", "declination_deg"):
        if key in fdoc:
            setattr(fs, key, _num(fdoc[key], f"[field] {key}", path, loc, "field", None, key))
    for key, ok, text in (("sd_nT", fs.sd_nT > 0, "> 0"),
                          ("total_nT", fs.total_nT is None or fs.total_nT > 0, "> 0"),
                          ("inclination_deg", -90 <= fs.inclination_deg <= 90, "in -90..90"),
                          ("declination_deg", -180 <= fs.declination_deg <= 360, "in -180..360")):
        if not ok:
            raise _err(f"[field] {key} must be {text}, got {fdoc[key]!r}", path, loc,
                       "field", None, key)
    place = [k for k in ("latitude_deg", "longitude_deg", "date") if k in fdoc]
    if fs.total_nT is not None:
        if place:
            raise _err(f"[field] has both total_nT and {place[0]}: give the value or the "
                       "place and date, not both", path, loc, "field", None, place[0])
        return fs
    if len(place) < 3:
        missing = [k for k in ("latitude_deg", "longitude_deg", "date") if k not in fdoc]
        what = f"lacks {missing[0]}" if place else "has no total_nT"
        raise _err(f"[field] {what}: {hint}", path, loc, "field", None, place[0] if place
                   else None)
    d = fdoc["date"]
    if isinstance(d, _dt.datetime):
        d = d.date()
    if isinstance(d, _dt.date):
        d = d.isoformat()
    try:
        check_igrf_place_date(fs.latitude_deg, fs.longitude_deg, fs.altitude_m, str(d))
    except InputError as exc:
        raise _err(f"[field] {exc}", path, loc, "field", None, exc.column or "date") from None
    fs.date = str(d)
    return fs


def _priors(doc, path, loc):
    from bayescal.bayes.priors import Priors

    priors = doc.get("priors", {})
    if not isinstance(priors, dict):
        raise _err("priors must be a [priors] table", path, loc, key="priors")
    known = {f.name for f in dc_fields(Priors)}
    _unknown(priors, known, "[priors]", path, loc, "priors")
    for k, v in priors.items():
        if _num(v, f"[priors] {k}", path, loc, "priors", None, k) <= 0:
            raise _err(f"[priors] {k} must be > 0, got {v!r}", path, loc, "priors", None, k)
    return priors


def _acquisition(doc, path, loc):
    acq = doc.get("acquisition")
    if acq is None:
        return None
    if not isinstance(acq, dict):
        raise _err("acquisition must be an [acquisition] table", path, loc, key="acquisition")
    _unknown(acq, ACQUISITION_KEYS, "[acquisition]", path, loc, "acquisition")
    cols = acq.get("columns")
    if cols is not None and (not isinstance(cols, list) or not cols
                             or not all(isinstance(c, str) and c for c in cols)):
        raise _err(f"[acquisition] columns must be a list of column names, got {cols!r}",
                   path, loc, "acquisition", None, "columns")
    if "scale_nT" in acq and _num(acq["scale_nT"], "[acquisition] scale_nT", path, loc,
                                  "acquisition", None, "scale_nT") <= 0:
        raise _err(f"[acquisition] scale_nT must be > 0, got {acq['scale_nT']!r}", path, loc,
                   "acquisition", None, "scale_nT")
    return acq


def array_from_dict(doc, path=None, text=None, locator=None):
    """Build an :class:`ArrayConfig` from a parsed TOML document, validating it.

    Parameters
    ----------
    doc : dict
        The parsed TOML.
    path : str, optional
        The file, for messages.
    text : str, optional
        The TOML text, so that messages can name the line and column.
    locator : TomlLocator, optional
        Instead of ``text``, when the caller already has one.

    Raises
    ------
    InputError
        Naming what is wrong, and where when ``text`` is given.
    """
    loc = locator if locator is not None else (TomlLocator(text) if text is not None else None)
    if not isinstance(doc, dict):
        raise InputError("an array file is a TOML table", path)
    _unknown(doc, _TOP_KEYS, "the array file", path, loc)
    default_type = doc.get("sensor_type", "fluxgate")
    if default_type not in SENSOR_TYPES:
        raise _err(f"sensor_type must be one of {SENSOR_TYPES}, got {default_type!r}",
                   path, loc, key="sensor_type")
    sensors = _sensors(doc, default_type, path, loc, "sensor_type" in doc)
    names = [s.name for s in sensors]
    ref = doc.get("reference", names[0])
    if ref not in names:
        raise _err(f"reference {ref!r} is not one of the sensors ({', '.join(names)})",
                   path, loc, key="reference")
    fs = _field(doc, path, loc)
    priors = _priors(doc, path, loc)
    acq = _acquisition(doc, path, loc)
    default_name = os.path.splitext(os.path.basename(path))[0] if path else "array"
    name = doc.get("name", default_name)
    if not isinstance(name, str) or not name.strip() or "\n" in name:
        raise _err(f"name must be a one-line string, got {name!r}", path, loc, key="name")
    return ArrayConfig(name=name, reference=ref, sensors=sensors, field=fs,
                       sensor_type=default_type, priors=priors, acquisition=acq, path=path)


def read_array(path):
    """Read and validate an array TOML file.

    Raises
    ------
    InputError
        Naming the file, the line and the column, and what is wrong.
    """
    path = os.fspath(path)
    doc, loc = read_toml(path, "an array TOML file")
    return array_from_dict(doc, path, locator=loc)
