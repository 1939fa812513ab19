#!/usr/bin/env python3
"""A fake magnetometer array that streams text lines over a pty or a local TCP socket.

It turns a simulated array (:mod:`bayescal.simulate`'s sensor model, the
array file's sensors and field; ``data/cross4-demo.toml`` by default) and sends
one line per epoch in the default wire layout of interfaces.md section 4::

    python scripts/fake_device.py --rate 200 --banner --garbage 0.02 &
    bayescal acquire --port /dev/pts/N --array data/cross4-demo.toml --coverage 0.9 -o rec.csv

The pty's path (or the ``socket://127.0.0.1:PORT`` URL with ``--socket``) is
printed alone on the first line of stdout. On a pty the device waits until a
reader opens the port (pyserial sets the line speed on open; the fake device
watches for that), then starts with a line end, as many devices do. Before
``--hangup-after`` closes the pty it waits (at most 2 s) until the reader has
taken everything sent, so a test can check that every line sent was recorded;
a real cable pull also loses what is in flight.

Everything random comes from ``--seed``. Importable: :func:`make_stream`,
:class:`PtyDevice`, :class:`SocketDevice` and :func:`pace` run in a thread
for tests, without subprocesses.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import fcntl
import os
import select
import socket
import struct
import sys
import termios
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from bayescal.bayes.priors import priors_for
from bayescal.io.arrayfile import read_array
from bayescal.simulate import attitude_sequence, draw_errors

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_ARRAY = ROOT / "data" / "cross4-demo.toml"
ATTITUDES = ("smooth", "sphere", "tilt30", "planar")
BANNER = (b"FAKEMAG-4 magnetometer array, firmware 1.2.3 (bayescal fake device)",
          b"# sensors: s1 s2 s3 s4, units nT",
          b"READY")
_MARKER_SPEED = termios.B50  # the pty's speed until a reader (pyserial) configures it


@dataclass
class Stream:
    """What the fake device sends.

    Attributes
    ----------
    frames : list of bytes
        ``frames[i]`` is good line ``i`` with its line end, preceded by the
        garbage lines (and, for ``i = 0``, the banner) sent just before it.
    values : ndarray (N, 3 S)
        The sensor values as sent (parsed back from the text), nT.
    t : ndarray (N,) or None
        The device time stamps as sent.
    n_garbage : int
        Garbage lines in ``frames`` (all must be rejected).
    n_banner : int
        Banner lines (all must be rejected).
    """

    frames: list
    values: np.ndarray
    t: np.ndarray | None
    n_garbage: int
    n_banner: int

    @property
    def n(self):
        """Number of good lines."""
        return len(self.frames)


def smooth_attitudes(n, rate, rng, turn_s=1.5):
    """Attitudes turning smoothly between random key attitudes, one every ``turn_s`` s."""
    span = max(n / rate, turn_s)
    keys = int(np.ceil(span / turn_s)) + 1
    key_rot = Rotation.random(keys, random_state=rng)
    t = np.arange(n) / rate
    return Slerp(np.arange(keys) * turn_s, key_rot)(np.minimum(t, (keys - 1) * turn_s)).as_matrix()


def simulate_readings(array, n, rate=100.0, seed=0, attitudes="smooth", noise_nT=1.0):
    """Raw readings of every sensor, shape (n, S, 3), from the simulator's sensor model."""
    rng = np.random.default_rng(seed)
    S = len(array.sensors)
    p = priors_for(array.sensor_type, array.priors, array.path)
    errors = draw_errors(S, array.ref_index, array.sensor_type, p, noise_nT, rng)
    if attitudes == "smooth":
        Q = smooth_attitudes(n, rate, rng)
    else:
        Q = attitude_sequence(attitudes, n, rng)
    F = array.field.total()
    inc, dec = np.radians([array.field.inclination_deg, array.field.declination_deg])
    b_world = F * np.array([np.cos(inc) * np.cos(dec), np.cos(inc) * np.sin(dec), np.sin(inc)])
    b_p = np.einsum("nji,j->ni", Q, b_world)
    C = np.array([e.matrix() for e in errors])
    O = np.array([e.offset() for e in errors])
    x = np.einsum("sij,nj->nsi", C, b_p) + O[None]
    return x + rng.normal(size=x.shape) * np.array([e.noise_nT for e in errors])[None, :, None]


