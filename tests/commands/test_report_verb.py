"""``bayescal report OUTDIR`` regenerates a report; calibrate's --field-nT and --igrf."""

from __future__ import annotations

import json

import pypdf
import pytest

from bayescal.cli import main


def _text(path):
    return "\n".join(p.extract_text() for p in pypdf.PdfReader(str(path)).pages)


@pytest.fixture(scope="module")
def cal_dir(tmp_path_factory):
    """A least-squares calibration of a simulated cross, made with calibrate."""
    d = tmp_path_factory.mktemp("rv")
    rec = d / "rec.csv"
    assert main(["simulate", "--array", "data/cross4-demo.toml", "--n", "400", "--seed", "3",
                 "-o", str(rec)]) == 0
    assert main(["calibrate", str(rec), "--array", "data/cross4-demo.toml", "-o",
                 str(d / "out"), "--method", "ls", "--no-report"]) == 0
    return d


def test_report_regenerates_from_the_recorded_inputs(cal_dir, capsys):
    out = cal_dir / "out"
    doc = json.loads((out / "calibration.json").read_text())
    inputs = doc["diagnostics"]["inputs"]
    assert inputs["recording"] == "../rec.csv"  # relative to OUTDIR, no absolute paths
    assert not inputs["array"].startswith("/")
    assert (out / inputs["array"]).resolve().name == "cross4-demo.toml"
    assert main(["report", str(out)]) == 0
    text = _text(out / "report.pdf")
    assert "Total-field residual" in text and "Model checks" in text
    assert "Held-out validation" in text and "Gradient tensor over the recording" in text
    assert main(["report", str(out), "-o", str(cal_dir / "again.pdf")]) == 0
    assert (cal_dir / "again.pdf").stat().st_size > 10_000


def test_report_without_the_recording(cal_dir, tmp_path, capsys):
    import shutil

    moved = tmp_path / "out"
    shutil.copytree(cal_dir / "out", moved)
    assert main(["report", str(moved), "-o", str(tmp_path / "r.pdf")]) == 0
    assert "no plots of it" in capsys.readouterr().err
    assert "No recording was given" in _text(tmp_path / "r.pdf")


def test_report_bad_folder(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_field_options(cal_dir, tmp_path, capsys):
    rec = str(cal_dir / "rec.csv")
    base = ["calibrate", rec, "--array", "data/cross4-demo.toml", "--method", "ls",
            "--no-report", "--no-holdout"]
    assert main([*base, "-o", str(tmp_path / "f"), "--field-nT", "45000",
                 "--field-sd-nT", "5"]) == 0
    d = json.loads((tmp_path / "f" / "calibration.json").read_text())
    assert d["diagnostics"]["field_given_by"] == "--field-nT"
    assert d["diagnostics"]["field_site_nT"] == 45000.0
    assert d["field_total_nT"]["mean"] == pytest.approx(45000.0)
    assert d["diagnostics"]["holdout"] == {"skipped": "switched off (--no-holdout)"}
    # the simulated field is 54000 nT: 45000 is 17 % off, a scale no fluxgate has (prior 2 %)
    assert any(w.startswith("units:") and "site field" in w for w in d["warnings"])
    assert main([*base, "-o", str(tmp_path / "g"), "--igrf", "48.1,11.6,500,2026-12-14"]) == 0
    d = json.loads((tmp_path / "g" / "calibration.json").read_text())
    assert d["diagnostics"]["field_given_by"] == "--igrf"
    assert 47000 < d["diagnostics"]["field_site_nT"] < 50000
    for bad, words in ((["--igrf", "48.1,11.6,2026-12-14"], "4 values"),
                       (["--igrf", "95,11.6,0,2026-12-14"], "latitude"),
                       (["--field-nT", "-3"], "> 0"),
                       (["--field-nT", "50000", "--igrf", "1,2,3,2020-01-01"], "not both")):
        capsys.readouterr()
        assert main([*base, "-o", str(tmp_path / "bad"), *bad]) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1
