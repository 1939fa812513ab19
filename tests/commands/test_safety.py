"""One test per attack of issue 13: nothing lost, nothing stale, nothing silently wrong.

Each runs the command line as a careless or hostile user would and checks the
exit status, the one-line message and that the user's files are as they were.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from fabricate import CROSS, ROOT, _run, real_build

from bayescal.io.calibfile import read_calibration
from bayescal.io.outdir import MANIFEST, OutputFolder
from bayescal.io.recording import read_recording, write_recording
from bayescal.io.runid import posterior_run_id, report_run_id, verify_folder
from bayescal.qa.accept import _one

SPEC = os.path.join(ROOT, "data", "acceptance-spec.toml")


def _digest(p):
    return hashlib.sha256(open(p, "rb").read()).hexdigest()


def _err_line(log):
    lines = [ln for ln in log.strip().splitlines() if "error" in ln]
    assert lines, log
    assert "Traceback" not in log
    return lines[0]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A Bayesian folder (its own run), an ls folder, the recording, the array, the spec."""
    b = real_build("twin", tmp_path_factory)
    assert b.rc == 0, b.log
    root = tmp_path_factory.mktemp("safety")
    shutil.copytree(b.folder, root / "cal")
    shutil.copy(CROSS, root / "a.toml")
    shutil.copy(SPEC, root / "spec.toml")
    shutil.copy(b.recording_path, root / "rec.csv")
    rc, _, log = _run(["calibrate", root / "rec.csv", "--array", root / "a.toml", "-o",
                       root / "ls", "--method", "ls", "--no-report"])
    assert rc == 0, log
    return root


@pytest.fixture
def w(work, tmp_path):
    d = tmp_path / "w"
    shutil.copytree(work, d)
    return d


# ------------------------------------------------------------ writing over an input


@pytest.mark.parametrize("argv, victim", [
    (["apply", "cal/calibration.json", "rec.csv", "-o", "cal/calibration.json"],
     "cal/calibration.json"),
    (["apply", "cal/calibration.json", "rec.csv", "-o", "cal/posterior.nc"], "cal/posterior.nc"),
    (["apply", "cal/calibration.json", "rec.csv", "-o", "rec.csv"], "rec.csv"),
    (["accept", "cal", "--spec", "spec.toml", "-o", "cal/calibration.json"],
     "cal/calibration.json"),
    (["accept", "cal", "--spec", "spec.toml", "-o", "cal/posterior.nc"], "cal/posterior.nc"),
    (["accept", "cal", "--spec", "spec.toml", "-o", "spec.toml"], "spec.toml"),
    (["compare", "cal", "ls", "-o", "cal/calibration.json"], "cal/calibration.json"),
    (["compare", "cal", "ls", "-o", "ls/calibration.json"], "ls/calibration.json"),
    (["simulate", "--array", "a.toml", "--n", "50", "-o", "a.toml"], "a.toml"),
    (["simulate", "--array", "a.toml", "--n", "50", "-o", "x.csv", "--truth", "a.toml"],
     "a.toml"),
    (["simulate", "--array", "a.toml", "--n", "50", "-o", "hard.toml"], "a.toml"),
    (["simulate", "--array", "a.toml", "--n", "50", "-o", "sym.toml"], "a.toml"),
    (["acquire", "--port", "loop://", "--array", "a.toml", "--force", "-o", "a.toml"], "a.toml"),
    (["convert", "rec.csv", "-o", "rec.csv"], "rec.csv"),
    (["convert", "rec.csv", "-o", "c.csv", "--array-out", "rec.csv"], "rec.csv"),
    (["calibrate", "cal/calibration.json", "--array", "a.toml", "-o", "cal"],
     "cal/calibration.json"),
])
def test_no_verb_writes_over_its_input(w, argv, victim, monkeypatch):
    os.link(w / "a.toml", w / "hard.toml")
    os.symlink(w / "a.toml", w / "sym.toml")
    monkeypatch.chdir(w)
    before = _digest(w / victim)
    rc, _, log = _run(argv)
    assert rc == 2, log
    assert "refusing to overwrite" in _err_line(log)
    assert _digest(w / victim) == before


@pytest.mark.parametrize("argv", [
    ["simulate", "--array", "a.toml", "--n", "50", "-o", "x.csv", "--truth", "x.csv"],
    ["convert", "rec.csv", "-o", "c.csv", "--array-out", "c.csv"],
    ["acquire", "--port", "loop://", "--array", "a.toml", "-o", "r.csv", "--rejected-log",
     "r.csv"],
])
def test_two_outputs_of_one_run_cannot_be_one_file(w, argv, monkeypatch):
    monkeypatch.chdir(w)
    rc, _, log = _run(argv)
    assert rc == 2 and "name the same file" in _err_line(log)
    assert not (w / "x.csv").exists()


