"""Each export format, applied the way its target applies it, reproduces bayescal's field.

The target's formula is written out here again from the target's own source
or documentation (not taken from bayescal.export), applied to the exported
*text* (parsed back) and compared with ``M (x - O)``: within rounding for a
target that holds the full matrix; for a target that holds a symmetric matrix
only, the total field within rounding, the vector equal to ``R^T B`` (the
rotation of the polar decomposition is what is lost) and the rms difference
equal to the loss the file states.
"""

from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess

import numpy as np
import pytest
from export_targets import ardupilot_correct, check_symmetric_target, stated

from bayescal.cli import main
from bayescal.io.calibfile import write_calibration
from bayescal.io.recording import write_recording


@pytest.fixture(scope="module")
def folder(tmp_path_factory, cross_cal_ls, cross_sim):
    d = tmp_path_factory.mktemp("cal")
    write_calibration(cross_cal_ls, d / "calibration.json")
    write_recording(cross_sim.recording, d / "rec.csv")
    return d


def export(folder, fmt, *extra):
    out = folder / f"out-{fmt}.txt"
    rc = main(["export", str(folder), "--format", fmt, "--recording", str(folder / "rec.csv"),
               "-o", str(out), *extra])
    assert rc == 0
    return out.read_text(encoding="utf-8")


def truth(cal, sim):
    """bayescal's calibrated field of every epoch (N, S, 3) and the raw readings."""
    x = sim.recording.stacked(cal.names)
    return np.einsum("sij,nsj->nsi", cal.matrices, x - cal.offsets[None]), x


# --- ArduPilot: AP_Compass_Backend::correct_field, float32 -----------------------------

def test_ardupilot(folder, cross_cal_ls, cross_sim):
    text = export(folder, "ardupilot")
    params = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.split()
            params[name] = float(value)
    assert len(params) == 3 * 10  # three compasses: OFS, DIA, ODI (x3) and SCALE
    assert "COMPASS_OFS2_X" in params and "COMPASS_ODI3_Z" in params
    assert "s4: not exported" in text
    B, x = truth(cross_cal_ls, cross_sim)
    loss = stated(text)
    for i in range(3):
        s = cross_cal_ls.names[i]
        Bt = ardupilot_correct(params, i, x[:, i])
        check_symmetric_target(Bt, B[:, i], cross_cal_ls.matrices[i], loss[s])
    # the sign convention: ArduPilot adds its offsets, so OFS = -O (in mG)
    assert params["COMPASS_OFS_X"] == pytest.approx(-cross_cal_ls.offsets[0, 0] / 100, rel=1e-6)


def test_ardupilot_sensor_choice(folder, cross_cal_ls, cross_sim):
    text = export(folder, "ardupilot", "--sensor", "s4")
    params = dict(line.split() for line in text.splitlines() if line and line[0] != "#")
    assert set(params) == {f"COMPASS_{k}_{a}" for k in ("OFS", "DIA", "ODI") for a in "XYZ"} | {
        "COMPASS_SCALE"}
    params = {k: float(v) for k, v in params.items()}
    B, x = truth(cross_cal_ls, cross_sim)
    Bt = ardupilot_correct(params, 0, x[:, 3])
    check_symmetric_target(Bt, B[:, 3], cross_cal_ls.matrices[3], stated(text)["s4"])


# --- PX4: calibration::Magnetometer::Correct, float32, QGC parameter file ---------------

def test_px4(folder, cross_cal_ls, cross_sim):
    text = export(folder, "px4")
    params = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            vid, cid, name, value, typ = line.split("\t")
            assert (vid, cid, typ) == ("1", "1", "9")
            params[name] = np.float32(value)
    B, x = truth(cross_cal_ls, cross_sim)
    loss = stated(text)
    for i, s in enumerate(cross_cal_ls.names):
        p = {k: params[f"CAL_MAG{i}_{k}"] for k in
             ("XOFF", "YOFF", "ZOFF", "XSCALE", "YSCALE", "ZSCALE", "XODIAG", "YODIAG", "ZODIAG")}
        off = np.array([p["XOFF"], p["YOFF"], p["ZOFF"]], np.float32)
        scale = np.array([[p["XSCALE"], p["XODIAG"], p["YODIAG"]],
                          [p["XODIAG"], p["YSCALE"], p["ZODIAG"]],
                          [p["YODIAG"], p["ZODIAG"], p["ZSCALE"]]], np.float32)
        raw_G = (x[:, i] / 1e5).astype(np.float32)
        Bt = ((raw_G - off) @ scale.T).astype(np.float64) * 1e5
        check_symmetric_target(Bt, B[:, i], cross_cal_ls.matrices[i], loss[s])
        assert off[0] == pytest.approx(cross_cal_ls.offsets[i, 0] / 1e5, rel=1e-6)  # subtracted


# --- MATLAB magcal: C = (D - b) * A, row vectors, uT -------------------------------------

def test_magcal(folder, cross_cal_ls, cross_sim):
    text = export(folder, "magcal")
    B, x = truth(cross_cal_ls, cross_sim)
    for i, s in enumerate(cross_cal_ls.names):
        k = i + 1
        assert re.search(rf"^cal\({k}\)\.name = '{s}';", text, re.M)
        A_txt = re.search(rf"^cal\({k}\)\.A = \[(.*)\];", text, re.M)[1]
        A = np.array([[float(v) for v in row.split()] for row in A_txt.split(";")])
        b = np.array([float(v) for v in re.search(rf"^cal\({k}\)\.b = \[(.*)\];", text,
                                                  re.M)[1].split()])
        D = x[:, i] / 1000.0
        C = (D - b) @ A
        assert np.abs(C * 1000.0 - B[:, i]).max() < 1e-6
        assert stated(text)[s][0] < 1e-6


