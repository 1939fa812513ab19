"""``bayescal acquire``: record from a device over a serial port (interfaces.md section 4).

Exit status: 0 when at least one row was recorded (whatever ended the session:
a stop condition, Ctrl-C, SIGTERM, the device hanging up or going silent); 4
(:data:`bayescal.acquire.NO_DATA_EXIT`) when no good line was received (no
recording is written; the rejected lines, if any, are in the side log); 2 for
bad arguments, an output that exists without ``--force``, or a port that
cannot be opened.
"""

from __future__ import annotations

import signal
import sys

from bayescal.acquire.session import MAX_T_LEAD_S, NO_DATA_EXIT, StopFlag, acquire
from bayescal.errors import InputError
from bayescal.io.arrayfile import read_array
from bayescal.io.outdir import check_outputs


def add_arguments(p):
    """Add the verb's options."""
    p.add_argument("--port", required=True, metavar="URL",
                   help="device path, pty, socket://host:port or any pyserial URL")
    p.add_argument("--baud", type=int, default=115200, help="baud rate (default 115200)")
    p.add_argument("--array", required=True, help="array TOML file (sensors, [acquisition])")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--samples", type=int, metavar="N", help="stop after N good rows")
    p.add_argument("--coverage", type=float, metavar="F",
                   help="stop when the fraction F (0..1) of the sphere of field directions "
                        "is covered (reference sensor)")
    p.add_argument("-o", "--output", required=True, help="recording CSV to write")
    p.add_argument("--rejected-log", metavar="PATH",
                   help="side log of rejected lines (default OUTPUT.rejected.log)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="stop when the device sends nothing for S seconds (default 10; 0: never)")
    p.add_argument("--max-t-lead", type=float, default=MAX_T_LEAD_S, metavar="S",
                   help="reject a line whose device time stamp runs more than S s (+2 %%) ahead "
                        f"of the host clock (default {MAX_T_LEAD_S:g}; 0: no check, for a "
                        "replay faster than real time)")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing recording (replaced when the first good line "
                        "arrives, so a session that receives nothing leaves it as it was)")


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
    stop = StopFlag()
    old = _install_handlers(stop)
    try:
        result = acquire(args.port, array, args.output, baudrate=args.baud,
                         duration=args.duration, samples=args.samples, coverage=args.coverage,
                         rejected_log=args.rejected_log, idle_timeout=args.timeout,
                         force=args.force, status_stream=sys.stderr, stop=stop,
                         max_t_lead=args.max_t_lead)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    print(f"bayescal acquire: {result.summary()}", file=sys.stderr)
    return 0 if result.samples else NO_DATA_EXIT
