"""``bayescal compare``: two calibrated builds side by side, with the probability that A is better.

Prints one line per figure of merit ("A better (P=0.99)", "B better (P=...)"
or "no clear difference", see :mod:`bayescal.compare` for the threshold) and
writes the comparison PDF. Exit status 0; 2 for a missing or unreadable folder, or two
folders that are not builds of the same array (sensor count or positions differ).
"""

from __future__ import annotations

import os

from bayescal.errors import InputError
from bayescal.io.outdir import check_outputs
from bayescal.qa.compare import compare, format_comparison


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("outdir_a", metavar="OUTDIR_A",
                   help="calibrate output folder of build A (required)")
    p.add_argument("outdir_b", metavar="OUTDIR_B",
                   help="calibrate output folder of build B (required)")
    p.add_argument("-o", "--output", required=True, metavar="COMPARE.pdf",
                   help="comparison PDF to write (required)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the random pairing of posterior draws (default: 0)")


def run(args):
    """Run the verb."""
    from bayescal.report.comparison import write_comparison_pdf

    check_outputs({"-o": args.output}, {"OUTDIR_A": args.outdir_a, "OUTDIR_B": args.outdir_b})
    out_dir = os.path.dirname(os.path.abspath(args.output))
    if not os.path.isdir(out_dir):
        raise InputError("the folder of the output PDF does not exist", args.output)
    comp = compare(args.outdir_a, args.outdir_b, seed=args.seed)
    print(format_comparison(comp))
    try:
        write_comparison_pdf(comp, args.output)
    except OSError as exc:
        raise InputError(f"cannot write: {exc.strerror or exc}", args.output) from None
    print(f"wrote {args.output}")
    return 0
