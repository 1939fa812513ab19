"""``bayescal batch``: calibrate, report and accept every build of a folder, on Dask.

``BUILDS_DIR`` holds one sub-folder per build (a recording ``*.csv``, its array
``*.toml`` and optionally ``spec.toml``); ``OUT_DIR/<build>/`` gets what
``calibrate -o`` writes (and the certificate), ``OUT_DIR`` the fleet summary
(``fleet.csv``, ``fleet.md``, ``fleet.pdf``) and, by default, the archive
``OUT_DIR/archive.sqlite``. Builds already complete are not redone. Exit
status 0 when every build calibrated, converged and (with a spec) passed, 1
otherwise.
"""

from __future__ import annotations

import os
import sys

from bayescal.errors import InputError


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("builds", metavar="BUILDS_DIR",
                   help="folder with one sub-folder per build (required)")
    p.add_argument("-o", "--output", required=True, metavar="OUT_DIR",
                   help="output folder (required)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler, tcp://host:port (default: a local cluster)")
    p.add_argument("--workers", type=int, default=2,
                   help="workers of the local cluster; 0: one build after another in this "
                        "process, no Dask (default: 2)")
    p.add_argument("--method", choices=("bayes", "ls"), default="bayes",
                   help="calibration method of every build (default: bayes)")
    p.add_argument("--no-report", action="store_true",
                   help="do not write each build's report (default: off)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default: 0)")
    p.add_argument("--max-seconds", type=float, default=300.0,
                   help="sampling budget per build (s; default: 300)")
    p.add_argument("--archive", metavar="DB",
                   help="archive file or database URL (default: OUT_DIR/archive.sqlite)")
    p.add_argument("--no-archive", action="store_true",
                   help="do not record in an archive (default: off)")
    p.add_argument("--quiet", action="store_true", help="no progress lines (default: off)")


def run(args):
    """Run the verb."""
    from bayescal._status import Progress
    from bayescal.fleet.archive import open_archive
    from bayescal.fleet.batch import discover, run_batch

    if args.workers < 0:
        raise InputError(f"--workers must be >= 0, got {args.workers}")
    if os.path.exists(args.output) and not os.path.isdir(args.output):
        raise InputError("exists and is not a folder", args.output)
    n = len(discover(args.builds))
    os.makedirs(args.output, exist_ok=True)
    archive = None
    if not args.no_archive:
        archive = open_archive(args.archive or os.path.join(args.output, "archive.sqlite"))
    client = cluster = None
    prog = Progress("batch", total=n, unit="builds", enabled=not args.quiet)

    def said(res):
        if res.get("resumed"):
            return
        if res["status"] != "ok":
            print(f"build {res['name']}: FAILED: {res['error']}", file=sys.stderr)

    try:
        if args.scheduler or args.workers:
            from bayescal.fleet.cluster import get_client

            client, cluster = get_client(args.scheduler, args.workers or 2)
        out = run_batch(args.builds, args.output, client=client, method=args.method,
                        report=not args.no_report, seed=args.seed,
                        max_seconds=args.max_seconds, archive=archive, progress=prog,
                        on_result=said)
    finally:
        prog.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        if archive is not None:
            archive.close()
    for name in out.resumed:
        print(f"build {name}: up to date, not redone", file=sys.stderr)
    flags = out.summary["flags"]
    for (name, key), (p, flag, direction) in sorted(flags.items()):
        if flag:
            print(f"outlier: build {name}, {key} {direction} (P = {p:.3f} that it differs from "
                  "the other builds)", file=sys.stderr)
    bad = [r["name"] for r in out.results if r["status"] == "ok" and
           (r.get("passed") is False or r.get("converged") is False)]
    ok = len(out.results) - len(out.failed)
    print(f"{len(out.results)} builds: {ok} calibrated ({len(out.resumed)} already done), "
          f"{len(out.failed)} failed, {len(bad)} not passed or not converged; archived "
          f"{out.archived}; summary {out.summary['md']}, {out.summary['pdf']}", file=sys.stderr)
    return 0 if not out.failed and not bad else 1
