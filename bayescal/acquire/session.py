"""Acquisition from a device over a serial port (interfaces.md section 4).

:func:`acquire` opens any URL that pyserial's ``serial_for_url`` accepts (a
device path, a pty, ``socket://host:port``, ``loop://``), reads whatever bytes
arrive, splits and parses them (:mod:`bayescal.wire`) and writes every good line
to the recording **and flushes it before reading again**, so a crash, a pulled
cable or Ctrl-C loses nothing that was received and the file so far is a valid
recording (:func:`bayescal.recording.read_recording` reads it).

The recording
-------------
It is created when the first good line arrives (so a session that receives
nothing leaves no empty file). Its metadata lines say where and when it was
acquired (``acquired-from``, ``baud``, ``started``, in UTC) and where ``t``
comes from (``t-source``):

- ``device``: the line's own time stamp minus the first one (kept as ``device-t0``);
- ``host``: seconds since the port was opened, taken by the host's monotonic
  clock when the bytes arrived; lines that arrive in one read are spaced by
  1 microsecond so that ``t`` strictly increases.

``t`` is written with 6 decimals and must strictly increase: a line whose
(rounded) ``t`` does not is rejected (``t-order``), and so is a line whose
device time stamp runs ahead of the host clock by more than
:data:`MAX_T_LEAD_S` s + 2 % (``t-jump``: garbled on the wire). With the
default wire layout the first good line decides whether lines carry a time
stamp; later lines with the other number of fields are rejected. A last
comment line ``# ended: ...`` says how the session ended (readers skip comment
lines).

Rejected lines
--------------
Nothing received is dropped silently. Every line that is not a good row goes to
the side log (by default ``REC.csv.rejected.log``, created only when needed,
appended to, never overwritten), one line each, tab separated::

    host time (UTC, ISO 8601)  s since the port opened  code  reason  raw line (bytes repr)

The codes are :data:`bayescal.wire.REJECT_CODES`. The bytes received before the
first line end are a partial line unless the port had been quiet for
:data:`SYNC_GAP_S` after opening (the device started sending after us).

How it ends
-----------
At ``duration`` s, after ``samples`` good lines, when the reference sensor's
field directions cover the ``coverage`` fraction of the sphere, with
``until_spec`` when the guidance predicts that the acceptance spec passes, on Ctrl-C or a
:class:`StopFlag`, when the device hangs up (pyserial raises, as a closed pty or
an unplugged adapter does) or when it sends nothing for ``idle_timeout`` s. In
every case the rows so far are kept and :class:`AcquisitionResult` says why.
With ``guide``, :mod:`bayescal.acquire.live` advises which way to turn next
(redrawn in place on a terminal, else a line per second to ``plain_stream``).
``bayescal acquire`` exits 0 when at least one row was recorded and
:data:`NO_DATA_EXIT` (4) when none was.
"""

from __future__ import annotations

import datetime as _dt
import os
import threading
import time
from collections import Counter
from dataclasses import dataclass

import serial

from bayescal._version import __version__
from bayescal.acquire.live import GuidanceWorker, guidance_summary, screen_lines
from bayescal.acquire.port import READ_TIMEOUT_S, _error_text, _waiting, open_port
from bayescal.acquire.status import (
    CoverageTracker,
    PlainStatus,
    RateMeter,
    StatusLine,
    format_missing,
)
from bayescal.acquire.wire import LineSplitter, Rejection, layout_from_array, parse_line
from bayescal.errors import AcquisitionError, BayescalError, InputError
from bayescal.io.recording import header_lines

__all__ = [
    "MAX_T_LEAD_S",
    "NO_DATA_EXIT",
    "SYNC_GAP_S",
    "AcquisitionResult",
    "StopFlag",
    "acquire",
    "check_output",
    "default_rejected_log",
    "open_port",
]

NO_DATA_EXIT = 4
SYNC_GAP_S = 0.1
REFRESH_S = 0.25
FSYNC_S = 1.0
MAX_T_LEAD_S = 5.0
_FMT = "{:.12g}".format


def _utc_now():
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


