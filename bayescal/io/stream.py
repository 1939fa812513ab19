"""Recordings read and written in chunks: bounded memory whatever the length.

A survey of hours at 1 kHz does not fit in memory as one :class:`Recording`.
:class:`SurveyReader` opens a recording (the CSV of interfaces.md 1 or, with
pyarrow installed, a Parquet file with the same column names) and yields it as
blocks of raw bytes (CSV) or of columns (Parquet); :func:`parse_block` turns a
block into a :class:`Chunk` (a clean CSV block read by pyarrow's CSV reader when
installed, else by pandas; any other by the careful row-by-row path) with the
same checks and messages as
:func:`~bayescal.io.recording.read_recording` (file, line, column; or the rows
skipped and why). Blocks are plain data, so they can be parsed in another
process (a Dask worker).

:func:`format_block` writes CSV rows fast (vectorised over the whole block, or
compiled with numba installed: :mod:`bayescal.io.jitcsv`, the same bytes):
each column with a fixed number of decimals, the shortest that reads back as
the same float (:func:`exact_decimals`) or a number of decimals chosen by the
caller (rounding to the data's precision). :class:`ChunkWriter` writes the
metadata, header and blocks to ``PATH.tmp`` and renames it when complete.

Limit of ``skip_bad`` across blocks: a row whose ``t`` does not exceed the last
``t`` of the block before it is skipped; within a block the longest increasing
run is kept, as :func:`~bayescal.io.recording.increasing_rows` does for a
whole file (the two differ only when ``t`` jumps back across a block edge).
"""

from __future__ import annotations

import io
import json
import os
import warnings
from dataclasses import dataclass, field

import numpy as np

from bayescal.errors import InputError, MissingDependencyError
from bayescal.io.fastcsv import (
    MAX_DECIMALS,
    exact_at,
    exact_decimals,
    format_block,
    precision_decimals,
)
from bayescal.io.recording import (
    MIN_ROWS,
    _check_header,
    _col,
    _find_sensors,
    header_lines,
    increasing_rows,
    parse_table,
)
from bayescal.io.textio import drop_rows

__all__ = ["MAX_DECIMALS", "Block", "Chunk", "ChunkWriter", "SurveyReader", "check_min_rows",
           "exact_at", "exact_decimals", "format_block", "parse_block", "precision_decimals"]

_AXES = ("x", "y", "z")
PARQUET_META_KEY = b"bayescal-metadata"


def _need_pyarrow():
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise MissingDependencyError("Parquet needs pyarrow: pip install 'bayescal[parquet]'") \
            from None


@dataclass
class Block:
    """One block of a recording, before parsing (plain data: it can travel to a worker).

    Attributes
    ----------
    index : int
        0-based block number.
    first_line : int
        1-based line (CSV) or row (Parquet) of the block's first row.
    raw : bytes or None
        The CSV rows as read (decoded, and checked as text, by :func:`parse_block`).
    text : str or None
        The CSV rows (``\\n`` line ends).
    columns : dict of str to ndarray or None
        Parquet: the columns used, by name.
    t_prev : float
        The last ``t`` before this block (``-inf`` for the first).
    nbytes : int
        Size of the block in the file (for progress).
    """

    index: int
    first_line: int
    raw: bytes | None = None
    text: str | None = None
    columns: dict | None = None
    t_prev: float = -np.inf
    nbytes: int = 0


@dataclass
class Chunk:
    """A parsed block: good rows only.

    Attributes
    ----------
    index : int
    data : dict of str to ndarray (n,)
        Every column used, by name.
    lines : ndarray of int (n,)
    skipped : list of (int, str)
    """

    index: int
    data: dict
    lines: np.ndarray
    skipped: list = field(default_factory=list)

    @property
    def n(self):
        """Rows in the chunk."""
        return len(self.lines)

    def readings(self, names):
        """Sensor readings (n, S, 3) in the order ``names``."""
        return np.stack([np.column_stack([self.data[f"{s}_{a}"] for a in _AXES])
                         for s in names], axis=1)


