"""``bayescal report``: (re)write the report of a calibration folder (interfaces.md section 7).

Reads ``OUTDIR/calibration.json`` and, when there, ``OUTDIR/posterior.nc``; the
recording and the array file are the ones ``calibrate`` recorded in
``diagnostics["inputs"]`` (paths relative to OUTDIR), or the ones given with
``--recording`` and ``--array``. Without a recording the report still has every
number, with a note where the plots of the recording would be.
"""

from __future__ import annotations

import os
import sys

from bayescal.errors import InputError


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("outdir", metavar="OUTDIR",
                   help="a calibrate output folder: calibration.json (required)")
    p.add_argument("-o", "--output", metavar="REPORT.pdf",
                   help="the PDF to write (default: OUTDIR/report.pdf)")
    p.add_argument("--recording", metavar="REC.csv",
                   help="the calibration recording (default: the one calibrate recorded)")
    p.add_argument("--array", metavar="ARRAY.toml",
                   help="the array file (default: the one calibrate recorded)")


def _recorded(folder, cal, key):
    """The input path calibrate recorded (relative to the folder), if it still exists."""
    rel = ((cal.diagnostics or {}).get("inputs") or {}).get(key)
    if not rel:
        return None
    path = rel if os.path.isabs(rel) else os.path.join(folder, rel)
    return path if os.path.exists(path) else None


def run(args):
    """Run the verb."""
    from bayescal.io.arrayfile import read_array
    from bayescal.io.draws import load_result
    from bayescal.io.recording import read_recording
    from bayescal.report.calibration import write_report

    if not os.path.isdir(args.outdir):
        raise InputError("no such folder (expected a calibrate output folder)", args.outdir)
    res = load_result(args.outdir)
    cal = res.calibration
    out = args.output or os.path.join(args.outdir, "report.pdf")
    out_dir = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(out_dir):
        raise InputError("the folder of the output PDF does not exist", out)
    arr_path = args.array or _recorded(args.outdir, cal, "array")
    rec_path = args.recording or _recorded(args.outdir, cal, "recording")
    array = read_array(arr_path) if arr_path else None
    names = cal.names
    rec = None
    if rec_path:
        rec = read_recording(rec_path, sensors=names,
                             skip_bad=bool((cal.diagnostics or {}).get("skipped_rows")))
    elif not args.recording:
        print("note: the calibration recording is not at the path calibrate recorded; the "
              "report has no plots of it (give --recording REC.csv)", file=sys.stderr)
    try:
        write_report(out, cal, posterior=res.posterior, recording=rec, array=array)
    except OSError as exc:
        raise InputError(f"cannot write: {exc.strerror or exc}", out) from None
    print(f"wrote {out}", file=sys.stderr)
    return 0
