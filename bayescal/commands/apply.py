"""``bayescal apply``: calibrated fields and the gradient tensor with credible bands."""

from __future__ import annotations

import os
import sys

from bayescal.errors import InputError
from bayescal.io.calibfile import read_calibration
from bayescal.io.outdir import check_outputs
from bayescal.io.recording import Recording, read_recording, write_recording
from bayescal.io.runid import check_pair, posterior_path


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("calibration", help="calibration.json (posterior.nc beside it is used)")
    p.add_argument("recording", help="recording CSV to correct")
    p.add_argument("-o", "--output", required=True, help="corrected CSV to write")
    p.add_argument("--level", type=float, default=90.0, help="credible level in percent (90)")
    p.add_argument("--draws", type=int, default=400, help="posterior draws used (400)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-bad", action="store_true", help="skip bad rows (reported)")


def run(args):
    """Run the verb."""
    from bayescal.calib.propagate import propagate
    from bayescal.calib.tensor import tensor_operator_or_none
    from bayescal.io.draws import draws_from_posterior
    from bayescal.io.posterior import read_posterior

    check_outputs({"-o": args.output}, {"CALIBRATION": args.calibration,
                                        "RECORDING": args.recording,
                                        "its posterior": posterior_path(args.calibration)})
    if not 0 < args.level < 100:
        raise InputError(f"--level must be between 0 and 100, got {args.level:g}")
    if args.draws < 2:
        raise InputError("--draws must be >= 2")
    cal = read_calibration(args.calibration)
    check_pair(cal, cal.path)
    if os.path.abspath(args.output) == os.path.abspath(args.recording):
        raise InputError("refusing to overwrite the input recording", args.output)
    rec = read_recording(args.recording, sensors=cal.names, skip_bad=args.skip_bad)
    x = rec.stacked(cal.names)
    meta = dict(rec.metadata)
    meta.update({"calibrated-with": os.path.abspath(cal.path or args.calibration),
                 "calibration-method": cal.method})
    if not cal.converged:
        print("warning: this calibration did NOT converge; its bands are not reliable",
              file=sys.stderr)
        meta["calibration-converged"] = "false"
    extra = dict(rec.extra)
    op, why = tensor_operator_or_none(cal.positions)
    has_tensor = op is not None
    if not has_tensor:
        print(f"note: no tensor columns: {why}", file=sys.stderr)
    fields = cal.correct(x)
    if has_tensor:
        posterior = read_posterior(cal.path or args.calibration)
        draws = None if posterior is None else draws_from_posterior(posterior, cal.names)
        bands = propagate(cal, x, draws, level=args.level, n_draws=args.draws, seed=args.seed)
        fields = bands.fields
        extra.update(bands.columns())
        meta["tensor-method"] = bands.method
        meta["band-level"] = f"{args.level:g}"
        meta["bands"] = ("calibration draws and noise" if bands.draws else
                         "noise only (no posterior draws)")
        meta["band-columns"] = ("G_*_lo/_hi: credible band (calibration + noise); "
                                "G_*_cal_sd: calibration part; G_*_noise_sd: noise part")
    out = Recording(t=rec.t, fields={s: fields[:, i] for i, s in enumerate(cal.names)},
                    f_ref=rec.f_ref, metadata=meta, extra=extra)
    write_recording(out, args.output)
    if rec.skipped:
        print(f"skipped {len(rec.skipped)} bad rows: {rec.skip_summary()}", file=sys.stderr)
    print(f"wrote {args.output} ({rec.n} epochs)", file=sys.stderr)
    return 0
