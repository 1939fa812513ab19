"""One array recalibrated three times, sensor SN-3's x offset drifting 5 nT per calibration:
``bayescal batch`` (Bayesian) then ``bayescal history`` for every serial; and a killed batch:
6 Bayesian builds, the batch SIGKILLed after 2 are done, restarted.

    .venv/bin/python scripts/demo_history.py [--drift-nT 5] [--work DIR] [--no-kill]

The restart must finish every build, redo none of the finished ones (their files keep their
time stamps) and add no duplicate rows to the archive: each is checked and printed.
"""

from __future__ import annotations

import argparse
import glob
import os
import signal
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)
sys.path.insert(0, ROOT)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--drift-nT", type=float, default=5.0)
    ap.add_argument("--work", default=None)
    ap.add_argument("--no-kill", action="store_true", help="skip the killed-batch part")
    a = ap.parse_args()
    from bayescal.fleet.simulated import write_builds
    from bayescal.simulate import draw_errors

    work = a.work or tempfile.mkdtemp(prefix="demo-history-")
    errors = draw_errors(4, 0, "fluxgate", noise_nT=1.0, rng=77)
    write_builds(os.path.join(work, "builds"), 3, seed=5, spec=False,
                 serials=[["SN-1", "SN-2", "SN-3", "SN-4"]] * 3, errors=errors,
                 bias_drift=(2, [a.drift_nT, 0.0, 0.0]))
    db = os.path.join(work, "archive.sqlite")
    subprocess.run([os.path.join(BIN, "bayescal"), "batch", os.path.join(work, "builds"), "-o",
                    os.path.join(work, "out"), "--workers", "0", "--no-report", "--archive", db,
                    "--quiet"], check=False)
    for sn in ("SN-1", "SN-2", "SN-3", "SN-4"):
        p = subprocess.run([os.path.join(BIN, "bayescal"), "history", db, "--serial", sn, "-o",
                            os.path.join(work, f"{sn}.png")], capture_output=True, text=True)
        lines = p.stdout.splitlines()
        keep = [ln for ln in lines if "DRIFT" in ln or "drift" in ln]
        print(f"{sn}: " + (keep[-1] if keep else "?"))
        for ln in lines:
            if "offset x" in ln or ("DRIFT" in ln and "P=" in ln):
                print("   " + ln.strip())
    print(f"plots: {work}/SN-*.png")
    if not a.no_kill:
        killed_batch(os.path.join(work, "killed"))


def stamps(folder):
    return {f: os.stat(f).st_mtime_ns for f in sorted(glob.glob(os.path.join(folder, "*")))}


def killed_batch(work, n=6, kill_after=2):
    """Start a Bayesian batch, SIGKILL it once ``kill_after`` builds are done, restart it."""
    from bayescal.fleet.archive import open_archive
    from bayescal.fleet.simulated import write_builds

    builds, out = os.path.join(work, "builds"), os.path.join(work, "out")
    write_builds(builds, n, seed=21, epochs=1500)
    cmd = [os.path.join(BIN, "bayescal"), "batch", builds, "-o", out, "--workers", "0",
           "--no-report", "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    while proc.poll() is None:
        if len(glob.glob(os.path.join(out, "build*", "batch.json"))) >= kill_after:
            os.killpg(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.2)
    proc.wait()
    killed_at = time.perf_counter() - t0
    done = sorted(os.path.basename(os.path.dirname(p))
                  for p in glob.glob(os.path.join(out, "build*", "batch.json")))
    before = {d: stamps(os.path.join(out, d)) for d in done}
    print(f"killed batch: SIGKILL after {killed_at:.0f} s with {len(done)} of {n} builds done "
          f"({', '.join(done)}), load average {os.getloadavg()[0]:.1f}")
    t0 = time.perf_counter()
    p = subprocess.run([c for c in cmd if c != "--quiet"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    redone = [d for d in done if stamps(os.path.join(out, d)) != before[d]]
    finished = len(glob.glob(os.path.join(out, "build*", "batch.json")))
    arch = open_archive(os.path.join(out, "archive.sqlite"), create=False)
    try:
        rows = arch.builds()
    finally:
        arch.close()
    names = [r["build"] for r in rows]
    print(f"  restart: exit {p.returncode} in {wall:.0f} s; {finished} of {n} builds finished; "
          f"finished before the kill and redone: {len(redone)} {redone or ''}; archive rows "
          f"{len(rows)} ({len(set(names))} builds, duplicates: {len(rows) - len(set(names))})")
    for ln in p.stderr.splitlines():
        if "up to date" in ln or "builds:" in ln:
            print("   " + ln.strip())


if __name__ == "__main__":
    main()
