"""Atomic files, output folders as transactions, and the input/output guard (issue 13)."""

from __future__ import annotations

import json
import os

import pytest

from bayescal.errors import InputError
from bayescal.io.outdir import (
    COMMIT,
    MANIFEST,
    STAGING,
    OutputFolder,
    atomic_path,
    check_outputs,
    read_manifest,
    settle,
)


def _listing(folder):
    return sorted(os.listdir(folder))


def test_atomic_path_replaces_or_leaves_the_old_file(tmp_path):
    p = tmp_path / "f.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        with open(tmp, "w") as fh:
            fh.write("half")
        raise RuntimeError("boom")
    assert p.read_text() == "old"
    assert _listing(tmp_path) == ["f.txt"]  # no temporary file left
    with pytest.raises(KeyboardInterrupt), atomic_path(p) as tmp:
        raise KeyboardInterrupt
    assert _listing(tmp_path) == ["f.txt"]
    with atomic_path(p) as tmp, open(tmp, "w") as fh:
        fh.write("new")
    assert p.read_text() == "new"
    assert _listing(tmp_path) == ["f.txt"]
    assert oct(p.stat().st_mode & 0o777) != oct(0o600)  # not mkstemp's private mode


def test_atomic_path_unwritable_is_input_error(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="cannot write"), atomic_path(tmp_path / "file" / "o"):
        pass


def _run(folder, files, run_id):
    with OutputFolder(folder, run_id) as out:
        for name, text in files.items():
            with open(out.path(name), "w") as fh:
                fh.write(text)
    return out


def test_folder_commit_swaps_the_set_and_removes_stale_files(tmp_path):
    d = tmp_path / "out"
    _run(d, {"calibration.json": "A", "posterior.nc": "A", "report.pdf": "A"}, "a")
    (d / "certificate.pdf").write_text("of run a")
    (d / "mine.txt").write_text("the user's")
    assert read_manifest(d)["run_id"] == "a"
    _run(d, {"calibration.json": "B", "report.pdf": "B"}, "b")
    assert _listing(d) == [MANIFEST, "calibration.json", "mine.txt", "report.pdf"]
    assert (d / "calibration.json").read_text() == "B"
    man = read_manifest(d)
    assert man["run_id"] == "b" and man["files"] == ["calibration.json", "report.pdf"]
    assert set(man["removed"]) == {"posterior.nc", "certificate.pdf"}


def test_folder_failure_keeps_the_old_set(tmp_path):
    d = tmp_path / "out"
    _run(d, {"calibration.json": "A", "posterior.nc": "A"}, "a")
    for exc in (RuntimeError, KeyboardInterrupt):
        with pytest.raises(exc), OutputFolder(d, "b") as out:
            with open(out.path("calibration.json"), "w") as fh:
                fh.write("B")
            raise exc()
        assert _listing(d) == [MANIFEST, "calibration.json", "posterior.nc"]
        assert (d / "calibration.json").read_text() == "A"


def test_second_writer_is_refused(tmp_path):
    d = tmp_path / "out"
    with OutputFolder(d, "a"):
        with pytest.raises(InputError, match="another bayescal is writing"), OutputFolder(d, "b"):
            pass
    _run(d, {"calibration.json": "C"}, "c")  # free again afterwards


def test_a_killed_commit_is_completed_by_the_next_reader(tmp_path):
    d = tmp_path / "out"
    _run(d, {"calibration.json": "A", "posterior.nc": "A"}, "a")
    # what a SIGKILL half way through the roll-forward leaves: the commit folder, one file moved
    c = d / COMMIT
    c.mkdir()
    (c / "report.pdf").write_text("B")
    (d / "calibration.json").write_text("B")
    (c / MANIFEST).write_text(json.dumps({"run_id": "b", "files": ["calibration.json",
                                                                   "report.pdf"],
                                          "removed": ["posterior.nc"]}))
    settle(d)
    assert _listing(d) == [MANIFEST, "calibration.json", "report.pdf"]
    assert read_manifest(d)["run_id"] == "b"
    # an abandoned staging folder is removed by the next writer
    (d / STAGING).mkdir()
    (d / STAGING / "calibration.json").write_text("half")
    _run(d, {"calibration.json": "D"}, "d")
    assert STAGING not in _listing(d)


def test_output_folder_unwritable(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="cannot create"), OutputFolder(tmp_path / "file" / "o"):
        pass
    with pytest.raises(InputError, match="not a folder"), OutputFolder(tmp_path / "file"):
        pass


def test_check_outputs_by_path_symlink_and_hard_link(tmp_path):
    a = tmp_path / "a.toml"
    a.write_text("x")
    os.symlink(a, tmp_path / "sym.toml")
    os.link(a, tmp_path / "hard.toml")
    for out in ("a.toml", "sym.toml", "hard.toml", "./a.toml"):
        with pytest.raises(InputError, match="--array"):
            check_outputs({"-o": tmp_path / out}, {"--array": a})
    with pytest.raises(InputError, match="name the same file"):
        check_outputs({"-o": tmp_path / "x.csv", "--truth": tmp_path / "x.csv"}, {})
    check_outputs({"-o": tmp_path / "new.csv", "--truth": None}, {"--array": a})
    # a folder input stands for its run files; a folder output for the files it will hold
    d = tmp_path / "cal"
    _run(d, {"calibration.json": "A", "posterior.nc": "A"}, "a")
    with pytest.raises(InputError, match=r"OUTDIR's posterior\.nc"):
        check_outputs({"-o": d / "posterior.nc"}, {"OUTDIR": d})
    with pytest.raises(InputError, match="RECORDING"):
        check_outputs([("-o", d, "folder")], {"RECORDING": d / "report.pdf"})


def test_an_interrupt_while_the_temporary_is_created_leaves_nothing(tmp_path, monkeypatch):
    import bayescal.io.outdir as od

    real = od.os.close

    def interrupted(fd):
        real(fd)
        raise KeyboardInterrupt          # the file exists, nothing has used it yet

    monkeypatch.setattr(od.os, "close", interrupted)
    with pytest.raises(KeyboardInterrupt), od.atomic_path(tmp_path / "out.csv"):
        pass
    monkeypatch.undo()
    assert os.listdir(tmp_path) == []


def test_the_command_line_removes_a_temporary_its_block_could_not(tmp_path):
    """An interrupt inside the context manager's own machinery: remove_temporaries cleans up."""
    import bayescal.io.outdir as od

    cm = od.atomic_path(tmp_path / "out.csv")
    tmp = cm.__enter__()                 # never exited, as when the interrupt lands in __exit__
    assert os.path.exists(tmp) and os.path.basename(tmp).startswith(".bayescal-tmp-out.csv-")
    od.remove_temporaries()
    assert os.listdir(tmp_path) == []
