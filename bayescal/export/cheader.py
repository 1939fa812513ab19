"""A C header: per sensor ``HARD_IRON[3]`` and ``SOFT_IRON[3][3]`` doubles, in nT.

``B = SOFT_IRON * (raw - HARD_IRON)``, ``SOFT_IRON[row][col]``, raw and B in
nT: bayescal's ``O`` and ``M`` unchanged, written with 17 significant digits
(a C compiler reads them back as exactly the same doubles). Sensor names
become upper-case C identifiers: ``BAYESCAL_<NAME>_HARD_IRON``.
"""

from __future__ import annotations

import re

import numpy as np

from bayescal.export.base import Exporter, double_list, double_text, register

__all__ = ["CHeader", "c_identifier"]


def c_identifier(name, taken=()):
    """``name`` as an upper-case C identifier fragment, unique among ``taken``."""
    s = re.sub(r"[^0-9A-Za-z]", "_", str(name)).upper() or "SENSOR"
    if s[0].isdigit():
        s = "S" + s
    base, k = s, 2
    while s in taken:
        s, k = f"{base}_{k}", k + 1
    return s


@register
class CHeader(Exporter):
    """A C header of static const double arrays."""

    name = "c-header"
    description = ("C header: B = SOFT_IRON * (raw - HARD_IRON), nT, SOFT_IRON[row][col] "
                   "(the full matrix is held)")
    comment = "//"

    def params(self, offset_nT, matrix):
        return {"hard_iron": np.array(double_list(offset_nT)),
                "soft_iron": np.array(double_list(matrix)).reshape(3, 3)}

    def apply(self, params, raw_nT):
        return (np.asarray(raw_nT, float) - params["hard_iron"]) @ params["soft_iron"].T

    def render(self, sensors, notes):
        taken = []
        lines = ["#ifndef BAYESCAL_CALIBRATION_H", "#define BAYESCAL_CALIBRATION_H", ""]
        for e in sensors:
            ident = c_identifier(e.name, taken)
            taken.append(ident)
            hi = ", ".join(double_text(v) for v in e.params["hard_iron"])
            rows = ",\n    ".join("{" + ", ".join(double_text(v) for v in r) + "}"
                                  for r in e.params["soft_iron"])
            lines += [f"/* sensor {e.name} */",
                      f"static const double BAYESCAL_{ident}_HARD_IRON[3] = {{{hi}}};",
                      f"static const double BAYESCAL_{ident}_SOFT_IRON[3][3] = {{\n    {rows}}};",
                      ""]
        lines += ["/* out = soft_iron * (raw - hard_iron), nT */",
                  "static inline void bayescal_correct(const double hard_iron[3],",
                  "                                    const double soft_iron[3][3],",
                  "                                    const double raw[3], double out[3])",
                  "{",
                  "    double d[3];",
                  "    for (int i = 0; i < 3; i++) d[i] = raw[i] - hard_iron[i];",
                  "    for (int i = 0; i < 3; i++)",
                  "        out[i] = soft_iron[i][0] * d[0] + soft_iron[i][1] * d[1]"
                  " + soft_iron[i][2] * d[2];",
                  "}",
                  "",
                  "#endif /* BAYESCAL_CALIBRATION_H */"]
        return self.comment_block(notes) + "\n".join(lines) + "\n"