# ------------------------------------------------------------ stale and mixed folders


def test_ls_into_a_bayes_folder_removes_the_stale_posterior(w):
    d = w / "cal"
    assert (d / "posterior.nc").exists()
    (d / "certificate.pdf").write_bytes(b"of the old run")
    rc, _, log = _run(["calibrate", w / "rec.csv", "--array", w / "a.toml", "-o", d,
                       "--method", "ls"])
    assert rc == 0, log
    assert sorted(os.listdir(d)) == [MANIFEST, "calibration.json", "report.pdf"]
    rid, problems = verify_folder(d)
    assert not problems and rid == read_calibration(d).run_id == report_run_id(d / "report.pdf")
    rc, _, log = _run(["apply", d / "calibration.json", w / "rec.csv", "-o", w / "o.csv"])
    assert rc == 0, log
    assert read_recording(w / "o.csv").metadata["bands"].startswith("noise only")


def test_a_run_carries_its_id_in_every_file(work):
    d = work / "cal"
    rid = read_calibration(d).run_id
    assert rid and len(rid) == 32
    assert posterior_run_id(d / "posterior.nc") == rid
    assert json.loads((d / MANIFEST).read_text())["run_id"] == rid
    assert verify_folder(d) == (rid, [])


@pytest.fixture
def mixed(w):
    """A folder with a calibration.json of another run than its posterior.nc."""
    doc = json.loads((w / "cal/calibration.json").read_text())
    doc["run_id"] = "0" * 32
    (w / "cal/calibration.json").write_text(json.dumps(doc))
    return w


@pytest.mark.parametrize("argv", [
    ["apply", "cal/calibration.json", "rec.csv", "-o", "o.csv"],
    ["accept", "cal", "--spec", "spec.toml", "-o", "c.pdf"],
    ["compare", "cal", "ls", "-o", "c.pdf"],
])
def test_readers_refuse_a_posterior_of_another_run(mixed, argv, monkeypatch):
    monkeypatch.chdir(mixed)
    rc, _, log = _run(argv)
    line = _err_line(log)
    assert rc == 2 and "belongs to another run" in line
    assert "posterior.nc" in line and "calibration.json" in line
    assert not (mixed / "o.csv").exists() and not (mixed / "c.pdf").exists()


@pytest.mark.parametrize("argv", [
    ["apply", "cal/calibration.json", "rec.csv", "-o", "o.csv"],
    ["accept", "cal", "--spec", "spec.toml", "-o", "c.pdf"],
    ["compare", "ls", "cal", "-o", "c.pdf"],
])
def test_readers_refuse_a_bayes_calibration_without_its_posterior(w, argv, monkeypatch):
    (w / "cal/posterior.nc").unlink()
    monkeypatch.chdir(w)
    rc, _, log = _run(argv)
    line = _err_line(log)
    assert rc == 2 and "is a Bayesian calibration but its posterior" in line
    assert "cal/posterior.nc" in line and "cal/calibration.json" in line


def test_a_posterior_beside_a_least_squares_calibration_is_refused(w):
    shutil.copy(w / "cal/posterior.nc", w / "ls/posterior.nc")
    rc, _, log = _run(["apply", w / "ls/calibration.json", w / "rec.csv", "-o", w / "o.csv"])
    assert rc == 2 and "does not belong to" in _err_line(log)


def test_second_writer_is_refused_with_exit_2(w):
    with OutputFolder(w / "cal"):
        rc, _, log = _run(["calibrate", w / "rec.csv", "--array", w / "a.toml", "-o",
                           w / "cal", "--method", "ls", "--no-report"])
    assert rc == 2 and "another bayescal is writing this folder" in _err_line(log)
    assert verify_folder(w / "cal")[1] == []


# ------------------------------------------------------------ accept: one source


def test_accept_value_and_probability_come_from_the_same_draws(work):
    from bayescal.io.draws import Draws, draws_from_point

    cal = read_calibration(work / "ls")
    point = draws_from_point(cal)  # its tensor RMS is not what the draws say
    rng = np.random.default_rng(0)
    ten = rng.normal(17.86, 0.5, 4000)  # the draws: all over the limit of 15
    d = Draws(names=list(cal.names), values={"tensor_rms_nT_per_m": ten}, chains=4)
    point.values["tensor_rms_nT_per_m"] = np.array([1.0])  # the JSON would say 1.0: it passes
    r = _one("tensor_rms_nT_per_m_max", 15.0, d, point, cal.names, 0.95)
    assert abs(r.measured - np.median(ten)) < 1e-12 and not r.passed and r.probability < 0.01
    ten = rng.normal(10.0, 0.5, 4000)
    r = _one("tensor_rms_nT_per_m_max", 15.0, Draws(list(cal.names), {
        "tensor_rms_nT_per_m": ten}, 4), point, cal.names, 0.95)
    assert r.passed and r.measured <= 15.0 and abs(r.measured - np.median(ten)) < 1e-12
    # over the limit never passes, even at a probability threshold below one half
    ten = rng.normal(16.0, 0.5, 4000)
    r = _one("tensor_rms_nT_per_m_max", 15.0, Draws(list(cal.names), {
        "tensor_rms_nT_per_m": ten}, 4), point, cal.names, 0.01)
    assert r.probability > 0.01 and r.measured > 15.0 and not r.passed


