"""The calibration report PDF: pages, text, metadata, reproducibility, odd arrays.

The Bayesian reports come from real calibrations (``bayescal calibrate`` on
simulated builds, see ``fabricate.real_build``); the least-squares ones from
the same recordings.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pypdf
import pytest
from fabricate import RING, build, cross, hardware, real_build

from bayescal.io.arrayfile import array_from_dict, read_array
from bayescal.report.calibration import write_report
from bayescal.report.data import report_date


def _text(path):
    reader = pypdf.PdfReader(str(path))
    return reader, [p.extract_text() for p in reader.pages]


@pytest.fixture(scope="module")
def array():
    return cross()


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A good build, calibrated by ``bayescal calibrate`` with its report.pdf."""
    return real_build("good", tmp_path_factory)


@pytest.fixture(scope="module")
def ls_pdf(tmp_path_factory, array, good):
    path = tmp_path_factory.mktemp("ls") / "report.pdf"
    write_report(path, good.ls_cal, None, good.recording, array)
    return _text(path)


@pytest.fixture(scope="module")
def bayes_pdf(good):
    """The report.pdf that ``bayescal calibrate`` wrote."""
    assert good.rc == 0, good.log
    return _text(f"{good.folder}/report.pdf")


def test_ls_report_has_every_page(ls_pdf, good):
    _reader, pages = ls_pdf
    cal = good.ls_cal
    assert len(pages) >= 6
    text = "\n".join(pages)
    for want in ("Calibration report", "NOT SAMPLED", "Attitude coverage", "Sensor parameters",
                 "Total-field residual", "Convergence", "No sampling was done", "Posterior pairs",
                 "Gradient tensor over the recording", "Warnings", "offset (nT)",
                 "non-orthogonality (deg)", "misalignment (deg)", "noise sd (nT)", "90 % HDI"):
        assert want in text, want
    for s in cal.names:
        assert f"Sensor {s}" in text
    assert "–" in pages[2]  # sd and HDI absent for least squares
    assert "CONVERGED" not in pages[0]


def test_ls_report_headline_numbers(ls_pdf, good):
    _, pages = ls_pdf
    cal = good.ls_cal
    tcal = cal.residuals["tensor_rms_nT_per_m"]["calibrated"]
    floor = cal.residuals["tensor_noise_floor_nT_per_m"]
    assert f"{tcal:.2f}" in pages[0] and f"{floor:.2f}" in pages[0]
    for s in cal.names:
        assert f"{cal.residuals['tmi_rms_nT']['calibrated'][s]:.3f}" in pages[0]


def test_report_metadata_fixed(ls_pdf):
    reader, pages = ls_pdf
    md = reader.metadata
    assert md["/Author"] == "bayescal"
    assert "cross4-demo" in md["/Title"]
    assert md["/Subject"]
    assert md["/CreationDate"].startswith("D:2000")  # no date recorded: a fixed one
    # no date recorded: no "date" row on the summary, only the running header says so
    assert "not recorded in the calibration" not in pages[0]
    assert "date not recorded" in pages[0]
    box = reader.pages[0].mediabox
    assert abs(float(box.width) - 595.4) < 1 and abs(float(box.height) - 841.7) < 1  # A4


def test_bayes_report(bayes_pdf, good):
    """The real engine's report: sensors, parameter tables with HDIs, verdict, convergence."""
    _reader, pages = bayes_pdf
    cal = good.cal
    assert cal.method == "bayes" and cal.converged
    assert len(pages) >= 8
    text = "\n".join(pages)
    assert "CONVERGED" in pages[0] and "NOT CONVERGED" not in pages[0]
    # the method line names the path the draws came from, not always emcee
    path = cal.diagnostics["posterior_path"]
    want = {"psis": "Gaussian checked by PSIS", "mcmc": "emcee on the exact posterior"}
    assert want[path] in " ".join(pages[0].split()), pages[0]
    assert want[{"psis": "mcmc", "mcmc": "psis"}[path]] not in " ".join(pages[0].split())
    # page 1's R-hat is the worst over the sampled parameters and the convergence table
    from bayescal.io.posterior import read_posterior
    from bayescal.report.data import convergence_table, table_extremes

    worst = max(cal.diagnostics["rhat_max"],
                table_extremes(convergence_table(read_posterior(good.folder), cal.names))[0])
    assert f"R-hat max {worst:.4f}" in pages[0]
    assert f"R-hat max {worst:.4f}" in "\n".join(pages[1:])  # the convergence page says the same
    assert "Model checks" in text and "no structure beyond noise" in text
    assert "not recorded in the calibration" not in pages[0]
    assert "total field from the array file's site value" in pages[0]
    for s in cal.names:
        assert f"Sensor {s}" in text
        assert f"{cal.residuals['tmi_rms_nT']['calibrated'][s]:.3f}" in pages[0]
    assert "Sensor s1 (reference)" in text
    assert "R-hat" in text and "bulk ESS" in text and "0 row(s) flagged" in text
    assert "traces and ranks" in text
    assert "Posterior pairs: sensor s2" in text and "draws of sensor s2" in text
    assert "move together with the site total field" in text  # no F_ref: k tied to F
    assert "band half-width" in text
    # the parameter table prints each sensor's HDIs (offsets to 0.001 nT: sd ~0.02 nT)
    for s in cal.names:
        for lo, hi in cal.sensors[s]["offset_nT"]["hdi90"]:
            assert f"[{lo:.3f}, {hi:.3f}]" in text, s
    lo, hi = cal.sensors["s3"]["noise_nT"]["hdi90"]
    assert f"[{lo:.3f}, {hi:.3f}]" in text
    assert "No warnings" in pages[-1]


