"""Checks of a recording that its parser applies: a known format version, plausible values."""

from __future__ import annotations

import numpy as np

from bayescal.errors import InputError

__all__ = ["MAX_FIELD_NT", "check_version", "implausible"]

FORMAT_KEY = "bayescal-recording"
FORMAT_VERSION = "1"
#: A sensor or F_ref value beyond this (nT; 0.1 T) is no geomagnetic reading: a bad row.
MAX_FIELD_NT = 1e8


def check_version(metadata, text, header_line, path):
    """Refuse a ``# bayescal-recording: V`` other than the version this bayescal reads.

    A file without the line is taken as version 1 (hand-written files often lack it).
    """
    version = metadata.get(FORMAT_KEY, FORMAT_VERSION)
    if version == FORMAT_VERSION:
        return
    at = next((k + 1 for k, ln in enumerate(text.split("\n", header_line)[:header_line])
               if FORMAT_KEY in ln), None)
    raise InputError(f"recording format version {version!r} is not known to this bayescal "
                     f"(it reads version {FORMAT_VERSION}); upgrade bayescal", path, at)


def implausible(data, cols, header):
    """Rows with a value beyond :data:`MAX_FIELD_NT` in ``cols``, and the reason of a row.

    Returns
    -------
    bad : ndarray of bool (n,)
    reason : callable
        ``reason(row) -> (message, column text)``.
    """
    big = np.abs(data[:, cols]) > MAX_FIELD_NT if len(cols) else np.zeros((len(data), 0), bool)

    def reason(r):
        j = cols[int(np.argmax(big[r]))]
        return (f"implausible field {data[r, j]:.4g} nT (beyond {MAX_FIELD_NT:g} nT = 0.1 T; "
                "wrong units?)", f"{j + 1} ({header[j]})")

    return big.any(axis=1), reason
