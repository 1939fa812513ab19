"""``bayescal batch``: every build calibrated, reported, accepted; failures reported; resumable."""

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from bayescal.cli import main
from bayescal.fleet.archive import open_archive
from bayescal.fleet.simulated import write_builds


def run(*argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main([str(a) for a in argv])
    return rc, err.getvalue()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet")
    builds = root / "builds"
    write_builds(str(builds), 6, seed=3, noisy=(2, 1, 6.0))
    with open(builds / "build06" / "recording.csv", "a", encoding="utf-8") as fh:
        fh.write("1e9,garbage\n")
    return root, builds


def test_batch_reports_the_failure_finishes_the_rest_and_flags_the_outlier(fleet):
    root, builds = fleet
    out = root / "out"
    rc, err = run("batch", builds, "-o", out, "--method", "ls", "--no-report", "--workers", 0)
    assert rc == 1, err
    assert "build build06: FAILED:" in err and "recording.csv" in err
    for k in range(1, 6):
        b = out / f"build{k:02d}"
        assert (b / "calibration.json").exists() and (b / "certificate.pdf").exists()
        assert json.loads((b / "batch.json").read_text())["status"] == "ok"
    assert not (out / "build06" / "batch.json").exists()
    md = (out / "fleet.md").read_text()
    assert "| build06 | FAILED |" in md and "| build03 | FAIL |" in md   # 6 nT > 3 nT spec
    flagged = {ln.split(",")[0].split()[-1] + ":" + ln.split(",")[1].split()[0]
               for ln in err.splitlines() if ln.startswith("outlier:")}
    assert "build03:noise:s2" in flagged
    assert not [f for f in flagged if f.startswith("build03") is False and "noise" in f]
    assert (out / "fleet.pdf").read_bytes()[:4] == b"%PDF"
    arch = open_archive(str(out / "archive.sqlite"), create=False)
    try:
        rows = arch.builds()
        assert sorted(r["build"] for r in rows) == [f"build{k:02d}" for k in range(1, 6)]
        serials = {r["serial"] for r in arch.rows(build="build02")}
        assert serials == {f"B02-S{j}" for j in range(1, 5)}
    finally:
        arch.close()


def test_dask_local_cluster_gives_the_same_builds(fleet, tmp_path):
    pytest.importorskip("dask.distributed")
    root, builds = fleet
    out = tmp_path / "dask"
    rc, err = run("batch", builds, "-o", out, "--method", "ls", "--no-report", "--workers", 2,
                  "--quiet")
    assert rc == 1, err
    ref = root / "out"
    for k in range(1, 6):
        a = json.loads((out / f"build{k:02d}" / "calibration.json").read_text())
        b = json.loads((ref / f"build{k:02d}" / "calibration.json").read_text())
        assert a["sensors"] == b["sensors"]


def test_killed_batch_restarted_does_not_redo_finished_builds(tmp_path):
    builds = tmp_path / "builds"
    write_builds(str(builds), 5, seed=11, epochs=1200)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "bayescal", "batch", str(builds), "-o", str(out),
           "--method", "ls", "--workers", "0"]         # with reports: slow enough to kill
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    t0 = time.time()
    try:
        while time.time() - t0 < 240:
            done = [p for p in out.glob("build*/batch.json")]
            if len(done) >= 2 or proc.poll() is not None:
                break
            time.sleep(0.2)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    finished = sorted(p.parent.name for p in out.glob("build*/batch.json"))
    assert 2 <= len(finished) < 5, finished
    stamps = {n: {f.name: f.stat().st_mtime_ns for f in (out / n).iterdir()} for n in finished}
    rc, err = run("batch", builds, "-o", out, "--method", "ls", "--workers", 0)
    assert rc == 0, err
    for n in finished:
        assert f"build {n}: up to date, not redone" in err
        assert {f.name: f.stat().st_mtime_ns for f in (out / n).iterdir()} == stamps[n]
    assert len(list(out.glob("build*/batch.json"))) == 5
    assert "5 builds: 5 calibrated" in err
    arch = open_archive(str(out / "archive.sqlite"), create=False)
    try:
        assert len(arch.builds()) == 5          # the killed run's builds are not archived twice
    finally:
        arch.close()
    # an input edited after its outputs makes that build stale: it is redone
    rec = builds / finished[0] / "recording.csv"
    os.utime(rec, None)
    rc, err = run("batch", builds, "-o", out, "--method", "ls", "--workers", 0, "--quiet")
    assert f"build {finished[0]}: up to date" not in err and "(4 already done)" in err


def test_bad_builds_dir(tmp_path):
    rc, err = run("batch", tmp_path / "nope", "-o", tmp_path / "o")
    assert rc == 2 and "no such folder" in err
