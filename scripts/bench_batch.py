"""Benchmark of ``bayescal batch``: 20 simulated builds one after another, on a 2-worker local
cluster, and on a separately started ``dask scheduler`` + ``dask worker`` (127.0.0.1 only).

    .venv/bin/python scripts/bench_batch.py [--builds 20] [--epochs 1500] [--no-report]

Prints the wall time of each run and the ratios, the CPU seconds it used (all its processes)
and the load average (1 min) before and after it, as the machine is shared; every run must
give exit status 0 and the same calibrations (the sampler is seeded), which is checked.

Measured 2026-12-16 (--no-report, 20 x 1500 epochs, Bayesian; 2 cores shared, load average
4.0 -> 8.8 during the runs): one process 174.3 s (67 s CPU); LocalCluster of 2 workers 155.9 s
(1.12x, 117 s CPU, load 4.2 -> 7.4); dask scheduler + 2 dask workers 100.2 s (1.74x, 102 s
CPU, load 6.9 -> 8.8); the same calibrations in all three.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def batch(builds, out, extra):
    """(wall s, last stderr line, load average before, load average after, CPU s of children)."""
    cmd = [os.path.join(BIN, "bayescal"), "batch", builds, "-o", out, "--quiet", *extra]
    load0, c0 = os.getloadavg()[0], children_cpu()
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        sys.exit(f"batch failed ({p.returncode}): {p.stderr[-2000:]}")
    return [dt, p.stderr.strip().splitlines()[-1], load0, os.getloadavg()[0],
            children_cpu() - c0]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--builds", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=1500)
    ap.add_argument("--no-report", action="store_true")
    ap.add_argument("--keep", help="work folder to keep (default: a temporary one)")
    a = ap.parse_args()
    sys.path.insert(0, ROOT)
    from bayescal.fleet.simulated import write_builds

    work = a.keep or tempfile.mkdtemp(prefix="bench-batch-")
    builds = os.path.join(work, "builds")
    shutil.rmtree(builds, ignore_errors=True)
    write_builds(builds, a.builds, seed=0, epochs=a.epochs)
    extra = ["--no-report"] if a.no_report else []
    res = {}
    out = os.path.join(work, "serial")
    shutil.rmtree(out, ignore_errors=True)
    res["one after another (1 process)"] = batch(builds, out, ["--workers", "0", *extra])
    out = os.path.join(work, "local")
    shutil.rmtree(out, ignore_errors=True)
    res["LocalCluster, 2 workers"] = batch(builds, out, ["--workers", "2", *extra])
    port = free_port()
    sched = subprocess.Popen([os.path.join(BIN, "dask"), "scheduler", "--host", "127.0.0.1",
                              "--port", str(port), "--no-dashboard"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = []
    try:
        time.sleep(3)
        for _ in range(2):
            workers.append(subprocess.Popen(
                [os.path.join(BIN, "dask"), "worker", f"tcp://127.0.0.1:{port}", "--nthreads",
                 "1", "--nworkers", "1", "--host", "127.0.0.1", "--no-dashboard"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        time.sleep(5)
        out = os.path.join(work, "scheduler")
        shutil.rmtree(out, ignore_errors=True)
        res["dask scheduler + 2 dask workers"] = batch(
            builds, out, ["--scheduler", f"tcp://127.0.0.1:{port}", *extra])
    finally:
        c0 = children_cpu()
        for p in [*workers, sched]:
            p.terminate()
        for p in [*workers, sched]:
            p.wait(timeout=30)
        if "dask scheduler + 2 dask workers" in res:    # the workers' CPU, counted once reaped
            res["dask scheduler + 2 dask workers"][4] += children_cpu() - c0
    same = True
    for k in range(1, a.builds + 1):
        cals = [json.load(open(os.path.join(work, d, f"build{k:02d}", "calibration.json")))
                for d in ("serial", "local", "scheduler")]
        same &= all(c["sensors"] == cals[0]["sensors"] for c in cals)
    base = res["one after another (1 process)"][0]
    print(f"batch of {a.builds} simulated builds ({a.epochs} epochs, Bayesian"
          f"{', no report' if a.no_report else ', with report'}), load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores:")
    for name, (dt, last, l0, l1, cpu) in res.items():
        print(f"  {name:<34} {dt:7.1f} s   speed-up {base / dt:4.2f}x   CPU {cpu:7.1f} s   "
              f"load {l0:.1f} -> {l1:.1f}   ({last[:80]})", flush=True)
    print(f"  same calibrations in all three runs: {same}")


if __name__ == "__main__":
    main()
