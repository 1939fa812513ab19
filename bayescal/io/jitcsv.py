"""A compiled CSV row writer (numba, optional): the bytes of :mod:`bayescal.io.fastcsv`, faster.

:func:`format_matrix` writes a block of columns, each with its own number of
decimals, in one compiled pass over the values (no intermediate arrays, the GIL
released, so blocks format in parallel on threads). The digits are those of
``rint(v * 10**d)``, exactly as the vectorised writer
(:func:`bayescal.io.fastcsv.format_block`) writes them, including no ``-0.00``
for a value that rounds to zero. A block it cannot write the same way (a
non-finite value, ``%.17g`` columns, more than 9 decimals, or ``|v| 10**d`` of
``1e15`` or more, where ``%.{d}f`` of the rounded double could show other
digits) returns None and the caller takes the vectorised path.

numba is optional (``pip install 'bayescal[fast]'``): without it, or with
``BAYESCAL_NO_NUMBA=1`` in the environment, :func:`available` is False and
nothing here is compiled.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["JIT_MAX_DECIMALS", "available", "format_matrix"]

JIT_MAX_DECIMALS = 9
_LIMIT = 1e15          # |v| * 10**d below this: the digits of rint are those %.{d}f writes

_kernel = None
_tried = False


def _compile():
    """The numba kernel, compiled (or loaded from its cache) on first use; None without numba."""
    global _kernel, _tried
    if _tried:
        return _kernel
    _tried = True
    if os.environ.get("BAYESCAL_NO_NUMBA"):
        return None
    try:
        import numba
    except ImportError:
        return None
    p10f = np.array([10.0**d for d in range(JIT_MAX_DECIMALS + 1)])
    p10i = np.array([10**k for k in range(19)], np.int64)
    pairs = np.frombuffer("".join(f"{k:02d}" for k in range(100)).encode(), np.uint8).copy()

    @numba.njit(cache=True, nogil=True, boundscheck=False)
    def kernel(V, dec, out, limit):  # pragma: no cover - compiled
        C, n = V.shape
        pos = 0
        tile = 64
        Kb = np.empty((tile, C), np.int64)
        for i0 in range(0, n, tile):
            i1 = min(i0 + tile, n)
            for j in range(C):                       # rint(v 10^d), column by column
                f = p10f[dec[j]]
                for i in range(i0, i1):
                    x = V[j, i] * f
                    if not (abs(x) < limit):
                        return -1
                    Kb[i - i0, j] = np.int64(np.rint(x))
            for i in range(i1 - i0):                 # then the rows, digits from the right
                for j in range(C):
                    d = dec[j]
                    K = Kb[i, j]
                    if K < 0:
                        out[pos] = 45
                        pos += 1
                        K = -K
                    m = 1
                    while m < 18 and K >= p10i[m]:
                        m += 1
                    if m <= d:
                        m = d + 1
                    end = pos + m + (1 if d else 0)
                    p = end                              # digits two at a time, from the right
                    k = d
                    while k >= 2:
                        q = K // 100
                        r = 2 * (K - 100 * q)
                        out[p - 2] = pairs[r]
                        out[p - 1] = pairs[r + 1]
                        p -= 2
                        k -= 2
                        K = q
                    if k == 1:
                        q = K // 10
                        out[p - 1] = 48 + (K - 10 * q)
                        p -= 1
                        K = q
                    if d:
                        p -= 1
                        out[p] = 46
                    while p - pos >= 2:
                        q = K // 100
                        r = 2 * (K - 100 * q)
                        out[p - 2] = pairs[r]
                        out[p - 1] = pairs[r + 1]
                        p -= 2
                        K = q
                    if p > pos:
                        out[pos] = 48 + K
                    out[end] = 44 if j < C - 1 else 10
                    pos = end + 1
        return pos

    _kernel = kernel
    return _kernel


def available():
    """True when numba is installed (the compiled writer can be used)."""
    return _compile() is not None


def format_matrix(V, decimals, as_array=False):
    """CSV rows of a (C, n) block, column ``j`` with ``decimals[j]`` decimals.

    Parameters
    ----------
    V : ndarray (C, n)
        The columns as rows (C-contiguous is fastest).
    decimals : list of int or None
    as_array : bool
        Return the bytes as a uint8 array (no copy) instead of ``bytes``.

    Returns
    -------
    bytes or ndarray of uint8 or None
        The rows (ASCII, ``\\n`` ends); None when numba is missing or the block
        is outside what this writer does (see the module's docstring).
    """
    kernel = _compile()
    if kernel is None or any(d is None or not 0 <= d <= JIT_MAX_DECIMALS for d in decimals):
        return None
    V = np.ascontiguousarray(V, dtype=np.float64)
    C, n = V.shape
    if n == 0 or C == 0:
        return np.zeros(0, np.uint8) if as_array else b""
    dec = np.asarray(decimals, np.int64)
    width = int(np.sum(dec + 19))          # sign, 15 digits, point, decimals, separator
    out = np.empty(n * width, np.uint8)
    pos = kernel(V, dec, out, _LIMIT)
    if pos < 0:
        return None
    return out[:pos] if as_array else out[:pos].tobytes()
