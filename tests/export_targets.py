"""What the export targets do with the numbers, written out again for the tests.

Each function is the target's own formula (from its source or documentation),
not bayescal.export's, so a test that applies an export with it checks the
export against the target, not against itself.
"""

from __future__ import annotations

import re

import numpy as np
import pytest


def stated(text):
    """{sensor: (vector rms, total-field rms)} from the loss lines of an export."""
    pat = r"(\S+): loss (\S+) nT rms \(vector\), (\S+) nT \(total field\)"
    return {m[1]: (float(m[2]), float(m[3])) for m in re.finditer(pat, text)}


def polar_rotation(M):
    U, _, Vt = np.linalg.svd(M)
    return U @ Vt


def rms(a):
    return float(np.sqrt(np.mean(np.sum(np.asarray(a) ** 2, axis=-1))))


def check_symmetric_target(Bt, B, M, loss):
    """A symmetric-matrix target: |Bt| = |B|, Bt = R^T B, rms |Bt - B| is the stated loss."""
    tot = np.abs(np.linalg.norm(Bt, axis=1) - np.linalg.norm(B, axis=1))
    assert tot.max() < 0.05  # float32 rounding of ~54000 nT
    R = polar_rotation(M)
    assert np.abs(Bt - B @ R).max() < 0.05  # B @ R == (R^T B^T)^T
    vec = rms(Bt - B)
    assert vec > 1.0  # the rotation really is lost (the test arrays are misaligned)
    assert vec == pytest.approx(loss[0], rel=6e-3)
    assert loss[1] < 0.05


def ardupilot_correct(params, compass, raw_nT):
    n = "" if compass == 0 else str(compass + 1)

    def v(key):
        return np.array([params[f"COMPASS_{key}{n}_{a}"] for a in "XYZ"], np.float32)

    ofs, dia, odi = v("OFS"), v("DIA"), v("ODI")
    scale = np.float32(params.get(f"COMPASS_SCALE{n}", 0.0))
    mag = (raw_nT / 100.0).astype(np.float32)  # milligauss
    mag = mag + ofs
    if scale != 0:
        mag = mag * scale
    mat = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]],
                    [odi[1], odi[2], dia[2]]], np.float32)
    return (mag @ mat.T).astype(np.float64) * 100.0