def _garbage_line(rng, good_fields, sep):
    """One line that the parser must reject (never a valid row under the default layouts)."""
    kind = int(rng.integers(0, 5))
    if kind == 0:
        return b"ERR %d sensor timeout" % int(rng.integers(0, 100))
    if kind == 1:  # line noise: bytes that are not ASCII (never a line end)
        return bytes(rng.integers(0x80, 0x100, int(rng.integers(3, 40))).astype(np.uint8))
    if kind == 2:  # a cut line: at most 3 S - 1 fields, the last possibly cut too
        k = int(rng.integers(1, len(good_fields) - 1))
        kept = list(good_fields[:k])
        kept[-1] = kept[-1][: max(1, int(rng.integers(1, len(kept[-1]) + 1)))]
        return sep.join(kept).encode()
    if kind == 3:
        bad = list(good_fields)
        bad[int(rng.integers(0, len(bad)))] = "nan"
        return sep.join(bad).encode()
    return sep.join([*good_fields, "1.0", "2.0", "3.0"]).encode()


def make_stream(array=DEFAULT_ARRAY, samples=1000, rate=100.0, seed=0, timestamps=False,
                banner=False, garbage=0.0, attitudes="smooth", noise_nT=1.0, t0=1000.0,
                decimals=2, sep=",", eol=b"\r\n"):
    """The lines a fake device sends, and the values a recording of them must hold.

    Parameters
    ----------
    array : str, Path or ArrayConfig
    samples : int
        Good lines.
    rate : float
        Device sample rate (Hz): time stamps and the attitude path use it.
    seed : int
        Seed of the simulation and of the garbage.
    timestamps : bool
        Lead each line with the device time ``t0 + i / rate`` (s).
    banner : bool
        Send a few banner lines first.
    garbage : float
        Probability that a garbage line precedes each good line.
    attitudes : str
        ``smooth`` (coverage grows over time) or a :func:`bayescal.simulate.attitude_sequence` kind.

    Returns
    -------
    Stream
    """
    arr = array if hasattr(array, "sensors") else read_array(array)
    x = simulate_readings(arr, samples, rate, seed, attitudes, noise_nT).reshape(samples, -1)
    rng = np.random.default_rng([seed, 1])
    cells = np.char.mod(f"%.{decimals}f", x)
    values = cells.astype(float)
    t = None
    if timestamps:
        t_txt = np.char.mod("%.6f", t0 + np.arange(samples) / rate)
        t = t_txt.astype(float)
        cells = np.column_stack([t_txt, cells])
    frames = []
    n_garbage = 0
    for i in range(samples):
        fields = list(cells[i])
        head = b""
        if i == 0 and banner:
            head = b"".join(b + eol for b in BANNER)
        if garbage and rng.random() < garbage:
            head += _garbage_line(rng, fields, sep) + eol
            n_garbage += 1
        frames.append(head + sep.join(fields).encode() + eol)
    return Stream(frames, values, t, n_garbage, len(BANNER) if banner else 0)


def pace(write, frames, rate=None, stop=None, lead=b"\r\n"):
    """Write ``frames`` at ``rate`` per second (as fast as possible if None); return how many.

    Frames that fall due together are written in one call. An OSError from
    ``write`` (the reader went away, the device was closed) ends it early.
    """
    try:
        if lead:
            write(lead)
    except OSError:
        return 0
    start = time.monotonic()
    i, n = 0, len(frames)
    while i < n:
        if stop is not None and stop.is_set():
            break
        if not rate:
            j = min(n, i + 64)
        else:
            now = time.monotonic()
            j = min(n, int((now - start) * rate) + 1)
            if j <= i:
                time.sleep(max(0.0, start + i / rate - now))
                continue
        try:
            write(b"".join(frames[i:j]))
        except OSError:
            break
        i = j
    return i


