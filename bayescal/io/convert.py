"""Turn a logger's CSV into a bayescal recording (interfaces.md section 1).

What ``bayescal convert`` does with a source file, in order:

1. **Preamble and header.** With ``skip_lines=N`` the first N lines are
   skipped and the next line is the header (or, if it is all numbers, there is
   no header and columns are called ``1``, ``2``, ...). Otherwise the header is
   the first line that is not all numbers and is followed by a line of numbers
   with as many cells; lines before it are the preamble (e.g. the QMC5883L's
   ``Fs,50.00`` / ``Initialization time,60``). A ``Fs,HZ`` (or ``rate``,
   ``sample rate``, ``sampling rate``, ``odr``) preamble line gives the
   sample rate. Every preamble line is kept as ``# source_line_K:`` metadata.
   The delimiter is that of the header: ``,``, else tab, else ``;``, else
   runs of white space.
2. **Columns.** ``columns`` (``x=COL,y=COL,z=COL`` or ``COL,COL,COL``; COL a
   name, or a 1-based number) or the preset's; otherwise the one triple of
   names ending in x, y, z (``mag_x_gauss``, ``flux_a_y_nT``, ``mx,my,mz``,
   ``Bx``, ...; when several triples exist, the only one whose name holds
   ``mag``, ``flux`` or ``b``).
3. **Time.** ``time=COL`` (seconds; ``_ms``/``_us`` suffixes or
   ``time_unit`` scale it), else ``rate=HZ`` or the preamble's rate
   (``t = i / rate``, i the sample index in the source), else a column called
   ``t``, ``t_s``, ``time``, ``time_s``, ``timestamp``, ``t_ms``, ``time_ms``, ...
   ``t`` keeps the source's origin (it is not shifted to 0).
4. **Unit.** ``scale_nT`` (multiply raw numbers by it), else ``unit``
   (``nT``, ``uT``, ``mT``, ``gauss``, ``tesla``, or ``counts`` with
   ``counts_per_gauss``), else the preset's, else a unit suffix shared by the
   three columns (``_nT``, ``_uT``, ``_mT``, ``_gauss``, ``_G``, ``_T``,
   ``_counts``), else a guess from the median ``|B|`` (the unit that puts it
   between 15,000 and 150,000 nT; said on stderr and in the metadata).
5. **F_ref.** ``f_ref=COL``, the preset's, or a column called ``F_ref``; in
   its own suffix's unit, else the vector's (nT if the vector is counts).
6. **Rows.** A row with a cell that is not a finite number, a reading at the
   preset's saturation limit, a non-positive ``F_ref`` or a ``t`` that does
   not increase stops the conversion with its line and column, or with
   ``skip_bad`` is skipped and counted (``# skipped:`` metadata and stderr).
   Scaled values are rounded to 12 significant digits (far below any sensor's
   resolution) so that the file shows ``24128.4``, not ``24128.399999999998``.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from bayescal._version import __version__
from bayescal.errors import InputError
from bayescal.io.recording import (
    MIN_ROWS,
    Recording,
    increasing_rows,
    parse_table,
    read_text,
    skip_summary,
)

__all__ = ["PRESETS", "UNITS", "Conversion", "array_toml", "convert_file", "parse_columns"]

#: nT per unit.
UNITS = {"nT": 1.0, "uT": 1e3, "mT": 1e6, "gauss": 1e5, "tesla": 1e9, "counts": None}
_ALIASES = {"nt": "nT", "nanotesla": "nT", "ut": "uT", "µt": "uT", "microtesla": "uT",
            "mt": "mT", "millitesla": "mT", "gauss": "gauss", "g": "gauss", "ga": "gauss",
            "tesla": "tesla", "t": "tesla", "counts": "counts", "count": "counts",
            "lsb": "counts", "raw": "counts"}
_SUFFIX = re.compile(r"[_\s\-(\[](nT|uT|µT|mT|gauss|Gauss|Ga|G|T|tesla|counts|lsb|LSB|raw)"
                     r"[)\]]?$", re.IGNORECASE)
_TIME_NAMES = {"t": 1.0, "t_s": 1.0, "time": 1.0, "time_s": 1.0, "timestamp": 1.0,
               "time (s)": 1.0, "time[s]": 1.0, "t[s]": 1.0, "seconds": 1.0, "t_ms": 1e-3,
               "time_ms": 1e-3, "timestamp_ms": 1e-3, "millis": 1e-3, "t_us": 1e-6,
               "time_us": 1e-6, "micros": 1e-6}
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
_RATE_KEYS = {"fs", "rate", "sample rate", "sampling rate", "sample_rate", "sampling frequency",
              "odr", "rate_hz", "fs_hz"}
_GUESS_RANGE_NT = (15_000.0, 150_000.0)

#: The presets: defaults for one logger, each overridden by an explicit option.
PRESETS = {
    "hmc5883l": {
        "about": "Honeywell HMC5883L (sunsided/sensor-fusion): t_s + mag_{x,y,z}_gauss",
        "columns": ("mag_x_gauss", "mag_y_gauss", "mag_z_gauss"), "time": "t_s",
        "unit": "gauss", "sensor_type": "mems",
        # 12-bit output at the default gain of 1090 LSB/gauss: -2048..2047, -4096 on overflow
        "saturation": 2048 / 1090.0,
    },
    "qmc5883l": {
        "about": "QST QMC5883L (tomisuarez2/MagnetometerCalibration): 'Fs,50.00' preamble, "
                 "mx,my,mz raw counts at 12000 LSB/gauss, no time column",
        # 12000 LSB/G (+-2 G), kept: the data's noise at rest fits it, not 8 G (issue 10)
        "columns": ("mx", "my", "mz"), "unit": "counts", "counts_per_gauss": 12000.0,
        "sensor_type": "mems", "saturation": 32767.0,  # the 16-bit register's limit
    },
    "magnav": {
        "about": "SGL 2020 flight (MagNav.jl): t_s, flux_a_{x,y,z}_nT fluxgate, "
                 "mag_1_uc_nT scalar reference as F_ref",
        "columns": ("flux_a_x_nT", "flux_a_y_nT", "flux_a_z_nT"), "time": "t_s", "unit": "nT",
        "f_ref": "mag_1_uc_nT", "sensor_type": "fluxgate",
    },
}


@dataclass
class Conversion:
    """The result of :func:`convert_file`.

    Attributes
    ----------
    recording : Recording
    sensor : str
    unit : str
        The source unit (``"scale"`` when ``scale_nT`` was given).
    scale_nT : float
        nT per source unit.
    sensor_type : str
        ``"mems"`` or ``"fluxgate"`` (from the preset, else guessed from the unit).
    notes : list of str
        What the operator should know (a guessed unit, skipped rows).
    """

    recording: Recording
    sensor: str
    unit: str
    scale_nT: float
    sensor_type: str
    notes: list = field(default_factory=list)


def parse_columns(text):
    """``"x=A,y=B,z=C"`` or ``"A,B,C"`` as ``(A, B, C)``.

    Raises
    ------
    InputError
        Unless exactly x, y and z are given once each.
    """
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3 or not all(parts):
        raise InputError(f"--columns needs x=COL,y=COL,z=COL (or three names), got {text!r}")
    if not any("=" in p for p in parts):
        return tuple(parts)
    out = {}
    for p in parts:
        axis, _, col = p.partition("=")
        axis = axis.strip().lower()
        if axis not in ("x", "y", "z") or axis in out or not col.strip():
            raise InputError(f"--columns needs x=COL,y=COL,z=COL, got {text!r}")
        out[axis] = col.strip()
    return out["x"], out["y"], out["z"]


def _unit_name(text, what="--unit"):
    u = _ALIASES.get(str(text).strip().lower())
    if u is None:
        raise InputError(f"{what}: unknown unit {text!r} (one of {', '.join(UNITS)})")
    return u


def _suffix_unit(name):
    m = _SUFFIX.search(name)
    if not m:
        return None
    s = m.group(1)
    if s in ("G", "T") or s.lower() not in ("g", "t"):
        return _ALIASES.get(s.lower())
    return None  # a lower-case _g or _t is too ambiguous


def _cells(line, delim):
    return [c.strip() for c in (line.split(delim) if delim else line.split())]


def _delimiter(line):
    for d in (",", "\t", ";"):
        if d in line:
            return d
    return None


def _numeric(cells):
    """True when every cell parses as a number."""
    try:
        [float(c) for c in cells]
    except ValueError:
        return False
    return bool(cells)


def _find_header(lines, skip_lines, path):
    """(preamble line numbers, header index or None, first data index, delimiter)."""
    content = [k for k, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if skip_lines is not None:
        if skip_lines < 0:
            raise InputError(f"--skip-lines must be >= 0, got {skip_lines}")
        rest = [k for k in content if k >= skip_lines]
        if not rest:
            raise InputError(f"nothing after the first {skip_lines} lines", path)
        h = rest[0]
        d = _delimiter(lines[h])
        pre = list(range(h))
        if _numeric(_cells(lines[h], d)):
            return pre, None, h, d
        return pre, h, h + 1, d
    for n, k in enumerate(content):
        d = _delimiter(lines[k])
        cells = _cells(lines[k], d)
        if _numeric(cells):
            if len(cells) >= 3:
                return list(range(k)), None, k, d
            continue
        nxt = content[n + 1] if n + 1 < len(content) else None
        if nxt is not None:
            ncells = _cells(lines[nxt], d)
            if _numeric(ncells) and len(ncells) == len(cells) and len(cells) >= 3:
                return list(range(k)), k, k + 1, d
    if not content:
        raise InputError("empty file: no header and no data", path, max(len(lines), 1))
    raise InputError("no header row followed by a row of numbers (three or more columns); "
                     "use --skip-lines N to say where the header is", path, content[0] + 1)


def _resolve(ref, header, path, line, what):
    """The index of column ``ref``: an exact name, a name in any case, or a 1-based number."""
    ref = str(ref).strip()
    for names in (header, [h.lower() for h in header]):
        key = ref if names is header else ref.lower()
        hits = [j for j, h in enumerate(names) if h == key]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise InputError(f"{what}: column {ref!r} appears {len(hits)} times in the header",
                             path, line)
    if ref.isdigit() and 1 <= int(ref) <= len(header):
        return int(ref) - 1
    shown = ", ".join(header[:12]) + (", ..." if len(header) > 12 else "")
    raise InputError(f"{what}: no column {ref!r} (the header has: {shown})", path, line)


def _auto_triple(header, path, line):
    triples = {}
    for j, h in enumerate(header):
        base = _SUFFIX.sub("", h) if _suffix_unit(h) else h
        m = re.fullmatch(r"(.*?)[_\s\-.]?([xyzXYZ])", base)
        if m:
            triples.setdefault(m.group(1).lower(), {})[m.group(2).lower()] = j
    full = {p: (d["x"], d["y"], d["z"]) for p, d in triples.items() if len(d) == 3}
    if len(full) > 1:
        full = {p: v for p, v in full.items() if re.search(r"mag|flux|^b$|^m$", p)} or full
    if len(full) == 1:
        return next(iter(full.values()))
    if not full and len(header) == 3 and all(h.isdigit() for h in header):
        return 0, 1, 2
    listed = "; ".join(",".join(header[j] for j in v) for v in full.values())
    why = f"several x,y,z triples ({listed})" if full else "no x,y,z columns found"
    raise InputError(f"cannot tell the sensor columns: {why}; give --columns x=COL,y=COL,z=COL",
                     path, line)


def _auto_time(header):
    for j, h in enumerate(header):
        if h.strip().lower() in _TIME_NAMES:
            return j, _TIME_NAMES[h.strip().lower()]
    return None, None


def _preamble_rate(lines, pre, delim):
    for k in pre:
        cells = _cells(lines[k].lstrip("#"), delim or ",")
        if len(cells) == 2 and cells[0].strip().lower() in _RATE_KEYS:
            try:
                rate = float(cells[1])
            except ValueError:
                continue
            if rate > 0 and math.isfinite(rate):
                return rate, k + 1
    return None, None


def _round12(v):
    v = np.asarray(v, float)
    top = float(np.max(np.abs(v))) if v.size else 0.0
    if top == 0.0:
        return v
    return np.round(v, max(0, 12 - math.ceil(math.log10(top) + 1e-12)))


def _scale(unit, counts_per_gauss, scale_nT):
    """(unit name, nT per raw number, description)."""
    if scale_nT is not None:
        if not (math.isfinite(scale_nT) and scale_nT != 0):
            raise InputError(f"--scale-nT must be a finite non-zero number, got {scale_nT}")
        if counts_per_gauss is not None:
            raise InputError("give --scale-nT or --counts-per-gauss, not both")
        if unit not in (None, "counts"):
            raise InputError(f"--scale-nT replaces --unit {unit}: give one of them")
        return "scale", float(scale_nT), f"raw -> nT x {scale_nT:.10g} (--scale-nT)"
    if unit == "counts":
        if counts_per_gauss is None:
            raise InputError("unit counts needs --counts-per-gauss N (or --scale-nT K)")
        if not (math.isfinite(counts_per_gauss) and counts_per_gauss > 0):
            raise InputError(f"--counts-per-gauss must be > 0, got {counts_per_gauss}")
        k = 1e5 / counts_per_gauss
        return "counts", k, f"counts -> nT x {k:.10g} ({counts_per_gauss:g} counts per gauss)"
    if counts_per_gauss is not None:
        raise InputError(f"--counts-per-gauss applies to --unit counts, not {unit}")
    k = UNITS[unit]
    return unit, k, f"{unit} -> nT x {k:g}"


def convert_file(path, *, sensor="s1", columns=None, time=None, rate=None, time_unit=None,
                 unit=None, counts_per_gauss=None, scale_nT=None, f_ref=None, skip_lines=None,
                 preset=None, keep=(), skip_bad=False, name=None, sensor_type=None):
    """Read a logger's CSV as a one-sensor :class:`Recording` in nT.

    Parameters
    ----------
    path : str or os.PathLike
        The source CSV.
    sensor : str
        Sensor name: the columns become ``<sensor>_x, _y, _z``.
    columns : str or (str, str, str), optional
        Source columns of x, y, z (names or 1-based numbers); see :func:`parse_columns`.
    time : str, optional
        Source time column. Exclusive with ``rate``.
    rate : float, optional
        Sample rate (Hz) when there is no time column: ``t = i / rate``.
    time_unit : {"s", "ms", "us"}, optional
        Unit of the time column (default from its name, else s).
    unit : str, optional
        Source unit of the field: nT, uT, mT, gauss, tesla or counts.
    counts_per_gauss : float, optional
        With ``unit="counts"``.
    scale_nT : float, optional
        nT per raw number, instead of ``unit``.
    f_ref : str, optional
        Source column of a scalar reference magnetometer.
    skip_lines : int, optional
        Lines before the header (default: found automatically).
    preset : {"hmc5883l", "qmc5883l", "magnav"}, optional
        Defaults for one of the loggers of :data:`PRESETS`.
    keep : sequence of str
        Further numeric source columns to keep as extra columns.
    skip_bad : bool
        Skip bad rows (counted and listed) instead of stopping.
    name : str, optional
        The array name written to the ``# array:`` metadata (default: ``sensor``).
    sensor_type : {"mems", "fluxgate"}, optional
        Default: the preset's, else ``mems`` for gauss or counts, else ``fluxgate``.

    Returns
    -------
    Conversion

    Raises
    ------
    InputError
        Naming the source file, line and column of the first problem.
    """
    path = os.fspath(path)
    if preset is not None and preset not in PRESETS:
        raise InputError(f"--preset: unknown preset {preset!r} (one of {', '.join(PRESETS)})")
    ps = PRESETS.get(preset, {})
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.\-]*", sensor or ""):
        raise InputError(f"--sensor: {sensor!r} is not a sensor name (letters, digits, _ . -)")
    src = _read_source(path, skip_lines)
    lay = _layout(src, ps, columns, time, rate, time_unit, f_ref, keep)
    unit, counts_per_gauss = _unit_plan(src, lay, ps, unit, counts_per_gauss, scale_nT)
    rows = _Rows(src, lay, skip_bad)
    notes = []
    guessed = unit is None and scale_nT is None
    if guessed:
        unit = _guess_unit(rows.data[:, :3], src.path, src.where, notes)
    src_unit, k, unit_text = _scale(unit, counts_per_gauss, scale_nT)
    if guessed:
        unit_text += " (guessed from the median |B|: give --unit to be sure)"
    explicit = unit != ps.get("unit") or scale_nT is not None
    sat = None if explicit else ps.get("saturation")
    if sat is not None:
        rows.saturation(sat, src_unit)
    if lay.jf is not None:
        rows.positive_f_ref()
    t, time_text = rows.time_axis()
    rows.skipped.sort()
    if len(t) < MIN_ROWS:
        raise InputError(f"too few rows: {len(t)} good rows, at least {MIN_ROWS} needed",
                         path, int(rows.lines[-1]) if len(rows.lines) else src.where)
    meta = _metadata(src, lay, rows, sensor, name or sensor, preset, unit_text, time_text)
    fref = None
    if lay.jf is not None:
        fu = _suffix_unit(src.header[lay.jf]) or (src_unit if src_unit in UNITS
                                                  and src_unit != "counts" else "nT")
        kf = UNITS[fu] if fu != "counts" else k
        fref = _round12(rows.column(lay.jf) * kf)
        meta["f_ref"] = f"F_ref <- {src.header[lay.jf]} ({fu} -> nT x {kf:g})"
    if sat is not None:
        meta["saturation_nT"] = f"{sat * k:.10g}"
    if rows.skipped:
        meta["skipped"] = skip_summary(rows.skipped, None)
        notes.append(skip_summary(rows.skipped, path))
    meta["converted_by"] = f"bayescal convert {__version__}"
    extra = {src.header[j]: rows.column(j) for j in lay.jkeep}
    rec = Recording(t=t, fields={sensor: _round12(rows.data[:, :3] * k)}, f_ref=fref,
                    metadata=meta, extra=extra, path=None, skipped=rows.skipped)
    stype = sensor_type or ps.get("sensor_type") or (
        "mems" if src_unit in ("gauss", "counts") else "fluxgate")
    return Conversion(recording=rec, sensor=sensor, unit=src_unit, scale_nT=k,
                      sensor_type=stype, notes=notes)


@dataclass
class _Source:
    """A source file split into preamble, header and body."""

    path: str
    text: str
    lines: list
    pre: list          # indices of the preamble lines
    h: int | None      # index of the header line (None: no header)
    first: int         # index of the first data line
    delim: str | None
    header: list

    @property
    def where(self):
        """Line number for messages about the columns: the header (or first data) line."""
        return (self.h if self.h is not None else self.first) + 1


def _read_source(path, skip_lines):
    text = read_text(path, "a CSV file")
    lines = text.split("\n")
    pre, h, first, delim = _find_header(lines, skip_lines, path)
    if h is None:
        header = [str(j + 1) for j in range(len(_cells(lines[first], delim)))]
    else:
        header = _cells(lines[h], delim)
    return _Source(path, text, lines, pre, h, first, delim, header)


@dataclass
class _Layout:
    """Which source columns are x, y, z, time, F_ref and kept extras."""

    jxyz: list
    jt: int | None
    t_scale: float | None
    rate: float | None
    rate_line: int | None
    jf: int | None
    jkeep: list

    @property
    def usecols(self):
        """Source columns in the order of the parsed table."""
        return [*self.jxyz, *(j for j in (self.jt, self.jf) if j is not None), *self.jkeep]


def _layout(src, ps, columns, time, rate, time_unit, f_ref, keep):
    path, header, where = src.path, src.header, src.where
    if time is not None and rate is not None:
        raise InputError("give --time COL or --rate HZ, not both")
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise InputError(f"--rate must be > 0 Hz, got {rate}")
    if time_unit is not None and time_unit not in _TIME_UNITS:
        raise InputError(f"--time-unit must be one of {', '.join(_TIME_UNITS)}")
    columns = ps.get("columns") if columns is None else columns
    if columns is not None:
        cols = parse_columns(columns) if isinstance(columns, str) else tuple(columns)
        jxyz = [_resolve(c, header, path, where, "--columns") for c in cols]
    else:
        jxyz = list(_auto_triple(header, path, where))
    if time is None and rate is None:
        time = ps.get("time")
    jt = t_scale = rate_line = None
    if time is not None:
        jt = _resolve(time, header, path, where, "--time")
        t_scale = _TIME_NAMES.get(header[jt].lower(), 1.0)
    elif rate is None:
        jt, t_scale = _auto_time(header)
        if jt is None:
            rate, rate_line = _preamble_rate(src.lines, src.pre, src.delim)
            if rate is None:
                raise InputError("no time column and no sample rate: give --time COL or "
                                 "--rate HZ", path, where)
    if time_unit is not None and jt is not None:
        t_scale = _TIME_UNITS[time_unit]
    f_ref = ps.get("f_ref") if f_ref is None else f_ref
    if f_ref is not None:
        jf = _resolve(f_ref, header, path, where, "--f-ref")
    else:
        jf = next((j for j, c in enumerate(header) if c.lower() in ("f_ref", "fref")), None)
    jkeep = [_resolve(c, header, path, where, "--keep") for c in keep]
    lay = _Layout(jxyz, jt, t_scale, rate, rate_line, jf, jkeep)
    if len(set(lay.usecols)) != len(lay.usecols):
        raise InputError("the same source column is used twice (--columns, --time, --f-ref, "
                         "--keep)", path, where)
    return lay


def _unit_plan(src, lay, ps, unit, counts_per_gauss, scale_nT):
    """(unit or None to guess, counts_per_gauss) from the options, preset and suffixes."""
    if unit is not None:
        unit = _unit_name(unit)
    elif scale_nT is None:
        unit = ps.get("unit")
        if unit is None:
            sfx = {_suffix_unit(src.header[j]) for j in lay.jxyz}
            unit = sfx.pop() if len(sfx) == 1 else None
    if counts_per_gauss is None and unit == "counts" and scale_nT is None:
        counts_per_gauss = ps.get("counts_per_gauss")
    return unit, counts_per_gauss


class _Rows:
    """The parsed rows, their source line numbers and what was skipped."""

    def __init__(self, src, lay, skip_bad):
        self.src, self.lay, self.skip_bad = src, lay, skip_bad
        body = "\n".join(src.lines[src.first:])
        self.data, self.lines, self.skipped = parse_table(
            body, src.first + 1, src.header, src.path, skip_bad=skip_bad, delimiter=src.delim,
            usecols=lay.usecols, strict_width=False)
        if not len(self.data) and not self.skipped:
            raise InputError(f"no data rows (at least {MIN_ROWS} needed)", src.path, src.where)
        self.pos = {j: n for n, j in enumerate(lay.usecols)}

    def column(self, j):
        """The parsed values of source column ``j``."""
        return self.data[:, self.pos[j]]

    def _col(self, j):
        return f"{j + 1} ({self.src.header[j]})"

    def drop(self, bad, why):
        """Raise at the first ``bad`` row, or skip them all; ``why(r) -> (text, column)``."""
        idx = np.flatnonzero(bad)
        if not idx.size:
            return
        if not self.skip_bad:
            msg, j = why(idx[0])
            raise InputError(msg, self.src.path, int(self.lines[idx[0]]), self._col(j))
        for r in idx:
            msg, j = why(r)
            self.skipped.append((int(self.lines[r]), f"{msg} (column {self._col(j)})"))
        self.data, self.lines = self.data[~bad], self.lines[~bad]

    def saturation(self, sat, unit):
        """Rows with a reading at or beyond ``sat`` (source units)."""
        over = np.abs(self.data[:, :3]) >= sat

        def why(r):
            a = int(np.argmax(over[r]))
            return f"saturated ({self.data[r, a]:g}, limit {sat:g} {unit})", self.lay.jxyz[a]

        self.drop(over.any(axis=1), why)

    def positive_f_ref(self):
        """Rows whose F_ref is not positive."""
        jf = self.lay.jf
        f = self.column(jf)
        self.drop(f <= 0, lambda r: (f"F_ref must be > 0, got {f[r]:g}", jf))

    def time_axis(self):
        """(t in s, description); rows whose time stamp does not increase are dropped or fatal."""
        lay, src = self.lay, self.src
        if lay.jt is None:
            content = [k + 1 for k in range(src.first, len(src.lines))
                       if src.lines[k].strip() and not src.lines[k].lstrip().startswith("#")]
            t = np.searchsorted(np.asarray(content, int), self.lines) / float(lay.rate)
            where = (f"rate from line {lay.rate_line} {src.lines[lay.rate_line - 1].strip()!r}"
                     if lay.rate_line else "--rate")
            return t, f"t = i / {lay.rate:g} Hz, i the sample index ({where})"
        raw = self.column(lay.jt)
        t = raw * lay.t_scale if lay.t_scale == 1.0 else _round12(raw * lay.t_scale)
        if len(t) > 1 and not np.all(np.diff(t) > 0):
            keep = increasing_rows(t)
            if not self.skip_bad:
                k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
                what = "duplicated" if t[k] == t[k - 1] else "decreasing"
                raise InputError(f"{what} time ({raw[k]:.10g} after {raw[k - 1]:.10g}); it "
                                 "must strictly increase", src.path, int(self.lines[k]),
                                 self._col(lay.jt))
            self.drop(~keep, lambda r: ("time does not increase", lay.jt))
            t = t[keep]
        unit = f" x {lay.t_scale:g} s" if lay.t_scale != 1.0 else " (s)"
        return t, f"t <- {src.header[lay.jt]}{unit}"


def _metadata(src, lay, rows, sensor, name, preset, unit_text, time_text):
    meta = {"array": name, "source": src.path,
            "source_sha256": hashlib.sha256(src.text.encode()).hexdigest()[:16]}
    if preset:
        meta["preset"] = f"{preset}: {PRESETS[preset]['about']}"
    for k in src.pre:
        if src.lines[k].strip():
            meta[f"source_line_{k + 1}"] = src.lines[k].strip()
    if src.h is not None:
        meta["source_header"] = f"line {src.h + 1}: {src.lines[src.h].strip()}"
    n = len(rows.lines)
    meta["source_rows"] = (f"{n} rows from lines {int(rows.lines[0])}-{int(rows.lines[-1])}"
                           if n else "none")
    meta["columns"] = ", ".join(f"{sensor}_{a} <- {src.header[j]}"
                                for a, j in zip("xyz", lay.jxyz, strict=True))
    meta["unit"] = unit_text
    meta["time"] = time_text
    return meta


def _guess_unit(raw, path, line, notes):
    """The unit that puts the median |B| of ``raw`` within the Earth's field range."""
    med = float(np.median(np.linalg.norm(raw, axis=1))) if len(raw) else 0.0
    lo, hi = _GUESS_RANGE_NT
    for u, k in UNITS.items():
        if k is not None and lo <= med * k < hi:
            notes.append(f"unit guessed as {u} from the median |B| = {med:.6g} (give --unit "
                         "to be sure)")
            return u
    raise InputError(f"cannot tell the unit (median |B| = {med:.6g} in file units matches no "
                     "unit of the Earth's field): give --unit nT|uT|mT|gauss|tesla|counts "
                     "or --scale-nT K", path, line)


