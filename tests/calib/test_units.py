"""Units and field sanity: a disagreement is said with its cause; arbitrary units calibrate."""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.calib.units import field_sanity, fold_scale, likely_cause


def test_causes():
    assert likely_cause(1e5, "value").startswith("units:") and "gauss" in likely_cause(1e5, "x")
    assert "uT" in likely_cause(1.02e3, "value")
    assert likely_cause(4.05, "value").startswith("scale per count")
    assert likely_cause(0.25, "value").startswith("scale per count")
    assert "site field" in likely_cause(1.3, "value")
    assert "F_ref" in likely_cause(1.3, "F_ref")


def test_agreement_and_disagreement():
    U = np.eye(3)[None] * 1.001
    rep, w = field_sanity(U, 50000.0, 20.0, "value", [0.01], ["s1"])
    assert rep["sensors"]["s1"]["agrees"] and w == [] and rep["arbitrary_factor"] is None
    rep, w = field_sanity(np.eye(3)[None] * 1.25, 50000.0, 20.0, "value", [0.01], ["s1"])
    assert not rep["sensors"]["s1"]["agrees"] and len(w) == 1 and "site field" in w[0]
    assert rep["arbitrary_factor"] is None  # 1.25 could still be a scale error
    rep, w = field_sanity(np.eye(3)[None] * 1e5, 50000.0, 20.0, "value", [0.05], ["s1"])
    assert "gauss" in w[0] and rep["arbitrary_factor"] == pytest.approx(1e5)
    # a poorly covering recording: the raw magnitude, not the ill-posed fit, is judged
    rep, w = field_sanity(np.eye(3)[None] * 7.0, 50000.0, 0.0, "F_ref", [0.01], ["s1"],
                          adequate=[False], raw=[50100.0], offset_sds=[100.0])
    assert rep["sensors"]["s1"]["agrees"] and rep["arbitrary_factor"] is None


def test_fold_scale():
    O, M = fold_scale(np.array([[10.0, 0, 0]]), np.eye(3)[None], 4.0)
    x = np.array([3.0, 1.0, 2.0])
    assert np.allclose(M[0] @ (x - O[0]), np.eye(3) @ (4.0 * x - np.array([10.0, 0, 0])))


def test_recording_in_arbitrary_units_calibrates_to_the_site_field(cross_array):
    """Counts at 0.37 nT each: calibrated to the site field, with a 'units' warning."""
    from bayescal.pipeline import calibrate
    from bayescal.simulate import simulate

    sim = simulate(cross_array, n=600, noise_nT=1.0, attitudes="sphere", seed=4)
    rec = sim.recording
    counts = type(rec)(t=rec.t, fields={k: v / 0.37 for k, v in rec.fields.items()},
                       metadata=dict(rec.metadata))
    cal = calibrate(counts, cross_array, method="ls", holdout=False).calibration
    u = cal.diagnostics["units"]
    assert u["applied_factor"] == pytest.approx(0.37, rel=0.01)
    assert any("arbitrary units" in w for w in cal.warnings)
    b = cal.correct(counts.stacked(cross_array.names))
    assert np.allclose(np.linalg.norm(b, axis=2).mean(), cross_array.field.total(), rtol=1e-4)
    assert np.max(cal.residuals["tmi_rms_nT"]["calibrated"]["s1"]) < 3.0
