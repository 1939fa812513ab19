"""`bayescal compare`: which of two builds is better, and how sure."""

from __future__ import annotations

import numpy as np
import pypdf
import pytest
from fabricate import build, cross, fabricate_posterior, hardware, with_noise, write_outdir

from bayescal.cli import main
from bayescal.compare import THRESHOLD, compare, prob_lower


@pytest.fixture(scope="module")
def outdirs(tmp_path_factory):
    """Builds of one simulated hardware: 1 nT, 5 nT and 1 nT again (another noise seed)."""
    array = cross()
    errors = hardware(array, seed=123)
    root = tmp_path_factory.mktemp("compare")
    out = {}
    for name, noise, seed in (("good", 1.0, 1), ("worse", 5.0, 2), ("twin", 1.0, 3)):
        cal, rec = build(array, with_noise(errors, noise), n=1500, seed=seed)
        bcal, post = fabricate_posterior(cal, rec, chains=4, draws=100, seed=seed)
        out[name] = write_outdir(root / name, bcal, post)
        out[name + "_ls"] = write_outdir(root / (name + "_ls"), cal)
    return out


def _fig(comp, key):
    return next(f for f in comp.figures if f.key == key)


def test_better_build_ranked_first(outdirs):
    comp = compare(outdirs["good"], outdirs["worse"], seed=0)
    assert comp.probabilities
    for key in ("noise_worst", "tensor_floor", "noise:s1", "noise:s2", "noise:s3", "noise:s4"):
        f = _fig(comp, key)
        assert f.p_a_better > THRESHOLD, key
        assert f.verdict.startswith("A better (P="), key
    rev = compare(outdirs["worse"], outdirs["good"], seed=0)
    f = _fig(rev, "noise_worst")
    assert f.p_a_better < 1 - THRESHOLD and f.verdict.startswith("B better (P=")


def test_same_hardware_no_clear_difference(outdirs):
    comp = compare(outdirs["good"], outdirs["twin"], seed=0)
    assert _fig(comp, "noise_worst").verdict == "no clear difference"
    assert _fig(comp, "tensor_floor").verdict == "no clear difference"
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
    write_outdir(broken, __import__("bayescal").read_calibration(outdirs["good_ls"]))
    (broken / "posterior.nc").write_bytes(b"not netcdf")
    assert main(["compare", outdirs["good"], str(broken), "-o", pdf]) == 2
    err = capsys.readouterr().err
    assert "posterior" in err and len(err.strip().splitlines()) == 1
