"""Acquisition over a pty, loop:// and socket:// (bayescal.acquire, bayescal acquire).

A fake device (bayescal.acquire.fakedevice) runs in a thread of the test process;
the SIGINT and exit-status tests run ``bayescal acquire`` as a subprocess.
Every wait is bounded, so a failing test fails instead of hanging.
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from bayescal.acquire import fakedevice as fd
from bayescal.acquire.session import NO_DATA_EXIT, StopFlag, acquire
from bayescal.acquire.status import CoverageTracker, StatusLine
from bayescal.errors import AcquisitionError, InputError
from bayescal.io.arrayfile import read_array
from bayescal.io.recording import read_recording

ROOT = Path(__file__).resolve().parents[2]
ARRAY_PATH = ROOT / "data" / "cross4-demo.toml"

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs ptys (POSIX)")


@pytest.fixture(scope="module")
def array():
    return read_array(ARRAY_PATH)


def values_of(rec, array):
    return rec.stacked(array.names).reshape(rec.n, -1)


def log_lines(path):
    with open(path, encoding="utf-8") as fh:
        return [ln.rstrip("\n").split("\t") for ln in fh if not ln.startswith("#")]


def feed_loop(stream, rate=None, delay=0.0, **kw):
    """A loop:// port and a function for on_open that starts sending the stream into it."""
    port = serial.serial_for_url("loop://", timeout=0.05)

    def start(_ser):
        def send():
            time.sleep(delay)
            fd.pace(port.write, stream.frames, rate, **kw)

        threading.Thread(target=send, daemon=True).start()

    return port, start


def test_loop_every_line_recorded_garbage_logged(array, tmp_path):
    st = fd.make_stream(array, samples=400, rate=1000, seed=1, timestamps=True, banner=True,
                        garbage=0.15)
    assert st.n_garbage > 30
    port, start = feed_loop(st)
    out = tmp_path / "rec.csv"
    res = acquire(port, array, out, samples=st.n, on_open=start, idle_timeout=5)
    assert res.stop == "samples" and res.samples == st.n
    assert res.n_rejected == st.n_garbage + st.n_banner
    rec = read_recording(out, sensors=array.names)
    assert rec.n == st.n
    np.testing.assert_array_equal(values_of(rec, array), st.values)
    np.testing.assert_allclose(rec.t, st.t - st.t[0], atol=1e-9)
    assert rec.metadata["t-source"] == "device"
    assert float(rec.metadata["device-t0"]) == st.t[0]
    assert rec.metadata["array"] == "cross4-demo"
    assert rec.metadata["acquired-from"] == "loop://"
    entries = log_lines(res.rejected_log)
    assert res.rejected_log == str(out) + ".rejected.log"
    assert len(entries) == res.n_rejected
    assert all(len(e) == 5 and e[4].startswith("b") for e in entries)
    assert {e[2] for e in entries} <= {"not-numeric", "not-text", "field-count", "non-finite"}
    assert "FAKEMAG-4" in entries[0][4]
    assert sum(res.rejected.values()) == len(entries)


def test_pty_host_time_every_line(array, tmp_path):
    st = fd.make_stream(array, samples=300, rate=2000, seed=2)
    out = tmp_path / "rec.csv"
    with fd.PtyDevice() as dev:
        go = threading.Event()
        dev.start(st, rate=2000, start=go)
        res = acquire(dev.path, array, out, samples=st.n, on_open=lambda s: go.set(),
                      idle_timeout=5)
    assert res.samples == st.n and res.n_rejected == 0
    rec = read_recording(out, sensors=array.names)
    np.testing.assert_array_equal(values_of(rec, array), st.values)
    assert rec.metadata["t-source"] == "host"
    assert np.all(np.diff(rec.t) > 0) and rec.t[0] >= 0
    assert rec.t[-1] < 10
    assert not os.path.exists(res.rejected_log)  # created only when something is rejected


