"""Kill ``bayescal calibrate`` at many moments and check the folder every time (issue 13).

The folder starts with a complete Bayesian run (calibration.json, posterior.nc,
report.pdf). A ``--method ls`` run with report (which replaces that set by
calibration.json and report.pdf and must remove the now stale posterior.nc)
is started into a copy of it and sent SIGINT, SIGTERM or SIGKILL (in turn)
after t seconds, for t every ``--every`` seconds over the length of a run.
After each, :func:`bayescal.io.runid.verify_folder` (what every reader does:
complete an interrupted commit, then check that every file carries the run
id of the manifest, that no stale or temporary file is left) must find the old
complete set or the new complete set.

Usage::

    python scripts/interrupt_study.py                  # every 100 ms over a run
    python scripts/interrupt_study.py --points 6       # the quick version the tests run

Prints one line per kill and a last line ``summary: {json}``; exit status 0
when every folder held one complete, consistent set.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIGNALS = {"INT": signal.SIGINT, "TERM": signal.SIGTERM, "KILL": signal.SIGKILL}


def _bayescal(*argv, cwd):
    return [sys.executable, "-m", "bayescal", *map(str, argv)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--every", type=float, default=0.1, help="seconds between kill moments")
    ap.add_argument("--points", type=int, help="instead: this many moments spread over a run")
    ap.add_argument("--signals", default="INT,TERM,KILL", help="signals used in turn")
    ap.add_argument("--n", type=int, default=400, help="epochs of the recording")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from bayescal.io.outdir import STAGING
    from bayescal.io.runid import verify_folder

    work = Path(tempfile.mkdtemp(prefix="bayescal-interrupt-"))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))

    def run(*argv):
        return subprocess.run(_bayescal(*argv, cwd=work), cwd=work, env=env,
                              capture_output=True, text=True)

    try:
        shutil.copy(ROOT / "data" / "cross4-demo.toml", work / "a.toml")
        run("simulate", "--array", "a.toml", "--n", a.n, "--seed", "1", "-o", "rec.csv")
        p = run("calibrate", "rec.csv", "--array", "a.toml", "-o", "base", "--max-seconds", "5")
        if p.returncode not in (0, 3):
            sys.exit(f"the first run failed: {p.stderr}")
        old_id, probs = verify_folder(work / "base")
        assert not probs and old_id, probs
        t0 = time.perf_counter()
        job = ("calibrate", "rec.csv", "--array", "a.toml", "--method", "ls")
        p = run(*job, "-o", "timing")
        length = time.perf_counter() - t0
        if p.returncode != 0:
            sys.exit(f"the ls run failed: {p.stderr}")
        if a.points:
            moments = [length * 1.1 * (k + 0.5) / a.points for k in range(a.points)]
        else:
            moments = [a.every * k for k in range(1, int(length * 1.1 / a.every) + 1)]
        sigs = [SIGNALS[s.strip().upper()] for s in a.signals.split(",")]
        print(f"one ls run with report takes {length:.2f} s; {len(moments)} kills, old run "
              f"{old_id}", flush=True)
        rows, bad = [], 0
        for k, t in enumerate(moments):
            sig = sigs[k % len(sigs)]
            d = work / f"k{k:04d}"
            shutil.copytree(work / "base", d)
            proc = subprocess.Popen(_bayescal(*job, "-o", d.name, cwd=work), cwd=work, env=env,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            time.sleep(t)
            if proc.poll() is None:
                proc.send_signal(sig)
            _, err = proc.communicate()
            leftover = (d / STAGING).exists()
            rid, probs = verify_folder(d)
            state = "old" if rid == old_id else "new"
            if sig != signal.SIGKILL and leftover:
                probs.append("staging folder left after a catchable signal")
            if state == "old" and proc.returncode == 0:
                probs.append("exit 0 but the old set is there")
            if (state == "new") != (not (d / "posterior.nc").exists()):
                probs.append("posterior.nc does not match the run")
            lines = [ln for ln in err.strip().splitlines() if ln.strip()]
            if proc.returncode in (130, 143) and (len(lines) != 1 or "Traceback" in err):
                probs.append(f"not one line on stderr: {lines[:3]}")
            bad += bool(probs)
            rows.append({"t": round(t, 3), "signal": signal.Signals(sig).name,
                         "exit": proc.returncode, "state": state, "problems": probs})
            print(f"t={t:6.2f} s {signal.Signals(sig).name:<7} exit {proc.returncode:>4}  "
                  f"{state}  {'; '.join(probs) if probs else 'consistent'}", flush=True)
            shutil.rmtree(d, ignore_errors=True)
        summary = {"kills": len(rows), "run_seconds": round(length, 2), "inconsistent": bad,
                   "old": sum(r["state"] == "old" for r in rows),
                   "new": sum(r["state"] == "new" for r in rows),
                   "exits": sorted({r["exit"] for r in rows})}
        print("summary: " + json.dumps(summary), flush=True)
        return 1 if bad else 0
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