class StopFlag:
    """Ask a running :func:`acquire` to stop (from a signal handler or another thread)."""

    def __init__(self):
        self._event = threading.Event()
        self.reason = None

    def set(self, reason="stopped on request"):
        """Ask to stop, saying why (the first reason given is kept)."""
        if self.reason is None:
            self.reason = reason
        self._event.set()

    def is_set(self):
        """Whether a stop was asked for."""
        return self._event.is_set()


@dataclass
class AcquisitionResult:
    """What an acquisition did.

    Attributes
    ----------
    samples : int
        Good rows written to the recording.
    rejected : Counter
        Rejected lines by code.
    duration_s : float
        From opening the port to the end.
    rate_hz : float
        Samples per second between the first and the last sample (by ``t``).
    coverage : float
        Fraction of the sphere of field directions covered (reference sensor).
    missing : list of str
        Principal directions not seen yet.
    stop : str
        ``duration``, ``samples``, ``coverage``, ``spec``, ``interrupted``, ``hangup`` or
        ``idle``.
    message : str
        How it ended, in words.
    output, rejected_log : str
        The recording and the side log (which exists only when ``rejected``).
    port : str
    t_source : str or None
        ``device`` or ``host`` (None when nothing was recorded).
    guidance : Guidance or None
        The last guidance update (with ``guide``).
    """

    samples: int
    rejected: Counter
    duration_s: float
    rate_hz: float
    coverage: float
    missing: list
    stop: str
    message: str
    output: str
    rejected_log: str
    port: str
    t_source: str | None = None
    guidance: object = None

    @property
    def n_rejected(self):
        """Total rejected lines."""
        return sum(self.rejected.values())

    def summary(self):
        """The one-line final summary."""
        rej = f"{self.n_rejected} rejected line{'' if self.n_rejected == 1 else 's'}"
        if self.n_rejected:
            kinds = ", ".join(f"{n} {c}" for c, n in self.rejected.most_common())  # every one
            rej += f" ({kinds}; see {self.rejected_log})"
        if self.samples == 0:
            return (f"no good line received from {self.port} in {self.duration_s:.1f} s, {rej}; "
                    f"stopped: {self.message}; nothing written (check --baud and the array "
                    "file's [acquisition] columns)")
        cov = f"coverage {self.coverage:.0%} ({format_missing(self.missing)})"
        guided = guidance_summary(self.guidance)
        return (f"{self.output}: {self.samples} samples in {self.duration_s:.1f} s "
                f"({self.rate_hz:.1f} Hz), {rej}, {cov}{guided}; stopped: {self.message}")


def default_rejected_log(output):
    """The default side log of a recording: ``REC.csv.rejected.log``."""
    return os.fspath(output) + ".rejected.log"


def _check_dir(path, what):
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise InputError(f"cannot write the {what}: no such folder {d}", path)
    if not os.access(d, os.W_OK):
        raise InputError(f"cannot write the {what}: folder {d} is not writable", path)


def check_output(output, force=False, rejected_log=None):
    """Refuse an output that exists (unless ``force``) or cannot be written.

    Raises
    ------
    InputError
    """
    output = os.fspath(output)
    if os.path.isdir(output):
        raise InputError("is a folder, not a recording file", output)
    if os.path.exists(output) and not force:
        raise InputError("already exists; use --force to overwrite it", output)
    _check_dir(output, "recording")
    if rejected_log is not None:
        if os.path.abspath(rejected_log) == os.path.abspath(output):
            raise InputError("the rejected-lines log cannot be the recording itself", output)
        if os.path.isdir(rejected_log):
            raise InputError("is a folder, not a log file", rejected_log)
        _check_dir(rejected_log, "rejected-lines log")