def test_pty_hangup_mid_stream_keeps_every_row(array, tmp_path):
    st = fd.make_stream(array, samples=1000, rate=1000, seed=3, garbage=0.05)
    out = tmp_path / "rec.csv"
    with fd.PtyDevice() as dev:
        go = threading.Event()
        dev.start(st, rate=4000, hangup_after=600, start=go)
        res = acquire(dev.path, array, out, on_open=lambda s: go.set(), idle_timeout=5)
    assert res.stop == "hangup" and "hung up" in res.message
    assert res.samples == 600
    rec = read_recording(out, sensors=array.names)
    np.testing.assert_array_equal(values_of(rec, array), st.values[:600])
    with open(out, encoding="utf-8") as fh:
        assert fh.read().rstrip().splitlines()[-1].startswith("# ended:")
    assert res.n_rejected == sum(1 for f in st.frames[:600] if f.count(b"\r\n") > 1)


def test_socket_hangup(array, tmp_path):
    st = fd.make_stream(array, samples=500, rate=1000, seed=4, timestamps=True)
    out = tmp_path / "rec.csv"
    with fd.SocketDevice() as dev:
        dev.start(st, rate=None, hangup_after=350)
        res = acquire(dev.url, array, out, idle_timeout=5)
    assert res.stop == "hangup" and res.samples == 350
    rec = read_recording(out, sensors=array.names)
    np.testing.assert_array_equal(values_of(rec, array), st.values[:350])


def test_partial_first_line_when_data_already_flowing(array, tmp_path):
    st = fd.make_stream(array, samples=25, seed=5)  # loop:// holds at most 4096 bytes
    port = serial.serial_for_url("loop://", timeout=0.05)
    data = st.frames[0][7:] + b"".join(st.frames[1:])  # opened in the middle of line 0
    assert len(data) < 4096  # or write() would wait for a reader forever
    port.write(data)
    res = acquire(port, array, tmp_path / "rec.csv", idle_timeout=0.3)
    assert res.samples == st.n - 1 and res.stop == "idle"
    assert dict(res.rejected) == {"partial": 1}
    rec = read_recording(tmp_path / "rec.csv", sensors=array.names)
    np.testing.assert_array_equal(values_of(rec, array), st.values[1:])


def test_first_line_trusted_after_a_quiet_start(array, tmp_path):
    st = fd.make_stream(array, samples=30, seed=5)
    port, start = feed_loop(st, lead=b"", delay=0.25)
    res = acquire(port, array, tmp_path / "rec.csv", samples=st.n, on_open=start,
                  idle_timeout=5)
    assert res.samples == st.n and res.n_rejected == 0


def test_t_not_increasing_is_rejected(array, tmp_path):
    st = fd.make_stream(array, samples=40, rate=100, seed=6, timestamps=True)
    frames = list(st.frames)
    frames.insert(20, frames[19])  # duplicated t
    frames.insert(30, frames[5])  # t goes back
    port, start = feed_loop(fd.Stream(frames, st.values, st.t, 0, 0))
    res = acquire(port, array, tmp_path / "rec.csv", samples=st.n, on_open=start,
                  idle_timeout=5)
    assert res.samples == st.n and dict(res.rejected) == {"t-order": 2}
    rec = read_recording(tmp_path / "rec.csv", sensors=array.names)
    np.testing.assert_array_equal(values_of(rec, array), st.values)


def test_garbled_future_t_is_rejected_not_fatal(array, tmp_path):
    st = fd.make_stream(array, samples=60, rate=100, seed=16, timestamps=True)
    garbled = b"98765.43" + st.frames[30][st.frames[30].index(b","):]  # t from a sensor value
    frames = [*st.frames[:30], garbled, *st.frames[30:]]
    port, start = feed_loop(fd.Stream(frames, None, None, 1, 0))
    res = acquire(port, array, tmp_path / "a.csv", samples=st.n, on_open=start, idle_timeout=5)
    assert res.samples == st.n and dict(res.rejected) == {"t-jump": 1}
    port, start = feed_loop(fd.Stream(frames, None, None, 1, 0))
    res = acquire(port, array, tmp_path / "b.csv", on_open=start, idle_timeout=0.3,
                  max_t_lead=None)  # without the check, every later line fails t-order
    assert res.samples == 31 and dict(res.rejected) == {"t-order": 30}


