#!/usr/bin/env python3
"""Benchmark of ``bayescal acquire``: the highest sustained rate of 4-sensor lines without loss.

Over a pty the fake device (bayescal.acquire.fakedevice) sends lines of the
cross4-demo array (a time stamp and 12 numbers, about 120 bytes) at each target
rate for ``--seconds`` s to ``bayescal acquire`` running as a separate process,
as it would with hardware. The device never waits for the reader: bytes that do
not fit in the pty's buffer are dropped, as on a serial line without flow
control. A rate is lossless when every line sent is in the recording with the
right values and nothing was dropped.

``loop://`` and ``socket://`` run in one process (pyserial's ``loop://`` is
in-process only): the writer sends as fast as it can and the table gives the
lines per second the acquisition took in (with back-pressure, nothing is lost;
the device time stamps run ahead of real time, so the t-jump check is off).

    python scripts/bench_acquire.py [--seconds 3] [--rates 500,1000,2000,5000,10000,20000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import serial

from bayescal.acquire import fakedevice as fd
from bayescal.acquire.session import acquire
from bayescal.io.arrayfile import read_array
from bayescal.io.recording import read_recording

ROOT = Path(__file__).resolve().parent.parent
ARRAY = ROOT / "data" / "cross4-demo.toml"


def bench_pty(rate, seconds, array, tmp, seed=0):
    """One target rate over a pty to a subprocess; returns a result dict."""
    n = max(500, int(rate * seconds))
    st = fd.make_stream(array, samples=n, rate=rate, seed=seed, timestamps=True)
    out = Path(tmp) / f"pty_{rate:g}.csv"
    dev = fd.PtyDevice(drop=True)
    proc = subprocess.Popen(
        [sys.executable, "-m", "bayescal.cli", "acquire", "--port", dev.path, "--array",
         str(ARRAY), "-o", str(out), "--samples", str(n), "--timeout", "3", "--force"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        if not dev.wait_for_reader(timeout=30):
            raise RuntimeError("acquire did not open the pty")
        t0 = time.monotonic()
        sent = fd.pace(dev.write, st.frames, rate)
        t_send = time.monotonic() - t0
        _, err = proc.communicate(timeout=seconds + 30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        dev.close(drain=False)
    got = 0
    ok_values = False
    if out.exists():
        rec = read_recording(out, sensors=array.names, min_rows=1)
        got = rec.n
        vals = rec.stacked(array.names).reshape(rec.n, -1)
        ok_values = got == n and np.array_equal(vals, st.values)
    lossless = sent == n and dev.dropped == 0 and ok_values
    return {"target": rate, "sent_hz": n / t_send, "received": got, "n": n,
            "dropped": dev.dropped, "lossless": lossless, "summary": err.strip()}


def bench_inprocess(kind, array, tmp, n=20000, seed=0):
    """Throughput of loop:// or socket:// with a writer thread sending as fast as it can."""
    st = fd.make_stream(array, samples=n, rate=1000, seed=seed, timestamps=True)
    out = Path(tmp) / f"{kind}.csv"
    t0 = time.monotonic()
    if kind == "loop":
        port = serial.serial_for_url("loop://", timeout=0.05)

        def start(_ser):
            threading.Thread(target=fd.pace, args=(port.write, st.frames, None),
                             daemon=True).start()

        res = acquire(port, array, out, samples=n, on_open=start, idle_timeout=5, force=True,
                      max_t_lead=None)
    else:
        with fd.SocketDevice() as dev:
            dev.start(st, rate=None, hangup_after=n)
            res = acquire(dev.url, array, out, idle_timeout=5, force=True, max_t_lead=None)
    dt = time.monotonic() - t0
    return {"kind": kind, "n": n, "received": res.samples, "lines_per_s": res.samples / dt}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3.0, help="seconds per rate (default 3)")
    p.add_argument("--rates", default="500,1000,2000,5000,10000,20000",
                   help="target rates in Hz, comma separated")
    p.add_argument("--no-inprocess", action="store_true", help="skip loop:// and socket://")
    args = p.parse_args(argv)
    array = read_array(ARRAY)
    rates = [float(r) for r in args.rates.split(",")]
    print(f"pty -> bayescal acquire (subprocess), 4 sensors + time stamp, {args.seconds:g} s "
          "per rate, device drops what the pty cannot hold")
    print(f"{'target Hz':>10} {'sent Hz':>9} {'received':>15} {'dropped B':>10}  lossless")
    best = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for rate in rates:
            r = bench_pty(rate, args.seconds, array, tmp)
            print(f"{r['target']:>10.0f} {r['sent_hz']:>9.0f} {r['received']:>7}/{r['n']:<7} "
                  f"{r['dropped']:>10}  {'yes' if r['lossless'] else 'NO'}", flush=True)
            if r["lossless"]:
                best = max(best, rate)
        print(f"highest lossless rate over a pty: {best:.0f} Hz (goal >= 1000 Hz)")
        if not args.no_inprocess:
            print("\nin-process, writer as fast as it can (back-pressure, no loss)")
            print(f"{'port':>10} {'received':>15} {'lines/s':>9}")
            for kind in ("loop", "socket"):
                r = bench_inprocess(kind, array, tmp)
                print(f"{kind + '://':>10} {r['received']:>7}/{r['n']:<7} {r['lines_per_s']:>9.0f}",
                      flush=True)
    return 0 if best >= 1000 else 1


if __name__ == "__main__":
    sys.exit(main())
