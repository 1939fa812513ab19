"""Time parsing and the least-squares calibration of a 4-sensor recording.

Usage: ``.venv/bin/python scripts/bench_core.py [--n 10000 100000] [--repeat 3] [--seed K]``

For each size, simulates ``data/cross4-demo.toml`` turned through the full
sphere (1 nT noise), writes it to a temporary CSV and times, best of
``--repeat``:

- ``read_recording``: parsing the CSV;
- ``calibrate_ls``: the seed paper's two stages on the readings in memory;
- ``calibrate(method="ls")``: the same plus coverage diagnostics and residuals
  (what ``bayescal calibrate --method ls`` runs between reading and writing).

It also prints the accuracy against the simulator's truth, so a fast but
wrong result does not go unnoticed.

The (N, 3) x (3, 3) products of the ellipsoid fit go through BLAS; on a small,
busy machine a multi-threaded BLAS can make them several times slower than one
thread (compare ``OPENBLAS_NUM_THREADS=1``). The header says what was set.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

from bayescal.calib.twostage import calibrate_ls
from bayescal.io.arrayfile import read_array
from bayescal.io.recording import read_recording, write_recording
from bayescal.pipeline import calibrate, field_for
from bayescal.simulate import simulate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _best(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def bench(array, n, repeat, seed):
    """Timings (s) and accuracy for one recording size."""
    sim = simulate(array, n=n, noise_nT=1.0, attitudes="sphere", seed=seed)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.csv")
        write_recording(sim.recording, path)
        size = os.path.getsize(path)
        t_parse, rec = _best(lambda: read_recording(path, sensors=array.names), repeat)
    x = rec.stacked(array.names)
    F, _ = field_for(rec, array)
    t_ls, ls = _best(lambda: calibrate_ls(x, F, array.ref_index, array.names), repeat)
    t_cal, (cal, _) = _best(lambda: calibrate(rec, array, method="ls"), repeat)
    return {
        "n": n, "mb": size / 1e6, "parse": t_parse, "calibrate_ls": t_ls, "calibrate": t_cal,
        "off_err": float(np.abs(cal.offsets - sim.truth.offsets).max()),
        "mat_err": float(np.abs(ls.matrices - sim.truth.matrices).max()),
    }


def main(argv=None):
    """Run the benchmark and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[10_000, 100_000],
                    help="epochs (default 10000 100000)")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs (default 3)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    array = read_array(os.path.join(ROOT, "data", "cross4-demo.toml"))
    rows = [bench(array, n, args.repeat, args.seed) for n in args.n]
    print(f"{len(array.names)} sensors ({array.name}), full sphere, 1 nT noise; "
          f"best of {args.repeat}; numpy {np.__version__}, Python {sys.version.split()[0]}; "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, "
          f"{os.cpu_count()} CPUs")
    head = (f"{'epochs':>8} {'CSV MB':>7} {'read_recording s':>17} {'calibrate_ls s':>15} "
            f"{'calibrate(ls) s':>16} {'us/epoch':>9} {'offset err nT':>14} {'matrix err':>11}")
    print(head)
    print("-" * len(head))
    for r in rows:
        per = 1e6 * (r["parse"] + r["calibrate"]) / r["n"]
        print(f"{r['n']:>8} {r['mb']:>7.1f} {r['parse']:>17.3f} {r['calibrate_ls']:>15.3f} "
              f"{r['calibrate']:>16.3f} {per:>9.1f} {r['off_err']:>14.3f} {r['mat_err']:>11.2e}")
    print("us/epoch: parse + calibrate(method='ls'), per epoch")
    return 0


if __name__ == "__main__":
    sys.exit(main())