def test_first_good_line_fixes_the_layout(array, tmp_path):
    with_t = fd.make_stream(array, samples=20, seed=7, timestamps=True)
    without = fd.make_stream(array, samples=20, seed=7)
    frames = with_t.frames[:10] + without.frames[10:15] + with_t.frames[10:]
    port, start = feed_loop(fd.Stream(frames, None, None, 0, 0))
    res = acquire(port, array, tmp_path / "rec.csv", idle_timeout=0.3, on_open=start)
    assert res.samples == 20 and dict(res.rejected) == {"field-count": 5}


def test_samples_stop_is_exact(array, tmp_path):
    st = fd.make_stream(array, samples=2000, seed=8)
    port, start = feed_loop(st)
    res = acquire(port, array, tmp_path / "rec.csv", samples=123, on_open=start, idle_timeout=5)
    assert res.stop == "samples" and res.samples == 123
    assert read_recording(tmp_path / "rec.csv").n == 123


def test_coverage_stop(array, tmp_path):
    st = fd.make_stream(array, samples=20000, rate=2000, seed=9, attitudes="sphere")
    port, start = feed_loop(st, rate=2000)
    res = acquire(port, array, tmp_path / "rec.csv", coverage=0.8, on_open=start, idle_timeout=5)
    assert res.stop == "coverage" and res.coverage >= 0.8
    assert 50 < res.samples < 10000
    rec = read_recording(tmp_path / "rec.csv", sensors=array.names)
    assert rec.n == res.samples


def test_duration_stop_and_stop_flag(array, tmp_path):
    st = fd.make_stream(array, samples=5000, seed=10)
    port, start = feed_loop(st, rate=500)
    t0 = time.monotonic()
    res = acquire(port, array, tmp_path / "a.csv", duration=0.4, on_open=start, idle_timeout=5)
    assert res.stop == "duration" and 0.4 <= time.monotonic() - t0 < 2.0
    assert 50 < res.samples < 400
    flag = StopFlag()
    port, start = feed_loop(st, rate=500)
    threading.Timer(0.3, flag.set, args=("test stop",)).start()
    res = acquire(port, array, tmp_path / "b.csv", stop=flag, on_open=start, idle_timeout=5)
    assert res.stop == "interrupted" and res.message == "test stop" and res.samples > 20


def test_idle_timeout_with_nothing_received_writes_nothing(array, tmp_path):
    port = serial.serial_for_url("loop://", timeout=0.05)
    res = acquire(port, array, tmp_path / "rec.csv", idle_timeout=0.2)
    assert res.stop == "idle" and res.samples == 0
    assert not (tmp_path / "rec.csv").exists()
    assert "no good line received" in res.summary()


def test_overwrite_refused_unless_force(array, tmp_path):
    out = tmp_path / "rec.csv"
    out.write_text("precious\n")
    port = serial.serial_for_url("loop://", timeout=0.05)
    with pytest.raises(InputError, match="already exists; use --force"):
        acquire(port, array, out, idle_timeout=0.2)
    assert out.read_text() == "precious\n"
    st = fd.make_stream(array, samples=20, seed=11)
    port, start = feed_loop(st)
    res = acquire(port, array, out, samples=20, force=True, on_open=start, idle_timeout=5)
    assert res.samples == 20 and read_recording(out).n == 20


