"""MATLAB ``magcal`` (Navigation / Sensor Fusion Toolbox): ``A``, ``b``, ``expmfs``.

``[A, b, expmfs] = magcal(D)`` documents the correction as ``C = (D - b) * A``
with readings as *row* vectors in uT. bayescal's column form ``B = M (x - O)``
is then ``A = M^T`` and ``b = O``, and the whole matrix is held (magcal's own
fit returns a symmetric ``A``; the formula takes any 3x3), so nothing is lost.
``expmfs`` is the calibration's total field. Written as a MATLAB/Octave script
that fills a struct array ``cal`` (one element per sensor), doubles exactly.
"""

from __future__ import annotations

import numpy as np

from bayescal.export.base import Exporter, double_list, double_text, register

__all__ = ["MagCal"]

NT_PER_UT = 1000.0


def _row(v):
    return " ".join(double_text(x) for x in v)


@register
class MagCal(Exporter):
    """A MATLAB script with ``cal(k).A``, ``cal(k).b``, ``cal(k).expmfs``."""

    name = "magcal"
    description = ("MATLAB magcal: C = (D - b) * A, D and C row vectors in uT; A = M^T, b = O "
                   "(the full matrix is held)")
    comment = "%"

    def params(self, offset_nT, matrix):
        A = np.asarray(matrix, float).T
        return {"A": np.array(double_list(A)).reshape(3, 3),
                "b": np.array(double_list(np.asarray(offset_nT) / NT_PER_UT)),
                "expmfs": float(double_text(self.field_nT / NT_PER_UT))}

    def apply(self, params, raw_nT):
        D = np.asarray(raw_nT, float) / NT_PER_UT
        return ((D - params["b"]) @ params["A"]) * NT_PER_UT

    def render(self, sensors, notes):
        lines = []
        for e in sensors:
            k = e.index + 1
            A = e.params["A"]
            lines += [f"cal({k}).name = '{e.name}';",
                      f"cal({k}).A = [{'; '.join(_row(r) for r in A)}];",
                      f"cal({k}).b = [{_row(e.params['b'])}];",
                      f"cal({k}).expmfs = {double_text(e.params['expmfs'])};"]
        lines.append("% apply: C = (D - cal(k).b) * cal(k).A   (D: N x 3 raw readings in uT)")
        return self.comment_block(notes) + "\n".join(lines) + "\n"
