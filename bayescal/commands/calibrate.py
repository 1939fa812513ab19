"""``bayescal calibrate``: calibration.json, posterior.nc and report.pdf from a recording."""

from __future__ import annotations

import os
import sys

from bayescal.errors import InputError
from bayescal.io.arrayfile import read_array
from bayescal.io.calibfile import write_calibration
from bayescal.io.outdir import OutputFolder, check_outputs
from bayescal.io.recording import read_recording
from bayescal.pipeline import calibrate

SHOW_SKIPPED = 20  # skipped rows listed one by one (the rest counted)


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("recording", help="recording CSV, bayescal format (required)")
    p.add_argument("--array", required=True, metavar="ARRAY.toml",
                   help="array TOML file (required)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR",
                   help="output folder (required)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default: 0)")
    p.add_argument("--method", choices=("bayes", "ls"), default="bayes",
                   help="bayes: joint posterior by MCMC; ls: the seed paper's two stages "
                        "(default: bayes)")
    p.add_argument("--no-report", action="store_true",
                   help="do not write report.pdf (default: off)")
    p.add_argument("--skip-bad", action="store_true",
                   help="skip bad rows (reported) instead of stopping at the first (default: off)")
    p.add_argument("--max-seconds", type=float, default=300.0,
                   help="sampling budget (s; a one-sensor array's richer chosen model gets a "
                        "quarter of it, at least 60 s, before the seed paper's model is the "
                        "fall-back; default: 300)")
    p.add_argument("--max-steps", type=int, default=200_000,
                   help="sampling budget in ensemble steps (default: 200000)")
    p.add_argument("--posterior-path", choices=("auto", "mcmc"), default="auto",
                   help="auto: the PSIS-checked Gaussian approximation when k-hat allows, "
                        "emcee on the exact posterior otherwise; mcmc: always emcee "
                        "(default: auto)")
    p.add_argument("--no-robust", action="store_true",
                   help="Gaussian likelihood for every epoch, no spike down-weighting (default: "
                        "off)")
    p.add_argument("--field-nT", type=float, metavar="F",
                   help="the site's total field, replacing the array file's [field] "
                        "(nT; default: the array file's)")
    p.add_argument("--field-sd-nT", type=float, metavar="S",
                   help="the sd of the site's total field (nT; default: 100 with --field-nT or "
                        "--igrf, else the array file's sd_nT)")
    p.add_argument("--igrf", metavar="LAT,LON,ALT_M,DATE",
                   help="the site's total field from the IGRF at latitude and longitude, altitude "
                        "and date, replacing the array file's [field] (deg, deg, m, YYYY-MM-DD; "
                        "default: the array file's)")
    p.add_argument("--no-holdout", action="store_true",
                   help="skip the held-out validation, which calibrates half the recording by "
                        "least squares, about a second (default: off: validation from 200 "
                        "epochs)")
    p.add_argument("--bias-check", choices=("auto", "always", "off"), default="auto",
                   help="the bias check (arrays of two or more sensors): a replicate of the "
                        "recording built from the calibration itself is calibrated again and the "
                        "draws moved back by any significant shift; auto: when the attitudes "
                        "leave part of the sphere uncovered, which about doubles the time "
                        "(default: auto)")
    p.add_argument("--direction", choices=("auto", "uniform", "conditional", "acg"),
                   default="auto",
                   help="the field directions' density in the array posterior (docs/method.md "
                        "section 12): auto = conditional (the likelihood given each epoch's "
                        "direction) when the attitudes cover less than 90 %% of the sphere, "
                        "uniform otherwise (default: auto)")
    p.add_argument("--models", choices=("auto", "select", "base"), default="auto",
                   help="choose each sensor's model by PSIS-LOO among richer ones (per-axis "
                        "noise, AR(1) residuals, F_ref offset, offset drift, axis nonlinearity, "
                        "temperature, eddy currents): auto = every sensor of arrays of 1 or 2 "
                        "sensors, and on larger arrays the sensors whose model checks find a "
                        "misfit; select = every sensor; base = never (default: auto)")
    p.add_argument("--static", metavar="STATIC.csv",
                   help="a recording of the same sensors at rest: their noise measured "
                        "independently of the fit (detrended, per axis), compared with the "
                        "noise the calibration leaves, a 'misfit' warning when clearly larger "
                        "(default: none)")
    p.add_argument("--archive", metavar="DB",
                   help="also record the calibration in this archive (SQLite file or database "
                        "URL; see 'bayescal history'; default: none)")
    p.add_argument("--build", metavar="NAME",
                   help="the build's name in the archive (default: the output folder's name)")
    p.add_argument("--spec", metavar="SPEC.toml",
                   help="with --archive: also archive the acceptance verdicts against this "
                        "spec, as batch does (default: none)")


GIVEN_FIELD_SD_NT = 100.0  #: sd of a field given on the command line (IGRF and local anomaly)


