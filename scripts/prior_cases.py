#!/usr/bin/env python
"""Issue 9's cases for the priors, the conflict check and identifiability, measured.

Simulated (truth from the hardware ranges, ``bayescal.simulate.HARDWARE_RANGES``;
array files without ``sensor_type`` unless said):

- planar turn, cross of 4, 1 nT, 1000 epochs, ``--draws`` hardware draws;
- +-10 deg tilt, 1500 epochs; 40 epochs, full sphere;
- MEMS-sized errors, 300 nT noise, 600 epochs, full sphere.

For each: coverage of the 90 % intervals (offsets, matrix entries), z rms,
the held-out total-field residual of a fresh recording of the same kind against
what the true calibration leaves, the sensor type chosen, prior conflicts, the
identifiability summary (smallest measured posterior/prior sd ratio of an
undetermined direction), the exit status (0, or the exception).

Real (when ``../shared/data/real`` is present): every recording converted with
its preset, calibrated with the array file's ``sensor_type`` line removed (the
type must come from the data), against least squares.

Usage::

    python scripts/prior_cases.py [--draws 3] [--no-real] [--out reports/prior_cases.json]
"""

from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import bayescal  # noqa: E402
from bayescal.io.arrayfile import read_array  # noqa: E402
from bayescal.io.recording import read_recording  # noqa: E402
from bayescal.simulate import draw_errors, simulate  # noqa: E402

CASES = [  # name, kind, attitudes, tilt, epochs, noise (None: from the ranges)
    ("planar turn, 1 nT, 1000 epochs", "fluxgate", "planar", 0.0, 1000, 1.0),
    ("+-10 deg tilt, 1500 epochs", "fluxgate", "tilt30", 10.0, 1500, 1.0),
    ("40 epochs, full sphere", "fluxgate", "sphere", 0.0, 40, 1.0),
    ("MEMS sizes, 300 nT, 600 epochs, sphere, no sensor_type", "mems", "sphere", 0.0, 600, 300.0),
]
H = "hmc5883l_sensor_fusion/"
REAL = [("hmc5883l-full-sphere", "hmc5883l", H + "full-sphere_hmc5883l_mag.csv"),
        ("hmc5883l-roll-and-tilt", "hmc5883l",
         "hmc5883l_sensor_fusion/roll-and-tilt-at-45-90_hmc5883l_mag.csv"),
        ("hmc5883l-z-turn", "hmc5883l",
         "hmc5883l_sensor_fusion/rotate-ccw-around-z-pointing-up_hmc5883l_mag.csv"),
        ("qmc5883l-filtered", "qmc5883l",
         "qmc5883l_magnetometer_calibration/filtered_raw_data.csv"),
        ("qmc5883l-noisy", "qmc5883l", "qmc5883l_magnetometer_calibration/noisy_raw_data.csv"),
        ("magnav-fluxgate", "magnav", "fluxgate_magnav_sgl2020/TL_segment_fluxA_mag1.csv")]


def _tmi_rms(x, off, M, F):
    b = np.einsum("sab,nsb->nsa", M, x - off[None])
    return float(np.sqrt(np.mean((np.linalg.norm(b, axis=2) - F) ** 2)))