class _Recorder:
    """The recording file: created at the first row, flushed after every row."""

    def __init__(self, path, force, metadata):
        self.path = path
        self.mode = "w" if force else "x"
        self.metadata = metadata
        self.fh = None
        self.last_sync = 0.0

    def start(self, columns, extra_meta):
        try:
            self.fh = open(self.path, self.mode, encoding="utf-8", newline="\n")
        except FileExistsError:
            raise InputError("already exists (created while waiting for data); use --force",
                             self.path) from None
        except OSError as exc:
            raise AcquisitionError(f"cannot write {self.path}: {_error_text(exc)}") from None
        self.fh.write(header_lines({**self.metadata, **extra_meta}, columns))

    def write(self, text, now):
        try:
            self.fh.write(text)
            self.fh.flush()
            if now - self.last_sync >= FSYNC_S:
                os.fsync(self.fh.fileno())
                self.last_sync = now
        except OSError as exc:
            raise AcquisitionError(f"cannot write {self.path}: {_error_text(exc)} (the rows "
                                   "before this one are in the file)") from None

    def close(self, comment=None):
        if self.fh is None:
            return
        try:
            if comment:
                self.fh.write(f"# {comment}\n")
            self.fh.flush()
            os.fsync(self.fh.fileno())
        finally:
            self.fh.close()


class _SideLog:
    """The rejected-lines log: created at the first rejection, appended to, flushed per line."""

    def __init__(self, path, header):
        self.path = path
        self.header = header
        self.fh = None
        self.counts = Counter()

    def write(self, raw, rej, elapsed):
        self.counts[rej.code] += 1
        if self.fh is None:
            self.fh = open(self.path, "a", encoding="utf-8", newline="\n")
            self.fh.write(self.header)
        self.fh.write(f"{_utc_now()}\t{elapsed:.6f}\t{rej.code}\t{rej.reason}\t{bytes(raw)!r}\n")
        self.fh.flush()

    def close(self):
        if self.fh is not None:
            self.fh.close()


def _field_total(array):
    try:
        return float(array.field.total())
    except (BayescalError, ImportError, ValueError, TypeError):
        return 50000.0


def _validate(duration, samples, coverage, idle_timeout, baudrate):
    if duration is not None and not duration > 0:
        raise InputError(f"--duration must be > 0 s, got {duration}")
    if samples is not None and samples < 1:
        raise InputError(f"--samples must be >= 1, got {samples}")
    if coverage is not None and not 0 < coverage <= 1:
        raise InputError(f"--coverage must be a fraction in (0, 1], got {coverage}")
    if idle_timeout is not None and idle_timeout < 0:
        raise InputError(f"--timeout must be >= 0 s, got {idle_timeout}")
    if not baudrate > 0:
        raise InputError(f"--baud must be > 0, got {baudrate}")