def test_acquisition_table_mapping_scale_and_f_ref(tmp_path):
    cols = [f"s{i}_{a}" for i in range(1, 5) for a in "xyz"]
    toml = tmp_path / "arr.toml"
    toml.write_text(ARRAY_PATH.read_text() + "\n[acquisition]\ncolumns = "
                    + str(["-", *cols[::-1], "t", "F_ref"]).replace("'", '"')
                    + "\nscale_nT = 0.5\n")
    arr = read_array(toml)
    rng = np.random.default_rng(14)
    raw = np.round(rng.normal(0, 30000, (40, 12)), 2)
    f_ref = np.round(54000 + rng.normal(0, 5, 40), 3)
    frames = [(",".join(["7", *map(str, raw[i][::-1]), f"{100 + i * 0.1:.1f}", str(f_ref[i])])
               + "\n").encode() for i in range(40)]
    port, start = feed_loop(fd.Stream(frames, None, None, 0, 0))
    res = acquire(port, arr, tmp_path / "rec.csv", samples=40, on_open=start, idle_timeout=5)
    assert res.samples == 40 and res.n_rejected == 0
    rec = read_recording(tmp_path / "rec.csv", sensors=arr.names)
    np.testing.assert_allclose(values_of(rec, arr), 0.5 * raw, rtol=1e-12)
    np.testing.assert_array_equal(rec.f_ref, f_ref)
    np.testing.assert_allclose(rec.t, np.arange(40) * 0.1, atol=1e-9)
    assert rec.metadata["scale_nT"] == "0.5"


def test_port_in_use_and_custom_side_log(array, tmp_path):
    with fd.PtyDevice() as dev:
        first = serial.serial_for_url(dev.path, exclusive=True)
        try:
            with pytest.raises(AcquisitionError, match="in use by another program"):
                acquire(dev.path, array, tmp_path / "rec.csv")
        finally:
            first.close()
    log = tmp_path / "junk.log"
    for k in range(2):  # a second session appends to the side log, under its own header
        port, start = feed_loop(fd.Stream([b"junk\n"] * 3, None, None, 3, 0))
        acquire(port, array, tmp_path / f"r{k}.csv", rejected_log=log, on_open=start,
                idle_timeout=0.3)
    text = log.read_text()
    assert text.count("# bayescal acquire: lines rejected") == 2
    assert len(log_lines(log)) == 6


def test_bad_port_raises_acquisition_error(array, tmp_path):
    with pytest.raises(AcquisitionError, match="cannot open port /nonexistent/tty0: No such file"):
        acquire("/nonexistent/tty0", array, tmp_path / "rec.csv")


def test_live_status_line(array, tmp_path):
    st = fd.make_stream(array, samples=1500, rate=2000, seed=12, attitudes="sphere")
    port, start = feed_loop(st, rate=3000)
    buf = io.StringIO()
    res = acquire(port, array, tmp_path / "rec.csv", samples=st.n, on_open=start,
                  status_stream=buf, live=True, idle_timeout=5)
    text = buf.getvalue()
    assert res.samples == st.n
    assert text.count("\r") >= 2 and "samples" in text and "Hz" in text and "coverage" in text
    quiet = io.StringIO()
    port, start = feed_loop(st)
    acquire(port, array, tmp_path / "q.csv", samples=100, on_open=start, status_stream=quiet,
            idle_timeout=5)
    assert quiet.getvalue() == ""  # not a terminal: no status


