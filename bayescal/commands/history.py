"""``bayescal history``: a build or a sensor serial over time, from the archive.

Prints every calibration and the change of each offset, scale and noise
between consecutive calibrations with the probability that it changed (a
DRIFT when at least 0.999), and with ``-o`` writes the plot (PDF or PNG).
"""

from __future__ import annotations

import sys


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("archive", metavar="DB", help="archive file (SQLite) or database URL (required)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--build", metavar="NAME",
                   help="the build's sensors, by name (or --serial; required)")
    g.add_argument("--serial", metavar="SERIAL",
                   help="one sensor, by serial, across builds (or --build; required)")
    p.add_argument("-o", "--output", metavar="PLOT.pdf",
                   help="write the plot, PDF or PNG by the extension (default: none)")
    p.add_argument("--all", action="store_true",
                   help="also non-orthogonality and misalignment (default: off)")


def run(args):
    """Run the verb."""
    from bayescal.fleet.archive import open_archive
    from bayescal.fleet.history import format_history, history, plot_history

    arch = open_archive(args.archive, create=False)
    try:
        show = ("offset_nT", "scale", "noise_nT")
        if args.all:
            show += ("nonorthogonality_deg", "misalignment_deg")
        h = history(arch, build=args.build, serial=args.serial)
    finally:
        arch.close()
    print(format_history(h, show=show))
    if args.output:
        plot_history(h, args.output, show=show)
        print(f"plot: {args.output}", file=sys.stderr)
    return 0
