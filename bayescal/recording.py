"""Recordings: the bayescal CSV format (interfaces.md section 1).

A recording is ``# key: value`` metadata lines, a header row and numeric rows:
``t`` (s, strictly increasing), one ``<name>_x,<name>_y,<name>_z`` triple per
sensor (nT), optionally ``F_ref`` (nT) and any other numeric columns, which are
kept. Bad rows are never dropped silently: reading stops with an
:class:`~bayescal.errors.InputError` naming file, line and column, or, with
``skip_bad=True``, the rows are skipped and listed in ``Recording.skipped``.
"""

from __future__ import annotations

import io
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

__all__ = ["FORMAT_KEY", "Recording", "read_recording", "write_recording"]

FORMAT_KEY = "bayescal-recording"
FORMAT_VERSION = "1"
MIN_ROWS = 10
_AXES = ("x", "y", "z")
_META = re.compile(r"^#\s*([^:]+?)\s*:\s*(.*?)\s*$")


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
        Lines skipped by ``skip_bad=True`` with the reason.
    """

    t: np.ndarray
    fields: dict
    f_ref: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    path: str | None = None
    skipped: list = field(default_factory=list)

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
        )


def _sensor_triples(header):
    """Sensor names whose x, y and z columns all appear, in header order."""
    names = []
    for col in header:
        m = re.fullmatch(r"(.+)_([xyz])", col)
        if m and m.group(1) not in names:
            if all(f"{m.group(1)}_{a}" in header for a in _AXES):
                names.append(m.group(1))
    return names


def _read_text(path):
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except IsADirectoryError:
        raise InputError("is a directory, not a recording", path) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", path) from None
    if b"\x00" in raw:
        raise InputError("binary data, not a CSV recording", path, raw[: raw.index(b"\x00")].count(b"\n") + 1)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputError("not UTF-8 text (binary data?)", path, line) from None


def _cell_problem(cell):
    """Why a cell is not a finite number, or None."""
    try:
        v = float(cell)
    except ValueError:
        return f"not a number: {cell.strip()!r}" if cell.strip() else "empty cell"
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "infinite value"
    return None


def read_recording(path, sensors=None, skip_bad=False, min_rows=MIN_ROWS):
    """Read a recording CSV.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    sensors : sequence of str, optional
        Sensor names that must be present (as in the array file). By default
        every complete ``_x, _y, _z`` triple of the header is a sensor.
    skip_bad : bool
        Skip rows that are not all finite numbers, or whose ``t`` does not
        increase, instead of stopping; they are listed in ``skipped``.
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
    text = _read_text(path)
    lines = text.splitlines()
    metadata = {}
    header = None
    header_line = 0
    for i, line in enumerate(lines, start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            m = _META.match(s)
            if m:
                metadata[m.group(1)] = m.group(2)
            continue
        header = [c.strip() for c in s.split(",")]
        header_line = i
        break
    if header is None:
        raise InputError("empty file: no header row", path)
    dup = {c for c in header if header.count(c) > 1}
    if dup:
        raise InputError(f"column {sorted(dup)[0]!r} appears twice in the header", path, header_line)
    if "t" not in header:
        raise InputError("missing column 't' (seconds since the start)", path, header_line)
    found = _sensor_triples(header)
    if sensors is None:
        sensors = found
        if not sensors:
            raise InputError(
                "no sensor columns: expected <name>_x,<name>_y,<name>_z triples", path, header_line
            )
    else:
        for s in sensors:
            for a in _AXES:
                if f"{s}_{a}" not in header:
                    raise InputError(
                        f"missing column '{s}_{a}' for sensor {s!r} of the array", path, header_line
                    )
    ncol = len(header)
    body = [(i, ln) for i, ln in enumerate(lines[header_line:], start=header_line + 1)
            if ln.strip() and not ln.lstrip().startswith("#")]
    data = None
    if not skip_bad:
        try:
            data = np.loadtxt(io.StringIO("\n".join(ln for _, ln in body)), delimiter=",",
                              ndmin=2, dtype=float)
            if data.shape[0] != len(body) or data.shape[1] != ncol or not np.isfinite(data).all():
                data = None
        except ValueError:
            data = None
    skipped = []
    if data is None:  # slow path: find and name the first problem, or skip row by row
        rows, keep_lines = [], []
        for i, ln in body:
            cells = ln.split(",")
            problem = None
            if len(cells) != ncol:
                problem = (f"has {len(cells)} cells, the header has {ncol}", None)
            else:
                for name, cell in zip(header, cells, strict=True):
                    why = _cell_problem(cell)
                    if why:
                        problem = (why, name)
                        break
            if problem:
                if not skip_bad:
                    raise InputError(problem[0], path, i, problem[1])
                skipped.append((i, problem[0] + (f" in column {problem[1]}" if problem[1] else "")))
                continue
            rows.append([float(c) for c in cells])
            keep_lines.append(i)
        data = np.array(rows, dtype=float).reshape(-1, ncol)
        line_no = np.array(keep_lines, dtype=int)
    else:
        line_no = np.array([i for i, _ in body], dtype=int)
    t_col = header.index("t")
    t = data[:, t_col]
    bad = np.flatnonzero(np.diff(t) <= 0) + 1 if len(t) > 1 else np.array([], int)
    if bad.size:
        if not skip_bad:
            k = bad[0]
            what = "duplicated" if t[k] == t[k - 1] else "decreasing"
            raise InputError(f"{what} t ({t[k]:g} after {t[k - 1]:g}); t must strictly increase",
                             path, int(line_no[k]), "t")
        keep = np.ones(len(t), bool)
        last = -np.inf
        for k in range(len(t)):
            if t[k] <= last:
                keep[k] = False
                skipped.append((int(line_no[k]), "t does not increase"))
            else:
                last = t[k]
        data, line_no, t = data[keep], line_no[keep], t[keep]
    if len(t) < min_rows:
        where = f"{len(t)} good rows" if skipped else f"{len(t)} rows"
        raise InputError(f"too few rows: {where}, at least {min_rows} needed", path)
    col = {c: data[:, j] for j, c in enumerate(header)}
    fields = {s: np.column_stack([col[f"{s}_{a}"] for a in _AXES]) for s in sensors}
    used = {"t", "F_ref"} | {f"{s}_{a}" for s in sensors for a in _AXES}
    extra = {c: col[c] for c in header if c not in used}
    skipped.sort()
    return Recording(t=t, fields=fields, f_ref=col.get("F_ref"), metadata=metadata,
                     extra=extra, path=path, skipped=skipped)


def header_lines(metadata, columns):
    """The metadata lines and the header row of a recording, as text."""
    meta = {FORMAT_KEY: FORMAT_VERSION}
    meta.update({k: v for k, v in metadata.items() if k != FORMAT_KEY})
    out = [f"# {k}: {v}\n" for k, v in meta.items()]
    out.append(",".join(columns) + "\n")
    return "".join(out)


def write_recording(rec, path, precision=6):
    """Write a :class:`Recording` as CSV (metadata, sensor triples, ``F_ref``, extras).

    Numbers are written with ``precision`` significant digits after the point
    (``%.{precision}f`` for ``t``, ``%.{precision}g``-like round trip for the rest),
    so writing then reading gives back the same numbers to that precision.
    """
    cols = ["t"]
    arrays = [rec.t[:, None]]
    for s, v in rec.fields.items():
        cols += [f"{s}_{a}" for a in _AXES]
        arrays.append(np.asarray(v, float))
    if rec.f_ref is not None:
        cols.append("F_ref")
        arrays.append(np.asarray(rec.f_ref, float)[:, None])
    for k, v in rec.extra.items():
        cols.append(k)
        arrays.append(np.asarray(v, float)[:, None])
    data = np.hstack(arrays)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(header_lines(rec.metadata, cols))
        np.savetxt(fh, data, delimiter=",", fmt=f"%.{precision}f")
