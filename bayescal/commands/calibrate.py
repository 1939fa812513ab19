"""``bayescal calibrate``: calibration.json, posterior.nc and report.pdf from a recording."""

from __future__ import annotations

import os
import sys

from bayescal.errors import InputError
from bayescal.io.arrayfile import read_array
from bayescal.io.calibfile import write_calibration
from bayescal.io.recording import read_recording
from bayescal.pipeline import calibrate


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("recording", help="recording CSV (bayescal format)")
    p.add_argument("--array", required=True, help="array TOML file")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    p.add_argument("--method", choices=("bayes", "ls"), default="bayes",
                   help="bayes (default): joint posterior by MCMC; ls: the seed paper's two stages")
    p.add_argument("--no-report", action="store_true", help="do not write report.pdf")
    p.add_argument("--skip-bad", action="store_true",
                   help="skip bad rows (reported) instead of stopping at the first")
    p.add_argument("--max-seconds", type=float, default=300.0,
                   help="sampling budget in seconds (default 300)")
    p.add_argument("--max-steps", type=int, default=200_000,
                   help="sampling budget in ensemble steps (default 200000)")
    p.add_argument("--posterior-path", choices=("auto", "mcmc"), default="auto",
                   help="auto: the PSIS-checked Gaussian approximation when k-hat allows, "
                        "emcee on the exact posterior otherwise (default); mcmc: always emcee")
    p.add_argument("--no-robust", action="store_true",
                   help="Gaussian likelihood for every epoch (no spike down-weighting)")
    p.add_argument("--static", metavar="STATIC.csv",
                   help="a recording of the same sensors at rest: their noise measured "
                        "independently of the fit (detrended, per axis), compared with the "
                        "noise the calibration leaves (a 'misfit' warning when clearly larger)")


def run(args):
    """Run the verb."""
    array = read_array(args.array)
    rec = read_recording(args.recording, sensors=array.names, skip_bad=args.skip_bad)
    static = None
    if args.static:
        static = read_recording(args.static, sensors=array.names, skip_bad=args.skip_bad)
    if os.path.exists(args.output) and not os.path.isdir(args.output):
        raise InputError("exists and is not a folder", args.output)
    os.makedirs(args.output, exist_ok=True)
    opts = {}
    if args.method == "bayes":
        opts = {"max_seconds": args.max_seconds, "max_steps": args.max_steps,
                "robust": not args.no_robust, "path": args.posterior_path}
    cal, posterior = calibrate(rec, array, method=args.method, seed=args.seed,
                               progress=sys.stderr.isatty(), static=static, **opts)
    cal_path = os.path.join(args.output, "calibration.json")
    write_calibration(cal, cal_path)
    written = [cal_path]
    if posterior is not None:
        from bayescal.io.posterior import write_posterior

        post_path = os.path.join(args.output, "posterior.nc")
        write_posterior(posterior, post_path)
        written.append(post_path)
    if not args.no_report:
        from bayescal.report.calibration import write_report

        rep_path = os.path.join(args.output, "report.pdf")
        write_report(rep_path, cal, posterior=posterior, recording=rec, array=array)
        written.append(rep_path)
    for w in cal.warnings:
        print(f"warning: {w}", file=sys.stderr)
    res = cal.residuals
    tmi = res["tmi_rms_nT"]
    line = ", ".join(f"{s} {tmi['raw'][s]:.1f} -> {tmi['calibrated'][s]:.2f}" for s in cal.names)
    print(f"total-field residual RMS (nT): {line}", file=sys.stderr)
    if "tensor_rms_nT_per_m" in res:
        t = res["tensor_rms_nT_per_m"]
        print(f"uniform-field tensor RMS (nT/m): {t['raw']:.1f} -> {t['calibrated']:.2f} "
              f"(noise floor {res['tensor_noise_floor_nT_per_m']:.2f})", file=sys.stderr)
    print("wrote " + ", ".join(written), file=sys.stderr)
    if not cal.converged:
        print("error: the posterior did not converge; the outputs are marked \"converged\": false. "
              "Record more epochs or more attitudes, or raise --max-seconds/--max-steps.",
              file=sys.stderr)
        return 3
    return 0