class SurveyReader:
    """A recording opened for reading in blocks.

    Parameters
    ----------
    path : str or os.PathLike
        ``*.parquet`` (needs pyarrow) or a recording CSV.
    sensors : sequence of str, optional
        Sensor names that must be present (as in the array file).
    block_rows : int
        About this many rows per block.

    Attributes
    ----------
    metadata : dict of str to str
    header : list of str
        Every column of the file.
    sensors : list of str
    extra : list of str
        Columns other than ``t``, ``F_ref`` and the sensor triples, kept on rewrite.
    kind : str
        ``"csv"`` or ``"parquet"``.
    size : int
        File size in bytes.
    """

    def __init__(self, path, sensors=None, block_rows=100_000):
        self.path = os.fspath(path)
        if os.path.isdir(self.path):
            raise InputError("is a directory, not a recording", self.path)
        if not os.path.exists(self.path):
            raise InputError("no such file", self.path)
        self.size = os.path.getsize(self.path)
        self.block_rows = max(int(block_rows), 1)
        self.kind = "parquet" if self.path.lower().endswith((".parquet", ".pq")) else "csv"
        if self.kind == "parquet":
            self._open_parquet()
        else:
            self._open_csv()
        _check_header(self.header, self.header_line, self.path)
        self.sensors = _find_sensors(self.header, sensors, self.header_line, self.path)
        used = {"t", "F_ref"} | {f"{s}_{a}" for s in self.sensors for a in _AXES}
        self.extra = [c for c in self.header if c not in used]
        self.saturation = None
        sat = self.metadata.get("saturation_nT")
        if sat is not None:
            try:
                self.saturation = float(sat)
            except ValueError:
                raise InputError(f"metadata saturation_nT is not a number: {sat!r}",
                                 self.path) from None

    # ---------------------------------------------------------------- CSV
    def _open_csv(self):
        meta, line_no = {}, 0
        with open(self.path, "rb") as fh:
            while True:
                raw = fh.readline()
                if not raw:
                    raise InputError("empty file: no header row (expected "
                                     "t,<name>_x,<name>_y,<name>_z,...)", self.path,
                                     max(line_no, 1))
                line_no += 1
                try:
                    s = raw.decode("utf-8-sig" if line_no == 1 else "utf-8").strip()
                except UnicodeDecodeError:
                    raise InputError("not UTF-8 text (binary data?)", self.path,
                                     line_no) from None
                if s.startswith("#"):
                    body = s[1:]
                    if ":" in body:
                        k, v = body.split(":", 1)
                        if k.strip():
                            meta[k.strip()] = v.strip()
                elif s:
                    self.header = [c.strip() for c in s.split(",")]
                    break
            self._body_offset = fh.tell()
        self.metadata = meta
        self.header_line = line_no

    def _csv_blocks(self):
        jt = self.header.index("t")
        with open(self.path, "rb") as fh:
            fh.seek(self._body_offset)
            sample = fh.read(1 << 16)
            nl = max(sample.count(b"\n"), 1)
            per_row = max(len(sample) // nl, 8)
            want = self.block_rows * per_row
            fh.seek(self._body_offset)
            line, rest, k, t_prev = self.header_line + 1, b"", 0, -np.inf
            while True:
                raw = fh.read(want)
                buf = rest + raw
                if not raw:
                    if not buf.strip():
                        return
                    cut = len(buf)
                else:
                    cut = buf.rfind(b"\n") + 1
                    if cut == 0:
                        rest = buf
                        continue
                chunk, rest = buf[:cut], buf[cut:]
                yield Block(index=k, first_line=line, raw=chunk, t_prev=t_prev,
                            nbytes=len(chunk))
                t_prev = max(t_prev, _last_t(_tail_text(chunk), jt))
                line += chunk.count(b"\n")
                k += 1
                if not raw:
                    return

    # ---------------------------------------------------------------- Parquet
    def _open_parquet(self):
        _need_pyarrow()
        import pyarrow.parquet as pq

        try:
            # pre_buffer off: with it, iter_batches keeps ~0.2 MB per batch (pyarrow 26),
            # memory that grows with the file
            self._pq = pq.ParquetFile(self.path, pre_buffer=False)
        except Exception as exc:  # pyarrow raises several kinds for a bad file
            raise InputError(f"not a Parquet file: {exc}", self.path) from None
        schema = self._pq.schema_arrow
        self.header = list(schema.names)
        meta = {}
        raw = (schema.metadata or {}).get(PARQUET_META_KEY)
        if raw:
            try:
                meta = {str(k): str(v) for k, v in json.loads(raw.decode()).items()}
            except (ValueError, AttributeError):
                meta = {}
        self.metadata = meta
        self.header_line = None

    def _parquet_blocks(self):
        row, t_prev = 1, -np.inf
        per_row = self.size / max(self._pq.metadata.num_rows, 1)
        for k, batch in enumerate(self._pq.iter_batches(batch_size=self.block_rows)):
            cols = {}
            for name in self.header:
                a = batch.column(name)
                try:
                    cols[name] = np.asarray(a.to_numpy(zero_copy_only=False), dtype=float)
                except (TypeError, ValueError):
                    raise InputError("column is not numeric", self.path, None, name) from None
            yield Block(index=k, first_line=row, columns=cols, t_prev=t_prev,
                        nbytes=int(per_row * batch.num_rows))
            t = cols["t"][np.isfinite(cols["t"])]
            if len(t):
                t_prev = max(t_prev, float(t[-1]))
            row += batch.num_rows

    def blocks(self):
        """Yield the file's :class:`Block` objects in order."""
        yield from (self._parquet_blocks() if self.kind == "parquet" else self._csv_blocks())


def _decode(chunk, line, path):
    """The text of a CSV block, or the file, line and reason it is not text."""
    nul = chunk.find(b"\x00")
    if nul >= 0:
        raise InputError("binary data (NUL byte), not a CSV recording", path,
                         line + chunk[:nul].count(b"\n"))
    try:
        text = chunk.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text (byte 0x{chunk[exc.start]:02x}; binary data?)",
                         path, line + chunk[:exc.start].count(b"\n")) from None
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def _tail_text(chunk, lines=64):
    """The last ``lines`` lines of a block's bytes as text (for the ``t`` of its last row)."""
    start = len(chunk)
    for _ in range(lines + 1):
        start = chunk.rfind(b"\n", 0, max(start - 1, 0))
        if start < 0:
            break
    return chunk[start + 1:].decode("utf-8", "replace").replace("\r", "\n")


