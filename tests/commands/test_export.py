"""``bayescal export`` on the command line: outputs, bad input, nothing overwritten."""

from __future__ import annotations

import pytest

from bayescal.cli import main
from bayescal.export import FORMATS, get_exporter
from bayescal.io.calibfile import write_calibration
from bayescal.io.recording import write_recording

ALL = ["ardupilot", "px4", "magcal", "motioncal", "c-header", "ros-yaml", "json"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory, cross_cal_ls, cross_sim):
    d = tmp_path_factory.mktemp("cal")
    write_calibration(cross_cal_ls, d / "calibration.json")
    write_recording(cross_sim.recording, d / "rec.csv")
    return d


def one_line_error(capsys, *words):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("bayescal export: error:")
    for w in words:
        assert w in err[0]
    return err[0]


def test_every_contract_format_is_registered():
    get_exporter("json")
    assert sorted(FORMATS) == sorted(ALL)


@pytest.mark.parametrize("fmt", ALL)
def test_stdout_is_the_file(folder, fmt, capsys, tmp_path):
    rec = str(folder / "rec.csv")
    assert main(["export", str(folder), "--format", fmt, "--recording", rec]) == 0
    cap = capsys.readouterr()
    out = tmp_path / "x.txt"
    assert main(["export", str(folder), "--format", fmt, "--recording", rec, "-o", str(out)]) == 0
    assert cap.out == out.read_text(encoding="utf-8")
    assert "loss" in cap.err and "nT" in cap.err  # the loss is always said on stderr


def test_the_recording_beside_is_found(folder, capsys):
    assert main(["export", str(folder), "--format", "ardupilot"]) == 0
    cap = capsys.readouterr()
    assert f"3000 epochs of the recording {folder / 'rec.csv'} (found beside" in cap.out
    assert "found beside" in cap.err


def test_without_a_recording_a_full_sphere(folder, tmp_path, capsys):
    (tmp_path / "calibration.json").write_bytes((folder / "calibration.json").read_bytes())
    short = tmp_path / "short.csv"  # same sensors, other epoch count: not the recording
    lines = (folder / "rec.csv").read_text(encoding="utf-8").splitlines()
    short.write_text("\n".join(lines[:500]) + "\n", encoding="utf-8")
    assert main(["export", str(tmp_path), "--format", "ardupilot"]) == 0
    cap = capsys.readouterr()
    assert "full sphere of field directions" in cap.out and "full sphere" in cap.err


def test_two_candidates_no_guess(folder, tmp_path, capsys):
    (tmp_path / "calibration.json").write_bytes((folder / "calibration.json").read_bytes())
    for name in ("a.csv", "b.csv"):
        (tmp_path / name).write_bytes((folder / "rec.csv").read_bytes())
    assert main(["export", str(tmp_path), "--format", "px4"]) == 0
    assert "full sphere" in capsys.readouterr().err


def test_never_overwrites_the_recording_found(folder, capsys):
    before = (folder / "rec.csv").read_bytes()
    assert main(["export", str(folder), "--format", "json", "-o", str(folder / "rec.csv")]) == 2
    one_line_error(capsys, "refusing to overwrite the recording")
    assert (folder / "rec.csv").read_bytes() == before


def test_missing_folder(tmp_path, capsys):
    assert main(["export", str(tmp_path / "nope"), "--format", "json"]) == 2
    one_line_error(capsys, "nope", "no such")


def test_unknown_format(folder, capsys):
    assert main(["export", str(folder), "--format", "betaflight"]) == 2
    one_line_error(capsys, "betaflight", "ardupilot")


def test_folder_without_calibration(tmp_path, capsys):
    assert main(["export", str(tmp_path), "--format", "px4"]) == 2
    one_line_error(capsys, "no calibration.json")


def test_broken_calibration(tmp_path, capsys):
    (tmp_path / "calibration.json").write_text("{\"format\": ", encoding="utf-8")
    assert main(["export", str(tmp_path), "--format", "px4"]) == 2
    one_line_error(capsys, "not valid JSON")


@pytest.mark.parametrize("target", ["calibration.json", "rec.csv"])
def test_never_overwrites_an_input(folder, target, capsys):
    path = folder / target
    before = path.read_bytes()
    rc = main(["export", str(folder), "--format", "json", "--recording", str(folder / "rec.csv"),
               "-o", str(path)])
    assert rc == 2
    one_line_error(capsys, "refusing to overwrite")
    assert path.read_bytes() == before


def test_output_folder_missing(folder, tmp_path, capsys):
    assert main(["export", str(folder), "--format", "json", "-o",
                 str(tmp_path / "no" / "x.json")]) == 2
    one_line_error(capsys, "does not exist")


def test_unknown_sensor(folder, capsys):
    assert main(["export", str(folder), "--format", "json", "--sensor", "s9"]) == 2
    one_line_error(capsys, "s9")


def test_too_many_sensors_asked(folder, capsys):
    argv = ["export", str(folder), "--format", "ardupilot"]
    for s in ("s1", "s2", "s3", "s4"):
        argv += ["--sensor", s]
    assert main(argv) == 2
    one_line_error(capsys, "at most 3")


def test_recording_without_the_sensors(folder, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,a_x,a_y,a_z\n" + "".join(f"{i},1,2,3\n" for i in range(30)),
                   encoding="utf-8")
    assert main(["export", str(folder), "--format", "json", "--recording", str(bad)]) == 2
    one_line_error(capsys, "bad.csv")
