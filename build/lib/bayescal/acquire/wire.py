"""The text lines a device sends over a serial port (interfaces.md section 4), as pure functions.

No port is opened here: :class:`LineSplitter` turns arbitrary byte chunks into
lines and :func:`parse_line` turns one line into a :class:`Row` (device time
stamp or None, the sensor values in nT) or a :class:`Rejection` (a short code
and a one-line reason). :func:`layout_from_array` reads and validates the
array file's ``[acquisition]`` table.

The wire layout
---------------
By default a line is ``3 x S`` numbers (sensor order as in the array file,
``x, y, z`` per sensor), or ``1 + 3 x S`` numbers whose first is the device's
time stamp in seconds. The array file may say otherwise::

    [acquisition]
    columns = ["t", "s1_x", "s1_y", "s1_z", "s2_x", "s2_y", "s2_z"]  # order on the wire
    scale_nT = 1.0          # multiply raw numbers by this to get nT

Besides ``t`` and the ``<sensor>_<axis>`` names, ``columns`` may hold
``"F_ref"`` (a reference scalar magnetometer's total field, already in nT, not
scaled) and ``"-"`` for a field that is on the wire but not recorded (a
temperature, a counter). Every sensor of the array needs its three axes.

Numbers are separated by commas, spaces or tabs (a comma may have spaces around
it; one trailing comma is tolerated; an empty field between two commas is not).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import NamedTuple

from bayescal.errors import InputError
from bayescal.io.arrayfile import ACQUISITION_KEYS

__all__ = [
    "MAX_LINE_BYTES",
    "REJECT_CODES",
    "Fragment",
    "LineSplitter",
    "Rejection",
    "Row",
    "WireLayout",
    "default_layout",
    "iter_lines",
    "layout_from_array",
    "parse_line",
    "split_fields",
    "validate_acquisition",
]

MAX_LINE_BYTES = 4096
_AXES = ("x", "y", "z")
_SEP = re.compile(r"[ \t]*,[ \t]*|[ \t]+")
_EOL = re.compile(rb"[\r\n]+")
SKIP = "-"

#: The rejection codes and what they mean (the side log and the summary use the codes).
REJECT_CODES = {
    "partial": "a partial line (the first after opening the port, or the last before it closed)",
    "too-long": f"no line end within {MAX_LINE_BYTES} bytes",
    "not-text": "bytes that are not ASCII text (noise, wrong baud rate)",
    "not-numeric": "a field that is not a number (a banner, a header, noise)",
    "field-count": "the wrong number of fields for the wire layout",
    "non-finite": "NaN or an infinite value",
    "t-order": "a device time stamp that does not increase",
    "t-jump": "a device time stamp far ahead of the host clock (garbled on the wire)",
}


class Row(NamedTuple):
    """One good line.

    Attributes
    ----------
    t : float or None
        The device's time stamp (s), or None when the line has none.
    values : tuple of float
        ``3 x S`` readings in nT, ``x, y, z`` per sensor in array order.
    f_ref : float or None
        The ``F_ref`` field (nT) when the layout has one.
    n_fields : int
        How many fields the line had (which layout it matched).
    """

    t: float | None
    values: tuple
    f_ref: float | None
    n_fields: int


class Rejection(NamedTuple):
    """A line that is not a good row: ``code`` (one of :data:`REJECT_CODES`) and ``reason``."""

    code: str
    reason: str


class Fragment(bytes):
    """Bytes that :class:`LineSplitter` knows are not a whole line.

    ``code`` and ``reason`` say why; :func:`parse_line` rejects a fragment with them.
    """

    def __new__(cls, data, code, reason):  # noqa: D102
        obj = super().__new__(cls, data)
        obj.code = code
        obj.reason = reason
        return obj


class _Plan(NamedTuple):
    columns: tuple
    t: int | None
    sensor_idx: tuple
    f_ref: int | None


@dataclass
class WireLayout:
    """How the fields of a line map to recording columns.

    Attributes
    ----------
    sensors : tuple of str
        The array's sensor names, in array order (the order of ``Row.values``).
    by_count : dict of int to tuple of str
        For each accepted number of fields, the column name of each field on
        the wire (``"t"``, ``"<sensor>_<axis>"``, ``"F_ref"`` or ``"-"``).
    scale_nT : float
        Multiplies every sensor field.
    source : str
        ``"default"`` or ``"[acquisition]"`` (for messages).
    """

    sensors: tuple
    by_count: dict
    scale_nT: float = 1.0
    source: str = "default"
    _plans: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        self.sensors = tuple(self.sensors)
        want = [f"{s}_{a}" for s in self.sensors for a in _AXES]
        for n, cols in self.by_count.items():
            cols = tuple(cols)
            self.by_count[n] = cols
            self._plans[n] = _Plan(
                columns=cols,
                t=cols.index("t") if "t" in cols else None,
                sensor_idx=tuple(cols.index(c) for c in want),
                f_ref=cols.index("F_ref") if "F_ref" in cols else None,
            )

    def plan(self, n_fields):
        """The plan for a line of ``n_fields`` fields, or None."""
        return self._plans.get(n_fields)

    def locked(self, n_fields):
        """A copy accepting only lines of ``n_fields`` fields (after a first good line)."""
        return WireLayout(self.sensors, {n_fields: self.by_count[n_fields]}, self.scale_nT,
                          self.source)

    def has_time(self, n_fields):
        """Whether lines of ``n_fields`` fields carry a device time stamp."""
        return "t" in self.by_count[n_fields]

    def has_f_ref(self, n_fields):
        """Whether lines of ``n_fields`` fields carry ``F_ref``."""
        return "F_ref" in self.by_count[n_fields]

    def output_columns(self, n_fields):
        """Recording columns written for lines of ``n_fields`` fields (``t`` first)."""
        cols = ["t"] + [f"{s}_{a}" for s in self.sensors for a in _AXES]
        return cols + (["F_ref"] if self.has_f_ref(n_fields) else [])

    def expected(self):
        """What a line should hold, in words, e.g. ``12 (3 x 4 sensors) or 13 (t + 3 x 4)``."""
        S = len(self.sensors)
        out = []
        for n, cols in sorted(self.by_count.items()):
            if self.source == "default":
                what = (f"t + 3 x {S} sensors" if "t" in cols
                        else f"3 x {S} sensor{'s' if S > 1 else ''}")
            else:
                what = "as [acquisition] columns"
            out.append(f"{n} ({what})")
        return " or ".join(out)

    def describe(self, n_fields=None):
        """The wire columns, comma separated (for the recording's metadata)."""
        cols = self.by_count[n_fields if n_fields is not None else min(self.by_count)]
        return ",".join(cols)


def default_layout(sensors, scale_nT=1.0):
    """The default layout: ``3 x S`` numbers, or ``1 + 3 x S`` with a leading time stamp."""
    cols = tuple(f"{s}_{a}" for s in sensors for a in _AXES)
    return WireLayout(tuple(sensors), {len(cols): cols, len(cols) + 1: ("t", *cols)},
                      float(scale_nT), "default")


def validate_acquisition(table, sensors, path=None):
    """Validate an ``[acquisition]`` table and return its :class:`WireLayout`.

    Parameters
    ----------
    table : dict or None
        The parsed table; None gives the default layout.
    sensors : sequence of str
        The array's sensor names, in order.
    path : str, optional
        The array file, named in messages.

    Raises
    ------
    InputError
        An unknown key, a column that is not one of the array's, a sensor axis
        missing or given twice, or a scale that is not a positive number.
    """
    sensors = tuple(sensors)
    if table is None:
        return default_layout(sensors)
    if not isinstance(table, dict):
        raise InputError("[acquisition] must be a table", path)
    extra = sorted(set(table) - ACQUISITION_KEYS)
    if extra:
        raise InputError(f"unknown key {extra[0]!r} in [acquisition] "
                         f"(allowed: {', '.join(sorted(ACQUISITION_KEYS))})", path)
    scale = table.get("scale_nT", 1.0)
    if (isinstance(scale, bool) or not isinstance(scale, int | float)
            or not math.isfinite(scale) or scale <= 0):
        raise InputError(f"[acquisition] scale_nT must be a positive number, got {scale!r}", path)
    if "columns" not in table:
        return default_layout(sensors, scale)
    cols = table["columns"]
    if not isinstance(cols, list) or not cols or not all(isinstance(c, str) for c in cols):
        raise InputError(f"[acquisition] columns must be a list of column names, got {cols!r}",
                         path)
    known = {f"{s}_{a}" for s in sensors for a in _AXES} | {"t", "F_ref"}
    seen = set()
    for c in cols:
        if c == SKIP:
            continue
        if c not in known:
            raise InputError(
                f"[acquisition] columns: {c!r} is not a column of this array (use t, F_ref, "
                f"'-' for an unused field, or <sensor>_x/_y/_z with sensors {', '.join(sensors)})",
                path)
        if c in seen:
            raise InputError(f"[acquisition] columns: {c!r} appears twice", path)
        seen.add(c)
    for s in sensors:
        lack = [f"{s}_{a}" for a in _AXES if f"{s}_{a}" not in seen]
        if lack:
            raise InputError(f"[acquisition] columns lack {', '.join(lack)} (every sensor of the "
                             "array needs _x, _y and _z)", path)
    return WireLayout(sensors, {len(cols): tuple(cols)}, float(scale), "[acquisition]")


def layout_from_array(array):
    """The :class:`WireLayout` of an :class:`~bayescal.arrayfile.ArrayConfig` (validated)."""
    return validate_acquisition(array.acquisition, array.names, array.path)


def split_fields(text):
    """Split a line's text into fields at commas, spaces or tabs.

    Leading and trailing white space and one trailing comma are ignored; an
    empty field between two commas is kept (as ``""``) so it can be rejected.
    """
    text = text.strip()
    if text.endswith(","):
        text = text[:-1].rstrip(" \t")
    return _SEP.split(text) if text else []


def _bad_token(tokens):
    """Index of the first field that is not a plain number, or None."""
    for k, tok in enumerate(tokens):
        if not tok or "_" in tok:
            return k
        try:
            float(tok)
        except ValueError:
            return k
    return None


def parse_line(raw, layout):
    """Parse one line into a :class:`Row` or a :class:`Rejection`.

    Parameters
    ----------
    raw : bytes or str
        One line without its line end (a :class:`Fragment` is rejected with
        its own reason).
    layout : WireLayout

    Returns
    -------
    Row or Rejection
    """
    if isinstance(raw, Fragment):
        return Rejection(raw.code, raw.reason)
    if isinstance(raw, bytes | bytearray | memoryview):
        raw = bytes(raw)
        if len(raw) > MAX_LINE_BYTES:
            return Rejection("too-long", f"line of {len(raw)} bytes (limit {MAX_LINE_BYTES})")
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError as exc:
            return Rejection("not-text",
                             f"byte 0x{raw[exc.start]:02x} at position {exc.start} is not ASCII")
    else:
        text = str(raw)
    tokens = split_fields(text)
    n = len(tokens)
    plan = layout.plan(n)
    try:
        if "_" in text:
            raise ValueError
        vals = [float(tok) for tok in tokens]
    except ValueError:
        k = _bad_token(tokens)
        tok = tokens[k]
        where = f"column {plan.columns[k]}" if plan else f"field {k + 1} of {n}"
        what = f"empty field ({where})" if not tok else f"not a number in {where}: {tok[:40]!r}"
        return Rejection("not-numeric", what)
    if plan is None:
        if n == 0:
            return Rejection("field-count", "blank line")
        return Rejection("field-count", f"{n} fields, expected {layout.expected()}")
    for k, v in enumerate(vals):
        if not math.isfinite(v):
            what = "NaN" if math.isnan(v) else "infinite value"
            return Rejection("non-finite", f"{what} in column {plan.columns[k]}")
    scale = layout.scale_nT
    if scale == 1.0:
        values = tuple(vals[i] for i in plan.sensor_idx)
    else:
        values = tuple(vals[i] * scale for i in plan.sensor_idx)
        if not all(math.isfinite(v) for v in values):
            return Rejection("non-finite", f"a value overflows when scaled by scale_nT = {scale:g}")
    return Row(None if plan.t is None else vals[plan.t], values,
               None if plan.f_ref is None else vals[plan.f_ref], n)


class LineSplitter:
    """Split a byte stream, arriving in arbitrary chunks, into lines.

    Lines end at ``\\n``, ``\\r`` or ``\\r\\n`` (also when the two are in
    different chunks); blank lines are dropped. Nothing else is dropped: a line
    longer than ``max_line`` bytes is returned once, cut to ``max_line`` bytes,
    as a :class:`Fragment` that says how long it was; with
    ``first_partial=True`` the bytes before the first line end are returned as
    a :class:`Fragment` (the port was opened in the middle of a line); and
    :meth:`flush` returns what is left after the last line end as a fragment.

    Parameters
    ----------
    max_line : int
        Longest line kept in memory.
    first_partial : bool
        Treat the bytes before the first line end as a partial line. May be set
        after construction, before the first :meth:`feed`.
    """

    def __init__(self, max_line=MAX_LINE_BYTES, first_partial=False):
        self.max_line = int(max_line)
        self.first_partial = bool(first_partial)
        self._buf = bytearray()
        self._total = 0  # length of the current line when it overflowed, else 0
        self._started = False

    def _append(self, piece):
        if self._total:
            self._total += len(piece)
            return
        self._buf += piece
        if len(self._buf) > self.max_line:
            self._total = len(self._buf)
            del self._buf[self.max_line:]

    def _take(self, at_end=False):
        line = bytes(self._buf)
        total = self._total
        self._buf.clear()
        self._total = 0
        first = not self._started
        self._started = True
        if not line.strip():
            return None
        if total:
            return Fragment(line, "too-long",
                            f"no line end within {self.max_line} bytes ({total} bytes; "
                            f"the first {self.max_line} are kept)")
        if first and self.first_partial:
            return Fragment(line, "partial", "partial first line (data was already flowing "
                                             "when the port was opened)")
        if at_end:
            return Fragment(line, "partial", "partial last line (the stream or the acquisition "
                                             "ended before its line end)")
        return line

    def feed(self, chunk):
        """Add a chunk of bytes; return the list of lines it completed."""
        out = []
        pos = 0
        for m in _EOL.finditer(chunk):
            self._append(chunk[pos:m.start()])
            line = self._take()
            if line is not None:
                out.append(line)
            pos = m.end()
        self._append(chunk[pos:])
        return out

    def flush(self):
        """End of the stream: the unterminated rest as a list of at most one fragment."""
        line = self._take(at_end=True)
        return [] if line is None else [line]

    @property
    def pending(self):
        """Bytes held for the current unterminated line."""
        return len(self._buf)


def iter_lines(chunks, max_line=MAX_LINE_BYTES, first_partial=False):
    """Yield the lines of an iterable of byte chunks (see :class:`LineSplitter`)."""
    sp = LineSplitter(max_line, first_partial)
    for chunk in chunks:
        yield from sp.feed(chunk)
    yield from sp.flush()