# --- MotionCal: Bc = invW (Bs - V), uT; its 68-byte calibration packet --------------------

def motioncal_crc(data):
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc >> 1) ^ 0xA001) if crc & 1 else (crc >> 1)
    return crc


def test_motioncal(folder, cross_cal_ls, cross_sim):
    text = export(folder, "motioncal")
    packets = [bytes.fromhex(m) for m in re.findall(r"packet \(68 bytes, hex\): ([0-9a-f ]+)",
                                                    text)]
    assert len(packets) == len(cross_cal_ls.names)
    B, x = truth(cross_cal_ls, cross_sim)
    loss = stated(text)
    for i, (s, pk) in enumerate(zip(cross_cal_ls.names, packets, strict=True)):
        assert len(pk) == 68 and pk[:2] == bytes([117, 84])
        assert motioncal_crc(pk[:66]) == pk[66] | (pk[67] << 8)
        f = np.array(struct.unpack("<16f", pk[2:66]), np.float32)
        assert not f[:6].any()  # no accelerometer or gyroscope offsets
        V, field = f[6:9], f[9]
        w = f[10:16]  # [0][0] [1][1] [2][2] [0][1] [0][2] [1][2]
        invW = np.array([[w[0], w[3], w[4]], [w[3], w[1], w[5]], [w[4], w[5], w[2]]])
        assert field == pytest.approx(cross_cal_ls.field_total["mean"] / 1000, rel=1e-6)
        Bc = ((x[:, i] / 1000.0).astype(np.float32) - V) @ invW.T
        check_symmetric_target(Bc.astype(np.float64) * 1000.0, B[:, i],
                               cross_cal_ls.matrices[i], loss[s])


# --- C header: compiled by the C compiler, the formula written here in C ---------------

@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_c_header(folder, cross_cal_ls, cross_sim, tmp_path):
    text = export(folder, "c-header")
    (tmp_path / "cal.h").write_text(text, encoding="utf-8")
    B, x = truth(cross_cal_ls, cross_sim)
    n = 200
    for i, s in enumerate(cross_cal_ls.names):
        ident = s.upper()
        prog = f"""#include <stdio.h>
#include "cal.h"
int main(void) {{
    double r[3];
    while (scanf("%lf %lf %lf", &r[0], &r[1], &r[2]) == 3) {{
        double d[3], o[3];
        for (int k = 0; k < 3; k++) d[k] = r[k] - BAYESCAL_{ident}_HARD_IRON[k];
        for (int k = 0; k < 3; k++) {{
            o[k] = 0.0;
            for (int j = 0; j < 3; j++) o[k] += BAYESCAL_{ident}_SOFT_IRON[k][j] * d[j];
        }}
        printf("%.17g %.17g %.17g\\n", o[0], o[1], o[2]);
    }}
    return 0;
}}
"""
        (tmp_path / "t.c").write_text(prog, encoding="utf-8")
        subprocess.run(["cc", "-std=c99", "-Wall", "-Werror", "-o", str(tmp_path / "t"),
                        str(tmp_path / "t.c")], check=True, cwd=tmp_path)
        stdin = "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in x[:n, i])
        out = subprocess.run([str(tmp_path / "t")], input=stdin, capture_output=True, text=True,
                             check=True).stdout
        Bt = np.array([[float(v) for v in line.split()] for line in out.splitlines()])
        assert Bt.shape == (n, 3)
        assert np.abs(Bt - B[:n, i]).max() < 1e-6


# --- ROS 2 magnetometer_pipeline: field = scaling * (field - bias), tesla ----------------

def test_ros_yaml(folder, cross_cal_ls, cross_sim):
    text = export(folder, "ros-yaml")
    B, x = truth(cross_cal_ls, cross_sim)
    blocks = re.split(r"^/(\w+)/magnetometer_bias_remover:.*$", text, flags=re.M)[1:]
    nodes = dict(zip(blocks[::2], blocks[1::2], strict=True))
    assert list(nodes) == cross_cal_ls.names
    for i, s in enumerate(cross_cal_ls.names):
        body = nodes[s]
        assert "  ros__parameters:" in body
        bias = np.array([float(re.search(rf"initial_mag_bias_{a}: (\S+)", body)[1]) for a in "xyz"])
        scaling = np.array([float(v) for v in re.search(
            r"initial_mag_scaling_matrix: \[(.*)\]", body)[1].split(",")]).reshape(3, 3)
        field_T = x[:, i] * 1e-9
        Bt = (field_T - bias) @ scaling.T  # Eigen row-major map, scaling * (field - bias)
        assert np.abs(Bt * 1e9 - B[:, i]).max() < 1e-6
    for v in re.findall(r"(?:bias_[xyz]: |[\[,] ?)([-0-9.e+]+)", text):
        assert "." in v.split("e")[0]  # a YAML 1.1 float, not a string


# --- json: bayescal's own numbers -----------------------------------------------------

def test_json(folder, cross_cal_ls, cross_sim):
    doc = json.loads(export(folder, "json"))
    assert doc["format"] == "bayescal-export/1" and doc["units"] == "nT"
    B, x = truth(cross_cal_ls, cross_sim)
    assert [e["name"] for e in doc["sensors"]] == cross_cal_ls.names
    for i, e in enumerate(doc["sensors"]):
        Bt = (x[:, i] - np.array(e["offset_nT"])) @ np.array(e["matrix"]).T
        assert np.abs(Bt - B[:, i]).max() < 1e-9
    assert stated("\n".join(doc["notes"]))["s1"][0] < 1e-9
