"""`bayescal compare`: which of two builds is better, and how sure.

The builds are real Bayesian calibrations of simulated hardware (see
``fabricate.real_build``): one set of sensor errors, with 1 nT noise
("good"), 5 nT noise ("worse"), 1 nT again with another noise realisation
("twin", the same hardware); and, by least squares only, a sensor with 2000 nT
more offset ("biased").
"""

from __future__ import annotations

import numpy as np
import pypdf
import pytest
from fabricate import real_build, write_outdir

from bayescal.cli import main
from bayescal.io.calibfile import read_calibration
from bayescal.qa.compare import THRESHOLD, compare, prob_lower

HEADLINE = ("noise_worst", "tensor_floor")


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    return {n: real_build(n, tmp_path_factory) for n in ("good", "worse", "twin", "biased")}


@pytest.fixture(scope="module")
def outdirs(builds):
    out = {}
    for name, b in builds.items():
        assert b.rc in (0, None), b.log
        out[name], out[name + "_ls"] = b.folder, b.ls_folder
    return out


def _show(comp, title):
    print(f"\n{title}: " + ", ".join(f"{f.key} P(A better)={f.p_a_better:.3f} ({f.verdict})"
                                      for f in comp.figures))


def _fig(comp, key):
    return next(f for f in comp.figures if f.key == key)


def test_better_build_ranked_first(outdirs):
    """1 nT against 5 nT noise on the same hardware: A better on every noise figure, P > 0.95."""
    comp = compare(outdirs["good"], outdirs["worse"], seed=0)
    _show(comp, "good vs worse")
    assert comp.probabilities
    for key in (*HEADLINE, "noise:s1", "noise:s2", "noise:s3", "noise:s4"):
        f = _fig(comp, key)
        assert f.p_a_better > THRESHOLD, key
        assert f.verdict.startswith("A better (P="), key
    # the noise does not change the hardware's offsets, angles and mounting
    for key in ("offset_max", "nonorth_max", "misalignment_max"):
        assert _fig(comp, key).verdict == "no clear difference", key
    rev = compare(outdirs["worse"], outdirs["good"], seed=0)
    for key in HEADLINE:
        f = _fig(rev, key)
        assert f.p_a_better < 1 - THRESHOLD and f.verdict.startswith("B better (P="), key


def test_offset_sensor_ranked_below_by_point_values(outdirs):
    """A sensor 2000 nT further off (least squares): A lower, with no probability."""
    comp = compare(outdirs["good_ls"], outdirs["biased_ls"], seed=0)
    assert not comp.probabilities
    f = _fig(comp, "offset_max")
    assert f.p_a_better is None and f.verdict == "A lower (point values, no probability)"
    assert f.summary_b[0] - f.summary_a[0] > 1500.0


def test_same_hardware_no_clear_difference(outdirs):
    """Two recordings of the same hardware: no clear difference on the headline figures.

    Per figure, P(A better) is about uniform between two builds of the same
    hardware, so about one figure in ten shows a "clear" difference by chance;
    with these seeds that is two per-sensor noise sds (differences of ~0.04 nT
    between the two noise realisations).
    """
    comp = compare(outdirs["good"], outdirs["twin"], seed=0)
    _show(comp, "good vs twin")
    for key in HEADLINE:
        f = _fig(comp, key)
        assert f.verdict == "no clear difference", key
        assert 1 - THRESHOLD < f.p_a_better < THRESHOLD
    for key in ("offset_max", "nonorth_max", "misalignment_max"):
        assert _fig(comp, key).verdict == "no clear difference", key
    unclear = sum(f.verdict == "no clear difference" for f in comp.figures)
    assert unclear >= len(comp.figures) / 2


def test_figures_cover_the_brief(outdirs):
    comp = compare(outdirs["good"], outdirs["worse"])
    keys = {f.key for f in comp.figures}
    assert {"noise_worst", "tensor_floor", "offset_max", "nonorth_max",
            "misalignment_max"} <= keys
    assert {f"noise:{s}" for s in ("s1", "s2", "s3", "s4")} <= keys


