"""MotionCal (Paul Stoffregen; NXP sensor fusion): hard iron ``V``, soft iron ``invW``, field ``B``.

MotionCal and the libraries that take its calibration (NXP fusion ``fInvertMagCal``,
Adafruit_Sensor_Calibration) correct as ``Bc = invW * (Bs - V)``, column
vectors in uT. MotionCal sends the calibration to the device as a 68-byte
packet: signature ``117 84``, then 16 little-endian float32 -- accelerometer
offsets (3, zero here), gyroscope offsets (3, zero), ``V`` (3), ``B`` (1),
``invW`` [0][0], [1][1], [2][2], [0][1], [0][2], [1][2] -- and a CRC-16
(polynomial 0xA001, initial 0xFFFF, low byte first) of the 66 bytes before
it. Only six soft-iron numbers travel, so ``invW`` is symmetric: the polar
factor ``S`` of ``M = R S`` is exported. The file gives MotionCal's display
values and the packet in hex, per sensor.
"""

from __future__ import annotations

import struct

import numpy as np

from bayescal.export.base import Exporter, float32_list, float32_text, polar_symmetric, register

__all__ = ["MotionCal", "crc16", "packet"]

NT_PER_UT = 1000.0
SIGNATURE = bytes([117, 84])


def crc16(data, crc=0xFFFF):
    """MotionCal's CRC-16 (reflected polynomial 0xA001) of ``data``."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def packet(V, invW, B):
    """The 68-byte calibration packet MotionCal sends (accelerometer and gyroscope zero)."""
    W = np.asarray(invW, float)
    floats = [0.0] * 6 + list(V) + [B, W[0, 0], W[1, 1], W[2, 2], W[0, 1], W[0, 2], W[1, 2]]
    body = SIGNATURE + struct.pack("<16f", *floats)
    c = crc16(body)
    return body + bytes([c & 0xFF, c >> 8])


@register
class MotionCal(Exporter):
    """MotionCal's V, invW and B, and its 68-byte calibration packet."""

    name = "motioncal"
    description = ("MotionCal: Bc = invW * (Bs - V), uT, invW symmetric (6 numbers in the packet); "
                   "float32")
    symmetric = True

    def params(self, offset_nT, matrix):
        _, S = polar_symmetric(matrix)
        return {"V": float32_list(np.asarray(offset_nT) / NT_PER_UT),
                "invW": np.array(float32_list(S)).reshape(3, 3),
                "B": float(float32_text(self.field_nT / NT_PER_UT))}

    def apply(self, params, raw_nT):
        x = np.asarray(raw_nT, float) / NT_PER_UT - np.asarray(params["V"])
        return (x @ np.asarray(params["invW"]).T) * NT_PER_UT

    def render(self, sensors, notes):
        lines = []
        for e in sensors:
            p = e.params
            W = p["invW"]
            pk = packet(p["V"], W, p["B"])
            lines += [f"# sensor {e.name}",
                      "Magnetic Offset (uT): " + " ".join(float32_text(v) for v in p["V"]),
                      "Magnetic Mapping (invW):"]
            lines += ["  " + " ".join(float32_text(v) for v in row) for row in W]
            lines += [f"Magnetic Field (uT): {float32_text(p['B'])}",
                      "Calibration packet (68 bytes, hex): " + pk.hex(" "),
                      ""]
        return self.comment_block(notes) + "\n".join(lines)