def test_not_converged_report(tmp_path, array, tmp_path_factory):
    """A real posterior cut short (200 steps): exit 3 and a report that says so."""
    bad = real_build("unconverged", tmp_path_factory)
    assert bad.rc == 3 and "did not converge" in bad.log
    cal = bad.cal
    assert not cal.converged and cal.diagnostics["rhat_max"] > 1.01
    path = write_report(tmp_path, cal, bad.posterior, None, array)
    assert path.endswith("report.pdf")
    _, pages = _text(path)
    assert "NOT CONVERGED" in pages[0]
    assert "Do not use these numbers" in pages[0]
    text = "\n".join(pages)
    assert "CHECK" in text  # flagged rows in the convergence table
    assert "CONVERGENCE:" in pages[-1] and "did NOT converge" in pages[-1]
    assert pages[-1].count("CONVERGENCE:") == 1  # the engine's warning, not a second copy
    assert "No recording was given" in text


def test_report_reproducible_and_dated(tmp_path, array, good):
    """The same calibration gives the same bytes; a recorded date is shown and stamped."""
    cal = copy.deepcopy(good.ls_cal)
    cal.diagnostics["created"] = "2026-12-14T10:30:00+00:00"
    a, b = tmp_path / "a.pdf", tmp_path / "b.pdf"
    write_report(a, cal, None, None, array)
    write_report(b, cal, None, None, array)
    assert a.read_bytes() == b.read_bytes()
    reader, pages = _text(a)
    assert len(pages) >= 6
    assert reader.metadata["/CreationDate"].startswith("D:20261214")
    assert "2026-12-14T10:30" in pages[0] and "date not recorded" not in pages[0]


def test_report_date_from_the_recording(good):
    """Without one in the calibration, the recording's metadata date (acquire's ``started``)."""
    assert report_date(good.ls_cal, good.recording) is None
    rec = dataclasses.replace(good.recording,
                              metadata={**good.recording.metadata,
                                        "started": "2026-12-14T10:30:00.000+00:00"})
    assert report_date(good.ls_cal, rec) == "2026-12-14T10:30:00.000+00:00"


def test_report_ring8_and_planar_coverage_warning(tmp_path):
    ring = read_array(RING)
    cal, rec = build(ring, hardware(ring, seed=3), n=400, seed=3, attitudes="planar")
    assert cal.warnings  # planar turns leave parameters undetermined
    path = write_report(tmp_path / "ring.pdf", cal, None, rec, ring)
    _, pages = _text(path)
    text = "\n".join(pages)
    for s in ring.names:
        assert f"Sensor {s}" in text
    assert "poorly determined" in text and "COVERAGE:" in pages[-1]
    assert "undet." in text


def test_report_three_sensors_no_tensor(tmp_path):
    doc = {"name": "tri", "reference": "a", "field": {"total_nT": 50000.0},
           "sensors": [{"name": n, "position_m": p}
                       for n, p in (("a", [0.1, 0, 0]), ("b", [0, 0.1, 0]), ("c", [-0.1, 0, 0]))]}
    tri = array_from_dict(doc)
    cal, rec = build(tri, hardware(tri, seed=2), n=600, seed=2)
    assert "tensor_rms_nT_per_m" not in cal.residuals
    path = write_report(tmp_path / "tri.pdf", cal, None, rec, tri)
    _, pages = _text(path)
    assert len(pages) >= 6
    assert "No tensor" in "\n".join(pages)
    assert np.isfinite(cal.noise).all()