def test_prob_lower_seeded_and_ties():
    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 1, 500), rng.normal(0.2, 1, 500)
    assert prob_lower(a, b, seed=3) == prob_lower(a, b, seed=3)
    assert prob_lower(np.ones(10), np.ones(10)) == 0.5
    assert prob_lower(np.zeros(10), np.ones(10)) == 1.0


def test_cli_compare(outdirs, tmp_path, capsys):
    pdf = tmp_path / "cmp.pdf"
    rc = main(["compare", outdirs["good"], outdirs["worse"], "-o", str(pdf)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "A better (P=" in out and "noise sd, worst sensor" in out
    assert f"{THRESHOLD}" in out  # the threshold is stated
    reader = pypdf.PdfReader(str(pdf))
    assert len(reader.pages) >= 2
    text = "\n".join(p.extract_text() for p in reader.pages)
    assert "Comparison of two array builds" in text and "P(A better)" in text
    assert "A better" in text and reader.metadata["/Author"] == "bayescal"
    assert "not recorded not recorded" not in text  # no date row: neither build is dated


def test_cli_compare_same_hardware_pdf(outdirs, tmp_path, capsys):
    pdf = tmp_path / "twin.pdf"
    assert main(["compare", outdirs["good"], outdirs["twin"], "-o", str(pdf)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("noise sd, worst sensor"))
    assert line.endswith("no clear difference")
    text = " ".join(" ".join(p.extract_text() for p in pypdf.PdfReader(str(pdf)).pages).split())
    assert "noise sd, worst sensor" in text and "no clear difference" in text


def test_cli_compare_ls_has_no_probabilities(outdirs, tmp_path, capsys):
    rc = main(["compare", outdirs["good_ls"], outdirs["worse_ls"], "-o", str(tmp_path / "c.pdf")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "probabilities are unavailable" in out
    assert "A lower (point values" in out
    assert "A better" not in out


def test_cli_compare_bad_folders(outdirs, tmp_path, capsys):
    pdf = str(tmp_path / "c.pdf")
    assert main(["compare", str(tmp_path / "nope"), outdirs["good"], "-o", pdf]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and len(err.strip().splitlines()) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["compare", outdirs["good"], str(empty), "-o", pdf]) == 2
    assert "calibration.json" in capsys.readouterr().err
    broken = tmp_path / "broken"
    write_outdir(broken, read_calibration(outdirs["good_ls"]))
    (broken / "posterior.nc").write_bytes(b"not netcdf")
    assert main(["compare", outdirs["good"], str(broken), "-o", pdf]) == 2
    err = capsys.readouterr().err
    assert "posterior" in err and len(err.strip().splitlines()) == 1


def test_compare_refuses_builds_of_different_arrays(outdirs, tmp_path, capsys):
    """A one-sensor build against a four-sensor one: exit 2, one line, no PDF."""
    import dataclasses

    from fabricate import write_outdir

    cal = read_calibration(outdirs["good_ls"])
    one = dataclasses.replace(cal, names=cal.names[:1], positions=cal.positions[:1],
                              offsets=cal.offsets[:1], matrices=cal.matrices[:1],
                              sensors={cal.names[0]: cal.sensors[cal.names[0]]},
                              residuals={})
    d = write_outdir(tmp_path / "one", one)
    pdf = tmp_path / "c.pdf"
    assert main(["compare", outdirs["good_ls"], d, "-o", str(pdf)]) == 2
    err = capsys.readouterr().err
    assert "not builds of the same array" in err and len(err.strip().splitlines()) == 1
    assert not pdf.exists()
    moved = dataclasses.replace(cal, positions=cal.positions * 2.0)
    d2 = write_outdir(tmp_path / "moved", moved)
    assert main(["compare", outdirs["good_ls"], d2, "-o", str(pdf)]) == 2
    assert "sits at" in capsys.readouterr().err