# ------------------------------------------------------------ inputs that make no sense


def _rewrite(src, dst, fn):
    rec = read_recording(src)
    write_recording(fn(rec), dst)


def _scaled(rec, k, fref=False):
    if fref:
        rec.f_ref = np.full(rec.n, 54000.0 * k)
    else:
        rec.fields = {s: v * k for s, v in rec.fields.items()}
    return rec


def _still(rec):
    rng = np.random.default_rng(0)
    rec.fields = {s: v[0] + rng.normal(0, 1.0, v.shape) for s, v in rec.fields.items()}
    return rec


@pytest.mark.parametrize("name, fn, words", [
    ("uT", lambda r: _scaled(r, 1e-3), "is it in uT"),
    ("fref-uT", lambda r: _scaled(r, 1e-3, fref=True), "F_ref has a median field of 54 nT"),
    ("still", lambda r: _still(r), "never turned"),
])
def test_nonsense_recordings_are_refused_by_name(w, name, fn, words):
    _rewrite(w / "rec.csv", w / f"{name}.csv", fn)
    rc, _, log = _run(["calibrate", w / f"{name}.csv", "--array", w / "a.toml", "-o",
                       w / name, "--method", "ls"])
    line = _err_line(log)
    assert rc == 2 and words in line and f"{name}.csv" in line
    assert not (w / name / "calibration.json").exists()


def test_values_times_1e26_and_one_1e30_cell_are_named_by_line_and_column(w):
    lines = (w / "rec.csv").read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("t,")) + 4
    cells = lines[k].split(",")
    cells[5] = "1e30"
    (w / "e30.csv").write_text("\n".join([*lines[:k], ",".join(cells), *lines[k + 1:]]) + "\n")
    rc, _, log = _run(["calibrate", w / "e30.csv", "--array", w / "a.toml", "-o", w / "o",
                       "--method", "ls"])
    line = _err_line(log)
    assert rc == 2 and f"e30.csv:{k + 1}: column 6" in line and "implausible" in line
    _rewrite(w / "rec.csv", w / "big.csv", lambda r: _scaled(r, 1e26))
    for method in ("ls", "bayes"):
        rc, _, log = _run(["calibrate", w / "big.csv", "--array", w / "a.toml", "-o", w / "o",
                           "--method", method])
        assert rc == 2 and "implausible" in _err_line(log)


def test_identical_rows_name_file_and_line(w):
    rec = read_recording(w / "rec.csv")
    rec.fields = {s: np.repeat(v[:1], rec.n, axis=0) for s, v in rec.fields.items()}
    write_recording(rec, w / "same.csv")
    rc, _, log = _run(["calibrate", w / "same.csv", "--array", w / "a.toml", "-o", w / "o",
                       "--method", "ls"])
    line = _err_line(log)
    assert rc == 2 and "never turned" in line and "same.csv:" in line and "column" in line


def test_coincident_sensors_in_the_array_file(w):
    text = (w / "a.toml").read_text()
    first = text.index("position_m")
    line = text[first:text.index("\n", first)]
    second = text.index("position_m", first + 1)
    end = text.index("\n", second)
    (w / "same.toml").write_text(text[:second] + line + text[end:])
    rc, _, log = _run(["simulate", "--array", w / "same.toml", "--n", "50", "-o", w / "x.csv"])
    msg = _err_line(log)
    assert rc == 2 and "same position" in msg and "same.toml:" in msg


@pytest.mark.parametrize("matrix, word", [
    ([[0.0] * 3] * 3, "zero"),
    ([[1.0, 0, 0], [2.0, 0, 0], [0, 0, 1.0]], "singular"),
])
def test_zero_or_singular_matrix_is_refused_on_read(w, matrix, word):
    doc = json.loads((w / "ls/calibration.json").read_text())
    doc["sensors"]["s2"]["matrix"]["mean"] = matrix
    (w / "ls/calibration.json").write_text(json.dumps(doc))
    rc, _, log = _run(["apply", w / "ls/calibration.json", w / "rec.csv", "-o", w / "o.csv"])
    msg = _err_line(log)
    assert rc == 2 and f"matrix mean is {word}" in msg and "'s2'" in msg
    assert not (w / "o.csv").exists()