def _arrow_parse(raw, ncol):
    """A clean block's rows read from its bytes by pyarrow; None when unusual or no pyarrow.

    Clean: no ``#``, quote, ``\r``, blank line or empty cell, every row ``ncol`` finite
    numbers; anything else goes to the careful path, which names it.
    """
    if b"#" in raw or b"\"" in raw or b"\r" in raw or b"\n\n" in raw or raw.startswith(b"\n"):
        return None
    try:
        import pyarrow as pa
        import pyarrow.csv as pcsv
    except ImportError:
        return None
    names = [f"c{j}" for j in range(ncol)]
    try:
        tbl = pcsv.read_csv(
            pa.py_buffer(raw),
            read_options=pcsv.ReadOptions(column_names=names, use_threads=False,
                                          block_size=max(len(raw) + 1, 1 << 20)),
            parse_options=pcsv.ParseOptions(quote_char=False, newlines_in_values=False),
            convert_options=pcsv.ConvertOptions(column_types=dict.fromkeys(names, pa.float64()),
                                                null_values=[], strings_can_be_null=False,
                                                quoted_strings_can_be_null=False))
    except Exception:  # any parser complaint: the careful path names it
        return None
    rows = raw.count(b"\n") + (0 if raw.endswith(b"\n") else 1)
    if tbl.num_rows != rows or tbl.num_columns != ncol:
        return None
    data = np.empty((rows, ncol))
    for j, col in enumerate(tbl.columns):
        if col.null_count:
            return None
        data[:, j] = col.to_numpy()
    if not np.isfinite(data).all():
        return None
    return data


def _last_t(text, jt):
    """The ``t`` of the last row of a block that has one (for the next block's check)."""
    end = len(text)
    for _ in range(64):
        start = text.rfind("\n", 0, max(end - 1, 0)) + 1
        ln = text[start:end].strip()
        if ln and not ln.startswith("#"):
            cells = ln.split(",")
            try:
                v = float(cells[jt])
                if np.isfinite(v):
                    return v
            except (ValueError, IndexError):
                pass
        if start == 0:
            break
        end = start - 1
    return -np.inf