class PtyDevice:
    """A pseudo-terminal: the device writes the master side, a reader opens :attr:`path`.

    Parameters
    ----------
    drop : bool
        Never wait: bytes the reader has not made room for are lost (counted in
        :attr:`dropped`), as on a serial line without flow control. By default
        writes wait for the reader.
    stall_timeout : float or None
        Give up (OSError) when the reader takes nothing for this many seconds
        (it went away); None waits forever.
    """

    def __init__(self, drop=False, stall_timeout=None):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        attrs = termios.tcgetattr(self.slave)
        attrs[4] = attrs[5] = _MARKER_SPEED
        termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.drop = drop
        self.stall_timeout = stall_timeout
        self.dropped = 0
        self.sent = 0
        self.result = None
        self._halt = threading.Event()
        self._lock = threading.Lock()
        self._thread = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close(drain=False)

    def reader_attached(self):
        """Whether a reader has configured the port (its speed is no longer the marker)."""
        try:
            return termios.tcgetattr(self.slave)[4] != _MARKER_SPEED
        except (termios.error, TypeError):
            return False

    def wait_for_reader(self, timeout=10.0, settle=0.05):
        """Wait until a reader opened the port (then ``settle`` s for its input flush)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and not self._halt.is_set():
            if self.reader_attached():
                time.sleep(settle)
                return True
            time.sleep(0.005)
        return False

    def write(self, data):
        """Write all of ``data`` (or, with ``drop``, what fits now); OSError once closed."""
        view = memoryview(data)
        since = time.monotonic()
        while view:
            if self._halt.is_set() or self.master is None:
                raise OSError(errno.EBADF, "fake device closed")
            try:
                k = os.write(self.master, view)
            except BlockingIOError:
                if self.drop:
                    self.dropped += len(view)
                    return
                if self.stall_timeout is not None and time.monotonic() - since > self.stall_timeout:
                    raise OSError(errno.ETIMEDOUT, "the reader stopped reading") from None
                select.select([], [self.master], [], 0.05)
                continue
            since = time.monotonic()
            self.sent += k
            view = view[k:]

    def unread(self):
        """Bytes sent that the reader has not taken yet."""
        buf = fcntl.ioctl(self.slave, termios.TIOCINQ, b"\0\0\0\0")
        return struct.unpack("I", buf)[0]

    def drain(self, timeout=2.0):
        """Wait until the reader has taken everything sent (at most ``timeout`` s).

        The kernel moves written bytes to the reader's queue a little later, so
        the queue must stay empty for 30 ms before everything counts as taken.
        """
        end = time.monotonic() + timeout
        empty_since = None
        while time.monotonic() < end and not self._halt.is_set():
            now = time.monotonic()
            if self.unread():
                empty_since = None
            elif empty_since is None:
                empty_since = now
            elif now - empty_since >= 0.03:
                return
            time.sleep(0.003)

    def hang_up(self, drain=True):
        """Close the pty now (the reader sees the port fail); ``drain`` first by default."""
        if drain and self.master is not None:
            self.drain()
        with self._lock:
            if self.master is not None:
                os.close(self.master)
                os.close(self.slave)
                self.master = self.slave = None

    def close(self, drain=True):
        """Stop the sending thread, if any, then hang up."""
        if drain and self.master is not None:
            self.drain()
        self._halt.set()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=5.0)
        self.hang_up(drain=False)

    def run(self, stream, rate=None, hangup_after=None, wait_reader=True, start=None, stop=None,
            timeout=10.0):
        """Send a :class:`Stream`: wait for a reader (or the ``start`` event), pace, hang up.

        Returns the number of good lines sent. Without ``hangup_after`` the
        port stays open (call :meth:`close`).
        """
        if start is not None:
            if not start.wait(timeout):
                return 0
            time.sleep(0.02)
        elif wait_reader and not self.wait_for_reader(timeout):
            return 0
        frames = stream.frames if hangup_after is None else stream.frames[:hangup_after]
        sent = pace(self.write, frames, rate, stop)
        if hangup_after is not None:
            self.hang_up(drain=True)
        return sent

    def start(self, stream, **kw):
        """:meth:`run` in a daemon thread; returns the thread (its result in ``self.result``)."""
        def target():
            self.result = self.run(stream, **kw)

        self._thread = threading.Thread(target=target, daemon=True, name="fake-pty-device")
        self._thread.start()
        return self._thread


class SocketDevice:
    """A TCP server on 127.0.0.1 that streams to the first client: ``socket://127.0.0.1:PORT``."""

    def __init__(self, port=0):
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", port))
        self.server.listen(1)
        self.port = self.server.getsockname()[1]
        self.url = f"socket://127.0.0.1:{self.port}"
        self.conn = None
        self.result = None
        self._thread = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def run(self, stream, rate=None, hangup_after=None, stop=None, timeout=10.0, settle=0.05):
        """Accept one client, send a :class:`Stream`, and hang up after ``hangup_after`` lines."""
        self.server.settimeout(timeout)
        try:
            self.conn, _ = self.server.accept()
        except TimeoutError:
            return 0
        time.sleep(settle)
        frames = stream.frames if hangup_after is None else stream.frames[:hangup_after]
        sent = pace(self.conn.sendall, frames, rate, stop)
        if hangup_after is not None:
            self.close()
        return sent

    def start(self, stream, **kw):
        """:meth:`run` in a daemon thread; returns the thread (its result in ``self.result``)."""
        def target():
            self.result = self.run(stream, **kw)

        self._thread = threading.Thread(target=target, daemon=True, name="fake-socket-device")
        self._thread.start()
        return self._thread

    def close(self):
        """Close the connection (waking a blocked send) and the server."""
        if self.conn is not None:
            with contextlib.suppress(OSError):
                self.conn.shutdown(socket.SHUT_RDWR)
        for s in (self.conn, self.server):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=5.0)


