"""Time the calibration report (write_report) of a 4-sensor calibration, bayes and ls.

Usage: ``.venv/bin/python scripts/bench_report.py [--epochs 3000 10000] [--repeat 3]``

For each number of epochs, simulates ``data/cross4-demo.toml`` (full sphere,
1 nT noise), calibrates it with ``--method bayes`` (sampler seed 0) and with
``--method ls``, then writes the report of each ``--repeat`` times into a
temporary folder and prints a table: the calibration time, the best and the
median report time and the page count. The issue's goal is <= 10 s per report.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
import warnings

import matplotlib

matplotlib.use("Agg")

import pypdf

from bayescal.io.arrayfile import read_array
from bayescal.pipeline import calibrate
from bayescal.report.calibration import write_report
from bayescal.simulate import simulate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GOAL_S = 10.0


def main():
    """Run the benchmark and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, nargs="+", default=[3000, 10000])
    ap.add_argument("--repeat", type=int, default=3, help="reports per case (best and median)")
    ap.add_argument("--seed", type=int, default=1, help="simulation seed")
    args = ap.parse_args()
    array = read_array(os.path.join(ROOT, "data", "cross4-demo.toml"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for n in args.epochs:
            rec = simulate(array, n=n, seed=args.seed).recording
            for method in ("bayes", "ls"):
                t0 = time.perf_counter()
                cal, post = calibrate(rec, array, method=method, seed=0)
                cal_s = time.perf_counter() - t0
                times = []
                path = os.path.join(tmp, f"{method}-{n}.pdf")
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    write_report(path, cal, post, rec, array)
                    times.append(time.perf_counter() - t0)
                pages = len(pypdf.PdfReader(path).pages)
                draws = cal.diagnostics.get("draws", "-") if method == "bayes" else "-"
                rows.append((n, method, draws, cal_s, min(times), statistics.median(times), pages,
                             os.path.getsize(path) / 1e6))
                print(f"  {method} {n}: report {min(times):.2f} s", flush=True)
    print(f"\nwrite_report, 4 sensors (cross4-demo), best / median of {args.repeat}, "
          f"{os.cpu_count()} CPUs")
    head = (f"{'epochs':>7} {'method':>6} {'draws':>6} {'calibrate s':>12} {'report s':>9} "
            f"{'median s':>9} {'pages':>6} {'MB':>6}  goal <= {GOAL_S:g} s")
    print(head)
    print("-" * len(head))
    for n, m, d, c, best, med, pages, mb in rows:
        print(f"{n:>7} {m:>6} {d!s:>6} {c:>12.2f} {best:>9.2f} {med:>9.2f} {pages:>6} "
              f"{mb:>6.2f}  {'ok' if med <= GOAL_S else 'OVER'}")


if __name__ == "__main__":
    main()