def simulated(case, k, seed):
    """One hardware draw of one case."""
    name, kind, att, tilt, n, noise = case
    array = copy.deepcopy(read_array(REPO / "data" / "cross4-demo.toml"))
    for s in array.sensors:
        s.sensor_type, s.sensor_type_given = kind, False
    rng = np.random.default_rng([seed, k, CASES.index(case)])
    errors = draw_errors(4, 0, kind, noise_nT=noise, rng=rng, ranges=kind)
    F_true = float(rng.normal(array.field.total(), array.field.sd_nT))
    sims = [simulate(array, n=n, noise_nT=noise, attitudes=att, seed=int(rng.integers(2**31)),
                     errors=errors, field_total_nT=F_true, tilt_deg=tilt or 30.0)
            for _ in range(2)]
    out = {"case": name, "k": k}
    t0 = time.perf_counter()
    try:
        cal, _ = bayescal.calibrate(sims[0].recording, array, seed=k, max_seconds=120)
    except Exception as exc:
        out["exit"] = f"{type(exc).__name__}: {exc}"[:200]
        return out
    out["exit"] = 3 if not cal.diagnostics.get("converged") else 0
    out["seconds"] = round(time.perf_counter() - t0, 1)
    truth = sims[0].truth
    ins, z, insm, zm = [], [], [], []
    for i, s in enumerate(cal.names):
        q = cal.sensors[s]
        for a in range(3):
            lo, hi = q["offset_nT"]["hdi90"][a]
            ins.append(bool(lo <= truth.offsets[i, a] <= hi))
            z.append((q["offset_nT"]["mean"][a] - truth.offsets[i, a]) / q["offset_nT"]["sd"][a])
            for c in range(3):
                if i == 0 and c < a:
                    continue
                lo, hi = np.asarray(q["matrix"]["hdi90"])[a, c]
                tv = truth.matrices[i, a, c]
                insm.append(bool(lo <= tv <= hi))
                zm.append((np.asarray(q["matrix"]["mean"])[a, c] - tv)
                          / np.asarray(q["matrix"]["sd"])[a, c])
    xh = sims[1].recording.stacked(cal.names)
    out.update(offsets_inside=int(sum(ins)), offsets_n=len(ins), matrix_inside=int(sum(insm)),
               matrix_n=len(insm), z_rms_offsets=float(np.sqrt(np.mean(np.square(z)))),
               z_rms_matrix=float(np.sqrt(np.mean(np.square(zm)))),
               heldout_tmi_rms_nT=_tmi_rms(xh, cal.offsets, cal.matrices, F_true),
               heldout_true_tmi_rms_nT=_tmi_rms(xh, truth.offsets, truth.matrices, F_true),
               # against the calibration's own total field: the shape error alone (a draw's
               # matrices scale with its field, which is known only to the field prior's sd)
               heldout_own_field_tmi_rms_nT=_tmi_rms(xh, cal.offsets, cal.matrices,
                                                     float(cal.field_total["mean"])),
               field_error_nT=float(cal.field_total["mean"]) - F_true,
               type_chosen=sorted({v["sensor_type"] for v in
                                   cal.diagnostics["sensor_type_chosen"].values()}),
               prior_conflicts=len(cal.diagnostics["prior_conflicts"]),
               identifiability=(cal.diagnostics.get("identifiability") or {}).get("summary"),
               warnings=[w[:160] for w in cal.warnings])
    return out


def real(name, preset, rel, root, work):
    """Convert, drop sensor_type, calibrate (bayes and ls) a real recording."""
    src = root / rel
    d = Path(work) / name
    d.mkdir()
    exe = str(Path(sys.executable).with_name("bayescal"))
    r = subprocess.run([exe, "convert", str(src), "--preset", preset, "-o", str(d / "rec.csv"),
                        "--array-out", str(d / "array.toml")], capture_output=True, text=True)
    if r.returncode:
        return {"case": name, "exit": f"convert {r.returncode}: {r.stderr.strip()[-160:]}"}
    text = (d / "array.toml").read_text()
    (d / "array.toml").write_text("\n".join(ln for ln in text.splitlines()
                                            if not ln.strip().startswith("sensor_type")) + "\n")
    array = read_array(d / "array.toml")
    rec = read_recording(d / "rec.csv")
    out = {"case": name, "sensor_type_in_file": "sensor_type" in text}
    ls, _ = bayescal.calibrate(rec, array, method="ls")
    out["ls_tmi_rms_nT"] = ls.residuals["tmi_rms_nT"]["calibrated"]
    t0 = time.perf_counter()
    try:
        cal, _ = bayescal.calibrate(rec, array, max_seconds=120)
    except bayescal.InputError as exc:
        out["exit"] = f"2: {exc}"[:200]
        return out
    except Exception as exc:
        out["exit"] = f"70: {type(exc).__name__}: {exc}"[:200]
        return out
    d_ = cal.diagnostics
    out.update(exit=0 if d_.get("converged") else 3, seconds=round(time.perf_counter() - t0, 1),
               bayes_tmi_rms_nT=cal.residuals["tmi_rms_nT"]["calibrated"],
               type_chosen={k: v["sensor_type"] for k, v in d_["sensor_type_chosen"].items()},
               prior_conflicts=[(c["sensor"], c["parameter"], round(c["sds_out"], 1))
                                for c in d_["prior_conflicts"]],
               offsets=np.round(cal.offsets, 0).tolist(),
               offsets_ls=np.round(ls.offsets, 0).tolist(),
               identifiability=(d_.get("identifiability") or {}).get("summary"),
               warnings=[w[:200] for w in cal.warnings])
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=3, help="hardware draws per simulated case")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-real", action="store_true")
    p.add_argument("--real", default=str(REPO.parent / "shared" / "data" / "real"),
                   help="folder of the real recordings (default ../shared/data/real)")
    p.add_argument("--out", default=str(REPO / "reports" / "prior_cases.json"))
    args = p.parse_args(argv)
    res = []
    for case in CASES:
        for k in range(args.draws):
            r = simulated(case, k, args.seed)
            res.append(r)
            print(json.dumps(r, default=float)[:900], flush=True)
    root = Path(args.real)
    if not args.no_real and root.is_dir():
        with tempfile.TemporaryDirectory() as work:
            for name, preset, rel in REAL:
                r = real(name, preset, rel, root, work)
                res.append(r)
                print(json.dumps(r, default=float)[:1500], flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