def main(argv=None):
    """Command line: stream until done, hung up, or Ctrl-C."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--array", default=str(DEFAULT_ARRAY), help="array TOML (default cross4-demo)")
    p.add_argument("--rate", type=float, default=100.0, help="lines per second (default 100)")
    p.add_argument("--samples", type=int, default=100_000, help="good lines (default 100000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timestamps", action="store_true", help="lead each line with the device time")
    p.add_argument("--banner", action="store_true", help="send a banner first")
    p.add_argument("--garbage", type=float, default=0.0, metavar="FRACTION",
                   help="probability of a garbage line before each good line")
    p.add_argument("--hangup-after", type=int, metavar="N", help="hang up after N good lines")
    p.add_argument("--attitudes", choices=ATTITUDES, default="smooth")
    p.add_argument("--noise-nT", type=float, default=1.0)
    p.add_argument("--socket", type=int, nargs="?", const=0, metavar="PORT",
                   help="serve socket://127.0.0.1:PORT instead of a pty (0 or none: any port)")
    p.add_argument("--no-wait", action="store_true",
                   help="pty: start sending at once instead of waiting for a reader")
    args = p.parse_args(argv)
    if args.samples < 1 or args.rate <= 0 or not 0 <= args.garbage < 1:
        p.error("--samples must be >= 1, --rate > 0 and --garbage in [0, 1)")
    stream = make_stream(args.array, args.samples, args.rate, args.seed, args.timestamps,
                         args.banner, args.garbage, args.attitudes, args.noise_nT)
    dev = SocketDevice(args.socket) if args.socket is not None else PtyDevice(stall_timeout=5.0)
    print(dev.url if isinstance(dev, SocketDevice) else dev.path, flush=True)
    print(f"fake device: {stream.n} lines at {args.rate:g} Hz ({stream.n_garbage} garbage); "
          "waiting for a reader", file=sys.stderr, flush=True)
    try:
        if isinstance(dev, SocketDevice):
            sent = dev.run(stream, args.rate, args.hangup_after, timeout=3600.0)
        else:
            sent = dev.run(stream, args.rate, args.hangup_after, wait_reader=not args.no_wait,
                           timeout=3600.0)
        print(f"fake device: sent {sent} lines", file=sys.stderr)
    except KeyboardInterrupt:
        print("fake device: interrupted", file=sys.stderr)
    finally:
        dev.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
