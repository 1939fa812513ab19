"""Time reading and writing a recording of 4 sensors x 100,000 epochs.

Usage: ``.venv/bin/python scripts/bench_parse.py [--n N] [--seed K]``

Simulates ``data/cross4-demo.toml`` (with a drifting field, so there is an
``F_ref`` column too), writes it to a temporary file and prints the write
time, the file size and the best of three parse times of
:func:`bayescal.recording.read_recording`, then checks the round trip is exact.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from bayescal.io.arrayfile import read_array
from bayescal.io.recording import read_recording, write_recording
from bayescal.simulate import simulate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main():
    """Run the benchmark and print its numbers."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="epochs (default 100000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3, help="parse this many times (best is shown)")
    args = ap.parse_args()
    array = read_array(os.path.join(ROOT, "data", "cross4-demo.toml"))
    rec = simulate(array, n=args.n, seed=args.seed, drift_nT=5.0).recording
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.csv")
        writes = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            write_recording(rec, path)
            writes.append(time.perf_counter() - t0)
        size = os.path.getsize(path)
        parses = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            back = read_recording(path, sensors=array.names)
            parses.append(time.perf_counter() - t0)
    exact = (np.array_equal(back.t, rec.t) and np.array_equal(back.f_ref, rec.f_ref)
             and all(np.array_equal(back.fields[s], rec.fields[s]) for s in array.names))
    cols = 1 + 3 * len(array.names) + 1
    print(f"recording: {len(array.names)} sensors x {args.n} epochs ({cols} columns), "
          f"{size / 1e6:.1f} MB")
    print(f"write: best {min(writes):.3f} s of {args.repeat} "
          f"({', '.join(f'{w:.3f}' for w in writes)})")
    print(f"parse: best {min(parses):.3f} s of {args.repeat} "
          f"({', '.join(f'{p:.3f}' for p in parses)})")
    print(f"round trip exact: {exact}")
    return 0 if exact else 1


if __name__ == "__main__":
    raise SystemExit(main())
