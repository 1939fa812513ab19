"""``bayescal apply``: calibrated fields, |B| and the gradient tensor with credible bands.

The survey is read and written in blocks (bounded memory whatever its
length); see :mod:`bayescal.survey` for the columns written. With
``--scheduler ADDRESS`` (or ``--workers N`` for a local cluster) the blocks are
processed on Dask workers. With numba installed (``pip install 'bayescal[fast]'``)
the CSV rows are written by a compiled writer and, with pyarrow, CSV blocks are
read by its CSV reader: the same output, several times faster. A calibration whose chosen
model has correction terms (nonlinearity, temperature, eddy currents) has them subtracted
from the readings first (:mod:`bayescal.bayes.surveyterms`; what is applied and what is
not is said on stderr and in the output's metadata).
"""

from __future__ import annotations

import hashlib
import os
import sys

from bayescal.errors import InputError
from bayescal.io.outdir import check_outputs
from bayescal.io.runid import check_pair, posterior_path


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("calibration",
                   help="calibration.json; posterior.nc beside it is used (required)")
    p.add_argument("recording", help="recording to correct: CSV, or Parquet *.parquet "
                                     "with the same column names, needs pyarrow (required)")
    p.add_argument("-o", "--output", required=True,
                   help="corrected recording to write: CSV, or Parquet when it ends .parquet "
                        "(required)")
    p.add_argument("--level", type=float, default=90.0,
                   help="credible level of the bands (%; default: 90)")
    p.add_argument("--draws", type=int, default=None,
                   help="posterior draws used for the bands; the cost per epoch does not "
                        "depend on it (default: all)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the draw subsample and of the band check (default: 0)")
    p.add_argument("--skip-bad", action="store_true", help="skip bad rows, reported (default: off)")
    p.add_argument("--block-epochs", type=int, default=10_000,
                   help="epochs per block read, computed and written at once (default: 10000)")
    p.add_argument("--no-field-bands", action="store_true",
                   help="do not write the bands of each calibrated field component; |B| and "
                        "tensor bands are still written (default: off)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler tcp://host:port: blocks are processed on its workers "
                        "(default: none)")
    p.add_argument("--workers", type=int, default=0,
                   help="start a local Dask cluster of this many workers, 0: none (default: 0)")
    p.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1),
                   help="without Dask: blocks processed by this many threads at once "
                        "(default: 2, or 1 on a one-core machine)")
    p.add_argument("--quiet", action="store_true", help="no progress lines (default: off)")


