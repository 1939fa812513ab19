"""The shared parts of the export family: the polar factor, the loss, the sphere readings."""

from __future__ import annotations

import re

import numpy as np
import pytest

from bayescal.export import export_calibration
from bayescal.export.base import (
    export_loss,
    float32_text,
    polar_symmetric,
    rotation_angle_deg,
    sphere_readings,
)
from bayescal.export.cheader import CHeader


def _rot(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def test_polar_recovers_a_known_rotation_and_symmetric_factor():
    rng = np.random.default_rng(4)
    S0 = np.eye(3) + 0.03 * rng.normal(size=(3, 3))
    S0 = 0.5 * (S0 + S0.T)
    R0 = _rot([1, -2, 0.5], 1.7)
    R, S = polar_symmetric(R0 @ S0)
    assert np.allclose(R, R0, atol=1e-12) and np.allclose(S, S0, atol=1e-12)
    assert rotation_angle_deg(R) == pytest.approx(1.7, abs=1e-9)
    y = rng.normal(size=(50, 3)) * 50000
    assert np.allclose(np.linalg.norm(y @ S.T, axis=1), np.linalg.norm(y @ (R0 @ S0).T, axis=1))


def test_sphere_readings_calibrate_onto_the_sphere():
    M = np.array([[1.01, 0.002, -0.001], [0.0, 0.99, 0.003], [0.0, 0.0, 1.02]])
    O = np.array([120.0, -40.0, 7.0])
    x = sphere_readings(O, M, 51000.0, n=500)
    B = (x - O) @ M.T
    assert np.allclose(np.linalg.norm(B, axis=1), 51000.0)
    assert np.abs(B.mean(axis=0)).max() < 51000.0 * 0.01  # directions cover the sphere


def test_float32_text_reads_back_as_the_float32():
    for v in (0.993715079373344, -31.18686885362564, 1e-7, 54000.48):
        assert np.float32(float32_text(v)) == np.float32(v)


def test_loss_of_a_lossless_target_is_rounding_only():
    M = _rot([0, 0, 1], 2.0) @ np.diag([1.01, 0.98, 1.0])
    O = np.array([10.0, 20.0, -30.0])
    x = sphere_readings(O, M, 50000.0, n=300)
    ex = CHeader()
    loss = export_loss(ex, ex.params(O, M), O, M, x, "test")
    assert loss.vector_rms_nT < 1e-9 and loss.rotation_deg == 0


def test_symmetric_target_loss_is_the_rotation(cross_cal_ls):
    """On a full sphere, |(R^T - I) B| rms is 2 sin(theta/2) |B| sqrt(2/3) for a rotation theta."""
    res = export_calibration(cross_cal_ls, "px4")
    F = cross_cal_ls.field_total["mean"]
    for e in res.sensors:
        th = np.radians(e.loss.rotation_deg)
        expect = 2 * np.sin(th / 2) * F * np.sqrt(2 / 3)
        assert e.loss.vector_rms_nT == pytest.approx(expect, rel=0.02)
        assert e.loss.total_rms_nT < 0.05


def test_identifiers_are_valid_and_unique():
    from bayescal.export.cheader import c_identifier
    from bayescal.export.rosyaml import ros_name

    taken = []
    for name in ("s-1", "s_1", "1st", "mag x"):
        ident = c_identifier(name, taken)
        assert re.fullmatch(r"[A-Z_][A-Z0-9_]*", ident) and ident not in taken
        taken.append(ident)
    assert ros_name("9 axis") == "s9_axis"


def test_yaml_floats_have_a_dot():
    from bayescal.export.rosyaml import yaml_float

    for v in (3e-08, 1e20, -2e-9, 0.5, 1.0):
        s = yaml_float(v)
        assert "." in s.split("e")[0] and float(s) == v


def test_ardupilot_says_when_offsets_are_beyond_its_limit(cross_cal_ls):
    import copy

    cal = copy.deepcopy(cross_cal_ls)
    cal.offsets[0] = [250000.0, 0.0, 0.0]  # 2500 mG
    res = export_calibration(cal, "ardupilot")
    assert any("COMPASS_OFFS_MAX" in n and n.startswith("s1") for n in res.messages)
    assert "COMPASS_OFS_X -2500" in res.text
    res = export_calibration(cross_cal_ls, "ardupilot")
    assert not any("COMPASS_OFFS_MAX" in n for n in res.messages)


def test_a_sensor_mounted_rotated_is_said(cross_cal_ls):
    import copy

    cal = copy.deepcopy(cross_cal_ls)
    cal.matrices[1] = _rot([0, 0, 1], 90.0) @ cal.matrices[1]  # s2 turned 90 deg about z
    res = export_calibration(cal, "px4")
    e = res.sensors[1]
    assert e.loss.rotation_deg == pytest.approx(90.0, abs=1.5)
    assert e.loss.vector_rms_nT > 0.5 * cal.field_total["mean"]  # the loss says it, too
    assert any(n.startswith("s2: its axes are 9") for n in res.messages)
    assert not any("its axes are" in n for n in export_calibration(cross_cal_ls, "px4").messages)
