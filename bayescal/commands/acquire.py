"""``bayescal acquire``: record from a device over a serial port (interfaces.md section 4).

Exit status: 0 when at least one row was recorded (whatever ended the session:
a stop condition, Ctrl-C, SIGTERM, the device hanging up or going silent); 4
(:data:`bayescal.acquire.NO_DATA_EXIT`) when no good line was received (no
recording is written; the rejected lines, if any, are in the side log); 2 for
bad arguments, an output that exists without ``--force``, or a port that
cannot be opened.

On a terminal (stderr) the live status is a few lines redrawn in place: samples,
rate, rejected lines, coverage, the fit, the target's sd and what to do next.
Otherwise a plain status line goes to stdout once a second and stderr gets
only the final summary.
"""

from __future__ import annotations

import argparse
import signal
import sys

from bayescal.acquire.session import MAX_T_LEAD_S, NO_DATA_EXIT, StopFlag, acquire
from bayescal.errors import InputError
from bayescal.io.arrayfile import read_array
from bayescal.io.outdir import check_outputs


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("--port", required=True, metavar="URL",
                   help="device path, pty, socket://host:port or any pyserial URL (required)")
    p.add_argument("--baud", type=int, default=115200, help="baud rate (bit/s; default: 115200)")
    p.add_argument("--array", required=True, metavar="ARRAY.toml",
                   help="array TOML file: sensors, [acquisition] (required)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (s; "
                   "default: no limit)")
    p.add_argument("--samples", type=int, metavar="N", help="stop after N good rows (default: no "
                   "limit)")
    p.add_argument("--coverage", type=float, metavar="F",
                   help="stop when the fraction F of the sphere of field directions is covered, "
                        "reference sensor (0..1; default: no limit)")
    p.add_argument("-o", "--output", required=True, metavar="REC.csv",
                   help="recording CSV to write (required)")
    p.add_argument("--rejected-log", metavar="PATH",
                   help="side log of rejected lines (default: REC.csv.rejected.log)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="stop when the device sends nothing for S seconds, 0: never (s; default: "
                        "10)")
    p.add_argument("--max-t-lead", type=float, default=MAX_T_LEAD_S, metavar="S",
                   help="reject a line whose device time stamp runs more than S s (+2 %%) ahead "
                        "of the host clock; 0: no check, for a replay faster than real time "
                        f"(s; default: {MAX_T_LEAD_S:g})")
    p.add_argument("--guide", action=argparse.BooleanOptionalAction, default=True,
                   help="advise, about every second, which way to turn the array next, with the "
                        "live fit and the target's posterior sd; --no-guide: off (default: on)")
    p.add_argument("--spec", metavar="SPEC.toml",
                   help="aim the guidance at the acceptance spec's requirement closest to "
                        "failing (default: the worst poorly-determined parameter)")
    p.add_argument("--until-spec", action="store_true",
                   help="stop when the spec is predicted to pass with its probability "
                        "(default: off)")
    p.add_argument("--guide-file", metavar="PATH",
                   help="also write each guidance update to PATH as JSON (default: none)")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing recording, replaced when the first good line "
                        "arrives, so a session that receives nothing leaves it as it was "
                        "(default: off)")


def _install_handlers(stop):
    """SIGINT and SIGTERM stop cleanly; a second SIGINT interrupts at once."""
    names = {signal.SIGINT: "interrupted (Ctrl-C)", signal.SIGTERM: "terminated (SIGTERM)"}

    def handler(signum, frame):
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop.set(names.get(signum, f"signal {signum}"))

    old = {}
    for sig in names:
        try:
            old[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):  # not the main thread
            pass
    return old


def run(args):
    """Run the verb."""
    check_outputs({"-o": args.output,
                   "--rejected-log": args.rejected_log or f"{args.output}.rejected.log"},
                  {"--array": args.array})
    array = read_array(args.array)
    if args.timeout is not None and args.timeout < 0:
        raise InputError(f"--timeout must be >= 0 s, got {args.timeout}")
    if args.max_t_lead < 0:
        raise InputError(f"--max-t-lead must be >= 0 s, got {args.max_t_lead}")
    spec = None
    if args.spec:
        from bayescal.qa.accept import read_spec

        spec = read_spec(args.spec)
    if args.until_spec and spec is None:
        raise InputError("--until-spec needs --spec SPEC.toml")
    if (spec is not None or args.guide_file) and not args.guide:
        raise InputError("--spec and --guide-file need the guidance: drop --no-guide")
    stop = StopFlag()
    old = _install_handlers(stop)
    try:
        result = acquire(args.port, array, args.output, baudrate=args.baud,
                         duration=args.duration, samples=args.samples, coverage=args.coverage,
                         rejected_log=args.rejected_log, idle_timeout=args.timeout,
                         force=args.force, status_stream=sys.stderr, stop=stop,
                         max_t_lead=args.max_t_lead, guide=args.guide, spec=spec,
                         until_spec=args.until_spec, guide_file=args.guide_file,
                         plain_stream=sys.stdout)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    print(f"bayescal acquire: {result.summary()}", file=sys.stderr)
    return 0 if result.samples else NO_DATA_EXIT