def _fast_parse(text, ncol):
    """Pandas' C parser on a clean block; None when anything is unusual."""
    if "#" in text or "\"" in text or "\n\n" in text or text.startswith("\n"):
        return None
    try:
        import pandas as pd

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            df = pd.read_csv(io.StringIO(text), header=None, dtype=np.float64, engine="c",
                             na_filter=False, skip_blank_lines=False)
    except Exception:  # any parser complaint: the careful path names it
        return None
    data = df.to_numpy()
    rows = text.count("\n") + (0 if text.endswith("\n") else 1)
    if data.shape != (rows, ncol) or not np.isfinite(data).all():
        return None
    return data


def parse_block(block, header, sensors, path, skip_bad=False, saturation=None):
    """Parse and check one block: the rules and messages of ``read_recording``.

    Parameters
    ----------
    block : Block
    header : list of str
    sensors : list of str
    path : str
        For messages.
    skip_bad : bool
    saturation : float or None
        The ``# saturation_nT`` limit.

    Returns
    -------
    Chunk

    Raises
    ------
    InputError
        At the first bad row unless ``skip_bad``.
    """
    jcol = {c: j for j, c in enumerate(header)}
    data = None
    if block.raw is not None:
        data = _arrow_parse(block.raw, len(header))
        if data is not None:
            lines, skipped = block.first_line + np.arange(len(data)), []
        else:
            block = Block(index=block.index, first_line=block.first_line,
                          text=_decode(block.raw, block.first_line, path),
                          t_prev=block.t_prev, nbytes=block.nbytes)
    if data is None and block.text is not None:
        data = _fast_parse(block.text, len(header))
        if data is not None:
            lines, skipped = block.first_line + np.arange(len(data)), []
        else:
            data, lines, skipped = parse_table(block.text, block.first_line, header, path,
                                               skip_bad=skip_bad)
    elif data is None:
        data = np.column_stack([block.columns[c] for c in header])
        lines = block.first_line + np.arange(len(data))
        skipped = []
        bad = ~np.isfinite(data).all(axis=1)
        if bad.any():
            def why_nan(r):
                j = int(np.flatnonzero(~np.isfinite(data[r]))[0])
                return ("NaN" if np.isnan(data[r, j]) else "infinite value"), _col(j, header[j])
            data, lines = _drop(bad, why_nan, data, lines, skipped, path, skip_bad, "row")
    sensor_j = [jcol[f"{s}_{a}"] for s in sensors for a in _AXES]
    if saturation is not None and len(data):
        vals = np.abs(data[:, sensor_j])
        bad = (vals >= saturation).any(axis=1)

        def why_sat(r):
            j = sensor_j[int(np.argmax(vals[r] >= saturation))]
            return f"saturated ({data[r, j]:g}, limit {saturation:g} nT)", _col(j, header[j])

        data, lines = _drop(bad, why_sat, data, lines, skipped, path, skip_bad)
    if "F_ref" in jcol and len(data):
        jf = jcol["F_ref"]
        data, lines = _drop(data[:, jf] <= 0,
                            lambda r: (f"F_ref must be > 0 nT, got {data[r, jf]:g}",
                                       _col(jf, "F_ref")),
                            data, lines, skipped, path, skip_bad)
    jt = jcol["t"]
    t = np.concatenate([[block.t_prev], data[:, jt]])
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        if True:
            if not skip_bad:
                k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
                what = "duplicated t" if t[k] == t[k - 1] else "t decreases"
                raise InputError(f"{what} ({float(t[k])!r} after {float(t[k - 1])!r}); "
                                 "t must strictly increase", path, int(lines[k - 1]),
                                 _col(jt, "t"))
            tt = t[1:]
            late = tt <= block.t_prev
            keep = ~late
            keep[keep] = increasing_rows(tt[keep])
            for k in np.flatnonzero(~keep):
                prev = tt[:k][keep[:k]]
                ref = prev[-1] if len(prev) else block.t_prev
                why = "duplicated t" if tt[k] == ref else "t out of order"
                skipped.append((int(lines[k]),
                                f"{why} ({float(tt[k])!r}) (column {_col(jt, 't')})"))
            data, lines = data[keep], lines[keep]
    skipped.sort()
    cols = {c: data[:, j] for j, c in enumerate(header)}
    return Chunk(index=block.index, data=cols, lines=np.asarray(lines, int), skipped=skipped)


