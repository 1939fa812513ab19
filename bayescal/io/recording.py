"""Recordings: the bayescal CSV format (interfaces.md section 1).

A recording is ``# key: value`` metadata lines, a header row and numeric rows:
``t`` (s, strictly increasing), one ``<name>_x,<name>_y,<name>_z`` triple per
sensor (nT), optionally ``F_ref`` (nT) and any other numeric columns, which are
kept. Bad rows are never dropped silently: reading stops with an
:class:`~bayescal.errors.InputError` naming file, line and column, or, with
``skip_bad=True``, the rows are skipped and listed in ``Recording.skipped``.

A row is bad when it has the wrong number of cells, a cell that is not a
finite number (text, empty, NaN, inf), a sensor reading at or beyond the
``# saturation_nT: X`` metadata value (when the file has one), an ``F_ref``
that is not positive, or a ``t`` that does not increase (duplicated or
decreasing). With ``skip_bad=True`` the fewest rows are dropped that leave
``t`` strictly increasing (the longest increasing run of the rest).

Numbers are written so that reading them back gives the same ``float`` bit
for bit: a column whose values all survive 15 significant digits is written
with ``%.15g`` (short, as the source had it), any other with ``%.17g``.
"""

from __future__ import annotations

import io
import math
import os
import re
import warnings
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from bayescal.errors import InputError
from bayescal.io.plausible import check_version, implausible
from bayescal.io.textio import (
    cell_problem,
    drop_rows,
    increasing_rows,
    read_text,
    skip_summary,
)

__all__ = [
    "FORMAT_KEY",
    "MIN_ROWS",
    "Recording",
    "increasing_rows",
    "parse_table",
    "read_recording",
    "read_text",
    "skip_summary",
    "write_recording",
]

FORMAT_KEY = "bayescal-recording"
FORMAT_VERSION = "1"
MIN_ROWS = 10
_AXES = ("x", "y", "z")
_META = re.compile(r"^#\s*([^:]+?)\s*:\s*(.*?)\s*$")
_TENSOR_COL = re.compile(r"G_[xyz]{2}(_.*)?")
_CHUNK = 50_000


@dataclass
class Recording:
    """One recording in memory.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Seconds since the start, strictly increasing.
    fields : dict of str to ndarray, shape (N, 3)
        Each sensor's reading in nT, by sensor name, in column order.
    f_ref : ndarray, shape (N,), or None
        Reference scalar magnetometer total field (nT).
    metadata : dict of str to str
        The ``# key: value`` lines, in order.
    extra : dict of str to ndarray, shape (N,)
        Every other numeric column, kept on rewrite.
    path : str or None
        Where it was read from, for messages.
    skipped : list of (int, str)
        Lines skipped by ``skip_bad=True`` with the reason, in line order.
    lines : ndarray of int (N,) or None
        The file line of every epoch (for messages), when read from a file.
    """

    t: np.ndarray
    fields: dict
    f_ref: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    path: str | None = None
    skipped: list = field(default_factory=list)
    lines: np.ndarray | None = None

    @property
    def sensor_names(self):
        """Sensor names in column order."""
        return list(self.fields)

    @property
    def n(self):
        """Number of epochs."""
        return len(self.t)

    def stacked(self, names=None):
        """Readings as one array of shape (N, S, 3) in the order of ``names``."""
        names = self.sensor_names if names is None else list(names)
        missing = [s for s in names if s not in self.fields]
        if missing:
            raise InputError(
                f"no columns for sensor {missing[0]!r} ({missing[0]}_x, _y, _z)", self.path
            )
        return np.stack([self.fields[s] for s in names], axis=1)

    def subset(self, index):
        """A new recording with only the epochs ``index`` (slice, mask or integers)."""
        return Recording(
            t=self.t[index],
            fields={k: v[index] for k, v in self.fields.items()},
            f_ref=None if self.f_ref is None else self.f_ref[index],
            metadata=dict(self.metadata),
            extra={k: v[index] for k, v in self.extra.items()},
            path=self.path,
            skipped=list(self.skipped),
            lines=None if self.lines is None else self.lines[index],
        )

    def skip_summary(self):
        """One line saying how many rows were skipped and why, or ``""`` if none.

        Examples
        --------
        ``"skipped 3 bad rows of rec.csv: 2 not a number, 1 duplicated t (lines 7, 9, 12)"``
        """
        return skip_summary(self.skipped, self.path)


# ---------------------------------------------------------------- reading


def _col(j, name):
    return f"{j + 1} ({name})" if name else str(j + 1)


