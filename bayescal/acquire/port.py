"""Opening a serial port and reading it without blocking; short reasons for its errors.

Used by :mod:`bayescal.acquire.session`.
"""

from __future__ import annotations

import os
import re
import struct

import serial

try:
    import fcntl
    import termios
except ImportError:  # pragma: no cover - not on Windows
    fcntl = termios = None

from bayescal.errors import AcquisitionError

__all__ = ["READ_TIMEOUT_S", "open_port"]

READ_TIMEOUT_S = 0.05


def _error_text(exc):
    """A short reason from a pyserial or OS error."""
    errno_ = getattr(exc, "errno", None)
    if isinstance(errno_, int) and errno_ > 0:
        text = os.strerror(errno_)
        if errno_ == 13:
            text += " (is the user in the dialout group?)"
        elif errno_ in (11, 16):
            text += " (in use by another program?)"
        return text
    msg = " ".join(str(exc).split())
    if "returned no data" in msg:  # pyserial's words for a port that went away
        return "disconnected"
    msg = re.sub(r"^could not (open|configure) port( \S+)?: ", "", msg, flags=re.IGNORECASE)
    m = re.search(r"\[Errno -?\d+\] ([^:']+)|\(\d+, '([^']+)'\)", msg)
    if m:
        msg = m.group(1) or m.group(2)
    if msg == os.strerror(25):
        msg += " (not a serial port?)"
    return msg.strip() or type(exc).__name__


def _waiting(ser):
    """Bytes ready to read without blocking (at least a guess of 1 when any are).

    pyserial's ``in_waiting`` is exact for device paths, ptys and ``loop://``,
    but only 0 or 1 for ``socket://``; reading a socket one byte per call is
    too slow for a kHz stream, so ask the socket itself (``FIONREAD``). Reading
    no more than is ready keeps each read to one system call, so a hang-up
    cannot discard bytes already taken in by a half-finished read.
    """
    n = ser.in_waiting
    sock = getattr(ser, "_socket", None)
    if n == 1 and sock is not None and fcntl is not None:
        try:
            buf = fcntl.ioctl(sock.fileno(), termios.FIONREAD, b"\0\0\0\0")
            n = max(1, struct.unpack("i", buf)[0])
        except (OSError, ValueError):
            n = 1
    return n


def open_port(url, baudrate=115200, timeout=READ_TIMEOUT_S):
    """Open a port with ``serial.serial_for_url`` (locked: a second reader would steal bytes).

    Raises
    ------
    AcquisitionError
        One line naming the port, when it cannot be opened.
    """
    if url.startswith("socket://") and not re.match(r"socket://[^/:]+:\d+", url):
        raise AcquisitionError(f"cannot open port {url}: a socket:// URL needs host:port")
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise AcquisitionError(f"cannot open port {url}: {_error_text(exc)}") from None
