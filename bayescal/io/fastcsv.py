"""Fast CSV rows: every column with its own fixed number of decimals, vectorised.

:func:`format_block` writes a block of columns as CSV bytes with digit groups
looked up in tables of 4-byte words (about 15 million numbers a second on one
core; with numba installed, :mod:`bayescal.io.jitcsv` writes the same bytes
in one compiled pass); :func:`exact_decimals` finds the fewest decimals that write a column
exactly (it reads back as the same floats), :func:`precision_decimals` the
decimals the data were written with.
"""

from __future__ import annotations

import numpy as np

from bayescal.io.recording import format_rows

__all__ = ["MAX_DECIMALS", "exact_at", "exact_decimals", "format_block", "precision_decimals"]

MAX_DECIMALS = 12          # beyond this a column is written with %.17g


def exact_decimals(values, most=MAX_DECIMALS):
    """Fewest decimals with which every value is written exactly (reads back the same float).

    Returns
    -------
    int or None
        None when ``most`` decimals are not enough (or a value is too large
        for fixed-point), so the column needs ``%.17g``.
    """
    v = np.asarray(values, float)
    if not len(v):
        return 0
    big = float(np.max(np.abs(v)))
    for d in range(most + 1):
        if big * 10.0**d >= 2.0**53:
            return None
        s = v * 10.0**d
        k = np.rint(s)
        if np.all(np.abs(s - k) <= 4 * np.spacing(np.maximum(np.abs(s), 1.0))):
            back = k / 10.0**d
            if np.array_equal(back, v):
                return d
    return None


def exact_at(values, d):
    """True when ``d`` decimals write every value exactly: then ``exact_decimals`` is <= d.

    The test :func:`exact_decimals` makes at ``d``, so ``max(exact_decimals(v), d)
    == d`` whenever this is True.
    """
    v = np.asarray(values, float)
    if d is None or not len(v):
        return d is not None
    if float(np.max(np.abs(v))) * 10.0**d >= 2.0**53:
        return False
    s = v * 10.0**d
    k = np.rint(s)
    return bool(np.all(np.abs(s - k) <= 4 * np.spacing(np.maximum(np.abs(s), 1.0)))
                and np.array_equal(k / 10.0**d, v))


def precision_decimals(values, most=6):
    """The data's precision: the decimals its values were written with (at most ``most``)."""
    d = exact_decimals(values, most)
    return most if d is None else d


def _word(b, right=False):
    return int.from_bytes(b.rjust(4, b"\0") if right else b.ljust(4, b"\0"), "little")


_ENDS = (b".", b",", b"\n")


def _tables():
    """4-byte words of digit groups (little-endian, 0 bytes are dropped after)."""
    hi = np.array([[_word((b"-" if neg else b"") + (str(k).encode() if k else b""), True)
                    for k in range(1000)] for neg in (0, 1)], np.uint32)
    lo = np.zeros((2, 3, 1000), np.uint32)     # [higher group non-zero][end char][q]
    fr = np.zeros((4, 3, 1000), np.uint32)     # [digits][end char][q]
    for e, end in enumerate(_ENDS):
        for k in range(1000):
            lo[0, e, k] = _word(str(k).encode() + end, True)
            lo[1, e, k] = _word(f"{k:03d}".encode() + end)
            for nd in range(1, 4):
                if k < 10**nd:
                    fr[nd, e, k] = _word(f"{k:0{nd}d}".encode() + end)
    mid = np.array([_word(f"{k:03d}".encode()) for k in range(1000)], np.uint32)
    return hi, lo, fr, mid


_TABLES = None
_FAST_MAX_INT = 999_999     # integer parts up to 6 digits take the fast path
_FAST_MAX_DEC = 6


def _runs(dec):
    """(start, stop, d) of the runs of equal decimals."""
    out, start = [], 0
    for j in range(1, len(dec) + 1):
        if j == len(dec) or dec[j] != dec[start]:
            out.append((start, j, int(dec[start])))
            start = j
    return out


def _format_fast(V, dec):
    """CSV bytes of a finite (n, C) block whose integer parts have at most 6 digits."""
    global _TABLES
    if _TABLES is None:
        _TABLES = _tables()
    HI, LO, FR, MID = _TABLES
    n, C = V.shape
    dmax = max(dec)
    nw = 2 + (0 if dmax == 0 else 1 if dmax <= 3 else 2)
    out = np.zeros((n, C, nw), np.uint32)
    for a, b, d in _runs(dec):
        K = np.rint(V[:, a:b] * float(10**d)).astype(np.int64)
        neg = -(K >> 63)
        ip, fp = np.divmod(np.abs(K), 10**d)
        qh, ql = np.divmod(ip.astype(np.int32), 1000)
        end = np.ones(b - a, np.intp)
        if b == C:
            end[-1] = 2
        out[:, a:b, 0] = HI[neg, qh]
        out[:, a:b, 1] = LO[(qh > 0).astype(np.intp), 0 if d else end, ql]
        if d:
            fp = fp.astype(np.int32)
            if d <= 3:
                out[:, a:b, 2] = FR[d, end, fp]
            else:
                fh, fl = np.divmod(fp, 10 ** (d - 3))
                out[:, a:b, 2] = MID[fh]
                out[:, a:b, 3] = FR[d - 3, end, fl]
    buf = out.view(np.uint8).reshape(-1)
    return buf[buf != 0].tobytes()


def format_block(columns, decimals, engine="auto", as_buffer=False):
    """CSV rows of equal-length columns, each with its own number of decimals.

    Parameters
    ----------
    columns : list of ndarray (n,)
        Finite values.
    decimals : list of int or None
        Decimals per column; None: ``%.17g`` (exact, any magnitude).
    engine : {"auto", "numpy"}
        ``"auto"``: the compiled writer (:mod:`bayescal.io.jitcsv`, with numba
        installed) where it writes the same bytes, else the vectorised one;
        ``"numpy"``: the vectorised one.
    as_buffer : bool
        The compiled writer's bytes may come as a uint8 array (no copy).

    Returns
    -------
    bytes or ndarray of uint8
        ASCII.

    Notes
    -----
    Vectorised over the block (digit groups looked up in tables of 4-byte
    words); values whose integer part has more than 6 digits, or more than 6
    decimals, take the printf path (:func:`~bayescal.io.recording.format_rows`).
    """
    if not columns or not len(columns[0]):
        return b""
    if engine == "auto":
        from bayescal.io.jitcsv import format_matrix

        out = format_matrix(np.stack(columns), decimals, as_array=as_buffer)
        if out is not None:
            return out
    V = np.column_stack(columns)
    fast = all(d is not None and d <= _FAST_MAX_DEC for d in decimals)
    if fast:
        scale = 10.0 ** np.asarray(decimals, float)
        fast = bool(np.all(np.abs(V) * scale < (_FAST_MAX_INT + 1) * scale - 0.5))
    if fast:
        return _format_fast(V, list(decimals))
    for j, d in enumerate(decimals):
        if d is not None:                    # no "-0.00" for a value that rounds to zero
            V[:, j] = np.round(V[:, j], d) + 0.0
    fmts = ["%.17g" if d is None else f"%.{d}f" for d in decimals]
    return format_rows(V, fmts).encode("ascii")
