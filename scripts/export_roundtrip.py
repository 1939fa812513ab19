"""Round-trip error of every export format on calibration recordings (issue 11, "Must show").

For each calibration folder and its recording, every format is exported and
applied the way its target applies it (the exporters' ``apply``; the tests in
tests/export/ check each against the target's formula written out again), and
the rms of ``|B_target - B_bayescal|`` (vector) and of ``|B_target| -
|B_bayescal|`` (total field) over the recording's epochs is printed, in nT.

For the targets that hold only a symmetric matrix it also compares the polar
factor (what is exported) with the two other symmetric choices: the
symmetric part ``(M + M^T) / 2`` and the least-squares symmetric affine map
fitted to bayescal's field on the recording itself.

    .venv/bin/python scripts/export_roundtrip.py /tmp/x-demo /tmp/x-demo/calibration-run.csv \
        cal hmc.csv
"""

from __future__ import annotations

import argparse

import numpy as np

from bayescal.export import FORMATS, export_calibration, get_exporter
from bayescal.export.base import polar_symmetric
from bayescal.io.calibfile import read_calibration
from bayescal.io.recording import read_recording

ORDER = ["ardupilot", "px4", "magcal", "motioncal", "c-header", "ros-yaml", "json"]


def _rms(d):
    return float(np.sqrt(np.mean(np.sum(d ** 2, axis=-1))))


def symmetric_alternatives(x, O, M):
    """(vector, total) rms in nT of the three symmetric choices on readings ``x``."""
    B = (x - O) @ M.T

    def cost(Bx):
        return (_rms(Bx - B),
                float(np.sqrt(np.mean((np.linalg.norm(Bx, axis=1)
                                       - np.linalg.norm(B, axis=1)) ** 2))))

    S = polar_symmetric(M)[1]
    out = {"polar S": cost((x - O) @ S.T), "(M+M^T)/2": cost((x - O) @ (0.5 * (M + M.T)).T)}
    idx = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
    A = np.zeros((3 * len(x), 9))
    for k, (a, b) in enumerate(idx):
        E = np.zeros((3, 3))
        E[a, b] = E[b, a] = 1
        A[:, k] = (x @ E.T).ravel()
    for j in range(3):
        A[j::3, 6 + j] = 1.0
    p = np.linalg.lstsq(A, B.ravel(), rcond=None)[0]
    Sl = np.zeros((3, 3))
    for k, (a, b) in enumerate(idx):
        Sl[a, b] = Sl[b, a] = p[k]
    out["least squares"] = cost(x @ Sl.T + p[6:])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", metavar="CALDIR REC.csv")
    args = ap.parse_args()
    if len(args.pairs) % 2:
        ap.error("give calibration folders and recordings in pairs")
    get_exporter("json")
    assert set(ORDER) == set(FORMATS)
    for folder, rec_path in zip(args.pairs[::2], args.pairs[1::2], strict=True):
        cal = read_calibration(folder)
        x = read_recording(rec_path, sensors=cal.names).stacked(cal.names)
        print(f"\n## {cal.path} on {rec_path} ({len(x)} epochs, method {cal.method})\n")
        print("| format | sensor | vector rms (nT) | total field rms (nT) | rotation not held |")
        print("|---|---|---|---|---|")
        for fmt in ORDER:
            res = export_calibration(cal, fmt, raw=x, source=rec_path)
            for e in res.sensors:
                rot = f"{e.loss.rotation_deg:.3f} deg" if e.loss.rotation_deg else "-"
                print(f"| {fmt} | {e.name} | {e.loss.vector_rms_nT:.3g} | "
                      f"{e.loss.total_rms_nT:.3g} | {rot} |")
            for s in res.left_out:
                print(f"| {fmt} | {s} | not held | | |")
        print("\nsymmetric choices (vector rms, total field rms, nT):\n")
        print("| sensor | polar S (exported) | (M+M^T)/2 | least squares |")
        print("|---|---|---|---|")
        for i, s in enumerate(cal.names):
            c = symmetric_alternatives(x[:, i], cal.offsets[i], cal.matrices[i])
            print(f"| {s} | " + " | ".join(f"{v[0]:.4g}, {v[1]:.3g}" for v in c.values()) + " |")


if __name__ == "__main__":
    main()
