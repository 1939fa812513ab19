"""``bayescal demo``: simulate a cross array, calibrate it, apply it to a survey, report."""

from __future__ import annotations

import os
import sys

import numpy as np

DIPOLE = {"position_m": [0.0, 3.0, -1.5], "moment_Am2": [0.0, 0.0, 500.0]}


def demo_array_text():
    """The demo array file (the seed paper's cross), shipped as package data."""
    from importlib.resources import files

    return files("bayescal.data").joinpath("cross4-demo.toml").read_text(encoding="utf-8")


def _args(module, argv):
    """Parse ``argv`` with a verb module's own options (the demo runs the real verbs)."""
    import argparse

    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return p.parse_args(argv)


def add_arguments(p):
    """Add the verb's options (help style: what it is (unit; default: X))."""
    p.add_argument("-o", "--output", default=os.path.join("reports", "demo"), metavar="OUTDIR",
                   help="output folder (default: reports/demo)")
    p.add_argument("--seed", type=int, default=1, help="seed of everything random (default: 1)")
    p.add_argument("--n", type=int, default=3000,
                   help="epochs of the calibration recording (default: 3000)")
    p.add_argument("--noise-nT", type=float, default=1.0,
                   help="white noise sd per axis (nT; default: 1)")


def run(args):
    """Run the verb."""
    from bayescal.calib.tensor import TENSOR_COLUMNS
    from bayescal.errors import InputError
    from bayescal.io.arrayfile import read_array
    from bayescal.io.calibfile import write_calibration
    from bayescal.io.outdir import atomic_write_text
    from bayescal.io.recording import read_recording, write_recording
    from bayescal.simulate import simulate

    from . import apply as apply_cmd
    from . import calibrate as calibrate_cmd

    out = args.output
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output folder: {exc.strerror or exc}", out) from None
    arr_path = os.path.join(out, "cross4-demo.toml")
    atomic_write_text(arr_path, demo_array_text())
    array = read_array(arr_path)
    say = lambda m: print(m, file=sys.stderr)  # noqa: E731
    sim = simulate(array, n=args.n, noise_nT=args.noise_nT, attitudes="sphere", seed=args.seed)
    rec_path = os.path.join(out, "calibration-run.csv")
    write_recording(sim.recording, rec_path)
    write_calibration(sim.truth, os.path.join(out, "truth.json"))
    survey = simulate(array, n=600, noise_nT=args.noise_nT, attitudes="survey",
                      seed=args.seed + 1000, errors=sim.errors, dipole=DIPOLE)
    survey_path = os.path.join(out, "survey.csv")
    write_recording(survey.recording, survey_path)
    say(f"simulated {args.n} epochs of a full-sphere rotation -> {rec_path}")
    rc = calibrate_cmd.run(_args(calibrate_cmd, [rec_path, "--array", arr_path, "-o", out,
                                                  "--seed", str(args.seed)]))
    corrected = os.path.join(out, "survey-calibrated.csv")
    apply_cmd.run(_args(apply_cmd, [os.path.join(out, "calibration.json"), survey_path,
                                    "-o", corrected, "--seed", str(args.seed)]))
    res = read_recording(corrected)
    from bayescal.io.calibfile import read_calibration

    cal = read_calibration(os.path.join(out, "calibration.json"))
    err_o = np.abs(cal.offsets - sim.truth.offsets).max()
    err_m = np.abs(cal.matrices - sim.truth.matrices).max()
    inside = []
    for c in TENSOR_COLUMNS:
        tr = res.extra[f"{c}_true"]
        inside.append(np.mean((res.extra[f"{c}_lo"] <= tr) & (tr <= res.extra[f"{c}_hi"])))
    say(f"against the simulator's truth: offsets within {err_o:.3f} nT, matrix entries within "
        f"{err_m * 1e6:.1f} ppm; the 90 % tensor bands of the survey hold the true dipole "
        f"tensor {100 * np.mean(inside):.1f} % of the time")
    say(f"report: {os.path.join(out, 'report.pdf')}")
    return rc
