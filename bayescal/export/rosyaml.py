"""ROS 2 parameter YAML for ``magnetometer_pipeline``'s ``magnetometer_bias_remover`` (tesla).

The node (ctu-vras / compass, ROS 2) corrects ``sensor_msgs/MagneticField``
(tesla, REP 103) as ``field = scaling * (field - bias)`` with parameters
``initial_mag_bias_x/y/z`` (double) and ``initial_mag_scaling_matrix``
(double[9], row-major). So ``bias = O`` and ``scaling = M`` in tesla
(1 T = 1e9 nT): the full matrix is held. One node entry per sensor,
``/<sensor>/magnetometer_bias_remover``; load with ``--params-file``.
"""

from __future__ import annotations

import re

import numpy as np

from bayescal.export.base import Exporter, register

__all__ = ["RosYaml", "yaml_float"]

NT_PER_T = 1e9


def yaml_float(v):
    """A float that every YAML resolver reads as a float (always a '.' in the mantissa)."""
    s = repr(float(v))
    if "e" in s and "." not in s.split("e")[0]:
        m, e = s.split("e")
        s = f"{m}.0e{e}"
    return s


def ros_name(name, taken=()):
    """``name`` as a ROS name token (letters, digits, underscores; not starting with a digit)."""
    s = re.sub(r"[^0-9A-Za-z_]", "_", str(name)) or "sensor"
    if s[0].isdigit():
        s = "s" + s
    base, k = s, 2
    while s in taken:
        s, k = f"{base}_{k}", k + 1
    return s


@register
class RosYaml(Exporter):
    """ROS 2 ``ros__parameters`` YAML, one node per sensor."""

    name = "ros-yaml"
    description = ("ROS 2 magnetometer_pipeline: field = scaling * (field - bias), tesla, "
                   "initial_mag_scaling_matrix row-major (the full matrix is held)")

    def params(self, offset_nT, matrix):
        return {"bias": [float(yaml_float(v / NT_PER_T)) for v in np.ravel(offset_nT)],
                "scaling": [float(yaml_float(v)) for v in np.ravel(matrix)]}

    def apply(self, params, raw_nT):
        S = np.asarray(params["scaling"]).reshape(3, 3)  # row-major
        x = np.asarray(raw_nT, float) / NT_PER_T - np.asarray(params["bias"])
        return (x @ S.T) * NT_PER_T

    def render(self, sensors, notes):
        taken, lines = [], []
        for e in sensors:
            node = ros_name(e.name, taken)
            taken.append(node)
            b = e.params["bias"]
            lines += [f"/{node}/magnetometer_bias_remover:   # bayescal sensor {e.name}",
                      "  ros__parameters:",
                      f"    initial_mag_bias_x: {yaml_float(b[0])}",
                      f"    initial_mag_bias_y: {yaml_float(b[1])}",
                      f"    initial_mag_bias_z: {yaml_float(b[2])}",
                      "    initial_mag_scaling_matrix: ["
                      + ", ".join(yaml_float(v) for v in e.params["scaling"]) + "]"]
        return self.comment_block(notes) + "\n".join(lines) + "\n"