def parse_table(body, first_line, header, path, *, skip_bad=False, delimiter=",",
                usecols=None, strict_width=True):
    """Parse the numeric rows of a CSV body.

    Parameters
    ----------
    body : str
        The text after the header row (``\\n`` line ends).
    first_line : int
        The 1-based line number of the first line of ``body``.
    header : list of str
        Column names (for messages and the row width).
    path : str
        The file, for messages.
    skip_bad : bool
        Skip bad rows (listed in the result) instead of raising.
    delimiter : str or None
        Cell separator; None for runs of whitespace.
    usecols : sequence of int, optional
        Only these columns are parsed and returned (others may hold anything).
    strict_width : bool
        Every row must have exactly ``len(header)`` cells (else, only enough
        cells to reach the columns used).

    Returns
    -------
    data : ndarray, shape (n, len(usecols))
    lines : ndarray of int, shape (n,)
        The line number of every row.
    skipped : list of (int, str)

    Raises
    ------
    InputError
        At the first bad row unless ``skip_bad``: file, line and column.

    Notes
    -----
    Blank lines and lines starting with ``#`` are not rows. The fast path is
    :func:`numpy.loadtxt`; a slow row-by-row pass runs only when it fails, to
    name the problem or to skip the bad rows.
    """
    ncol = len(header)
    use = list(range(ncol)) if usecols is None else [int(j) for j in usecols]
    if not body.strip():
        return np.empty((0, len(use))), np.empty(0, int), []
    if "#" not in body:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                data = np.loadtxt(io.StringIO(body), delimiter=delimiter, comments=None,
                                  ndmin=2, dtype=float, usecols=None if strict_width else use,
                                  quotechar=None)
            if strict_width and usecols is not None:
                data = data[:, use]
            if np.isfinite(data).all():
                trimmed = body.rstrip("\n")
                if "\n\n" in trimmed or trimmed.startswith("\n"):  # blank lines: count them
                    rows = [k for k, ln in enumerate(body.split("\n")) if ln.strip()]
                else:
                    rows = range(trimmed.count("\n") + 1)
                if data.shape == (len(rows), len(use)):
                    return data, first_line + np.asarray(rows, int), []
        except ValueError:
            pass
    return _parse_slow(body.split("\n"), first_line, header, path, skip_bad, delimiter, use,
                       strict_width)


def _parse_slow(raw_lines, first_line, header, path, skip_bad, delimiter, use, strict_width):
    ncol = len(header)
    need = max(use) + 1
    rows, lines, skipped = [], [], []
    for k, ln in enumerate(raw_lines):
        s = ln.strip()
        if not s or s.startswith("#"):
            continue
        i = first_line + k
        cells = ln.split(delimiter) if delimiter else ln.split()
        problem = None
        if (strict_width and len(cells) != ncol) or len(cells) < need:
            j = min(len(cells), ncol - 1) if len(cells) < ncol else ncol
            name = header[j] if j < ncol else None
            problem = (f"ragged row: {len(cells)} cells, the header has {ncol}", _col(j, name))
        else:
            try:
                vals = [float(cells[j]) for j in use]
                bad = next((j for j, v in zip(use, vals, strict=True) if not math.isfinite(v)
                            or "_" in cells[j]), None)
            except ValueError:
                bad = next((j for j in use if cell_problem(cells[j])), use[0])
            if bad is not None:
                problem = (cell_problem(cells[bad]), _col(bad, header[bad]))
        if problem:
            if not skip_bad:
                raise InputError(problem[0], path, i, problem[1])
            skipped.append((i, f"{problem[0]} (column {problem[1]})"))
            continue
        rows.append(vals)
        lines.append(i)
    return np.array(rows, dtype=float).reshape(-1, len(use)), np.array(lines, int), skipped


def _split_preamble(text, path):
    """Metadata, the header cells, the header's line number and the body text."""
    metadata = {}
    pos, line_no = 0, 0
    while pos < len(text):
        end = text.find("\n", pos)
        end = len(text) if end < 0 else end
        line_no += 1
        s = text[pos:end].strip()
        nxt = end + 1
        if s.startswith("#"):
            m = _META.match(s)
            if m:
                metadata[m.group(1)] = m.group(2)
        elif s:
            header = [c.strip() for c in s.split(",")]
            return metadata, header, line_no, text[nxt:]
        pos = nxt
    raise InputError("empty file: no header row (expected t,<name>_x,<name>_y,<name>_z,...)",
                     path, max(line_no, 1))


def _check_header(header, line, path):
    if all(cell_problem(c) is None for c in header):
        raise InputError("no header row: the first row is numbers; expected "
                         "t,<name>_x,<name>_y,<name>_z,...", path, line)
    seen = {}
    for j, c in enumerate(header):
        if not c:
            raise InputError("empty column name in the header", path, line, _col(j, None))
        if c in seen:
            raise InputError(f"column {c!r} appears twice in the header (also column "
                             f"{seen[c] + 1})", path, line, _col(j, c))
        seen[c] = j
    if "t" not in seen:
        raise InputError("missing column 't' (seconds since the start)", path, line)