def _drop(mask_bad, reason_of, data, lines, skipped, path, skip_bad, what="line"):
    """:func:`bayescal.io.textio.drop_rows`; ``what="row"`` names a row number, not a line."""
    rows = np.flatnonzero(mask_bad)
    if rows.size and not skip_bad and what == "row":
        msg, col = reason_of(rows[0])
        raise InputError(f"row {int(lines[rows[0]])}: {msg}", path, None, col)
    return drop_rows(mask_bad, reason_of, data, lines, skipped, path, skip_bad)


# ---------------------------------------------------------------- writing
# (the rows themselves: bayescal.io.fastcsv)


class ChunkWriter:
    """A recording written block by block to ``PATH.tmp``, renamed when complete.

    Parameters
    ----------
    path : str
        ``*.parquet`` (needs pyarrow) or CSV.
    metadata : dict of str to str
    columns : list of str

    Use as a context manager; an exception removes the temporary file, so a
    failure never leaves half a file under ``path``. Parquet blocks are gathered
    into row groups of about :attr:`ROW_GROUP_BYTES` (the writer keeps every row
    group's metadata until it closes: few large groups keep that small).
    """

    ROW_GROUP_BYTES = 32 << 20

    def __init__(self, path, metadata, columns):
        self.path = os.fspath(path)
        self.tmp = f"{self.path}.tmp"
        self.columns = list(columns)
        self.metadata = dict(metadata)
        self.kind = "parquet" if self.path.lower().endswith((".parquet", ".pq")) else "csv"
        self.rows = 0
        self._fh = self._pw = None
        self._pending, self._pending_rows = [], 0
        dup = sorted({c for c in self.columns if self.columns.count(c) > 1})
        if dup:
            raise InputError(f"cannot write: column {dup[0]!r} would appear twice", self.path)

    def __enter__(self):
        try:
            if self.kind == "parquet":
                _need_pyarrow()
                import pyarrow as pa
                import pyarrow.parquet as pq

                meta = {PARQUET_META_KEY: json.dumps(self.metadata).encode()}
                schema = pa.schema([(c, pa.float64()) for c in self.columns], metadata=meta)
                self._pw = pq.ParquetWriter(self.tmp, schema)
            else:
                self._fh = open(self.tmp, "wb")
                self._fh.write(header_lines(self.metadata, self.columns).encode("utf-8"))
        except OSError as exc:
            raise InputError(f"cannot write: {exc.strerror or exc}", self.path) from None
        return self

    def write(self, payload, rows=None):
        """Write one block: CSV bytes (from :func:`format_block`) or a list of columns.

        ``rows``: the block's rows when known (else counted).
        """
        if self.kind == "parquet":
            n = len(payload[0]) if payload else 0
            if n:
                self._pending.append([np.asarray(c, float) for c in payload])
                self._pending_rows += n
                self.rows += n
            if self._pending_rows * 8 * len(self.columns) >= self.ROW_GROUP_BYTES:
                self._flush()
        else:
            self._fh.write(payload)
            self.rows += bytes(payload).count(b"\n") if rows is None else int(rows)

    def _flush(self):
        """Write the gathered Parquet blocks as one row group."""
        if not self._pending:
            return
        import pyarrow as pa

        arrays = [pa.array(np.concatenate([b[j] for b in self._pending]))
                  for j in range(len(self.columns))]
        self._pending, self._pending_rows = [], 0
        self._pw.write_table(pa.Table.from_arrays(arrays, names=self.columns),
                             row_group_size=1 << 30)

    def __exit__(self, exc_type, exc, tb):
        if self._fh is not None:
            self._fh.close()
        if self._pw is not None:
            try:
                if exc_type is None:
                    self._flush()
            finally:
                self._pw.close()
        if exc_type is None:
            os.replace(self.tmp, self.path)
        elif os.path.exists(self.tmp):
            os.remove(self.tmp)
        return False


def check_min_rows(total, path, skipped=0):
    """Raise when fewer than :data:`MIN_ROWS` good rows were read."""
    if total < MIN_ROWS:
        what = f"{total} good rows ({skipped} skipped)" if skipped else f"{total} rows"
        raise InputError(f"too few rows: {what}, at least {MIN_ROWS} needed", path)
