"""The attacks of issue 13, each run as a careless or hostile user would, with the outcome.

Usage::

    python scripts/attacks.py [--python PY] [--out reports/attacks.md]

Every attack runs ``bayescal`` in a fresh folder under a temporary directory
and records the exit code, the first line of stderr and whether the user's
data survived (``kept``/``LOST``), as one Markdown table row. Run it on two
checkouts (``--python`` of each venv, or ``PYTHONPATH``) for a before/after table.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARRAY = ROOT / "data" / "cross4-demo.toml"
SPEC = ROOT / "data" / "acceptance-spec.toml"


class Runner:
    """Runs ``python -m bayescal`` in a work folder."""

    def __init__(self, python, work):
        self.python, self.work = python, Path(work)

    def __call__(self, *argv, timeout=300, env=None):
        e = dict(os.environ, **(env or {}))
        p = subprocess.run([self.python, "-m", "bayescal", *map(str, argv)], cwd=self.work,
                           capture_output=True, text=True, timeout=timeout, env=e)
        return p.returncode, p.stderr, p.stdout

    def popen(self, *argv):
        return subprocess.Popen([self.python, "-m", "bayescal", *map(str, argv)], cwd=self.work,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def digest(p):
    p = Path(p)
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None


def first(err):
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    if not lines:
        return ""
    if any(ln.startswith("Traceback") for ln in lines):
        return f"TRACEBACK ({len(lines)} lines): {lines[-1][:90]}"
    errs = [ln for ln in lines if "error" in ln or "refus" in ln]
    pick = errs[0] if errs else lines[-1]
    return pick[:150] + (f" (+{len(lines) - 1} lines)" if len(lines) > 1 else "")


def setup(r):
    """A small recording, an ls and a bayes calibration."""
    w = r.work
    shutil.copy(ARRAY, w / "a.toml")
    shutil.copy(SPEC, w / "spec.toml")
    r("simulate", "--array", "a.toml", "--n", "400", "--seed", "1", "-o", "rec.csv",
      "--truth", "truth.json")
    r("calibrate", "rec.csv", "--array", "a.toml", "-o", "cal", "--seed", "0", "--no-report")
    r("calibrate", "rec.csv", "--array", "a.toml", "-o", "ls", "--method", "ls", "--no-report")


def rec_lines(path):
    return Path(path).read_text().splitlines()


def write_scaled(src, dst, factor, cols=None, fref=False):
    """A copy of a recording with sensor (or F_ref) columns multiplied by ``factor``."""
    lines = rec_lines(src)
    out, header = [], None
    for ln in lines:
        if ln.startswith("#"):
            out.append(ln)
            continue
        if header is None:
            header = ln.split(",")
            if fref and "F_ref" not in header:
                header.append("F_ref")
                out.append(",".join(header))
                continue
            out.append(ln)
            continue
        cells = ln.split(",")
        if fref:
            if len(cells) < len(header):
                cells.append(repr(54000.0 * factor))
            else:
                cells[header.index("F_ref")] = repr(float(cells[header.index("F_ref")]) * factor)
        else:
            for j, c in enumerate(header):
                if c.startswith("s") and c[-2:] in ("_x", "_y", "_z"):
                    cells[j] = repr(float(cells[j]) * factor)
        out.append(",".join(cells))
    Path(dst).write_text("\n".join(out) + "\n")


def attacks(base):
    rows = []
    state = {"k": 0}

    def fresh():
        """A fresh copy of the set-up folder for the next attack."""
        state["k"] += 1
        dst = base.work.parent / f"attack{state['k']:02d}"
        shutil.copytree(base.work, dst, symlinks=True)
        return Runner(base.python, dst), dst

    def row(name, rc, err, kept=None):
        k = "" if kept is None else ("kept" if kept else "LOST")
        rows.append((name, rc, first(err), k))
        print(f"{name}: {rc} {first(err)} {k}", file=sys.stderr, flush=True)

    # ---- data loss: -o onto an input
    r, w = fresh()
    h = digest(w / "cal" / "calibration.json")
    rc, err, _ = r("apply", "cal/calibration.json", "rec.csv", "-o", "cal/calibration.json")
    row("apply -o cal/calibration.json", rc, err, digest(w / "cal/calibration.json") == h)
    for target in ("cal/calibration.json", "cal/posterior.nc", "spec.toml"):
        r, w = fresh()
        h = digest(w / target)
        rc, err, _ = r("accept", "cal", "--spec", "spec.toml", "-o", target)
        row(f"accept -o {target}", rc, err, digest(w / target) == h)
    r, w = fresh()
    h = digest(w / "cal/calibration.json")
    rc, err, _ = r("compare", "cal", "ls", "-o", "cal/calibration.json")
    row("compare -o cal/calibration.json", rc, err, digest(w / "cal/calibration.json") == h)
    r, w = fresh()
    h = digest(w / "a.toml")
    rc, err, _ = r("simulate", "--array", "a.toml", "--n", "50", "-o", "a.toml")
    row("simulate -o a.toml --array a.toml", rc, err, digest(w / "a.toml") == h)
    r, w = fresh()
    h = digest(w / "a.toml")
    os.link(w / "a.toml", w / "hard.toml")
    rc, err, _ = r("simulate", "--array", "a.toml", "--n", "50", "-o", "hard.toml")
    row("simulate -o HARDLINK-of-array", rc, err, digest(w / "a.toml") == h)
    r, w = fresh()
    rc, err, _ = r("simulate", "--array", "a.toml", "--n", "50", "-o", "x.csv", "--truth", "x.csv")
    body = (w / "x.csv").read_text() if (w / "x.csv").exists() else ""
    row("simulate -o X --truth X", rc, err, body.startswith("# bayescal-recording") or rc == 2)
    r, w = fresh()
    h = digest(w / "a.toml")
    rc, err, _ = r("acquire", "--port", "loop://", "--array", "a.toml", "--force", "-o", "a.toml",
                   "--timeout", "1")
    row("acquire --force -o ARRAY --array ARRAY", rc, err, digest(w / "a.toml") == h)
    r, w = fresh()
    rc, err, _ = r("convert", "rec.csv", "-o", "cv.csv", "--array-out", "rec.csv")
    row("convert --array-out IN", rc, err, None)

    # ---- stale posterior: ls into a bayes folder
    r, w = fresh()
    shutil.copytree(w / "cal", w / "mix")
    r("calibrate", "rec.csv", "--array", "a.toml", "-o", "mix", "--method", "ls", "--no-report")
    rc, err, _ = r("apply", "mix/calibration.json", "rec.csv", "-o", "mix-ap.csv")
    row("ls over bayes folder, then apply", rc, err, None)
    rc, err, _ = r("accept", "mix", "--spec", "spec.toml", "-o", "mix-cert.pdf")
    row("ls over bayes folder, then accept", rc, err, None)
    # a new JSON with an old posterior (interrupt just after the JSON)
    shutil.copytree(w / "cal", w / "mix2")
    r("calibrate", "rec.csv", "--array", "a.toml", "-o", "mix3", "--seed", "5", "--no-report")
    shutil.copy(w / "mix3/calibration.json", w / "mix2/calibration.json")
    rc, err, _ = r("apply", "mix2/calibration.json", "rec.csv", "-o", "mix2-ap.csv")
    row("new calibration.json + old posterior.nc, apply", rc, err, None)
    rc, err, _ = r("compare", "mix2", "cal", "-o", "cmp.pdf")
    row("new calibration.json + old posterior.nc, compare", rc, err, None)
    # missing posterior
    shutil.copytree(w / "cal", w / "nopost")
    (w / "nopost/posterior.nc").unlink()
    rc, err, _ = r("apply", "nopost/calibration.json", "rec.csv", "-o", "np.csv")
    row("bayes calibration without posterior.nc, apply", rc, err, None)
    rc, err, _ = r("accept", "nopost", "--spec", "spec.toml", "-o", "np.pdf")
    row("bayes calibration without posterior.nc, accept", rc, err, None)

    # ---- two writers
    p1 = r.popen("calibrate", "rec.csv", "--array", "a.toml", "-o", "two", "--seed", "1")
    time.sleep(4.0)  # the first has taken the folder's lock by then
    rc2, err2, _ = r("calibrate", "rec.csv", "--array", "a.toml", "-o", "two", "--seed", "2")
    _, _e1 = p1.communicate()
    row(f"two calibrate into one folder (first: {p1.returncode})", rc2, err2, None)

    # ---- silent wrong results
    lines = rec_lines(w / "rec.csv")
    head = [ln for ln in lines if ln.startswith("#")]
    hdr = next(ln for ln in lines if not ln.startswith("#"))
    data = [ln for ln in lines if not ln.startswith("#")][1:]
    fixed = data[0].split(",")
    import random

    rng = random.Random(0)
    un = []
    for i in range(300):
        c = [f"{0.1 * i:.1f}"] + [repr(float(v) + rng.gauss(0, 1)) for v in fixed[1:]]
        un.append(",".join(c))
    (w / "unrot.csv").write_text("\n".join([*head, hdr, *un]) + "\n")
    rc, err, _ = r("calibrate", "unrot.csv", "--array", "a.toml", "-o", "unrot", "--method", "ls",
                   "--no-report")
    row("unrotated recording (ls)", rc, err, None)
    write_scaled(w / "rec.csv", w / "uT.csv", 1e-3)
    rc, err, _ = r("calibrate", "uT.csv", "--array", "a.toml", "-o", "uT", "--method", "ls",
                   "--no-report")
    row("recording in uT (ls)", rc, err, None)
    write_scaled(w / "rec.csv", w / "fuT.csv", 1e-3, fref=True)
    rc, err, _ = r("calibrate", "fuT.csv", "--array", "a.toml", "-o", "fuT", "--method", "ls",
                   "--no-report")
    row("F_ref column in uT (ls)", rc, err, None)
    write_scaled(w / "rec.csv", w / "big.csv", 1e26)
    rc, err, _ = r("calibrate", "big.csv", "--array", "a.toml", "-o", "big", "--method", "ls",
                   "--no-report")
    row("values x1e26 (ls)", rc, err, None)
    rc, err, _ = r("calibrate", "big.csv", "--array", "a.toml", "-o", "bigb", "--no-report",
                   "--max-seconds", "20")
    row("values x1e26 (bayes)", rc, err, None)
    txt = (w / "a.toml").read_text().replace("position_m = [0.0, 0.1, 0.0]",
                                             "position_m = [0.1, 0.0, 0.0]")
    (w / "same.toml").write_text(txt)
    rc, err, _ = r("simulate", "--array", "same.toml", "--n", "50", "-o", "same.csv")
    row("coincident sensor positions (array file)", rc, err, None)
    import json

    doc = json.loads((w / "ls/calibration.json").read_text())
    first_s = next(iter(doc["sensors"]))
    doc["sensors"][first_s]["matrix"]["mean"] = [[0.0] * 3] * 3
    (w / "zero").mkdir()
    (w / "zero/calibration.json").write_text(json.dumps(doc))
    rc, err, _ = r("apply", "zero/calibration.json", "rec.csv", "-o", "z.csv")
    row("zero matrix in calibration.json, apply", rc, err, None)
    doc["sensors"][first_s]["matrix"]["mean"] = [[1.0, 0, 0], [2.0, 0, 0], [0, 0, 1.0]]
    (w / "zero/calibration.json").write_text(json.dumps(doc))
    rc, err, _ = r("apply", "zero/calibration.json", "rec.csv", "-o", "z.csv")
    row("singular matrix in calibration.json, apply", rc, err, None)
    doc = json.loads((w / "ls/calibration.json").read_text())
    doc["format"] = "bayescal-calibration/2"
    (w / "v2").mkdir()
    (w / "v2/calibration.json").write_text(json.dumps(doc))
    rc, err, _ = r("apply", "v2/calibration.json", "rec.csv", "-o", "v2.csv")
    row("calibration format version 2", rc, err, None)
    (w / "v2.csv").write_text((w / "rec.csv").read_text().replace("bayescal-recording: 1",
                                                                  "bayescal-recording: 2"))
    rc, err, _ = r("calibrate", "v2.csv", "--array", "a.toml", "-o", "v2o", "--method", "ls",
                   "--no-report")
    row("recording format version 2", rc, err, None)

    # ---- tracebacks, exit 70
    for delay in (0.03, 0.1, 0.15, 0.3):
        p = r.popen("calibrate", "rec.csv", "--array", "a.toml", "-o", "ci")
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, e = p.communicate()
        row(f"Ctrl-C {int(delay * 1000)} ms after start", p.returncode, e, None)
    p = r.popen("calibrate", "rec.csv", "--array", "a.toml", "-o", "ct")
    time.sleep(0.15)
    p.send_signal(signal.SIGTERM)
    _, e = p.communicate()
    row("SIGTERM 150 ms after start", p.returncode, e, None)
    # an unwritable path (a folder under a file: root ignores permission bits)
    rc, err, _ = r("calibrate", "rec.csv", "--array", "a.toml", "-o", "a.toml/out", "--method",
                   "ls")
    row("calibrate -o unwritable folder", rc, err, None)
    rc, err, _ = r("demo", "-o", "a.toml/demo", "--n", "300")
    row("demo -o unwritable folder", rc, err, None)
    rc, err, _ = r("simulate", "--array", "a.toml", "--n", "100000000000", "-o", "huge.csv")
    row("simulate --n 1e11", rc, err, None)

    # ---- unclear messages
    bad = lines[:]
    k = len(head) + 5
    c = bad[k].split(",")
    c[2] = "nan"
    bad[k] = ",".join(c)
    c = bad[k + 7].split(",")
    c[3] = "abc"
    bad[k + 7] = ",".join(c)
    (w / "bad.csv").write_text("\n".join(bad) + "\n")
    rc, err, _ = r("calibrate", "bad.csv", "--array", "a.toml", "-o", "sb", "--method", "ls",
                   "--skip-bad", "--no-report")
    skip = [ln for ln in err.splitlines() if "skip" in ln]
    rows.append(("calibrate --skip-bad", rc, (skip[0] if skip else first(err))[:150], ""))
    one = lines[:]
    c = one[k].split(",")
    c[4] = "1e30"
    one[k] = ",".join(c)
    (w / "e30.csv").write_text("\n".join(one) + "\n")
    rc, err, _ = r("calibrate", "e30.csv", "--array", "a.toml", "-o", "e30", "--method", "ls",
                   "--no-report")
    row("one 1e30 cell", rc, err, None)
    same = head + [hdr] + [f"{0.1 * i:.1f}," + ",".join(fixed[1:]) for i in range(50)]
    (w / "same.csv").write_text("\n".join(same) + "\n")
    rc, err, _ = r("calibrate", "same.csv", "--array", "a.toml", "-o", "sm", "--method", "ls",
                   "--no-report")
    row("identical rows", rc, err, None)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--out", help="Markdown table to write")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    a = ap.parse_args(argv)
    work = tempfile.mkdtemp(prefix="bayescal-attacks-")
    r = Runner(a.python, work)
    try:
        (Path(work) / "base").mkdir()
        r = Runner(a.python, Path(work) / "base")
        setup(r)
        rows = attacks(r)
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)
    text = "| attack | exit | message (first error line) | data |\n|---|---|---|---|\n"
    text += "".join(f"| {n} | {rc} | {m.replace('|', '/')} | {k} |\n" for n, rc, m, k in rows)
    if a.out:
        Path(a.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