def array_toml(name, sensor, sensor_type="mems", field_nT=None, field_sd_nT=None,
               f_ref=None, source=None):
    """The text of a one-sensor array file (interfaces.md section 2).

    Parameters
    ----------
    name, sensor : str
    sensor_type : {"mems", "fluxgate"}
    field_nT, field_sd_nT : float, optional
        The site's total field and its sd. Without ``field_nT``: the median of
        ``f_ref`` (sd 100 nT) when given, else 50,000 nT with a wide 15,000 nT sd.
        ``field_sd_nT`` defaults to 100 nT when ``field_nT`` is given.
    f_ref : ndarray, optional
        The recording's F_ref column.
    source : str, optional
        Which recording it is for and where that came from, for a comment line.
    """
    if field_nT is not None:
        total, sd = float(field_nT), 100.0
        why = "from --field-nT"
    elif f_ref is not None and len(f_ref):
        total, sd = round(float(np.median(f_ref)), 1), 100.0
        why = "the median of the recording's F_ref (which replaces it per epoch)"
    else:
        total, sd = 50000.0, 15000.0
        why = "not measured: a wide prior; give --field-nT or the place and date"
    if field_sd_nT is not None:
        sd = float(field_sd_nT)
    for what, v in (("--field-nT", total), ("--field-sd-nT", sd)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{what} must be > 0, got {v:g}")
    head = f"# One-sensor array written by bayescal convert {__version__}"
    src = f"\n# for {source}" if source else ""
    return (f'{head}{src}\nname = "{name}"\nreference = "{sensor}"\n'
            f'sensor_type = "{sensor_type}"\n\n[field]\n# {why}\n'
            f"total_nT = {total!r}\nsd_nT = {sd!r}\n\n[[sensors]]\n"
            f'name = "{sensor}"\nposition_m = [0.0, 0.0, 0.0]\n')
