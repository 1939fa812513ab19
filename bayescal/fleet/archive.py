"""The archive of calibrations: SQLite by default (one file), any database URL optionally.

Every ``batch`` build and every ``calibrate --archive DB`` adds one row to
``calibrations`` (build, array, method, convergence, acceptance verdicts,
headline figures with their 90 % intervals, when) and one row per sensor and
quantity component to ``sensor_values`` (sensor name, its ``serial`` from the
array file, mean, sd and 90 % interval of ``offset_nT``, ``scale``,
``nonorthogonality_deg``, ``misalignment_deg`` and ``noise_nT``).

``DB`` is a file path (SQLite, created when missing) or an SQLAlchemy URL
(``postgresql+psycopg://user@host/db``, ``sqlite:///path``). The same
calibration (same build and calibration.json contents) is recorded once, so a
resumed batch does not add it twice.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
from dataclasses import dataclass

import numpy as np

from bayescal.errors import InputError, MissingDependencyError

__all__ = ["QUANTITIES", "Archive", "entry_from_calibration", "open_archive"]

#: Per-sensor quantities archived: (key in calibration.json, components).
QUANTITIES = (("offset_nT", 3), ("scale", 3), ("nonorthogonality_deg", 3),
              ("misalignment_deg", 3), ("noise_nT", 1))


def _sa():
    try:
        import sqlalchemy as sa
    except ImportError:
        raise MissingDependencyError("the archive needs SQLAlchemy: pip install sqlalchemy") \
            from None
    return sa


def _tables(sa):
    md = sa.MetaData()
    cal = sa.Table(
        "calibrations", md,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("build", sa.String(200), nullable=False, index=True),
        sa.Column("array", sa.String(200)),
        sa.Column("method", sa.String(20)),
        sa.Column("converged", sa.Boolean),
        sa.Column("passed", sa.Boolean, nullable=True),
        sa.Column("calibrated_at", sa.String(40), index=True),
        sa.Column("archived_at", sa.String(40)),
        sa.Column("recording", sa.String(500)),
        sa.Column("calibration_sha256", sa.String(64)),
        sa.Column("verdicts", sa.Text),
        sa.Column("figures", sa.Text),
        sa.UniqueConstraint("build", "calibration_sha256", name="uq_build_calibration"),
    )
    val = sa.Table(
        "sensor_values", md,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("calibration_id", sa.Integer, sa.ForeignKey("calibrations.id"), index=True),
        sa.Column("sensor", sa.String(200)),
        sa.Column("serial", sa.String(200), index=True),
        sa.Column("quantity", sa.String(40)),
        sa.Column("component", sa.Integer),
        sa.Column("mean", sa.Float),
        sa.Column("sd", sa.Float, nullable=True),
        sa.Column("lo", sa.Float, nullable=True),
        sa.Column("hi", sa.Float, nullable=True),
    )
    return md, cal, val


def _url(db):
    db = os.fspath(db)
    if "://" in db:
        return db
    if os.path.isdir(db):
        raise InputError("is a folder, not an archive file", db)
    parent = os.path.dirname(os.path.abspath(db))
    if not os.path.isdir(parent):
        raise InputError("the folder of the archive does not exist", db)
    return "sqlite:///" + os.path.abspath(db)


@dataclass
class Archive:
    """An open archive (see :func:`open_archive`)."""

    engine: object
    calibrations: object
    values: object
    where: str

    def has(self, build, calibration_sha256):
        """True when this build's calibration is already recorded."""
        sa = _sa()
        c = self.calibrations
        with self.engine.connect() as conn:
            q = sa.select(c.c.id).where(c.c.build == build,
                                        c.c.calibration_sha256 == calibration_sha256)
            return conn.execute(q).first() is not None

    def record(self, entry):
        """Add one calibration (a dict from :func:`entry_from_calibration`).

        Returns
        -------
        int or None
            The new row's id; None when it was recorded before.
        """
        if self.has(entry["build"], entry["calibration_sha256"]):
            return None
        head = {k: v for k, v in entry.items() if k != "sensors"}
        head["verdicts"] = json.dumps(head.get("verdicts") or {})
        head["figures"] = json.dumps(head.get("figures") or {})
        head["archived_at"] = _now()
        with self.engine.begin() as conn:
            cid = conn.execute(self.calibrations.insert().values(**head)).inserted_primary_key[0]
            rows = [dict(r, calibration_id=cid) for r in entry["sensors"]]
            if rows:
                conn.execute(self.values.insert(), rows)
        return int(cid)

    def rows(self, build=None, serial=None):
        """Sensor values joined with their calibration, oldest calibration first.

        Parameters
        ----------
        build : str, optional
        serial : str, optional
            At least one of the two.

        Returns
        -------
        list of dict
            Keys: ``id, build, calibrated_at, converged, passed, sensor, serial,
            quantity, component, mean, sd, lo, hi``.
        """
        sa = _sa()
        c, v = self.calibrations, self.values
        q = (sa.select(c.c.id, c.c.build, c.c.calibrated_at, c.c.converged, c.c.passed,
                       v.c.sensor, v.c.serial, v.c.quantity, v.c.component, v.c.mean, v.c.sd,
                       v.c.lo, v.c.hi)
             .select_from(v.join(c, v.c.calibration_id == c.c.id)))
        if build is not None:
            q = q.where(c.c.build == build)
        if serial is not None:
            q = q.where(v.c.serial == serial)
        q = q.order_by(c.c.calibrated_at, c.c.id, v.c.sensor, v.c.quantity, v.c.component)
        with self.engine.connect() as conn:
            return [dict(r._mapping) for r in conn.execute(q)]

    def builds(self):
        """Every calibration row (dicts), oldest first."""
        sa = _sa()
        c = self.calibrations
        with self.engine.connect() as conn:
            q = sa.select(c).order_by(c.c.calibrated_at, c.c.id)
            return [dict(r._mapping) for r in conn.execute(q)]

    def close(self):
        """Release the database connections."""
        self.engine.dispose()


