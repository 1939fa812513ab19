"""``bayescal accept``: acceptance test of a calibrated build against a spec, with certificate.

Prints each requirement with its verdict and the posterior probability that
it holds, writes the certificate PDF (default ``OUTDIR/certificate.pdf``) and
exits 0 when every requirement passes, 1 when one fails (or the posterior did
not converge), 2 for a bad spec or a bad output folder.
"""

from __future__ import annotations

import os

from bayescal.errors import InputError
from bayescal.io.draws import load_result
from bayescal.io.outdir import check_outputs
from bayescal.qa.accept import evaluate, format_acceptance, read_spec


def add_arguments(p):
    """Add the verb's options (help style: what it is (unit; default: X))."""
    p.add_argument("outdir", metavar="OUTDIR", help="calibrate output folder (required)")
    p.add_argument("--spec", required=True, metavar="SPEC.toml",
                   help="acceptance spec TOML (required)")
    p.add_argument("-o", "--output", metavar="CERTIFICATE.pdf",
                   help="certificate PDF to write (default: OUTDIR/certificate.pdf)")


def run(args):
    """Run the verb."""
    from bayescal.report.certificate import write_certificate

    check_outputs({"-o": args.output}, {"OUTDIR": args.outdir, "--spec": args.spec})
    spec = read_spec(args.spec)
    loaded = load_result(args.outdir)
    out = args.output or os.path.join(loaded.folder, "certificate.pdf")
    check_outputs({"-o": out}, {"OUTDIR": args.outdir, "--spec": args.spec})
    if not os.path.isdir(os.path.dirname(os.path.abspath(out))):
        raise InputError("the folder of the certificate does not exist", out)
    acc = evaluate(loaded, spec)
    print(format_acceptance(acc))
    try:
        write_certificate(acc, out)
    except OSError as exc:
        raise InputError(f"cannot write: {exc.strerror or exc}", out) from None
    print(f"certificate: {out}")
    return 0 if acc.passed else 1
