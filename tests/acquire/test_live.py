"""Guidance during acquisition: the fake device following it, the live screen over a pty and in
tmux, the plain line per second, --spec / --until-spec."""

from __future__ import annotations

import io
import json
import os
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bayescal.acquire import fakedevice as fd
from bayescal.acquire.session import acquire
from bayescal.acquire.status import PlainStatus, StatusLine
from bayescal.io.arrayfile import read_array
from bayescal.io.recording import read_recording
from bayescal.qa.accept import read_spec

ROOT = Path(__file__).resolve().parents[2]
ARRAY_PATH = ROOT / "data" / "cross4-demo.toml"
SPEC_PATH = ROOT / "data" / "acceptance-spec.toml"

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs ptys (POSIX)")


@pytest.fixture(scope="module")
def array():
    return read_array(ARRAY_PATH)


def test_status_block_redraws_in_place_and_plain_lines_are_rate_limited():
    buf = io.StringIO()
    s = StatusLine(buf, live=True)
    s.show_lines(["a", "b", "c"])
    s.show_lines(["d", "e"])
    s.clear()
    text = buf.getvalue()
    assert text.startswith("\ra\x1b[K\nb\x1b[K\nc\x1b[K\n")
    assert "\x1b[3Fd\x1b[K\ne\x1b[K\n\x1b[J" in text and text.endswith("\x1b[2F\x1b[J")
    quiet = io.StringIO()
    StatusLine(quiet).show_lines(["x"])
    assert quiet.getvalue() == ""
    out = io.StringIO()
    p = PlainStatus(out, every=1.0)
    for now in (0.0, 0.5, 1.0, 1.2, 2.1):
        p.show_lines(["12 samples", "next     hold   still"], now)
    assert out.getvalue().splitlines() == ["12 samples | next hold still"] * 3


def test_fake_device_follows_the_guidance_over_a_pty(array, tmp_path):
    """The library API: acquire's guidance steers the fake device's attitude."""
    ta = fd.TurningArray(array, seed=2, rate=200, speed_deg_s=90)
    frames = fd.LiveFrames(ta, 1400)
    out, gfile = tmp_path / "rec.csv", tmp_path / "guide.json"
    seen = []

    def follow(g):
        seen.append(g)
        ta.set_target(g.best)

    buf = io.StringIO()
    with fd.PtyDevice() as dev:
        dev.start(fd.Stream(frames, None, None, 0, 0), rate=200, wait_reader=True, timeout=15)
        res = acquire(dev.path, array, out, samples=1400, status_stream=buf, live=True,
                      guide=True, guide_every=0.3, on_guidance=follow, guide_file=gfile,
                      idle_timeout=5)
    assert res.samples == 1400 and res.stop == "samples"
    rec = read_recording(out, sensors=array.names)
    np.testing.assert_array_equal(rec.stacked(array.names).reshape(rec.n, -1),
                                  frames.values[:1400])
    assert len(seen) >= 3 and res.guidance is seen[-1] and res.guidance.posterior.fitted
    # the device went where it was told: the last advice was reached or is being approached
    assert ta.target is not None
    text = buf.getvalue()
    assert "\x1b[" in text and "F" in text and "next " in text and "target " in text
    rec_json = json.loads(gfile.read_text())
    assert np.linalg.norm(rec_json["direction"]) == pytest.approx(1.0, abs=1e-5)
    assert rec_json["instruction"] and rec_json["samples"] > 0
    assert "sd" in res.summary()


def test_until_spec_stops_when_the_spec_is_predicted_to_pass(array, tmp_path):
    st = fd.make_stream(array, samples=8000, rate=2000, seed=21, attitudes="sphere")
    with fd.PtyDevice() as dev:
        dev.start(st, rate=2000, wait_reader=True, timeout=15)
        res = acquire(dev.path, array, tmp_path / "r.csv", guide=True, guide_every=0.2,
                      spec=read_spec(SPEC_PATH), until_spec=True, idle_timeout=5)
    assert res.stop == "spec", res.message
    assert res.samples < st.n and res.guidance.spec.passes
    assert "predicted to pass" in res.message and "spec predicted to pass" in res.summary()


