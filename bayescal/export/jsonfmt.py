"""bayescal's own numbers in a small JSON document (``bayescal-export/1``).

::

    {"format": "bayescal-export/1",
     "model": "B = M (x - O)", "units": "nT", "frame": "...",
     "array": "cross4-demo", "reference": "s1", "field_total_nT": 54000.5,
     "sensors": [{"name": "s1", "offset_nT": [3], "matrix": [[3], [3], [3]],
                  "offset_sd_nT": [3] or null, "matrix_sd": [[3x3]] or null}],
     "notes": ["..."]}

``matrix`` is row-major (``matrix[i][j]`` multiplies component ``j``); the
numbers are bayescal's point estimates, written exactly (17 digits).
"""

from __future__ import annotations

import json

import numpy as np

from bayescal.export.base import Exporter, register

__all__ = ["Json"]

FORMAT = "bayescal-export/1"
FRAME = ("the reference sensor's orthogonal frame: z along its z axis, y in the plane of its "
         "y and z axes")


def _list(a):
    """A nested list of floats, NaN as None (JSON has no NaN)."""
    if a is None:
        return None
    a = np.asarray(a, float)
    return np.where(np.isfinite(a), a, None).tolist()


@register
class Json(Exporter):
    """The offsets and matrices (with their sd when sampled) as plain JSON."""

    name = "json"
    description = "json: B = matrix * (raw - offset_nT), nT (the full matrix is held)"
    comment = None

    def params(self, offset_nT, matrix):
        return {"offset_nT": np.array(offset_nT, float), "matrix": np.array(matrix, float)}

    def apply(self, params, raw_nT):
        return (np.asarray(raw_nT, float) - params["offset_nT"]) @ params["matrix"].T

    def render(self, sensors, notes):
        cal = self.cal
        doc = {"format": FORMAT, "model": "B = M (x - O)", "units": "nT", "frame": FRAME}
        if cal is not None:
            ft = cal.field_total.get("mean") if isinstance(cal.field_total, dict) else None
            doc.update({"array": cal.array, "reference": cal.reference,
                        "field_total_nT": None if ft is None else float(ft),
                        "method": cal.method, "converged": cal.converged})
        out = []
        for e in sensors:
            q = cal.sensors.get(e.name, {}) if cal is not None else {}
            out.append({"name": e.name, "offset_nT": _list(e.params["offset_nT"]),
                        "matrix": _list(e.params["matrix"]),
                        "offset_sd_nT": _list(q.get("offset_nT", {}).get("sd")),
                        "matrix_sd": _list(q.get("matrix", {}).get("sd"))})
        doc["sensors"] = out
        doc["notes"] = list(notes)
        return json.dumps(doc, indent=1, allow_nan=False) + "\n"