def test_unknown_format_versions_are_refused(w):
    doc = json.loads((w / "ls/calibration.json").read_text())
    doc["format"] = "bayescal-calibration/2"
    (w / "ls/calibration.json").write_text(json.dumps(doc))
    rc, _, log = _run(["apply", w / "ls/calibration.json", w / "rec.csv", "-o", w / "o.csv"])
    assert rc == 2 and "calibration format version '2'" in _err_line(log)
    (w / "v2.csv").write_text((w / "rec.csv").read_text().replace("bayescal-recording: 1",
                                                                  "bayescal-recording: 2"))
    rc, _, log = _run(["calibrate", w / "v2.csv", "--array", w / "a.toml", "-o", w / "o",
                       "--method", "ls"])
    assert rc == 2 and "v2.csv:1: recording format version '2'" in _err_line(log)


def test_skip_bad_lists_lines_and_reasons(w):
    lines = (w / "rec.csv").read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("t,")) + 3
    for j, bad in ((k, "nan"), (k + 5, "abc")):
        cells = lines[j].split(",")
        cells[2] = bad
        lines[j] = ",".join(cells)
    (w / "bad.csv").write_text("\n".join(lines) + "\n")
    rc, _, log = _run(["calibrate", w / "bad.csv", "--array", w / "a.toml", "-o", w / "o",
                       "--method", "ls", "--no-report", "--skip-bad"])
    assert rc == 0, log
    assert f"bad.csv:{k + 1}: NaN (column 3 (s1_y))" in log
    assert f"bad.csv:{k + 6}: not a number ('abc') (column 3 (s1_y))" in log


# ------------------------------------------------------------ resources and interrupts


def test_unwritable_output_is_exit_2(w):
    for argv in (["calibrate", w / "rec.csv", "--array", w / "a.toml", "-o", w / "a.toml" / "o",
                  "--method", "ls"], ["demo", "-o", w / "a.toml" / "demo", "--n", "100"]):
        rc, _, log = _run(argv)
        assert rc == 2 and "a.toml" in _err_line(log), log


def test_impossible_size_is_exit_2(w):
    rc, _, log = _run(["simulate", "--array", w / "a.toml", "--n", "100000000000", "-o",
                       w / "x.csv"])
    assert rc == 2 and "memory" in _err_line(log)


def _bayescal(*argv):
    return subprocess.Popen([sys.executable, "-m", "bayescal", *map(str, argv)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)


@pytest.mark.parametrize("delay, sig, status", [
    (0.4, signal.SIGINT, 130), (1.0, signal.SIGINT, 130), (0.4, signal.SIGTERM, 143),
    (1.5, signal.SIGTERM, 143),
])
def test_an_interrupt_at_any_moment_is_one_line(tmp_path, delay, sig, status):
    p = _bayescal("demo", "-o", tmp_path / "d", "--n", "300")
    time.sleep(delay)
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert p.returncode == status, err
    assert "Traceback" not in err, err
    assert sum(("interrupted" in ln or "terminated" in ln) for ln in lines) == 1, err
    assert "interrupted" in lines[-1] or "terminated" in lines[-1]
    leftovers = [n for n in os.listdir(tmp_path / "d") if "tmp" in n] if (
        tmp_path / "d").exists() else []
    assert leftovers == []


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupt_during_the_first_imports_is_one_line(sig, status):
    """The package's first import installs the handlers when it is the command line."""
    code = ("import os, sys, time; sys.argv[0] = '-m'; import bayescal; "
            f"os.kill(os.getpid(), {int(sig)}); time.sleep(30); print('not stopped')")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == status and p.stdout == ""
    assert p.stderr.strip().splitlines() == [
        "bayescal: " + ("interrupted (Ctrl-C)" if status == 130 else "terminated (SIGTERM)")]


def test_an_interrupt_while_the_parser_is_set_up_is_one_line(monkeypatch, capsys):
    import bayescal.cli as cli

    def boom():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", boom)
    assert cli.main(["demo"]) == 130
    assert capsys.readouterr().err == "bayescal: interrupted (Ctrl-C)\n"


def test_calibrate_killed_at_many_points_leaves_one_complete_set():
    """The quick version of scripts/interrupt_study.py: 4 kills over one run."""
    p = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "interrupt_study.py"),
                        "--points", "4", "--n", "300"], capture_output=True, text=True,
                       timeout=600)
    summary = json.loads(p.stdout.strip().splitlines()[-1].split("summary: ", 1)[1])
    assert p.returncode == 0, p.stdout + p.stderr
    assert summary["kills"] == 4 and summary["inconsistent"] == 0