def _find_sensors(header, sensors, line, path):
    """Sensor names of the file: the given ones (checked) or every ``_x,_y,_z`` triple."""
    cols = set(header)
    if sensors is not None:
        for s in sensors:
            for a in _AXES:
                if f"{s}_{a}" not in cols:
                    raise InputError(f"missing column '{s}_{a}' for sensor {s!r} of the array",
                                     path, line)
        return list(sensors)
    names = []
    for col in header:
        m = re.fullmatch(r"(.+)_([xyz])", col)
        if not m or _TENSOR_COL.fullmatch(col) or m.group(1) in names:
            continue
        s = m.group(1)
        lacking = [f"{s}_{a}" for a in _AXES if f"{s}_{a}" not in cols]
        if lacking:
            raise InputError(f"missing column {lacking[0]!r}: sensor {s!r} needs "
                             f"{s}_x, {s}_y and {s}_z", path, line)
        names.append(s)
    if not names:
        raise InputError("no sensor columns: expected <name>_x,<name>_y,<name>_z triples",
                         path, line)
    return names


def read_recording(path, sensors=None, skip_bad=False, min_rows=MIN_ROWS):
    """Read a recording CSV.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    sensors : sequence of str, optional
        Sensor names that must be present (as in the array file). By default
        every complete ``_x, _y, _z`` triple of the header is a sensor
        (tensor columns ``G_xx ... G_zz`` excepted).
    skip_bad : bool
        Skip bad rows (see the module notes) instead of stopping; they are
        listed in ``skipped`` and summarised by :meth:`Recording.skip_summary`.
    min_rows : int
        Fewest good rows accepted.

    Returns
    -------
    Recording

    Raises
    ------
    InputError
        With file, line and column of the first problem.
    """
    path = os.fspath(path)
    text = read_text(path, "a CSV recording")
    metadata, header, header_line, body = _split_preamble(text, path)
    check_version(metadata, text, header_line, path)
    _check_header(header, header_line, path)
    sensors = _find_sensors(header, sensors, header_line, path)
    data, lines, skipped = parse_table(body, header_line + 1, header, path, skip_bad=skip_bad)
    if not len(data) and not skipped:
        raise InputError(f"header only: no data rows (at least {min_rows} needed)",
                         path, header_line)
    jcol = {c: j for j, c in enumerate(header)}
    sensor_j = [jcol[f"{s}_{a}"] for s in sensors for a in _AXES]
    sat = metadata.get("saturation_nT")
    if sat is not None:
        try:
            sat = float(sat)
        except ValueError:
            raise InputError(f"metadata saturation_nT is not a number: {sat!r}", path) from None
        vals = np.abs(data[:, sensor_j])
        bad = (vals >= sat).any(axis=1)

        def why_sat(r):
            j = sensor_j[int(np.argmax(vals[r] >= sat))]
            return f"saturated ({data[r, j]:g}, limit {sat:g} nT)", _col(j, header[j])

        data, lines = drop_rows(bad, why_sat, data, lines, skipped, path, skip_bad)
    big, why_big = implausible(data, sensor_j + [jcol[c] for c in ("F_ref",) if c in jcol],
                               header)
    data, lines = drop_rows(big, why_big, data, lines, skipped, path, skip_bad)
    if "F_ref" in jcol:
        jf = jcol["F_ref"]
        data, lines = drop_rows(data[:, jf] <= 0,
                            lambda r: (f"F_ref must be > 0 nT, got {data[r, jf]:g}",
                                       _col(jf, "F_ref")),
                            data, lines, skipped, path, skip_bad)
    jt = jcol["t"]
    t = data[:, jt]
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        if not skip_bad:
            k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
            what = "duplicated t" if t[k] == t[k - 1] else "t decreases"
            raise InputError(f"{what} ({float(t[k])!r} after {float(t[k - 1])!r}); "
                             "t must strictly increase", path, int(lines[k]), _col(jt, "t"))
        keep = increasing_rows(t)
        for k in np.flatnonzero(~keep):
            j = k - 1
            while j > 0 and not keep[j]:
                j -= 1
            why = "duplicated t" if t[k] == t[j] else "t out of order"
            skipped.append((int(lines[k]), f"{why} ({float(t[k])!r}) (column {_col(jt, 't')})"))
        data, lines, t = data[keep], lines[keep], t[keep]
    if len(t) < min_rows:
        what = f"{len(t)} good rows ({len(skipped)} skipped)" if skipped else f"{len(t)} rows"
        last = int(lines[-1]) if len(lines) else header_line
        raise InputError(f"too few rows: {what}, at least {min_rows} needed", path, last)
    col = {c: data[:, j] for j, c in enumerate(header)}
    fields = {s: np.column_stack([col[f"{s}_{a}"] for a in _AXES]) for s in sensors}
    used = {"t", "F_ref"} | {f"{s}_{a}" for s in sensors for a in _AXES}
    extra = {c: col[c] for c in header if c not in used}
    skipped.sort()
    return Recording(t=t, fields=fields, f_ref=col.get("F_ref"), metadata=metadata,
                     extra=extra, path=path, skipped=skipped, lines=lines)


