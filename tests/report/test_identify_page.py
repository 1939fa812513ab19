"""The report's identifiability page: the named combination and the ridge on a planar turn."""

from __future__ import annotations

import subprocess

import pytest

from bayescal.pipeline import calibrate
from bayescal.report.calibration import write_report
from bayescal.simulate import simulate


def _pdf_text(path):
    try:
        return subprocess.run(["pdftotext", str(path), "-"], capture_output=True, text=True,
                              check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("pdftotext is not available")


def test_planar_report_names_the_determined_combination(cross_array, tmp_path):
    sim = simulate(cross_array, n=600, noise_nT=1.0, attitudes="planar", seed=2,
                   ranges="fluxgate")
    cal, post = calibrate(sim.recording, cross_array, seed=0, max_seconds=60)
    path = write_report(tmp_path / "r.pdf", cal, post, sim.recording, cross_array)
    text = _pdf_text(path)
    assert "What the data determine" in text
    assert "s1: k_z (x_z - O_z)" in text and "the ridge" in text
    assert "undetermined" in text
