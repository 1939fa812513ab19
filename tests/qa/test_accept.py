"""`bayescal accept`: the spec, the probabilities, the verdicts, the certificate, the exit codes.

The builds are real calibrations of simulated hardware (see
``fabricate.real_build``), Bayesian: a good build (1 nT noise), the same
hardware with sensor s3 at 10 nT ("noisy") and the good recording sampled
for too few steps ("unconverged"); least squares: the good build and the
same hardware with sensor s2 2000 nT further off on x ("biased").
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pypdf
import pytest
from fabricate import ROOT, build, hardware, real_build, write_outdir

from bayescal.cli import main
from bayescal.errors import InputError
from bayescal.io.arrayfile import array_from_dict
from bayescal.io.draws import Draws, LoadedResult, draws_from_point, load_result
from bayescal.qa.accept import evaluate, read_spec, spec_from_dict

SPEC = os.path.join(ROOT, "data", "acceptance-spec.toml")


@pytest.fixture(scope="module")
def outdirs(tmp_path_factory):
    out = {}
    for name in ("good", "noisy", "biased", "unconverged"):
        b = real_build(name, tmp_path_factory)
        assert b.rc == {"unconverged": 3, "biased": None}.get(name, 0), b.log
        out[name], out[name + "_ls"] = b.folder, b.ls_folder
        if name == "good":
            out["cal"] = b.ls_cal
    return out


def _pdf_text(path):
    r = pypdf.PdfReader(str(path))
    return " ".join(" ".join(p.extract_text() for p in r.pages).split())


def _lines(out):
    return [x for x in out.splitlines() if x.startswith(("PASS", "FAIL"))]


def test_example_spec_passes_good_build(outdirs, capsys, tmp_path):
    cert = tmp_path / "cert.pdf"
    rc = main(["accept", outdirs["good"], "--spec", SPEC, "-o", str(cert)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "overall: PASS" in out
    for key in read_spec(SPEC).requirements:
        line = next(x for x in out.splitlines() if f" {key} " in x)
        assert line.startswith("PASS") and "P=1.000" in line
    assert "FAIL" not in _pdf_text(cert)


def test_good_build_passes(outdirs, capsys, tmp_path):
    """A spec written out requirement by requirement (all but the TMI residual) passes too."""
    spec = tmp_path / "spec.toml"
    doc = read_spec(SPEC)
    spec.write_text("[acceptance]\nprobability = 0.95\n[requirements]\n" + "".join(
        f"{k} = {v!r}\n" for k, v in doc.requirements.items() if k != "tmi_rms_nT_max"))
    rc = main(["accept", outdirs["good"], "--spec", str(spec)])
    out = capsys.readouterr().out
    assert rc == 0, out
    draws = json.loads((Path(outdirs["good"]) / "calibration.json").read_text())[
        "diagnostics"]["draws"]
    assert "overall: PASS" in out and f"{draws} draws" in out
    lines = _lines(out)
    assert len(lines) == len(doc.requirements) - 1
    assert all(x.startswith("PASS") and "P=1.000" in x for x in lines), out
    cert = os.path.join(outdirs["good"], "certificate.pdf")
    text = _pdf_text(cert)
    assert "Acceptance certificate" in text and "PASS" in text and "cross4-demo" in text
    assert "offset_abs_max_nT" in text and "spec.toml" in text
    assert f"CONVERGED, {draws} draws" in text
    assert "FAIL" not in text


def test_borderline_limit_gives_a_probability(outdirs):
    """A limit at the posterior median of the worst noise sd holds in about half the draws."""
    loaded = load_result(outdirs["good"])
    worst = loaded.draws["noise_nT"].max(axis=1)
    lim = float(np.median(worst))
    r = evaluate(loaded, spec_from_dict({"requirements": {"noise_nT_max": lim}})).results[0]
    print(f"\nnoise_nT_max = {lim:.4f} nT: P = {r.probability:.3f}, per sensor {r.per_sensor}")
    assert r.sampled and 0.4 < r.probability < 0.6 and not r.passed
    hi = float(np.quantile(worst, 0.99))
    r = evaluate(loaded, spec_from_dict({"requirements": {"noise_nT_max": hi}})).results[0]
    assert r.passed and 0.95 < r.probability < 1.0


def test_ls_uses_point_values_and_says_so(outdirs, capsys, tmp_path):
    cert = tmp_path / "c.pdf"
    rc = main(["accept", outdirs["good_ls"], "--spec", SPEC, "-o", str(cert)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "probability not available" in out and "point estimate" in out
    assert "probability is NOT available" in _pdf_text(cert)


def test_noisy_sensor_fails(outdirs, capsys):
    rc = main(["accept", outdirs["noisy"], "--spec", SPEC])
    out = capsys.readouterr().out
    assert rc == 1
    line = next(x for x in out.splitlines() if " noise_nT_max " in x)
    assert line.startswith("FAIL") and "(s3)" in line and "P=0.000" in line
    for key in ("offset_abs_max_nT", "scale_error_max", "nonorthogonality_max_deg",
                "misalignment_max_deg"):  # the hardware is as good as before
        line = next(x for x in out.splitlines() if f" {key} " in x)
        assert line.startswith("PASS") and "P=1.000" in line, key
    assert "overall: FAIL" in out
    text = _pdf_text(os.path.join(outdirs["noisy"], "certificate.pdf"))
    assert "FAIL" in text and "noise_nT_max" in text


def test_offset_sensor_fails(outdirs, capsys, tmp_path):
    cert = tmp_path / "biased.pdf"
    rc = main(["accept", outdirs["biased_ls"], "--spec", SPEC, "-o", str(cert)])
    out = capsys.readouterr().out
    assert rc == 1
    line = next(x for x in out.splitlines() if " offset_abs_max_nT " in x)
    assert line.startswith("FAIL") and "(s2 x)" in line and "P=0 (point estimate" in line
    assert "overall: FAIL (1 of 7 requirements failed)" in out
    assert "FAIL" in _pdf_text(cert)


def test_not_converged_cannot_pass(outdirs, capsys):
    rc = main(["accept", outdirs["unconverged"], "--spec", SPEC])
    out = capsys.readouterr().out
    assert rc == 1
    assert "did not converge" in out and "overall: FAIL" in out
    text = _pdf_text(os.path.join(outdirs["unconverged"], "certificate.pdf"))
    assert "did not converge" in text and "FAIL" in text and "NOT CONVERGED" in text


@pytest.mark.parametrize("body, needle", [
    ("[requirements]\nnoise_max = 3.0\n", "noise_max"),
    ("[acceptance]\nprob = 0.9\n[requirements]\nnoise_nT_max = 3.0\n", "prob"),
    ("[extra]\nx = 1\n[requirements]\nnoise_nT_max = 3.0\n", "extra"),
    ("[acceptance]\nprobability = 1.5\n[requirements]\nnoise_nT_max = 3.0\n", "probability"),
    ("[acceptance]\nprobability = 'high'\n[requirements]\nnoise_nT_max = 3.0\n", "probability"),
    ("[requirements]\nnoise_nT_max = -1.0\n", "noise_nT_max"),
    ("[requirements]\nnoise_nT_max = true\n", "noise_nT_max"),
    ("[requirements]\n", "empty"),
    ("[acceptance]\nprobability = 0.9\n", "requirements"),
    ("requirements = [1\n", "TOML"),
])
def test_bad_spec_exits_2(outdirs, tmp_path, capsys, body, needle):
    spec = tmp_path / "spec.toml"
    spec.write_text(body)
    rc = main(["accept", outdirs["good"], "--spec", str(spec)])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and str(spec) in err
    assert len(err.strip().splitlines()) == 1


def test_missing_inputs_exit_2(outdirs, tmp_path, capsys):
    assert main(["accept", str(tmp_path / "none"), "--spec", SPEC]) == 2
    assert "none" in capsys.readouterr().err
    assert main(["accept", outdirs["good_ls"], "--spec", str(tmp_path / "no.toml")]) == 2
    assert "no.toml" in capsys.readouterr().err


def test_tensor_requirement_needs_a_tensor(tmp_path, capsys):
    doc = {"name": "tri", "reference": "a", "field": {"total_nT": 50000.0},
           "sensors": [{"name": n, "position_m": p}
                       for n, p in (("a", [0.1, 0, 0]), ("b", [0, 0.1, 0]), ("c", [-0.1, 0, 0]))]}
    tri = array_from_dict(doc)
    cal, _ = build(tri, hardware(tri, seed=2), n=600, seed=2)
    d = write_outdir(tmp_path / "tri", cal)
    assert main(["accept", d, "--spec", SPEC]) == 2
    assert "tensor" in capsys.readouterr().err


# Hand-made draws, not a posterior: these check how a requirement is evaluated on draws
# with a chosen structure (independent per-sensor failures, a known rotation angle),
# which no real posterior of a good or bad build gives on purpose.
def _loaded(cal, values, chains=4):
    return LoadedResult(calibration=cal, posterior=None,
                        draws=Draws(names=list(cal.names), values=values, chains=chains),
                        folder="x")


def test_probability_is_for_all_sensors_at_once(outdirs):
    """Each sensor holds in 97 % of draws, independently: jointly only ~88 %: FAIL at 0.95."""
    cal = outdirs["cal"]
    rng = np.random.default_rng(0)
    D, S = 4000, len(cal.names)
    noise = np.where(rng.random((D, S)) < 0.97, 1.0, 5.0)
    spec = spec_from_dict({"acceptance": {"probability": 0.95},
                           "requirements": {"noise_nT_max": 3.0}})
    r = evaluate(_loaded(cal, {"noise_nT": noise, "offset_nT": np.zeros((D, S, 3))}),
                 spec).results[0]
    assert all(abs(p - 0.97) < 0.02 for p in r.per_sensor.values())
    assert abs(r.probability - 0.97 ** S) < 0.02
    assert not r.passed and r.sampled


def test_misalignment_is_the_rotation_angle(outdirs):
    cal = outdirs["cal"]
    D, S = 100, len(cal.names)
    mis = np.zeros((D, S, 3))
    mis[:, 1] = 0.8  # each component 0.8 deg, the rotation angle 1.39 deg
    spec = spec_from_dict({"requirements": {"misalignment_max_deg": 1.2}})
    assert spec.probability == 0.95
    r = evaluate(_loaded(cal, {"misalignment_deg": mis, "offset_nT": np.zeros((D, S, 3))}),
                 spec).results[0]
    assert r.probability == 0.0 and r.per_sensor["s1"] == 1.0 and r.per_sensor["s2"] == 0.0


def test_scale_error_is_abs_k_minus_one(outdirs):
    cal = outdirs["cal"]
    point = draws_from_point(cal)
    worst = float(np.max(np.abs(point["scale"] - 1.0)))
    for lim, ok in ((worst * 1.01, True), (worst * 0.99, False)):
        spec = spec_from_dict({"requirements": {"scale_error_max": lim}})
        r = evaluate(LoadedResult(cal, None, point, "x"), spec).results[0]
        assert r.passed is ok and r.probability == float(ok) and not r.sampled


def test_read_spec_example():
    spec = read_spec(SPEC)
    assert spec.probability == 0.95
    assert list(spec.requirements) == ["offset_abs_max_nT", "scale_error_max",
                                       "nonorthogonality_max_deg", "misalignment_max_deg",
                                       "noise_nT_max", "tmi_rms_nT_max", "tensor_rms_nT_per_m_max"]
    with pytest.raises(InputError, match="unknown key 'foo'"):
        spec_from_dict({"requirements": {"foo": 1.0}}, "s.toml")
