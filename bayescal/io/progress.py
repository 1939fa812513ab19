"""Progress of long work: a bar on a terminal, one line per step otherwise.

:class:`Progress` is given the size of the work (epochs, bytes, builds) when
known. On a terminal it redraws one line (``\\r``) at most a few times a
second; written to a file or a pipe (a log, CI) it prints one line per call
of :meth:`Progress.step` that the caller makes (a chunk, a build), so a log
shows where a long run was.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """A progress reporter.

    Parameters
    ----------
    label : str
        What is being done (``"apply"``, ``"batch"``).
    total : float or None
        Size of the work in ``unit`` (None: unknown).
    unit : str
    stream : file, optional
        Default ``sys.stderr``.
    tty : bool or None
        Draw a bar (default: when ``stream`` is a terminal).
    enabled : bool
        False: print nothing.
    """

    def __init__(self, label, total=None, unit="", stream=None, tty=None, enabled=True):
        self.label = label
        self.total = total
        self.unit = unit
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)()) if tty is None else tty
        self.enabled = enabled
        self.done = 0.0
        self.t0 = time.perf_counter()
        self._last_draw = 0.0

    def _rate(self):
        dt = time.perf_counter() - self.t0
        return self.done / dt if dt > 0 else 0.0

    def line(self, note=""):
        """The current state in words."""
        rate = self._rate()
        f = ",.0f" if max(self.total or 0, self.done) >= 100 else ",.2f"
        if self.total:
            frac = min(self.done / self.total, 1.0)
            what = (f"{self.done:{f}} of {self.total:{f}} {self.unit} "
                    f"({100 * frac:.0f} %)")
        else:
            what = f"{self.done:{f}} {self.unit}"
        if rate and self.unit:
            tail = (f", {rate:,.0f} {self.unit}/s" if rate >= 10 else
                    f", {60 * rate:.2g} {self.unit}/min")
        else:
            tail = ""
        return f"{self.label}: {what}{tail}{(', ' + note) if note else ''}"

    def step(self, n=1, note=""):
        """Add ``n`` to the work done and show it."""
        self.done += n
        if not self.enabled:
            return
        if self.tty:
            now = time.perf_counter()
            if now - self._last_draw < 0.2 and (not self.total or self.done < self.total):
                return
            self._last_draw = now
            bar = ""
            if self.total:
                k = int(30 * min(self.done / self.total, 1.0))
                bar = "[" + "#" * k + "." * (30 - k) + "] "
            self.stream.write("\r" + bar + self.line(note) + "\x1b[K")
        else:
            self.stream.write(self.line(note) + "\n")
        self.stream.flush()

    def close(self, note=""):
        """End the bar (a newline on a terminal); print ``note`` when given."""
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\n")
        if note:
            self.stream.write(f"{self.label}: {note}\n")
        self.stream.flush()
