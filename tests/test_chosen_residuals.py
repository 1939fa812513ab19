"""The residuals reported, checked and held out are the chosen model's, not the base model's."""

import numpy as np
import pytest
from bayes.test_selection import one_sensor
from fabricate import ONE_SENSOR_TOML

from bayescal.bayes.choose import chosen_correction
from bayescal.io.arrayfile import read_array
from bayescal.io.recording import Recording
from bayescal.pipeline import calibrate
from bayescal.simulate import simulate

ONE = ONE_SENSOR_TOML
NOISE = 2.0


@pytest.fixture(scope="module")
def nonlinear(tmp_path_factory):
    """A fluxgate with an unmodelled 50 nT axis nonlinearity, noise 2 nT, calibrated."""
    path = tmp_path_factory.mktemp("one") / "one.toml"
    path.write_text(ONE)
    arr = read_array(path)
    data, _, _ = one_sensor(n=800, noise=NOISE, nonlin=50.0, seed=3)
    rec = Recording(t=data.t, fields={"s1": data.x})
    return arr, rec, calibrate(rec, arr, seed=0).calibration


def test_in_sample_residual_is_the_chosen_models(nonlinear):
    arr, rec, cal = nonlinear
    assert "nonlinearity" in cal.diagnostics["chosen_model"]
    assert cal.residuals["model"] == cal.diagnostics["chosen_model"]
    chosen = cal.residuals["tmi_rms_nT"]["calibrated"]["s1"]
    assert chosen < 1.2 * NOISE, chosen                   # at the noise level
    # the seed paper's model (least squares) leaves the nonlinearity in the residual
    ls = calibrate(rec, arr, method="ls", holdout=False).calibration
    base = ls.residuals["tmi_rms_nT"]["calibrated"]["s1"]
    assert base > 3 * NOISE, base
    # and the chosen calibration without its terms is no better
    x = rec.stacked(["s1"])
    bare = np.sqrt(np.mean((np.linalg.norm(cal.correct(x), axis=2)
                            - cal.field_total["mean"]) ** 2))
    assert bare > 3 * NOISE, bare


def test_models_base_is_the_seed_papers_model_and_leaves_the_misfit(nonlinear):
    """--models base on one sensor: the exact one-sensor posterior of the seed paper's model."""
    arr, rec, _ = nonlinear
    cal = calibrate(rec, arr, seed=0, models="base", holdout=False).calibration
    d = cal.diagnostics
    assert d["chosen_model"] == "base" and d["converged"] and not d["model_selection"]
    assert d["engine"].startswith("one-sensor model")
    assert cal.residuals["model"] == "base"
    assert cal.residuals["tmi_rms_nT"]["calibrated"]["s1"] > 3 * NOISE
    assert d["model_checks"]["misfit"]


def test_checks_and_holdout_use_the_chosen_model(nonlinear):
    _, _, cal = nonlinear
    mc = cal.diagnostics["model_checks"]
    assert mc["model"] == cal.diagnostics["chosen_model"]
    assert mc["sensors"]["s1"]["residual_rms_nT"] < 1.2 * NOISE
    assert not mc["misfit"], mc["sensors"]["s1"]["direction"]["p_value"]
    h = cal.diagnostics["holdout"]
    assert "nonlinearity" in h["model"]
    s = h["sensors"]["s1"]
    assert s["held_out_rms_nT"] < 1.3 * NOISE and 0.8 <= s["band_coverage"] <= 0.97, s


def test_correction_is_rebuilt_from_the_json_alone(nonlinear, tmp_path):
    """The report regenerated from calibration.json sees the same residuals."""
    from bayescal.io.calibfile import read_calibration, write_calibration
    from bayescal.report.data import residual_series

    _, rec, cal = nonlinear
    write_calibration(cal, tmp_path / "calibration.json")
    back = read_calibration(tmp_path / "calibration.json")
    assert chosen_correction(back.diagnostics, rec, back.names) is not None
    r = residual_series(back, rec)["calibrated"][:, 0]
    assert np.sqrt(np.mean(r**2)) == pytest.approx(cal.residuals["tmi_rms_nT"]["calibrated"]["s1"],
                                                  rel=1e-6)


