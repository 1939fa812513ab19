"""ArduPilot (AP_Compass): ``COMPASS_OFS*``, ``COMPASS_DIA*``, ``COMPASS_ODI*``, ``COMPASS_SCALE*``.

ArduPilot corrects a compass (``AP_Compass_Backend::correct_field``) as::

    mag += offsets                       # COMPASS_OFS_X/Y/Z, milligauss
    mag *= scale_factor                  # COMPASS_SCALE (0: no scaling)
    mag  = mat * mag                     # mat = [[DIA_X, ODI_X, ODI_Y],
                                         #        [ODI_X, DIA_Y, ODI_Z],
                                         #        [ODI_Y, ODI_Z, DIA_Z]]

so the offsets are added (``OFS = -O``), in milligauss (1 mG = 100 nT), and the
matrix is symmetric: the polar factor ``S`` of ``M = R S`` is exported. The
parameters are float32. Compasses are ``COMPASS_*`` (first), ``COMPASS_*2``,
``COMPASS_*3``; ArduPilot holds three. ArduPilot rotates the raw field (the
driver's board orientation, then ``COMPASS_ORIENT`` for an external compass or
``AHRS_ORIENTATION`` for an internal one) *before* this correction: the
numbers hold for readings in the axes the recording was made in, i.e. with
the orientation settings under which the recording's axes are ArduPilot's.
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

__all__ = ["ArduPilot"]

NT_PER_MG = 100.0
OFFS_MAX_MG = 1800.0  # COMPASS_OFFS_MAX default: larger offsets fail ArduPilot's pre-arm check


@register
class ArduPilot(Exporter):
    """ArduPilot parameter file: one ``NAME VALUE`` line per parameter."""

    name = "ardupilot"
    description = ("ArduPilot: field_mG = mat * (COMPASS_SCALE * (raw_mG + COMPASS_OFS)), "
                   "mat symmetric from COMPASS_DIA (diagonal) and COMPASS_ODI (XY, XZ, YZ); "
                   "1 mG = 100 nT; float32; raw in the recording's axes (orientation applied "
                   "before), no motor compensation")
    max_sensors = 3
    symmetric = True

    def params(self, offset_nT, matrix):
        _, S = polar_symmetric(matrix)
        return {"OFS": float32_list(-np.asarray(offset_nT) / NT_PER_MG),
                "DIA": float32_list(np.diag(S)),
                "ODI": float32_list(off_diagonal(S)),
                "SCALE": 1.0}

    def apply(self, params, raw_nT):
        dx, dy, dz = params["DIA"]
        ox, oy, oz = params["ODI"]
        mat = np.array([[dx, ox, oy], [ox, dy, oz], [oy, oz, dz]])
        mag = np.asarray(raw_nT, float) / NT_PER_MG + np.asarray(params["OFS"])
        if params["SCALE"]:
            mag = mag * params["SCALE"]
        return (mag @ mat.T) * NT_PER_MG

    @staticmethod
    def names(index):
        """ArduPilot's parameter names of compass ``index`` (0-based)."""
        n = "" if index == 0 else str(index + 1)
        out = {}
        for key in ("OFS", "DIA", "ODI"):
            for k, ax in enumerate("XYZ"):
                out[(key, k)] = f"COMPASS_{key}{n}_{ax}"
        out[("SCALE", 0)] = f"COMPASS_SCALE{n}"
        return out

    def check(self, e):
        """Notes on numbers ArduPilot will refuse or that its own calibration would not give."""
        out = []
        if max(abs(v) for v in e.params["OFS"]) > OFFS_MAX_MG:
            out.append(f"{e.name}: offsets beyond {OFFS_MAX_MG:g} mG (COMPASS_OFFS_MAX "
                       "default): ArduPilot's pre-arm check will refuse them")
        if (any(not 0.8 <= v <= 1.2 for v in e.params["DIA"])
                or any(abs(v) > 0.2 for v in e.params["ODI"])):
            out.append(f"{e.name}: DIA outside 0.8..1.2 or ODI outside +-0.2 (the range "
                       "ArduPilot's own calibration accepts; correct_field applies any)")
        return out

    def render(self, sensors, notes):
        lines = []
        for e in sensors:
            names = self.names(e.index)
            lines.append(f"# compass {e.index + 1} = bayescal sensor {e.name}")
            for key in ("OFS", "DIA", "ODI"):
                for k in range(3):
                    lines.append(f"{names[(key, k)]} {float32_text(e.params[key][k])}")
            lines.append(f"{names[('SCALE', 0)]} {float32_text(e.params['SCALE'])}")
        return self.comment_block(notes) + "\n".join(lines) + "\n"
