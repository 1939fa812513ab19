"""Export of a real one-sensor calibration: the HMC5883L turned through the full sphere.

Converted and calibrated (least squares) through the command line, then
exported to ArduPilot and applied the way ArduPilot applies it: the total
field is kept to float32 rounding; what is lost is the rotation of the polar
decomposition, as stated.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from export_targets import ardupilot_correct, check_symmetric_target, stated

from bayescal.cli import main
from bayescal.io.calibfile import read_calibration
from bayescal.io.recording import read_recording


@pytest.fixture(scope="module")
def hmc(real_data_dir, tmp_path_factory):
    src = real_data_dir / "hmc5883l_sensor_fusion" / "full-sphere_hmc5883l_mag.csv"
    if not src.exists():
        pytest.skip(f"{src} not present")
    d = tmp_path_factory.mktemp("hmc")
    rec, arr, out = d / "hmc.csv", d / "hmc.toml", d / "cal"
    assert main(["convert", str(src), "--preset", "hmc5883l", "-o", str(rec),
                 "--array-out", str(arr)]) == 0
    assert main(["calibrate", str(rec), "--array", str(arr), "-o", str(out), "--method", "ls",
                 "--no-report"]) == 0
    return rec, out


def test_hmc5883l_ardupilot(hmc, capsys):
    rec, out = hmc
    assert main(["export", str(out), "--format", "ardupilot", "--recording", str(rec)]) == 0
    text = capsys.readouterr().out
    params = {k: float(v) for k, v in re.findall(r"^(COMPASS_\w+) (\S+)$", text, re.M)}
    cal = read_calibration(out)
    x = read_recording(rec, sensors=cal.names).stacked(cal.names)[:, 0]
    B = (x - cal.offsets[0]) @ cal.matrices[0].T
    check_symmetric_target(ardupilot_correct(params, 0, x), B, cal.matrices[0],
                           stated(text)["s1"])
    assert np.isfinite(list(params.values())).all()