def site_field(array, field_nT=None, field_sd_nT=None, igrf=None):
    """The array with its ``[field]`` replaced by ``--field-nT``/``--igrf``; and what gave it.

    Returns
    -------
    array : ArrayConfig
    given : str or None
        ``"--field-nT"``, ``"--igrf"`` or None (the array file's own field).
    """
    import dataclasses
    import math

    from bayescal.calib.igrf import check_igrf_place_date

    if field_nT is not None and igrf is not None:
        raise InputError("give --field-nT or --igrf, not both")
    given_field = field_nT is not None or igrf is not None
    sd = (GIVEN_FIELD_SD_NT if given_field else array.field.sd_nT) if field_sd_nT is None \
        else field_sd_nT
    if not (math.isfinite(sd) and sd > 0):
        raise InputError(f"--field-sd-nT must be a number > 0, got {sd:g}")
    fs = dataclasses.replace(array.field, sd_nT=float(sd))
    given = "--field-sd-nT" if field_sd_nT is not None else None
    if field_nT is not None:
        if not (math.isfinite(field_nT) and field_nT > 0):
            raise InputError(f"--field-nT must be a number > 0 (nT), got {field_nT:g}")
        fs = dataclasses.replace(fs, total_nT=float(field_nT), latitude_deg=None,
                                 longitude_deg=None, date=None)
        given = "--field-nT"
    elif igrf is not None:
        parts = [x.strip() for x in str(igrf).split(",")]
        if len(parts) != 4:
            raise InputError(f"--igrf wants LAT,LON,ALT_M,DATE (4 values), got {igrf!r}")
        try:
            lat, lon, alt = (float(v) for v in parts[:3])
        except ValueError:
            raise InputError(f"--igrf: latitude, longitude and altitude must be numbers, "
                             f"got {igrf!r}") from None
        try:
            date = check_igrf_place_date(lat, lon, alt, parts[3])
        except InputError as exc:
            raise InputError(f"--igrf: {exc}") from None
        fs = dataclasses.replace(fs, total_nT=None, latitude_deg=lat, longitude_deg=lon,
                                 altitude_m=alt, date=date.isoformat())
        given = "--igrf"
    return dataclasses.replace(array, field=fs), given


def run(args):
    """Run the verb."""
    check_outputs([("-o", args.output, "folder")],
                  {"RECORDING": args.recording, "--array": args.array,
                   "--static": args.static, "--spec": args.spec})
    if args.spec and not args.archive:
        raise InputError("--spec is for the archive's verdicts: give --archive DB too")
    spec = None
    if args.spec:
        from bayescal.qa.accept import read_spec

        spec = read_spec(args.spec)
    array = read_array(args.array)
    array, field_given = site_field(array, args.field_nT, args.field_sd_nT, args.igrf)
    rec = read_recording(args.recording, sensors=array.names, skip_bad=args.skip_bad)
    static = None
    if args.static:
        static = read_recording(args.static, sensors=array.names, skip_bad=args.skip_bad)
    for r in (rec, static):
        if r is not None and r.skipped:
            print(f"bayescal calibrate: {r.skip_summary()}", file=sys.stderr)
            for line, why in r.skipped[:SHOW_SKIPPED]:
                print(f"  {r.path}:{line}: {why}", file=sys.stderr)
            if len(r.skipped) > SHOW_SKIPPED:
                print(f"  ... and {len(r.skipped) - SHOW_SKIPPED} more", file=sys.stderr)
    opts = {}
    if args.method == "bayes":
        opts = {"max_seconds": args.max_seconds, "max_steps": args.max_steps,
                "robust": not args.no_robust, "models": args.models,
                "path": args.posterior_path, "direction": args.direction,
                "bias_check": False if args.bias_check == "off" else args.bias_check}
    with OutputFolder(args.output) as out:  # locked now; files swapped in together at the end
        cal, posterior = calibrate(rec, array, method=args.method, seed=args.seed,
                                   progress=sys.stderr.isatty(), static=static,
                                   holdout=not args.no_holdout, **opts)
        out.run_id = cal.run_id
        out_abs = os.path.abspath(args.output)
        cal.diagnostics["inputs"] = {  # relative to OUTDIR: what `bayescal report` reads back
            "recording": os.path.relpath(os.path.abspath(args.recording), out_abs),
            "array": os.path.relpath(os.path.abspath(args.array), out_abs)}
        if field_given:
            cal.diagnostics["field_given_by"] = field_given
            cal.diagnostics["field_site_nT"] = float(array.field.total())
        write_calibration(cal, out.path("calibration.json"))
        if posterior is not None:
            from bayescal.io.posterior import write_posterior

            write_posterior(posterior, out.path("posterior.nc"))
        if not args.no_report:
            from bayescal.report.calibration import write_report

            write_report(out.path("report.pdf"), cal, posterior=posterior, recording=rec,
                         array=array)
    written = [out.final(n) for n in out.files]
    if args.archive:
        from bayescal.fleet.archive import open_archive
        from bayescal.fleet.build import archive_entry

        out_dir = os.path.dirname(out.final("calibration.json"))
        acc = None
        if spec is not None:
            from bayescal.io.draws import load_result
            from bayescal.qa.accept import evaluate

            acc = evaluate(load_result(out_dir), spec)
        arch = open_archive(args.archive)
        try:
            build = args.build or os.path.basename(os.path.normpath(args.output))
            arch.record(archive_entry(build, cal, array, out_dir, args.recording, acc))
        finally:
            arch.close()
        written.append(f"archive {args.archive}")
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
