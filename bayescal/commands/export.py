"""``bayescal export``: a calibration in a flight stack's or tool's own format.

Writes to standard output, or to ``-o FILE`` (never over the calibration or an
input). The target's formula, units and what it cannot hold are comment lines
of the file where the format has comments; the loss (rms of ``|B_exported -
B_bayescal|`` in nT, per sensor) is always printed on stderr. It is measured
on the calibration recording: ``--recording``, or else the one CSV beside
``calibration.json`` with its sensors and its number of epochs, or else (none
found) a full sphere of field directions at the calibration's total field.
"""

from __future__ import annotations

import os
import sys

from bayescal.errors import InputError
from bayescal.io.calibfile import read_calibration

FORMAT_NAMES = "ardupilot|px4|magcal|motioncal|c-header|ros-yaml|json"


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("outdir", metavar="OUTDIR",
                   help="calibrate output folder, or its calibration.json (required)")
    p.add_argument("--format", required=True, metavar="FORMAT",
                   help=f"{FORMAT_NAMES} (required)")
    p.add_argument("-o", "--output", metavar="FILE",
                   help="file to write (default: standard output)")
    p.add_argument("--recording", metavar="REC.csv",
                   help="the calibration recording: the loss of the export is measured on its "
                        "epochs (default: the one CSV beside calibration.json with its sensors "
                        "and epoch count, else a full sphere of field directions)")
    p.add_argument("--sensor", action="append", metavar="NAME",
                   help="a sensor to export, in the target's order (repeat; default: all, cut "
                        "at what the target holds)")
    p.add_argument("--skip-bad", action="store_true",
                   help="skip bad rows of --recording, reported (default: off)")


def _same(a, b):
    """True when paths ``a`` and ``b`` name the same file (or would)."""
    if os.path.exists(a) and os.path.exists(b):
        return os.path.samefile(a, b)
    return os.path.abspath(a) == os.path.abspath(b)


def _check_output(out, protected):
    if os.path.isdir(out):
        raise InputError("is a folder; -o takes a file name", out)
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise InputError("the folder of the output file does not exist", out)
    for what, path in protected:
        if path and _same(out, path):
            raise InputError(f"refusing to overwrite {what}", out)


def _write(text, out):
    tmp = f"{out}.tmp"
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.replace(tmp, out)
    except OSError as exc:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise InputError(f"cannot write: {exc.strerror or exc}", out) from None


def run(args):
    """Run the verb."""
    from bayescal.export import export_calibration, get_exporter

    get_exporter(args.format)  # an unknown format is reported before any file is read
    if not os.path.exists(args.outdir):
        raise InputError("no such calibration folder or file", args.outdir)
    cal = read_calibration(args.outdir)
    folder = os.path.dirname(os.path.abspath(cal.path))
    protected = [("the calibration", cal.path), ("the recording", args.recording),
                 ("the posterior", os.path.join(folder, "posterior.nc")),
                 ("the report", os.path.join(folder, "report.pdf"))]
    if args.output:
        _check_output(args.output, protected)
    raw, source, t, extra = None, None, None, None
    if args.recording:
        from bayescal.io.recording import read_recording

        rec = read_recording(args.recording, sensors=cal.names, skip_bad=args.skip_bad)
        raw, source = rec.stacked(cal.names), f"the recording {args.recording}"
        t, extra = rec.t, rec.extra
        if rec.skipped:
            print(f"skipped {len(rec.skipped)} bad rows: {rec.skip_summary()}", file=sys.stderr)
    else:
        from bayescal.export.locate import find_recording

        hit = find_recording(cal)
        if hit is not None:
            path, rec = hit
            raw, t, extra = rec.stacked(cal.names), rec.t, rec.extra
            source = f"the recording {path} (found beside the calibration)"
            protected.append(("the recording", path))
            if args.output:
                _check_output(args.output, protected)
    res = export_calibration(cal, args.format, raw=raw, source=source, sensors=args.sensor,
                             t=t, columns=extra)
    for n in res.messages:
        print(f"export: {n}", file=sys.stderr)
    if args.output:
        _write(res.text, args.output)
        print(f"wrote {args.output} ({args.format}, {len(res.sensors)} sensors)", file=sys.stderr)
    else:
        sys.stdout.write(res.text)
        sys.stdout.flush()
    return 0
