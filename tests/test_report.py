"""The calibration report PDF: pages, text, metadata, reproducibility, odd arrays."""

from __future__ import annotations

import time

import numpy as np
import pypdf
import pytest
from fabricate import RING, build, cross, fabricate_posterior, hardware

from bayescal.arrayfile import array_from_dict, read_array
from bayescal.report import write_report


def _text(path):
    reader = pypdf.PdfReader(str(path))
    return reader, [p.extract_text() for p in reader.pages]


@pytest.fixture(scope="module")
def array():
    return cross()


@pytest.fixture(scope="module")
def ls_build(array):
    return build(array, hardware(array), n=1500, seed=4)


@pytest.fixture(scope="module")
def bayes_build(ls_build):
    """A Bayesian calibration with a fabricated posterior of the engine's shape."""
    cal, rec = ls_build
    bcal, post = fabricate_posterior(cal, rec, chains=4, draws=100, seed=5)
    return bcal, post, rec


@pytest.fixture(scope="module")
def ls_pdf(tmp_path_factory, array, ls_build):
    cal, rec = ls_build
    path = tmp_path_factory.mktemp("ls") / "report.pdf"
    write_report(path, cal, None, rec, array)
    return _text(path)


@pytest.fixture(scope="module")
def bayes_pdf(tmp_path_factory, array, bayes_build):
    cal, post, rec = bayes_build
    path = tmp_path_factory.mktemp("bayes") / "report.pdf"
    t0 = time.perf_counter()
    write_report(path, cal, post, rec, array)
    seconds = time.perf_counter() - t0
    return (*_text(path), seconds)


def test_ls_report_has_every_page(ls_pdf, ls_build):
    _reader, pages = ls_pdf
    cal, _ = ls_build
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


def test_ls_report_headline_numbers(ls_pdf, ls_build):
    _, pages = ls_pdf
    cal, _ = ls_build
    tcal = cal.residuals["tensor_rms_nT_per_m"]["calibrated"]
    floor = cal.residuals["tensor_noise_floor_nT_per_m"]
    assert f"{tcal:.2f}" in pages[0] and f"{floor:.2f}" in pages[0]
    for s in cal.names:
        assert f"{cal.residuals['tmi_rms_nT']['calibrated'][s]:.3f}" in pages[0]


def test_report_metadata_fixed(ls_pdf):
    reader, _ = ls_pdf
    md = reader.metadata
    assert md["/Author"] == "bayescal"
    assert "cross4-demo" in md["/Title"]
    assert md["/Subject"]
    assert md["/CreationDate"].startswith("D:2000")  # no date recorded: a fixed one
    box = reader.pages[0].mediabox
    assert abs(float(box.width) - 595.4) < 1 and abs(float(box.height) - 841.7) < 1  # A4


def test_bayes_report(bayes_pdf, bayes_build):
    _reader, pages, seconds = bayes_pdf
    cal, _, _ = bayes_build
    assert len(pages) >= 8
    text = "\n".join(pages)
    assert "CONVERGED" in pages[0] and "NOT CONVERGED" not in pages[0]
    assert "R-hat" in text and "bulk ESS" in text
    assert "traces and ranks" in text
    assert "Posterior pairs: sensor s2" in text and "draws of sensor s2" in text
    assert "band half-width" in text
    # the offset's HDI of sensor s2 is printed
    lo, hi = cal.sensors["s2"]["offset_nT"]["hdi90"][0]
    assert f"{lo:.3f}" in text and f"{hi:.3f}" in text
    assert seconds < 10.0


def test_not_converged_report(tmp_path, array, bayes_build):
    cal, _, rec = bayes_build
    bad, post = fabricate_posterior(cal, rec, chains=4, draws=60, seed=6, converged=False)
    assert bad.diagnostics["rhat_max"] > 1.01
    path = write_report(tmp_path, bad, post, None, array)
    assert path.endswith("report.pdf")
    _, pages = _text(path)
    assert "NOT CONVERGED" in pages[0]
    assert "Do not use these numbers" in pages[0]
    text = "\n".join(pages)
    assert "CHECK" in text  # flagged rows in the convergence table
    assert "CONVERGENCE:" in pages[-1] and "more epochs or more steps" in pages[-1]
    assert "No recording was given" in text


def test_report_reproducible_and_dated(tmp_path, array, ls_build):
    import copy

    cal = copy.deepcopy(ls_build[0])
    cal.diagnostics["created"] = "2026-12-14T10:30:00+00:00"
    a, b = tmp_path / "a.pdf", tmp_path / "b.pdf"
    write_report(a, cal, None, None, array)
    write_report(b, cal, None, None, array)
    assert a.read_bytes() == b.read_bytes()
    reader, pages = _text(a)
    assert len(pages) >= 6
    assert reader.metadata["/CreationDate"].startswith("D:20261214")
    assert "2026-12-14" in pages[0]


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
