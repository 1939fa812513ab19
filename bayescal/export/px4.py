"""PX4: ``CAL_MAGn_XOFF``.., ``CAL_MAGn_XSCALE``.., ``CAL_MAGn_XODIAG``.. in a QGroundControl file.

PX4 corrects a magnetometer (``calibration::Magnetometer::Correct``) as::

    field_G = rotation * (scale * (raw_G - offset))

with ``offset = CAL_MAGn_{X,Y,Z}OFF`` (gauss, subtracted, so ``OFF = O``), and
``scale`` symmetric: diagonal ``CAL_MAGn_{X,Y,Z}SCALE``, off-diagonal
``CAL_MAGn_XODIAG`` (0,1), ``YODIAG`` (0,2), ``ZODIAG`` (1,2). The polar factor
``S`` of ``M = R S`` is exported; ``rotation`` is ``CAL_MAGn_ROT`` (a discrete
orientation), so the numbers hold with ``ROT`` none. Parameters are float32;
PX4 holds four magnetometers (n = 0..3) and uses slot n only for the device
whose id is ``CAL_MAGn_ID`` (set on the vehicle; bayescal does not know it).
The file is QGroundControl's parameter file: ``vehicle component name value
type`` separated by tabs, type 9 = float32.
"""

from __future__ import annotations

import numpy as np

from bayescal.export.base import (
    Exporter,
    float32_list,
    float32_text,
    off_diagonal,
    polar_symmetric,
    register,
)

__all__ = ["PX4"]

NT_PER_GAUSS = 1e5


@register
class PX4(Exporter):
    """PX4 parameters as a QGroundControl ``.params`` file."""

    name = "px4"
    description = ("PX4: field_G = S * (raw_G - CAL_MAGn_OFF), S symmetric from CAL_MAGn_SCALE "
                   "(diagonal) and CAL_MAGn_ODIAG (X=xy, Y=xz, Z=yz); 1 G = 1e5 nT; float32; "
                   "for CAL_MAGn_ROT none and no power compensation; "
                   "set CAL_MAGn_ID on the vehicle")
    max_sensors = 4
    symmetric = True

    def params(self, offset_nT, matrix):
        _, S = polar_symmetric(matrix)
        return {"OFF": float32_list(np.asarray(offset_nT) / NT_PER_GAUSS),
                "SCALE": float32_list(np.diag(S)),
                "ODIAG": float32_list(off_diagonal(S))}

    def apply(self, params, raw_nT):
        sx, sy, sz = params["SCALE"]
        a, b, c = params["ODIAG"]
        scale = np.array([[sx, a, b], [a, sy, c], [b, c, sz]])
        x = np.asarray(raw_nT, float) / NT_PER_GAUSS - np.asarray(params["OFF"])
        return (x @ scale.T) * NT_PER_GAUSS

    def check(self, e):
        if any(v <= 0 for v in e.params["SCALE"]):
            return [f"{e.name}: a CAL_MAG SCALE is <= 0: PX4 ignores the scale then"]
        return []

    def render(self, sensors, notes):
        lines = ["#", "# Vehicle-Id Component-Id Name Value Type"]
        for e in sensors:
            lines.append(f"# CAL_MAG{e.index} = bayescal sensor {e.name}")
            for key in ("OFF", "SCALE", "ODIAG"):
                for k, ax in enumerate("XYZ"):
                    name = f"CAL_MAG{e.index}_{ax}{key}"
                    lines.append(f"1\t1\t{name}\t{float32_text(e.params[key][k])}\t9")
        return self.comment_block(notes) + "\n".join(lines) + "\n"
