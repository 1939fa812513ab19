"""A fake magnetometer array that streams text lines over a pty or a local TCP socket.

It turns a simulated array (:mod:`bayescal.simulate`'s sensor model, the
array file's sensors and field; the demo array ``cross4-demo`` by default) and
sends one line per epoch in the default wire layout of interfaces.md section 4.
``scripts/fake_device.py`` is its command line; tests and benchmarks use the
classes directly, in a thread, without subprocesses:

- :func:`make_stream` precomputes the lines (attitudes ``smooth``, ``sphere``,
  ``tilt30``, ``planar``) and the values a recording of them must hold;
- :class:`PtyDevice` and :class:`SocketDevice` send them (:func:`pace`);
- :class:`TurningArray` is the guided mode: an array whose attitude follows
  the guidance (:mod:`bayescal.acquire.guidance`) as an obliging operator
  would, turning at a limited rate towards the field direction it is told;
  :func:`live_frames` turns it into lines generated as they are sent.

On a pty the device waits until a reader opens the port (pyserial sets the
line speed on open; the fake device watches for that), then starts with a
line end, as many devices do. Before a hang-up it waits (at most 2 s) until the
reader has taken everything sent, so a test can check that every line sent
was recorded; a real cable pull also loses what is in flight.

Everything random comes from a seed.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import socket
import struct
import termios
import threading
import time
import tty
from dataclasses import dataclass
from importlib.resources import as_file, files

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from bayescal.io.arrayfile import read_array
from bayescal.simulate import attitude_sequence, draw_errors

__all__ = ["ATTITUDES", "BANNER", "LiveFrames", "PtyDevice", "SocketDevice", "Stream",
           "TurningArray", "load_array", "make_stream", "pace", "simulate_readings",
           "smooth_attitudes"]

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
    # a good build of the array's sensor type (the simulator's default draw)
    errors = draw_errors(S, array.ref_index, array.sensor_type, None, noise_nT, rng)
    if attitudes == "smooth":
        Q = smooth_attitudes(n, rate, rng)
    else:
        Q = attitude_sequence(attitudes, n, rng)
    b_world = _field_world(array)
    b_p = np.einsum("nji,j->ni", Q, b_world)
    C = np.array([e.matrix() for e in errors])
    O = np.array([e.offset() for e in errors])
    x = np.einsum("sij,nj->nsi", C, b_p) + O[None]
    return x + rng.normal(size=x.shape) * np.array([e.noise_nT for e in errors])[None, :, None]


def _field_world(arr):
    """The site field in the world frame (north, east, down), nT."""
    F = arr.field.total()
    inc, dec = np.radians([arr.field.inclination_deg, arr.field.declination_deg])
    return F * np.array([np.cos(inc) * np.cos(dec), np.cos(inc) * np.sin(dec), np.sin(inc)])


def _rotate(v, axis, angle):
    """Rodrigues: v rotated by ``angle`` (rad) about the unit ``axis``."""
    c, s = np.cos(angle), np.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * (axis @ v) * (1.0 - c)


def _axis_matrix(axis, angle):
    """Rotation matrix of ``angle`` (rad) about the unit ``axis``."""
    return np.column_stack([_rotate(e, axis, angle) for e in np.eye(3)])


class TurningArray:
    """A simulated array that turns as the operator is told: the guided mode of the fake device.

    The sensors' errors are drawn as :func:`simulate_readings` draws them (the
    same seed gives the same array). The array starts level (its frame is the
    world's north, east, down) and, every sample, turns by at most
    ``speed_deg_s / rate`` towards an attitude at which the field has the
    target direction in the array frame (the smallest such turn: what an
    operator following "tilt the +x arm down ~40 deg" does), while the hand
    holding it lets the heading wander by ``wander_deg_s`` (random walk).
    With no target it holds its attitude (up to the wander).

    Parameters
    ----------
    array : str, Path, ArrayConfig or None
    seed : int
    noise_nT : float
    rate : float
        Samples per second (sets the turn per sample).
    speed_deg_s : float
        How fast the operator turns.
    wander_deg_s : float
        Heading wander of the hand (sd of the random walk per sqrt(s)).
    """

    def __init__(self, array=None, seed=0, noise_nT=1.0, rate=100.0, speed_deg_s=45.0,
                 wander_deg_s=2.0):
        arr = load_array(array)
        self.array = arr
        self.rng = np.random.default_rng(seed)
        # a good build, drawn as simulate_readings draws it (the simulator's default)
        errors = draw_errors(len(arr.sensors), arr.ref_index, arr.sensor_type, None, noise_nT,
                             self.rng)
        self.errors = errors
        self.C = np.array([e.matrix() for e in errors])
        self.O = np.array([e.offset() for e in errors])
        self.sigma = np.array([e.noise_nT for e in errors])
        self.b_world = _field_world(arr)
        self.rate = float(rate)
        self.step_rad = np.radians(speed_deg_s) / self.rate
        self.wander_rad = np.radians(wander_deg_s) / np.sqrt(self.rate)
        self.Q = np.eye(3)  # platform -> world
        self.target = None

    def field_direction(self):
        """The field's unit direction in the array frame now."""
        b = self.Q.T @ self.b_world
        return b / np.linalg.norm(b)

    def set_target(self, direction):
        """Turn towards the attitude where the field has ``direction`` (array frame); None: hold."""
        if direction is None:
            self.target = None
        else:
            d = np.asarray(direction, float)
            self.target = d / np.linalg.norm(d)

    def _turn(self):
        c = self.field_direction()
        d = self.target
        axis = np.cross(c, d)
        s = np.linalg.norm(axis)
        theta = np.arctan2(s, c @ d)
        if theta < 1e-9:
            return
        if s < 1e-9:  # opposite: any axis at right angles
            axis = np.cross(c, np.eye(3)[np.argmin(np.abs(c))])
            s = np.linalg.norm(axis)
        # the field turns from c to d in the array frame when the array turns the other way
        self.Q = self.Q @ _axis_matrix(axis / s, -min(theta, self.step_rad))

    def true_field(self, n):
        """Advance ``n`` samples; the field in the array frame at each, shape (n, 3)."""
        out = np.empty((n, 3))
        down = np.array([0.0, 0.0, 1.0])
        for i in range(n):
            if self.target is not None:
                self._turn()
            if self.wander_rad:
                self.Q = _axis_matrix(down, self.rng.normal(0.0, self.wander_rad)) @ self.Q
            out[i] = self.Q.T @ self.b_world
        return out

    def step(self, n):
        """Advance ``n`` samples; the raw readings of every sensor, shape (n, S, 3)."""
        b = self.true_field(n)
        x = np.einsum("sij,nj->nsi", self.C, b) + self.O[None]
        return x + self.rng.normal(size=x.shape) * self.sigma[None, :, None]


class LiveFrames:
    """The lines of a :class:`TurningArray`, made as they are sent (for :func:`pace`).

    It looks like the list of frames of a :class:`Stream` of ``samples`` lines
    to :func:`pace`, but each slice is simulated when asked for (slices must be
    asked for in order), so the attitude can follow guidance that arrives while
    it is being sent. :attr:`values` holds the values sent, as sent.
    """

    def __init__(self, turning, samples, decimals=2, sep=",", eol=b"\r\n"):
        self.turning = turning
        self.samples = int(samples)
        self.fmt = f"%.{decimals}f"
        self.sep = sep
        self.eol = eol
        self.sent = 0
        self._values = []

    def __len__(self):
        return self.samples

    def __getitem__(self, item):
        if not isinstance(item, slice):
            raise TypeError("LiveFrames gives slices only")
        start, stop, _ = item.indices(self.samples)
        if start != self.sent:
            raise IndexError("LiveFrames are made in order")
        n = max(0, stop - start)
        x = self.turning.step(n).reshape(n, -1)
        cells = np.char.mod(self.fmt, x)
        self._values.append(cells.astype(float))
        self.sent = stop
        return [self.sep.join(row).encode() + self.eol for row in cells]

    @property
    def values(self):
        """The values sent so far, shape (sent, 3 S)."""
        if not self._values:
            return np.empty((0, 3 * len(self.turning.array.sensors)))
        return np.concatenate(self._values)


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


def load_array(array=None):
    """An :class:`~bayescal.io.arrayfile.ArrayConfig` from a path, an ArrayConfig or None.

    None gives the demo array shipped as package data (``cross4-demo``).
    """
    if hasattr(array, "sensors"):
        return array
    if array is None:
        with as_file(files("bayescal.data").joinpath("cross4-demo.toml")) as path:
            return read_array(path)
    return read_array(array)


def make_stream(array=None, samples=1000, rate=100.0, seed=0, timestamps=False,
                banner=False, garbage=0.0, attitudes="smooth", noise_nT=1.0, t0=1000.0,
                decimals=2, sep=",", eol=b"\r\n"):
    """The lines a fake device sends, and the values a recording of them must hold.

    Parameters
    ----------
    array : str, Path, ArrayConfig or None
        None: the demo array (``cross4-demo``).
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
    arr = load_array(array)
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
