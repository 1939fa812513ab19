"""Status lines and progress for long work: one helper for every verb and the sampler.

:class:`StatusLine` redraws one line (:meth:`StatusLine.show`) or a block of
a few lines (:meth:`StatusLine.show_lines`, ANSI cursor-up and erase) on a
terminal a few times a second and stays silent on anything else;
:class:`PlainStatus` is the line-per-second log for anything that is not a
terminal (``acquire`` uses both). :class:`Progress` is given the size of the
work (epochs, bytes, builds, sampler steps) when known: on a terminal it draws
a bar through a :class:`StatusLine`; written to a file or a pipe (a log, CI)
it prints one line per call of :meth:`Progress.step` that the caller makes (a
chunk, a build, a convergence check), so a log shows where a long run was.

Standard library only, at the bottom of the layers, so that the sampler
(``bayes``), ``apply``/``batch`` and ``acquire`` all draw through it.
"""

from __future__ import annotations

import io
import os
import shutil
import sys
import time

__all__ = ["PlainStatus", "Progress", "StatusLine"]


class StatusLine:
    """One line of live status on a terminal, redrawn in place; silent when not ``live``.

    Parameters
    ----------
    stream : file-like or None
    live : bool or None
        Draw at all; by default when ``stream`` is a terminal.
    """

    def __init__(self, stream, live=None):
        self.stream = stream
        if live is None:
            try:
                live = bool(stream is not None and stream.isatty())
            except (AttributeError, ValueError):
                live = False
        self.live = bool(live) and stream is not None
        self._shown = False
        self._height = 0  # lines of the block drawn by show_lines

    def show(self, text):
        """Redraw the line with ``text`` (cut to the terminal width)."""
        if not self.live:
            return
        width = max(20, shutil.get_terminal_size((100, 24)).columns - 1)
        self.stream.write("\r" + text[:width] + "\x1b[K")
        self.stream.flush()
        self._shown = True

    def _columns(self):
        """The width of the stream's own terminal (else $COLUMNS or 100)."""
        try:
            return os.get_terminal_size(self.stream.fileno()).columns
        except (AttributeError, ValueError, OSError, io.UnsupportedOperation):
            return shutil.get_terminal_size((100, 24)).columns

    def show_lines(self, lines):
        """Redraw a block of lines in place (each cut to the terminal width)."""
        if not self.live:
            return
        width = max(20, self._columns() - 1)
        up = f"\x1b[{self._height}F" if self._height else "\r"
        self.stream.write(up + "".join(ln[:width] + "\x1b[K\n" for ln in lines) + "\x1b[J")
        self.stream.flush()
        self._height = len(lines)
        self._shown = False

    def clear(self):
        """Erase the line or the block (before a final message)."""
        if self.live and self._height:
            self.stream.write(f"\x1b[{self._height}F\x1b[J")
            self.stream.flush()
            self._height = 0
        if self.live and self._shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._shown = False

    def say(self, text):
        """Print a whole line on a terminal only (clearing the status first)."""
        if self.live:
            self.clear()
            self.stream.write(text + "\n")
            self.stream.flush()


class PlainStatus:
    """The status as one plain line every ``every`` seconds (a log, a pipe, a file).

    Parameters
    ----------
    stream : file-like or None
        Nothing is written when None.
    every : float
    """

    def __init__(self, stream, every=1.0):
        self.stream = stream
        self.every = float(every)
        self._next = None

    def due(self, now):
        """Whether a line would be written at ``now``."""
        return self.stream is not None and (self._next is None or now >= self._next)

    def show_lines(self, lines, now):
        """Write ``lines`` joined on one line, if ``every`` s have passed since the last one."""
        if not self.due(now):
            return
        self._next = now + self.every
        self.stream.write(" | ".join(" ".join(ln.split()) for ln in lines) + "\n")
        self.stream.flush()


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
        self._line = StatusLine(self.stream, live=self.tty and enabled)

    def _rate(self):
        dt = time.perf_counter() - self.t0
        return self.done / dt if dt > 0 else 0.0

    def line(self, note=""):
        """The current state in words."""
        rate = self._rate()
        whole = float(self.done).is_integer() and float(self.total or 0).is_integer()
        f = ",.0f" if whole or max(self.total or 0, self.done) >= 100 else ",.2f"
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
            self._line.show(bar + self.line(note))
        else:
            self.stream.write(self.line(note) + "\n")
            self.stream.flush()

    def close(self, note=""):
        """End the bar (a newline on a terminal); print ``note`` when given."""
        if not self.enabled:
            return
        if self.tty and self._line._shown:
            self.stream.write("\n")
            self._line._shown = False
        if note:
            self.stream.write(f"{self.label}: {note}\n")
        self.stream.flush()