# ---------------------------------------------------------------- writing


def header_lines(metadata, columns):
    """The metadata lines and the header row of a recording, as text."""
    meta = {FORMAT_KEY: FORMAT_VERSION}
    meta.update({k: v for k, v in metadata.items() if k != FORMAT_KEY})
    out = []
    for k, v in meta.items():
        k = str(k).strip()
        if not k or ":" in k or "\n" in k or k.startswith("#"):
            raise InputError(f"metadata key {k!r} cannot be written (no ':', '#' or line breaks)")
        v = " ".join(str(v).split())
        out.append(f"# {k}: {v}\n")
    out.append(",".join(columns) + "\n")
    return "".join(out)


def _roundtrips(values, fmt):
    """True when every value formatted with ``fmt`` reads back as the same float."""
    if not len(values):
        return True
    text = ((fmt + ",") * len(values)) % tuple(values.tolist())
    back = np.array(text[:-1].split(","), dtype=float)
    return bool(np.array_equal(back, values))


def _column_format(values, precision):
    if precision is not None:
        return f"%.{int(precision)}g"
    if _roundtrips(values[:2000], "%.15g") and _roundtrips(values, "%.15g"):
        return "%.15g"
    return "%.17g"


def format_rows(data, formats):
    """CSV text of the rows of ``data`` (N, C), one printf format per column."""
    row = ",".join(formats) + "\n"
    parts = []
    for start in range(0, len(data), _CHUNK):
        block = data[start:start + _CHUNK]
        parts.append((row * len(block)) % tuple(block.ravel().tolist()))
    return "".join(parts)


def _columns_of(rec):
    """Column names and the (N,) arrays of a recording, checked for shape and names."""
    t = np.asarray(rec.t, float).reshape(-1)
    n = len(t)
    cols, arrays = ["t"], [t]

    def add(name, v):
        v = np.asarray(v, float)
        if v.shape != (n,):
            raise InputError(f"cannot write column {name!r}: {v.shape[0] if v.ndim else 0} "
                             f"values for {n} epochs")
        if any(c in name for c in ",\n\r#") or not name.strip() or name != name.strip():
            raise InputError(f"cannot write column {name!r}: a name without commas, '#', "
                             "line breaks or surrounding spaces is needed")
        cols.append(name)
        arrays.append(v)

    for s, v in rec.fields.items():
        v = np.asarray(v, float)
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(f"cannot write sensor {s!r}: readings of shape {v.shape}, "
                             "expected (N, 3)")
        for j, a in enumerate(_AXES):
            add(f"{s}_{a}", v[:, j])
    if rec.f_ref is not None:
        add("F_ref", rec.f_ref)
    for k, v in rec.extra.items():
        add(str(k), v)
    dup = [c for c, k in Counter(cols).items() if k > 1]
    if dup:
        raise InputError(f"cannot write: column {dup[0]!r} would appear twice")
    return cols, arrays


def write_recording(rec, path, precision=None):
    """Write a :class:`Recording` as CSV (metadata, sensor triples, ``F_ref``, extras).

    Parameters
    ----------
    rec : Recording
    path : str or os.PathLike
    precision : int or None
        None (default): every number reads back bit for bit (``%.15g`` for a
        column whose values all survive it, else ``%.17g``). An int: that many
        significant digits (``%.{precision}g``) for every column but ``t``,
        which is always written exactly.

    Raises
    ------
    InputError
        When a value is not finite (NaN or inf would not read back), a column
        has the wrong length or a name cannot be written.

    Notes
    -----
    Metadata lines come first (``# bayescal-recording: 1``, then
    ``rec.metadata`` in order). The file is written under a temporary name and
    renamed (:func:`bayescal.io.outdir.atomic_path`), so a failure or an
    interrupt never leaves half a recording under ``path``.
    """
    path = os.fspath(path)
    cols, arrays = _columns_of(rec)
    data = np.column_stack(arrays) if arrays[0].size else np.empty((0, len(cols)))
    finite = np.isfinite(data)
    if not finite.all():
        r, j = np.argwhere(~finite)[0]
        raise InputError(f"cannot write {data[r, j]} in column {cols[j]!r} at epoch {r}: "
                         "a recording holds finite numbers only", path)
    formats = [_column_format(data[:, j], None if j == 0 else precision)
               for j in range(len(cols))]
    from bayescal.io.outdir import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(header_lines(rec.metadata, cols))
        fh.write(format_rows(data, formats))
