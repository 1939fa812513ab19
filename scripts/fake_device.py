#!/usr/bin/env python3
"""A fake magnetometer array that streams text lines over a pty or a local TCP socket.

The device itself is :mod:`bayescal.acquire.fakedevice`; this is its command line::

    python scripts/fake_device.py --rate 200 --banner --garbage 0.02 &
    bayescal acquire --port /dev/pts/N --array data/cross4-demo.toml --coverage 0.9 -o rec.csv

The pty's path (or the ``socket://127.0.0.1:PORT`` URL with ``--socket``) is
printed alone on the first line of stdout. With ``--follow GUIDE.json`` the
array turns as the guidance says (the file ``bayescal acquire --guide-file``
rewrites about every second): an obliging operator, for demos and the tmux test.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

from bayescal.acquire.fakedevice import (
    ATTITUDES,
    LiveFrames,
    PtyDevice,
    SocketDevice,
    Stream,
    TurningArray,
    make_stream,
)

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_ARRAY = ROOT / "data" / "cross4-demo.toml"


def follow_file(path, turning, stop, every=0.2):
    """Point ``turning`` at the direction in the guidance file whenever it changes."""
    last = None
    while not stop.wait(every):
        try:
            text = Path(path).read_text(encoding="utf-8")
            if text == last:
                continue
            last = text
            direction = json.loads(text).get("direction")
        except (OSError, ValueError, AttributeError):
            continue
        if direction is not None and len(direction) == 3:
            turning.set_target(direction)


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
    p.add_argument("--follow", metavar="GUIDE.json",
                   help="turn as the guidance in this file says (bayescal acquire --guide-file)")
    p.add_argument("--speed-deg-s", type=float, default=45.0,
                   help="--follow: how fast the array turns (default 45 deg/s)")
    p.add_argument("--no-wait", action="store_true",
                   help="pty: start sending at once instead of waiting for a reader")
    args = p.parse_args(argv)
    if args.samples < 1 or args.rate <= 0 or not 0 <= args.garbage < 1:
        p.error("--samples must be >= 1, --rate > 0 and --garbage in [0, 1)")
    halt = threading.Event()
    if args.follow:
        turning = TurningArray(args.array, args.seed, args.noise_nT, args.rate, args.speed_deg_s)
        frames = LiveFrames(turning, args.samples)
        stream = Stream(frames, None, None, 0, 0)
        threading.Thread(target=follow_file, args=(args.follow, turning, halt),
                         daemon=True).start()
    else:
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
        halt.set()
        dev.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
