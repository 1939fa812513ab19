"""Text helpers shared by every file format: reading text, rejecting rows, TOML with locations.

One home for what the recording, the logger converter, the array file and the
acceptance spec all need: :func:`read_text` (refuses binary and non-UTF-8
files, naming line and column), :func:`cell_problem`, :func:`increasing_rows`,
:func:`drop_rows` and :func:`skip_summary` (bad rows stop with file, line and
column, or are skipped and listed), and :func:`read_toml` with a
:class:`TomlLocator` so that every TOML error names its line and column.
"""

from __future__ import annotations

import bisect
import math
import os
import re
import tomllib
from collections import Counter

import numpy as np

from bayescal.errors import InputError

__all__ = ["TomlLocator", "cell_problem", "drop_rows", "increasing_rows", "read_text",
           "read_toml", "skip_summary", "toml_error"]


def read_text(path, what="a CSV file"):
    """The text of a file, or an :class:`InputError` naming why it is not text.

    Refuses a missing file, a directory, NUL bytes and non-UTF-8 bytes (with
    the line of the first bad byte). A UTF-8 byte-order mark is dropped and
    line ends are normalised to ``\\n``.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        raise InputError(f"is a directory, not {what}", path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", path) from None
    nul = raw.find(b"\x00")
    if nul >= 0:
        line = raw[:nul].count(b"\n") + 1
        col = nul - (raw.rfind(b"\n", 0, nul) + 1) + 1
        raise InputError(f"binary data (NUL byte), not {what}", path, line, col)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        col = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise InputError(f"not UTF-8 text (byte 0x{raw[exc.start]:02x}; binary data?)",
                         path, line, col) from None
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def skip_summary(skipped, path=None, max_lines=8):
    """One line summarising ``(line, reason)`` pairs: how many, why, which lines."""
    if not skipped:
        return ""
    kinds = Counter(reason.split(" (")[0] for _, reason in skipped)
    why = ", ".join(f"{k} {w}" for w, k in kinds.most_common())
    lines = [str(i) for i, _ in skipped[:max_lines]]
    more = ", ..." if len(skipped) > max_lines else ""
    where = f" of {path}" if path else ""
    word = "row" if len(skipped) == 1 else "rows"
    return f"skipped {len(skipped)} bad {word}{where}: {why} (lines {', '.join(lines)}{more})"


def cell_problem(cell):
    """Why a cell is not a finite number, or None."""
    s = cell.strip()
    if not s:
        return "empty cell"
    try:
        if "_" in s:  # float() takes "1_000"; numpy and every other CSV reader do not
            raise ValueError(s)
        v = float(s)
    except ValueError:
        return f"not a number ({s[:40]!r})"
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "infinite value"
    return None


def increasing_rows(t):
    """Mask keeping the most rows whose ``t`` is strictly increasing.

    A longest strictly increasing subsequence, the earliest one among equals
    (of two rows with the same ``t`` the first is kept), so one wild time
    stamp costs one row, not every row after it.
    """
    t = np.asarray(t, float)
    n = len(t)
    if n < 2 or np.all(np.diff(t) > 0):
        return np.ones(n, bool)
    # run[k]: length of the longest strictly increasing run of rows starting at k
    run = np.zeros(n, int)
    tails, neg = [], (-t).tolist()
    for k in range(n - 1, -1, -1):
        v = neg[k]
        p = bisect.bisect_left(tails, v)
        if p == len(tails):
            tails.append(v)
        else:
            tails[p] = v
        run[k] = p + 1
    keep = np.zeros(n, bool)
    need, last, tl, rl = len(tails), -math.inf, t.tolist(), run.tolist()
    for k in range(n):
        if need and rl[k] == need and tl[k] > last:
            keep[k] = True
            need -= 1
            last = tl[k]
    return keep


def drop_rows(mask_bad, reason_of, data, lines, skipped, path, skip_bad):
    """Raise at the first bad row, or drop the bad rows and note why.

    Parameters
    ----------
    mask_bad : ndarray of bool (R,)
    reason_of : callable
        ``reason_of(r) -> (message, column)`` for row ``r``.
    data, lines : ndarray
        The rows and their line numbers in the file.
    skipped : list
        ``(line, reason)`` pairs are appended here when ``skip_bad``.
    path : str
    skip_bad : bool

    Returns
    -------
    data, lines : the rows kept.
    """
    rows = np.flatnonzero(mask_bad)
    if not rows.size:
        return data, lines
    if not skip_bad:
        msg, col = reason_of(rows[0])
        raise InputError(msg, path, int(lines[rows[0]]), col)
    for r in rows:
        msg, col = reason_of(r)
        skipped.append((int(lines[r]), msg + (f" (column {col})" if col else "")))
    keep = ~mask_bad
    return data[keep], lines[keep]


class TomlLocator:
    """Line and column of keys and tables in a TOML text (for messages).

    Tracks ``[table]`` and ``[[array]]`` headers and ``key = value`` lines; for
    anything it cannot place (inline tables, dotted keys) it returns None and
    the message names the file only.
    """

    _TABLE = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?")
    _KEY = re.compile(r"^(\s*)([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=\s*")

    def __init__(self, text):
        self.keys = {}
        self.tables = {}
        ctx, counts = (None, None), {}
        for i, line in enumerate((text or "").split("\n"), start=1):
            m = self._TABLE.match(line)
            if m:
                name = m.group(2).strip("\"'")
                if m.group(1) == "[[":
                    counts[name] = counts.get(name, -1) + 1
                    ctx = (name, counts[name])
                else:
                    ctx = (name, None)
                self.tables.setdefault(ctx, (i, m.start(2) + 1))
                continue
            m = self._KEY.match(line)
            if m:
                self.keys.setdefault((*ctx, m.group(2).strip('"')), (i, m.end() + 1))

    def at(self, table=None, index=None, key=None):
        """(line, column) of ``key`` in ``table`` (``index``-th of an array), else of the table."""
        if key is not None and (table, index, key) in self.keys:
            return self.keys[(table, index, key)]
        return self.tables.get((table, index), (None, None))


def toml_error(loc, msg, path, table=None, index=None, key=None):
    """An :class:`InputError` at the line and column of ``key`` (or ``table``) in a TOML file."""
    line, col = loc.at(table, index, key) if loc is not None else (None, None)
    return InputError(msg, path, line, col)


def read_toml(path, what="a TOML file"):
    """Parse a TOML file; returns ``(document, TomlLocator)``.

    Raises
    ------
    InputError
        For a missing or binary file, or TOML that does not parse, naming the
        line and column of the problem.
    """
    path = os.fspath(path)
    text = read_text(path, what)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\s*\(at line (\d+), column (\d+)\)\s*$", msg)
        if m:
            raise InputError(f"not valid TOML: {msg[:m.start()]}", path, int(m.group(1)),
                             int(m.group(2))) from None
        m = re.search(r"\s*\(at end of document\)\s*$", msg)
        line = text.count("\n") + (0 if text.endswith("\n") else 1)
        raise InputError(f"not valid TOML: {msg[:m.start()] if m else msg} (at the end)",
                         path, max(line, 1)) from None
    return doc, TomlLocator(text)