def open_archive(db, create=True):
    """Open (and, with ``create``, create) the archive at a path or database URL.

    Raises
    ------
    InputError
        When the database cannot be opened, or (``create=False``) has no archive.
    """
    sa = _sa()
    url = _url(db)
    if not create and url.startswith("sqlite:///") and not os.path.exists(url[10:]):
        raise InputError("no such archive", db)
    try:
        engine = sa.create_engine(url)
        md, cal, val = _tables(sa)
        if create:
            md.create_all(engine)
        elif not sa.inspect(engine).has_table("calibrations"):
            raise InputError("not a bayescal archive (no calibrations table)", db)
    except InputError:
        raise
    except ImportError as exc:
        raise MissingDependencyError(f"the database driver is missing: {exc}") from None
    except Exception as exc:  # SQLAlchemy's errors: bad URL, server down, not a database
        msg = str(exc).splitlines()[0][:200]
        raise InputError(f"cannot open the archive: {msg}", _redact(db)) from None
    return Archive(engine=engine, calibrations=cal, values=val, where=_redact(db))


def _redact(db):
    """A URL without its password, for messages."""
    db = os.fspath(db)
    if "://" in db and "@" in db:
        scheme, rest = db.split("://", 1)
        cred, host = rest.rsplit("@", 1)
        return f"{scheme}://{cred.split(':')[0]}:***@{host}"
    return db


def _now():
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="microseconds")


def file_sha256(path):
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for b in iter(lambda: fh.read(1 << 20), b""):
            h.update(b)
    return h.hexdigest()


def _f(v):
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def entry_from_calibration(build, cal, array, calibration_path, recording_path=None,
                           acceptance=None, figures=None, calibrated_at=None):
    """The archive entry of one calibration.

    Parameters
    ----------
    build : str
    cal : Calibration
    array : ArrayConfig
        For the sensors' serials.
    calibration_path : str
        calibration.json (its hash identifies the calibration).
    recording_path : str, optional
        Only its file name is kept.
    acceptance : Acceptance, optional
        Verdicts per requirement with their probabilities.
    figures : dict, optional
        Headline figures ``key -> {"label", "unit", "median", "lo", "hi"}``.
    calibrated_at : str, optional
        ISO time; default now.

    Returns
    -------
    dict
    """
    serials = {s.name: s.serial for s in array.sensors}
    sensors = []
    for s in cal.names:
        q = cal.sensors.get(s, {})
        for key, ncomp in QUANTITIES:
            d = q.get(key) or {}
            mean = np.atleast_1d(np.asarray(d.get("mean", np.nan), float)).reshape(-1)
            if mean.size != ncomp:
                continue
            sd = d.get("sd")
            sd = None if sd is None else np.atleast_1d(np.asarray(sd, float)).reshape(-1)
            hdi = d.get("hdi90")
            hdi = None if hdi is None else np.asarray(hdi, float).reshape(ncomp, 2)
            for k in range(ncomp):
                sensors.append({"sensor": s, "serial": serials.get(s), "quantity": key,
                                "component": k, "mean": _f(mean[k]),
                                "sd": None if sd is None else _f(sd[k]),
                                "lo": None if hdi is None else _f(hdi[k, 0]),
                                "hi": None if hdi is None else _f(hdi[k, 1])})
    verdicts = {}
    passed = None
    if acceptance is not None:
        passed = bool(acceptance.passed)
        verdicts = {r.key: {"passed": bool(r.passed), "probability": _f(r.probability),
                            "limit": _f(r.limit)} for r in acceptance.results}
    return {"build": str(build), "array": cal.array, "method": cal.method,
            "converged": bool(cal.converged), "passed": passed,
            "calibrated_at": calibrated_at or _now(),
            "recording": None if recording_path is None else os.path.basename(recording_path),
            "calibration_sha256": file_sha256(calibration_path),
            "verdicts": verdicts, "figures": figures or {}, "sensors": sensors}
