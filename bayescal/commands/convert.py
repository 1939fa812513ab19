"""``bayescal convert``: a logger's CSV as a bayescal recording (and a one-sensor array file).

The mapping from source columns, units and time stamps is described in
:mod:`bayescal.convert`; every choice made is written to the output's
``# key: value`` metadata lines, so the recording says where it came from.
"""

from __future__ import annotations

import os
import sys

from bayescal.io.arrayfile import read_array
from bayescal.io.convert import PRESETS, UNITS, array_toml, convert_file
from bayescal.io.outdir import atomic_write_text, check_outputs
from bayescal.io.recording import write_recording


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("input", metavar="IN.csv", help="the logger's CSV file (required)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.csv",
                   help="bayescal recording to write (required)")
    p.add_argument("--preset", choices=sorted(PRESETS),
                   help="defaults for a known logger: " + "; ".join(
                       f"{k}: {v['about']}" for k, v in sorted(PRESETS.items()))
                   + " (default: none)")
    p.add_argument("--sensor", default="s1", metavar="NAME",
                   help="sensor name of the output columns NAME_x,NAME_y,NAME_z (default: s1)")
    p.add_argument("--columns", metavar="x=COL,y=COL,z=COL",
                   help="source columns of the three axes, names or 1-based numbers (default: the "
                        "one x,y,z triple of the header)")
    tg = p.add_mutually_exclusive_group()
    tg.add_argument("--time", metavar="COL",
                    help="source time column (s, or as --time-unit; default: t, t_s, time, "
                         "time_ms, ... when present)")
    tg.add_argument("--rate", type=float, metavar="HZ",
                    help="sample rate when there is no time column: t = i / HZ (Hz; default: the "
                         "preamble's Fs line, else a time column)")
    p.add_argument("--time-unit", choices=("s", "ms", "us"),
                   help="unit of the time column (default: from its name, else s)")
    p.add_argument("--unit", metavar="|".join(UNITS),
                   help="unit of the source field (default: the columns' suffix, e.g. _gauss)")
    p.add_argument("--counts-per-gauss", type=float, metavar="N",
                   help="with --unit counts: the sensor's sensitivity (LSB per gauss; default: "
                        "the preset's)")
    p.add_argument("--scale-nT", type=float, metavar="K", dest="scale_nT",
                   help="multiply raw numbers by K to get nT, instead of --unit (nT per unit; "
                        "default: none)")
    p.add_argument("--f-ref", metavar="COL", help="source column of a scalar reference "
                                                 "magnetometer, written as F_ref (default: "
                                                 "the preset's, else a column F_ref)")
    p.add_argument("--skip-lines", type=int, metavar="N",
                   help="lines before the header (default: found automatically)")
    p.add_argument("--keep", metavar="COL[,COL...]", default="",
                   help="further numeric source columns to keep as extra columns, e.g. a "
                        "temperature (default: none)")
    p.add_argument("--skip-bad", action="store_true",
                   help="skip bad rows (counted and listed) instead of stopping (default: off)")
    p.add_argument("--name", help="array name (default: the output file's name)")
    p.add_argument("--array-out", metavar="ARRAY.toml",
                   help="also write a one-sensor array file for the recording (default: none)")
    p.add_argument("--sensor-type", choices=("mems", "fluxgate"),
                   help="for --array-out (default: the preset's, else mems for gauss or "
                        "counts, fluxgate otherwise)")
    p.add_argument("--field-nT", type=float, metavar="F", dest="field_nT",
                   help="for --array-out: the site's total field (nT; default: the median F_ref, "
                        "else 50000 with a wide sd)")
    p.add_argument("--field-sd-nT", type=float, metavar="SD", dest="field_sd_nT",
                   help="for --array-out: the sd of --field-nT (nT; default: 100)")


def run(args):
    """Run the verb."""
    check_outputs({"-o": args.output, "--array-out": args.array_out}, {"IN.csv": args.input})
    name = args.name or os.path.splitext(os.path.basename(args.output))[0]
    keep = [c.strip() for c in args.keep.split(",") if c.strip()]
    conv = convert_file(
        args.input, sensor=args.sensor, columns=args.columns, time=args.time, rate=args.rate,
        time_unit=args.time_unit, unit=args.unit, counts_per_gauss=args.counts_per_gauss,
        scale_nT=args.scale_nT, f_ref=args.f_ref, skip_lines=args.skip_lines,
        preset=args.preset, keep=keep, skip_bad=args.skip_bad, name=name,
        sensor_type=args.sensor_type)
    rec = conv.recording
    if args.array_out:
        text = array_toml(name, conv.sensor, conv.sensor_type, args.field_nT, args.field_sd_nT,
                          rec.f_ref, source=f"{args.output}, converted from {args.input}")
    write_recording(rec, args.output)
    for note in conv.notes:
        print(f"bayescal convert: note: {note}", file=sys.stderr)
    msg = (f"wrote {args.output} ({rec.n} epochs, sensor {conv.sensor}, {rec.metadata['unit']}"
           f"{', F_ref' if rec.f_ref is not None else ''})")
    if args.array_out:
        atomic_write_text(args.array_out, text)
        read_array(args.array_out)  # what we wrote must read back
        msg += f" and {args.array_out} ({conv.sensor_type})"
    print(f"bayescal convert: {msg}", file=sys.stderr)
    return 0