def test_rhat_one_rounding_one_comparison():
    """A value printed 1.0100 is never flagged, one printed 1.0101 always is."""
    from bayescal.report.data import flagged, rhat_text

    assert rhat_text(1.010049) == "1.0100" and not flagged(1.010049, 1000, 1000)
    assert rhat_text(1.010051) == "1.0101" and flagged(1.010051, 1000, 1000)
    assert flagged(1.0, 399, 1000) and not flagged(float("nan"), 1000, 1000)


def test_verdict_agrees_with_the_table(good):
    """CONVERGED with a flagged derived quantity says so on page 1 too."""
    from bayescal.report.pages import verdict

    cal = good.cal
    table = {"scale": {"rhat": [1.0, 1.0101, 1.0, 1.0], "ess_bulk": [900] * 4,
                       "ess_tail": [900] * 4}}
    _word, why = verdict(cal, table)
    assert "1.0101" in why and "1 derived quantity" in why


@pytest.mark.parametrize("n", [1, 2])
def test_report_one_sensor_fits_it(tmp_path, n):
    """One- and two-sensor arrays (the real recordings' case): no crash, no tensor page,
    misalignment rows only for a sensor that has one, the model checks page."""
    doc = {"name": "small", "reference": "s1", "sensor_type": "mems",
           "field": {"total_nT": 50000.0, "sd_nT": 100.0},
           "sensors": [{"name": f"s{k + 1}", "position_m": [0.1 * k, 0, 0]} for k in range(n)]}
    one = array_from_dict(doc)
    cal, rec = build(one, hardware(one, seed=4), n=800, seed=4)
    path = write_report(tmp_path / "one.pdf", cal, None, rec, one)
    _, pages = _text(path)
    text = "\n".join(pages)
    assert ("No tensor: a single sensor" if n == 1 else "No tensor: an array of 2") in text
    assert "Gradient tensor over the recording" not in text
    assert text.count("misalignment (deg)") == n - 1
    assert "Model checks" in text and "Held-out validation" in text
    assert [f"page {k}" in p for k, p in enumerate(pages, 1)] == [True] * len(pages)


def test_method_line_names_a_proposal_placed_by_the_walkers():
    """A posterior whose PSIS proposal was fitted to emcee's walkers says so, with its k-hat."""
    from types import SimpleNamespace

    from bayescal.report.pages import method_text

    d = {"posterior_path": "psis", "psis_proposal": "walkers", "psis_khat": 0.53}
    cal = SimpleNamespace(method="bayes", diagnostics=d, names=["a", "b"])
    text = method_text(cal)
    assert "a Student-t from emcee checked by PSIS, k-hat 0.53" in text
    assert "whole array" in text
    d["psis_proposal"] = "ridge"
    assert "Gaussian checked by PSIS" in method_text(cal)


def test_summary_names_the_sensor_type_chosen_from_the_data(tmp_path, good, array):
    """An array file without sensor_type: page 1 names the type the engine chose from the
    data, not the array file's default."""
    import copy

    cal = copy.deepcopy(good.ls_cal)
    cal.diagnostics = dict(cal.diagnostics or {}, sensor_type_chosen={
        s: {"sensor_type": "mems", "source": "data"} for s in cal.names})
    from bayescal.io.draws import draws_from_point
    from bayescal.report.layout import PdfDoc
    from bayescal.report.pages import summary_page

    path = tmp_path / "page1.pdf"   # page 1 alone (the whole report takes ~20 s)
    with PdfDoc(str(path), "t", "s") as doc:
        summary_page(doc, cal, draws_from_point(cal), None, good.recording, array)
    first = _text(path)[1][0]
    assert "mems (from the data)" in first
    assert f"{array.sensor_type}:" not in first.split("reference")[0]


def test_long_bias_check_reason_is_cut_to_its_first_clause():
    """The convergence table's cell does not wrap: a long reason keeps its first clause."""
    from bayescal.pipeline import NO_BIAS_CHECK
    from bayescal.report.data import first_clause

    assert len(NO_BIAS_CHECK) > 60
    cut = first_clause(NO_BIAS_CHECK)
    assert cut == "the field directions' density is conditional ..."
    assert first_clause("the attitudes cover the sphere") == "the attitudes cover the sphere"