def _sha(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for b in iter(lambda: fh.read(1 << 20), b""):
            h.update(b)
    return h.hexdigest()[:16]


def _terms_metadata(terms):
    """The chosen model's terms in the output's metadata; their notes and warnings on stderr."""
    if terms is None:
        return {}
    for w in terms.warnings:
        print(f"warning: {w}", file=sys.stderr)
    for n in terms.notes:
        print(f"note: {n}", file=sys.stderr)
    meta = {"sensor-terms": ("; ".join(terms.applied) + " (subtracted from the raw readings at "
                             "their posterior means, before the offset and matrix)"
                             if terms.applied else "none applied")}
    if terms.applied:
        meta["sensor-terms-bands"] = ("the calibration part of the bands of the fields, |B| and "
                                      "the tensor includes the terms' coefficient sds (taken as "
                                      "independent; their correlations are not stored)")
    if terms.notes:
        meta["sensor-terms-notes"] = "; ".join(terms.notes)
    if terms.warnings:
        meta["sensor-terms-not-applied"] = "; ".join(terms.warnings)
    return meta


def run(args):
    """Run the verb."""
    from bayescal._status import Progress
    from bayescal.io.calibfile import read_calibration
    from bayescal.io.draws import draws_from_posterior
    from bayescal.io.posterior import read_posterior
    from bayescal.io.stream import SurveyReader
    from bayescal.survey import apply_survey, make_plan

    check_outputs({"-o": args.output}, {"CALIBRATION": args.calibration,
                                        "RECORDING": args.recording,
                                        "its posterior": posterior_path(args.calibration)})
    if not 0 < args.level < 100:
        raise InputError(f"--level must be between 0 and 100, got {args.level:g}")
    if args.draws is not None and args.draws < 2:
        raise InputError("--draws must be >= 2")
    if args.block_epochs < 1:
        raise InputError("--block-epochs must be >= 1")
    cal = read_calibration(args.calibration)
    check_pair(cal, cal.path)
    if os.path.abspath(args.output) == os.path.abspath(args.recording):
        raise InputError("refusing to overwrite the input recording", args.output)
    reader = SurveyReader(args.recording, sensors=cal.names, block_rows=args.block_epochs)
    cal_file = cal.path or args.calibration
    posterior = read_posterior(cal_file)
    draws = None if posterior is None else draws_from_posterior(posterior, cal.names)
    out_kind = "parquet" if args.output.lower().endswith((".parquet", ".pq")) else "csv"
    plan, first, blocks = make_plan(cal, draws, reader, level=args.level, n_draws=args.draws,
                                    seed=args.seed, field_bands=not args.no_field_bands,
                                    out_kind=out_kind, skip_bad=args.skip_bad)
    m = plan.model
    meta = dict(reader.metadata)
    meta.update({"calibrated-with": os.path.basename(cal_file),
                 "calibration-sha256": _sha(cal_file) if os.path.isfile(cal_file) else "",
                 "calibration-method": cal.method,
                 "source-recording": os.path.basename(args.recording)})
    if not cal.converged:
        print("warning: this calibration did NOT converge; its bands are not reliable",
              file=sys.stderr)
        meta["calibration-converged"] = "false"
    if m.W is None:
        from bayescal.calib.tensor import tensor_operator_or_none

        print(f"note: no tensor columns: {tensor_operator_or_none(cal.positions)[1]}",
              file=sys.stderr)
    else:
        meta["tensor-method"] = m.method
    meta["band-level"] = f"{args.level:g}"
    meta["bands"] = (f"calibration ({m.draws} posterior draws) and noise" if m.draws else
                     "noise only (no posterior draws)")
    meta.update(_terms_metadata(plan.terms))
    meta["band-columns"] = ("<col>_raw: the reading as recorded; <s>_<axis>_lo/_hi, <s>_F "
                            "(|B|), <s>_F_lo/_hi, G_*_lo/_hi: credible band (calibration + "
                            "noise); G_*_cal_sd: calibration part; G_*_noise_sd: noise part")
    meta["precision"] = (f"fields and bands {plan.field_decimals} decimals (nT), tensor "
                         f"{plan.tensor_decimals} decimals (nT/m)")
    client = cluster = None
    try:
        if args.scheduler or args.workers:
            from bayescal.fleet.cluster import get_client

            client, cluster = get_client(args.scheduler, args.workers or 2)
        prog = Progress("apply", total=reader.size / 1e6, unit="MB", enabled=not args.quiet)
        summary = apply_survey(plan, first, blocks, args.output, meta, client=client,
                               progress=prog, threads=max(args.threads, 1))
        prog.close()
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    if summary.skipped:
        from bayescal.io.recording import skip_summary

        print(skip_summary(summary.skipped, args.recording), file=sys.stderr)
    if m.draws:
        print(f"band check: Gaussian bands within {summary.band_check_worst:.1f} Monte Carlo "
              f"standard errors of the draw-by-draw ones at {summary.band_check_epochs} "
              "epochs", file=sys.stderr)
        if summary.band_check_worst > 5:
            print("warning: the bands are not Gaussian enough: their edges differ from the "
                  "draw-by-draw ones by more than 5 Monte Carlo standard errors",
                  file=sys.stderr)
    print(f"wrote {args.output} ({summary.epochs} epochs)", file=sys.stderr)
    return 0
