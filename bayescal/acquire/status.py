"""What the operator sees while acquiring: running coverage of field directions and a status line.

:class:`CoverageTracker` follows how much of the sphere of field directions the
reference sensor has seen (:mod:`bayescal.coverage`). Raw readings carry an
offset that can be large (MEMS), so it subtracts a running centre estimate (the
midpoint of the running minimum and maximum on each axis) before normalising;
readings closer to that centre than ``min_radius`` of the expected field (an
array that has not turned yet, or noise) count as no direction at all.

:class:`StatusLine` and :class:`PlainStatus` (the live line on a terminal,
the line-per-second log elsewhere) live in :mod:`bayescal._status`, the one
status helper that the sampler, ``apply`` and ``batch`` use too; they are
re-exported here.
"""

from __future__ import annotations

import collections

import numpy as np

from bayescal._status import PlainStatus, StatusLine
from bayescal.calib.coverage import coverage_fraction, missing_directions

__all__ = ["CoverageTracker", "PlainStatus", "RateMeter", "StatusLine", "format_missing"]


class CoverageTracker:
    """Running coverage of field directions from raw readings of one sensor.

    Parameters
    ----------
    field_nT : float
        The expected total field (the array file's ``[field]``), which sets the
        scale below which a reading is too close to the centre to give a direction.
    min_radius : float
        That scale, as a fraction of ``field_nT``.
    max_points : int
        At most this many readings (evenly strided) enter each update, so an
        update stays cheap however long the acquisition.
    """

    def __init__(self, field_nT=50000.0, min_radius=0.3, max_points=100_000):
        self.field_nT = float(field_nT)
        self.min_radius = float(min_radius)
        self.max_points = int(max_points)
        self._data = np.empty((1024, 3))
        self._n = 0
        self._pending = []
        self.lo = np.full(3, np.inf)
        self.hi = np.full(3, -np.inf)
        self.fraction = 0.0
        self.missing = missing_directions(np.empty((0, 3)))

    def add(self, xyz):
        """Add one reading (three numbers, nT)."""
        self._pending.append(xyz)

    @property
    def n(self):
        """Number of readings added."""
        return self._n + len(self._pending)

    def centre(self):
        """The running centre estimate (midpoint of the running min and max per axis)."""
        return (self.lo + self.hi) / 2.0

    def update(self):
        """Recompute the coverage from every reading so far; return ``(fraction, missing)``."""
        if self._pending:
            block = np.asarray(self._pending, float).reshape(-1, 3)
            self._pending = []
            need = self._n + len(block)
            if need > len(self._data):
                grown = np.empty((max(need, 2 * len(self._data)), 3))
                grown[: self._n] = self._data[: self._n]
                self._data = grown
            self._data[self._n:need] = block
            self._n = need
            self.lo = np.minimum(self.lo, block.min(axis=0))
            self.hi = np.maximum(self.hi, block.max(axis=0))
        if self._n == 0:
            return self.fraction, self.missing
        stride = max(1, -(-self._n // self.max_points))
        d = self._data[: self._n: stride] - self.centre()
        r = np.linalg.norm(d, axis=1)
        keep = r > self.min_radius * self.field_nT
        u = d[keep] / r[keep, None]
        self.fraction = coverage_fraction(u)
        self.missing = missing_directions(u)
        return self.fraction, self.missing


def format_missing(missing, limit=6):
    """The missing principal directions in a few words (at most ``limit`` labels)."""
    if not missing:
        return "all principal directions seen"
    shown = " ".join(missing[:limit])
    more = f" +{len(missing) - limit} more" if len(missing) > limit else ""
    return f"missing {shown}{more}"


class RateMeter:
    """Sample rate over a sliding window of ``window_s`` seconds."""

    def __init__(self, window_s=2.0):
        self.window_s = float(window_s)
        self._marks = collections.deque()

    def mark(self, now, count):
        """Record that ``count`` samples had been seen at time ``now`` (s); return the rate (Hz)."""
        self._marks.append((now, count))
        while len(self._marks) > 2 and now - self._marks[0][0] > self.window_s:
            self._marks.popleft()
        t0, c0 = self._marks[0]
        return (count - c0) / (now - t0) if now > t0 else 0.0