def test_coverage_tracker_ignores_offset_and_standing_still():
    rng = np.random.default_rng(0)
    offset = np.array([30000.0, -20000.0, 15000.0])  # MEMS-like, comparable to the field
    cov = CoverageTracker(field_nT=50000.0)
    for _ in range(500):  # standing still: noise around one reading is no direction at all
        cov.add(offset + np.array([0.0, 0.0, 50000.0]) + rng.normal(0, 5, 3))
    frac, missing = cov.update()
    assert frac < 0.05 and len(missing) >= 13
    u = rng.normal(size=(3000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for v in offset + 50000.0 * u:
        cov.add(v)
    frac, missing = cov.update()
    assert frac > 0.95 and missing == []
    assert np.allclose(cov.centre(), offset, atol=2000)


def test_status_line_silent_when_not_live():
    buf = io.StringIO()
    s = StatusLine(buf)
    s.show("x")
    s.say("y")
    assert buf.getvalue() == ""


# ---- the command line, as a subprocess ----

def cli(*args, timeout=20):
    return subprocess.run([sys.executable, "-m", "bayescal.cli", "acquire", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_cli_bad_port_exit_2_one_line(tmp_path):
    r = cli("--port", "/dev/does-not-exist", "--array", ARRAY_PATH, "-o", tmp_path / "r.csv")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "/dev/does-not-exist" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "r.csv").exists()


def test_cli_overwrite_refused(tmp_path):
    out = tmp_path / "r.csv"
    out.write_text("keep me\n")
    r = cli("--port", "loop://", "--array", ARRAY_PATH, "-o", out, "--timeout", "0.2")
    assert r.returncode == 2 and "--force" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert out.read_text() == "keep me\n"


def test_cli_nothing_received_exit_4(tmp_path):
    r = cli("--port", "loop://", "--array", ARRAY_PATH, "-o", tmp_path / "r.csv",
            "--timeout", "0.3")
    assert r.returncode == NO_DATA_EXIT
    assert len(r.stderr.strip().splitlines()) == 1 and "no good line received" in r.stderr
    assert not (tmp_path / "r.csv").exists()


def test_cli_bad_options_and_bad_acquisition_table(tmp_path):
    r = cli("--port", "loop://", "--array", ARRAY_PATH, "-o", tmp_path / "r.csv",
            "--coverage", "1.5")
    assert r.returncode == 2 and "--coverage" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(ARRAY_PATH.read_text() + '\n[acquisition]\ncolumns = ["s1_x", "s1_y"]\n')
    r = cli("--port", "loop://", "--array", bad, "-o", tmp_path / "r.csv")
    assert r.returncode == 2 and str(bad) in r.stderr and "lack" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_cli_sigint_keeps_every_row(array, tmp_path):
    st = fd.make_stream(array, samples=20000, rate=500, seed=13, garbage=0.02)
    out = tmp_path / "r.csv"
    with fd.PtyDevice() as dev:
        dev.start(st, rate=500, wait_reader=True, timeout=15)
        proc = subprocess.Popen(
            [sys.executable, "-m", "bayescal.cli", "acquire", "--port", dev.path,
             "--array", str(ARRAY_PATH), "-o", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        try:
            end = time.monotonic() + 15
            while time.monotonic() < end:  # wait until rows are arriving
                if out.exists() and out.read_text().count("\n") > 60:
                    break
                time.sleep(0.02)
            else:
                pytest.fail("no rows arrived")
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "interrupted (Ctrl-C)" in err
    rec = read_recording(out, sensors=array.names)
    assert rec.n > 50
    np.testing.assert_array_equal(values_of(rec, array), st.values[:rec.n])
    assert f"{rec.n} samples" in err


def test_cli_hangup_exit_0_rows_kept(array, tmp_path):
    st = fd.make_stream(array, samples=400, rate=1000, seed=15, timestamps=True, banner=True)
    out = tmp_path / "r.csv"
    with fd.PtyDevice() as dev:
        dev.start(st, rate=2000, hangup_after=250, wait_reader=True, timeout=15)
        r = cli("--port", dev.path, "--array", ARRAY_PATH, "-o", out)
    assert r.returncode == 0, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert "hung up" in r.stderr and "250 samples" in r.stderr and "3 rejected" in r.stderr
    rec = read_recording(out, sensors=array.names)
    np.testing.assert_array_equal(values_of(rec, array), st.values[:250])


def test_summary_counts_every_category_of_rejected_line():
    """Five kinds of rejected line: the summary names all five, with their counts."""
    from collections import Counter

    from bayescal.acquire.session import AcquisitionResult

    rej = Counter({"fields": 7, "number": 5, "t-order": 3, "t-lead": 2, "saturated": 1})
    res = AcquisitionResult(samples=100, rejected=rej, duration_s=1.0, rate_hz=100.0,
                            coverage=0.5, missing=[], stop="duration", message="duration",
                            output="rec.csv", rejected_log="rec.csv.rejected.log", port="loop://")
    s = res.summary()
    assert "18 rejected lines" in s
    for code, n in rej.items():
        assert f"{n} {code}" in s