def acquire(port, array, output, *, baudrate=115200, duration=None, samples=None, coverage=None,
            rejected_log=None, idle_timeout=10.0, force=False, status_stream=None, live=None,
            stop=None, on_open=None, read_timeout=READ_TIMEOUT_S, layout=None,
            max_t_lead=MAX_T_LEAD_S, guide=False, spec=None, until_spec=False, guide_file=None,
            on_guidance=None, plain_stream=None, guide_every=1.0):
    """Record from a device until a stop condition; keep everything received.

    Parameters
    ----------
    port : str or serial.Serial-like
        A URL for ``serial.serial_for_url`` (opened and closed here), or an
        open port object with ``read``, ``in_waiting`` (left open).
    array : ArrayConfig
        Sensors, reference sensor, expected field and ``[acquisition]`` layout.
    output : str or os.PathLike
        The recording CSV to write.
    baudrate : int
    duration : float, optional
        Stop after this many seconds.
    samples : int, optional
        Stop after this many good rows (the rest of that read is not recorded).
    coverage : float, optional
        Stop when this fraction of the sphere of field directions is covered.
    rejected_log : str, optional
        The side log; :func:`default_rejected_log` by default.
    idle_timeout : float or None
        Stop when nothing arrives for this many seconds (0 or None: wait forever).
    force : bool
        Overwrite an existing recording.
    status_stream : file-like, optional
        Where the live status goes (e.g. ``sys.stderr``).
    live : bool, optional
        Draw the live status; by default when ``status_stream`` is a terminal.
    stop : StopFlag, optional
        Set it to stop cleanly.
    on_open : callable, optional
        Called with the port once it is open (tests use it to start a device).
    read_timeout : float
        How long one read waits for data (bounds how late a stop is noticed).
    layout : WireLayout, optional
        Overrides the array file's layout.
    max_t_lead : float or None
        Reject a line whose device time stamp has run ahead of the host clock
        (both counted from the first row) by more than this many seconds plus
        2 % (``t-jump``): a line garbled on the wire into a far-future ``t``
        would otherwise make every later line fail the increasing-``t`` check.
        None or 0: no check (a replay faster than real time).
    guide, spec, until_spec, guide_file, on_guidance, guide_every
        Guidance about every ``guide_every`` s (:class:`~bayescal.acquire.live.GuidanceWorker`),
        aimed at ``spec``; ``until_spec``: stop when the spec is predicted to pass.
    plain_stream : file-like, optional
        When the status is not live: one plain status line per second goes here.

    Returns
    -------
    AcquisitionResult

    Raises
    ------
    InputError
        Bad options, an existing output without ``force``, a bad ``[acquisition]`` table.
    AcquisitionError
        The port cannot be opened, or the recording cannot be written.
    """
    _validate(duration, samples, coverage, idle_timeout, baudrate)
    if until_spec and spec is None:
        raise InputError("--until-spec needs --spec SPEC.toml")
    if (spec is not None or until_spec or guide_file) and not guide:
        raise InputError("--spec, --until-spec and --guide-file need the guidance (--guide)")
    layout = layout or layout_from_array(array)
    output = os.fspath(output)
    rejected_log = os.fspath(rejected_log) if rejected_log else default_rejected_log(output)
    check_output(output, force, rejected_log)
    owned = isinstance(port, str | os.PathLike)
    url = os.fspath(port) if owned else str(getattr(port, "port", None) or port)
    ser = open_port(url, baudrate, read_timeout) if owned else port

    clock = time.monotonic
    t_open = clock()
    started = _utc_now()
    status = StatusLine(status_stream, live)
    plain = PlainStatus(None if status.live else plain_stream)
    worker = (GuidanceWorker(array, spec, guide_every, guide_file, on_guidance) if guide
              else None)
    meta = {"array": array.name, "acquired-from": url, "baud": str(baudrate),
            "started": started, "acquired-by": f"bayescal {__version__} acquire"}
    rec = _Recorder(output, force, meta)
    log = _SideLog(rejected_log, f"# bayescal acquire: lines rejected from {url} (recording "
                                 f"{output}), session started {started}; tab-separated fields: "
                                 "host time (UTC), s since the port opened, code, reason, "
                                 "raw line\n")
    ref = array.ref_index
    cov = CoverageTracker(_field_total(array))
    rate = RateMeter()
    splitter = LineSplitter()
    n = 0
    last_t = None
    t0_dev = None
    t_source = None
    first_t = None
    first_rx = None
    stop_kind, message = None, None
    got_data = False
    last_data = t_open
    next_refresh = t_open

    def handle(raw, now):
        nonlocal n, last_t, t0_dev, t_source, layout, first_t, first_rx
        res = parse_line(raw, layout)
        if isinstance(res, Rejection):
            log.write(raw, res, now - t_open)
            return
        if t_source is None:  # the first good line fixes the layout and opens the recording
            layout = layout.locked(res.n_fields)
            t_source = "device" if res.t is not None else "host"
            extra = {"t-source": t_source}
            if t_source == "device":
                t0_dev = res.t
                extra["device-t0"] = repr(t0_dev)
            extra["wire-columns"] = layout.describe()
            if layout.scale_nT != 1.0:
                extra["scale_nT"] = repr(layout.scale_nT)
            rec.start(layout.output_columns(res.n_fields), extra)
        if res.t is not None:
            t_str = f"{res.t - t0_dev:.6f}"
            t_val = float(t_str)
            if last_t is not None and t_val <= last_t:
                log.write(raw, Rejection("t-order", f"device t {res.t!r} does not increase "
                                                    f"(t {t_str} after {last_t:.6f})"),
                          now - t_open)
                return
            if max_t_lead and first_rx is not None:
                host = now - first_rx
                if t_val - host > max_t_lead + 0.02 * host:
                    log.write(raw, Rejection("t-jump", f"device t {res.t!r} is "
                                                       f"{t_val - host:.3g} s ahead of the host "
                                                       "clock"), now - t_open)
                    return
        else:
            t_val = float(f"{now - t_open:.6f}")
            if last_t is not None and t_val <= last_t:
                t_val = last_t + 1e-6
            t_str = f"{t_val:.6f}"
            t_val = float(t_str)
        text = t_str + "," + ",".join(map(_FMT, res.values))
        if res.f_ref is not None:
            text += "," + _FMT(res.f_ref)
        rec.write(text + "\n", now)
        last_t = t_val
        n += 1
        if first_t is None:
            first_t, first_rx = t_val, now
        cov.add(res.values[3 * ref: 3 * ref + 3])
        if worker is not None:
            worker.add(res.values)

    def refresh(now, final=False):
        need_cov = final or status.live or coverage is not None or plain.due(now)
        if need_cov:
            cov.update()
        if (status.live or plain.due(now)) and not final:
            hz = rate.mark(now, n)
            line = (f"{now - t_open:6.1f} s  {n} samples  {hz:6.1f} Hz  "
                    f"{log.counts.total()} rejected  coverage {cov.fraction:4.0%}  "
                    f"{format_missing(cov.missing)}")
            if status.live and worker is None:
                status.show(line)
            elif status.live:
                status.show_lines(screen_lines(line, worker))
            else:
                plain.show_lines(screen_lines(line, worker), now)

    try:
        if worker is not None:
            worker.start()
        if on_open is not None:
            on_open(ser)
        status.say(f"acquiring from {url} at {baudrate} baud into {output} (Ctrl-C to stop)")
        try:
            while stop_kind is None:
                now = clock()
                if stop is not None and stop.is_set():
                    stop_kind, message = "interrupted", stop.reason
                    break
                if duration is not None and now - t_open >= duration:
                    stop_kind, message = "duration", f"--duration {duration:g} s reached"
                    break
                try:
                    waiting = _waiting(ser)
                    chunk = ser.read(waiting if waiting > 0 else 1)
                except (serial.SerialException, OSError) as exc:
                    stop_kind, message = "hangup", f"the device hung up ({_error_text(exc)})"
                    break
                now = clock()
                if chunk:
                    if not got_data:
                        got_data = True
                        splitter.first_partial = now - t_open < SYNC_GAP_S
                    last_data = now
                    for raw in splitter.feed(chunk):
                        handle(raw, now)
                        if samples is not None and n >= samples:
                            stop_kind, message = "samples", f"--samples {samples} reached"
                            break
                elif idle_timeout and now - last_data >= idle_timeout:
                    stop_kind = "idle"
                    message = f"nothing received for {idle_timeout:g} s"
                if now >= next_refresh and stop_kind is None:
                    next_refresh = now + REFRESH_S
                    refresh(now)
                    if coverage is not None and cov.fraction >= coverage:
                        stop_kind, message = "coverage", f"--coverage {coverage:g} reached"
                    if until_spec and worker.spec_passes():
                        stop_kind, message = "spec", worker.spec_message()
        except KeyboardInterrupt:
            stop_kind, message = "interrupted", "interrupted (Ctrl-C)"
        now = clock()
        if stop_kind != "samples":
            for raw in splitter.flush():
                handle(raw, now)
        refresh(now, final=True)
    finally:
        if worker is not None:
            worker.stop()
        status.clear()
        end = _utc_now()
        try:
            rec.close(f"ended: {end} ({n} samples; {message or 'aborted'})")
        finally:
            log.close()
            if owned:
                try:
                    ser.close()
                except (serial.SerialException, OSError):
                    pass
    elapsed = clock() - t_open
    hz = (n - 1) / (last_t - first_t) if n > 1 else 0.0
    return AcquisitionResult(samples=n, rejected=log.counts, duration_s=elapsed, rate_hz=hz,
                             coverage=cov.fraction, missing=list(cov.missing), stop=stop_kind,
                             message=message, output=output, rejected_log=rejected_log,
                             port=url, t_source=t_source,
                             guidance=worker.latest if worker is not None else None)
