"""One array recalibrated three times, sensor SN-3's x offset drifting 5 nT per calibration:
``bayescal batch`` (Bayesian) then ``bayescal history`` for every serial.

    .venv/bin/python scripts/demo_history.py [--drift-nT 5] [--work DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)
sys.path.insert(0, ROOT)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--drift-nT", type=float, default=5.0)
    ap.add_argument("--work", default=None)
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


if __name__ == "__main__":
    main()