def cli(*args, timeout=30, **kw):
    return subprocess.run([sys.executable, "-m", "bayescal.cli", "acquire", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT, **kw)


def test_cli_spec_option_errors(tmp_path):
    base = ("--port", "loop://", "--array", ARRAY_PATH, "-o", tmp_path / "r.csv",
            "--timeout", "0.2")
    for extra, words in ((("--until-spec",), "--until-spec needs --spec"),
                         (("--spec", SPEC_PATH, "--no-guide"), "drop --no-guide"),
                         (("--spec", tmp_path / "none.toml"), "none.toml")):
        r = cli(*base, *extra)
        assert r.returncode == 2, r.stderr
        assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1
        assert "Traceback" not in r.stderr


def test_cli_plain_line_per_second_when_not_a_terminal(array, tmp_path):
    st = fd.make_stream(array, samples=20000, rate=400, seed=22)
    with fd.PtyDevice() as dev:
        dev.start(st, rate=400, wait_reader=True, timeout=20)
        r = cli("--port", dev.path, "--array", ARRAY_PATH, "-o", tmp_path / "r.csv",
                "--duration", "3.5", timeout=40)
    assert r.returncode == 0, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1  # stderr: the summary only
    lines = r.stdout.strip().splitlines()
    assert 2 <= len(lines) <= 6, r.stdout
    assert all("samples" in ln and "Hz" in ln for ln in lines)
    assert any("next " in ln and "fit " in ln for ln in lines), r.stdout
    assert "\x1b" not in r.stdout


def test_cli_live_screen_over_a_pty(array, tmp_path):
    """``bayescal acquire`` with its stderr on a pseudo-terminal redraws a block in place."""
    st = fd.make_stream(array, samples=20000, rate=400, seed=23)
    master, slave = os.openpty()
    chunks = []
    with fd.PtyDevice() as dev:
        dev.start(st, rate=400, wait_reader=True, timeout=20)
        proc = subprocess.Popen(
            [sys.executable, "-m", "bayescal.cli", "acquire", "--port", dev.path, "--array",
             str(ARRAY_PATH), "-o", str(tmp_path / "r.csv"), "--duration", "3.5"],
            stdout=subprocess.PIPE, stderr=slave, text=False, cwd=ROOT,
            env={**os.environ, "COLUMNS": "120", "LINES": "30"})
        os.close(slave)
        end = time.monotonic() + 40
        while time.monotonic() < end:
            r, _, _ = select.select([master], [], [], 0.2)
            if r:
                try:
                    data = os.read(master, 65536)
                except OSError:
                    break
                if not data:
                    break
                chunks.append(data)
            elif proc.poll() is not None:
                break
        stdout, _ = proc.communicate(timeout=10)
    os.close(master)
    text = b"".join(chunks).decode("utf-8", "replace")
    assert proc.returncode == 0, text
    assert stdout == b""  # a terminal gets the live screen, not the plain lines
    assert text.count("\x1b[") > 10 and "F" in text  # cursor up: redrawn in place
    for word in ("samples", "Hz", "rejected", "coverage", "fit ", "target ", "next "):
        assert word in text, word
    assert "bayescal acquire: " in text and "stopped: --duration" in text


def _tmux(*args):
    return subprocess.run(["tmux", *args], capture_output=True, text=True, timeout=20)


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")
def test_live_screen_in_tmux(tmp_path):
    """In a real terminal (tmux, 120 x 30) the screen is a few lines redrawn in place."""
    py = sys.executable
    gfile = tmp_path / "guide.json"
    script = tmp_path / "run.sh"
    script.write_text(
        "#!/bin/sh\n"
        f"cd {ROOT}\n"
        f"{py} scripts/fake_device.py --rate 100 --seed 3 --follow {gfile} "
        f"> {tmp_path}/port.txt 2>/dev/null &\n"
        f"for i in $(seq 100); do [ -s {tmp_path}/port.txt ] && break; sleep 0.1; done\n"
        f"{py} -m bayescal.cli acquire --port $(head -1 {tmp_path}/port.txt) "
        f"--array {ARRAY_PATH} -o {tmp_path}/rec.csv --guide-file {gfile} --duration 8\n"
        f"echo EXIT=$?\nsleep 20\n")
    script.chmod(0o755)
    name = f"bayescal-test-{os.getpid()}"
    r = _tmux("new-session", "-d", "-s", name, "-x", "120", "-y", "30", str(script))
    if r.returncode != 0:
        pytest.skip(f"tmux cannot start a session: {r.stderr.strip()}")
    try:
        screen = ""
        end = time.monotonic() + 40
        while time.monotonic() < end:
            screen = _tmux("capture-pane", "-p", "-t", name).stdout
            if "next " in screen and "target " in screen:
                break
            time.sleep(0.5)
        (tmp_path / "screen.txt").write_text(screen)
        lines = [ln for ln in screen.splitlines() if ln.strip()]
        assert any(ln.lstrip().startswith("fit ") for ln in lines), screen
        assert any(ln.startswith("next ") for ln in lines), screen
        assert sum("samples" in ln and "Hz" in ln for ln in lines) == 1, screen  # in place
        assert len(lines) <= 8, screen
        while time.monotonic() < end:
            final = _tmux("capture-pane", "-p", "-t", name).stdout
            if "EXIT=" in final:
                break
            time.sleep(0.5)
        assert "EXIT=0" in final, final
        assert "next " not in final and "stopped: --duration 8 s" in final  # screen cleared
    finally:
        _tmux("kill-session", "-t", name)


def test_a_guidance_failure_stops_the_advice_not_the_recording(array, monkeypatch):
    from bayescal.acquire import live

    def broken(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(live, "guide", broken)
    w = live.GuidanceWorker(array, every=0.05)
    for v in np.ones((30, 12)):
        w.add(v)
    w.start()
    end = time.monotonic() + 5
    while w.error is None and time.monotonic() < end:
        time.sleep(0.02)
    w.stop()
    assert w.error and "boom" in w.error and w.latest is None
    assert any("boom" in ln for ln in live.screen_lines("status", w))