def test_report_shows_the_model_comparison(nonlinear, tmp_path):
    import pypdf

    from bayescal.report.calibration import write_report

    arr, rec, cal = nonlinear
    path = write_report(tmp_path / "r.pdf", cal, None, rec, arr)
    text = " ".join(pg.extract_text() for pg in pypdf.PdfReader(path).pages)
    assert "Model comparison (PSIS-LOO)" in text
    assert "axis nonlinearity (nonlinearity)" in text
    assert "arviz.loo" in text


def test_array_misfit_sensor_gets_its_model_and_terms(cross_array, tmp_path):
    """--models auto on a 4-sensor array: selection on the sensor the checks flag, named, and
    the array posterior sampled again with its chosen terms subtracted (plug-in)."""
    sim = simulate(cross_array, n=400, seed=1)
    x = sim.recording.fields["s3"]
    c, h = 0.5 * (x.max(0) + x.min(0)), 0.5 * (x.max(0) - x.min(0))
    z = (x - c) / h
    sim.recording.fields["s3"] = x + 50.0 * (z**2 - np.mean(z**2, axis=0))
    run = calibrate(sim.recording, cross_array, seed=0, holdout=False)
    cal = run.calibration
    dg = cal.diagnostics
    ms = dg["model_selection"]
    assert list(ms) == ["s3"], dg.get("model_selection_scope")
    assert "nonlinearity" in ms["s3"]["chosen"]
    assert any(r["model"] == "base" for r in ms["s3"]["table"])
    assert any(w.startswith("misfit: sensor s3: the data ask for axis nonlinearity")
               and "plug-in" in w for w in cal.warnings), cal.warnings
    # the array posterior with the term: s3 at the noise level (1 nT), checked clean, truth held
    assert dg["array_terms"] == {"s3": ms["s3"]["chosen"]}
    assert cal.residuals["tmi_rms_nT"]["calibrated"]["s3"] < 1.3, cal.residuals
    assert "s3: nonlinearity" in cal.residuals["model"]
    assert not dg["model_checks"]["misfit"] and "plug-in" in dg["model_checks"]["model"]
    assert cal.noise[2] < 1.3
    q = cal.sensors["s3"]["offset_nT"]
    zo = (np.asarray(q["mean"]) - sim.truth.offsets[2]) / np.asarray(q["sd"])
    assert np.all(np.abs(zo) < 4.0), zo
    # the term's own uncertainty is in s3's intervals (imputation), not in the reference's
    spread = dg["term_spread"]
    assert spread["imputations"] >= 8
    assert spread["sensors"]["s3"]["offset_sd_ratio"] > 1.05, spread
    assert spread["sensors"]["s1"]["offset_sd_ratio"] < spread["sensors"]["s3"]["offset_sd_ratio"]
    # the report's tensor is of the readings the model sees (s3's term off, as apply does):
    # in the calibration's uniform field it is near zero, and far from it with the term left in
    import copy

    from bayescal.report.data import tensor_bands

    bare = copy.deepcopy(cal)
    bare.diagnostics.pop("array_terms")
    rms = [float(np.sqrt(np.mean(tensor_bands(c, None, sim.recording)["point"] ** 2)))
           for c in (cal, bare)]
    assert rms[0] < rms[1] / 3, rms
    # and the report says what the array posterior did with s3's model
    import pypdf

    from bayescal.report.calibration import write_report

    path = write_report(tmp_path, cal, run.posterior, sim.recording, cross_array)
    text = " ".join(" ".join((pg.extract_text() or "").split())
                    for pg in pypdf.PdfReader(path).pages)
    assert "readings less the chosen correction terms of s3" in text, text[:2000]
    assert "keeps the seed paper's model" not in text
