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
    quads = np.frombuffer("".join(f"{k:04d}" for k in range(10000)).encode(), np.uint8).copy()

    @numba.njit(cache=True, nogil=True)
    def kernel(V, dec, out, limit):  # pragma: no cover - compiled
        C, n = V.shape
        pos = 0
        tmp = np.empty(24, np.uint8)
        for i in range(n):
            for j in range(C):
                d = dec[j]
                x = V[j, i] * p10f[d]
                if not (abs(x) < limit):
                    return -1
                K = np.int64(np.rint(x))
                if K < 0:
                    out[pos] = 45
                    pos += 1
                    K = -K
                m = 0
                while K >= 10000:
                    q = K // 10000
                    r = 4 * (K - 10000 * q)
                    tmp[m] = quads[r + 3]
                    tmp[m + 1] = quads[r + 2]
                    tmp[m + 2] = quads[r + 1]
                    tmp[m + 3] = quads[r]
                    m += 4
                    K = q
                r = 4 * K
                tmp[m] = quads[r + 3]
                m += 1
                if K >= 10:
                    tmp[m] = quads[r + 2]
                    m += 1
                    if K >= 100:
                        tmp[m] = quads[r + 1]
                        m += 1
                        if K >= 1000:
                            tmp[m] = quads[r]
                            m += 1
                while m <= d:
                    tmp[m] = 48
                    m += 1
                w = m - d
                for k in range(w):
                    out[pos + k] = tmp[m - 1 - k]
                pos += w
                if d:
                    out[pos] = 46
                    pos += 1
                    for k in range(d):
                        out[pos + k] = tmp[d - 1 - k]
                    pos += d
                out[pos] = 44 if j < C - 1 else 10
                pos += 1
        return pos

    _kernel = kernel
    return _kernel


def available():
    """True when numba is installed (the compiled writer can be used)."""
    return _compile() is not None


def format_matrix(V, decimals):
    """CSV rows of a (C, n) block, column ``j`` with ``decimals[j]`` decimals.

    Parameters
    ----------
    V : ndarray (C, n)
        The columns as rows (C-contiguous is fastest).
    decimals : list of int or None

    Returns
    -------
    bytes or None
        The rows (ASCII, ``\\n`` ends); None when numba is missing or the block
        is outside what this writer does (see the module's docstring).
    """
    kernel = _compile()
    if kernel is None or any(d is None or not 0 <= d <= JIT_MAX_DECIMALS for d in decimals):
        return None
    V = np.ascontiguousarray(V, dtype=np.float64)
    C, n = V.shape
    if n == 0 or C == 0:
        return b""
    dec = np.asarray(decimals, np.int64)
    width = int(np.sum(dec + 19))          # sign, 15 digits, point, decimals, separator
    out = np.empty(n * width, np.uint8)
    pos = kernel(V, dec, out, _LIMIT)
    if pos < 0:
        return None
    return out[:pos].tobytes()
