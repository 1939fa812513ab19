"""The ``bayescal`` command line: a thin layer over the library.

Each verb lives in ``bayescal.commands.<verb>`` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``. Errors the user can cause
become one line on stderr and exit status 2; a posterior that did not
converge gives exit status 3; an internal error (a bug) gives exit status 70,
so that it never reads as ``accept``'s FAIL (1).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from bayescal import _signals
from bayescal._version import __version__
from bayescal.errors import BayescalError, Terminated

__all__ = ["INTERNAL_ERROR", "main"]

INTERNAL_ERROR = 70  # EX_SOFTWARE

VERBS = {
    "simulate": "simulate a rotating array with known errors",
    "calibrate": "calibrate an array from a recording",
    "apply": "apply a calibration to a recording: calibrated fields and gradient tensor",
    "convert": "convert a logger's CSV into a bayescal recording",
    "compare": "compare two calibrated array builds",
    "accept": "acceptance test of a calibrated build against a spec",
    "acquire": "record from a device over a serial port",
    "export": "export a calibration to ArduPilot, PX4, magcal, MotionCal, C, ROS or JSON",
    "demo": "simulate, calibrate and report, in one go",
    "report": "(re)write the report of a calibration folder",
    "batch": "calibrate, report and accept every build of a folder (on Dask), fleet summary",
    "history": "a build or a sensor serial over time from the archive: drift with probability",
}


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit status 2."""

    def error(self, message):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser():
    """Return the top-level argument parser with every verb."""
    parser = _Parser(prog="bayescal", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"bayescal {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    sub.required = True
    for verb, help_ in VERBS.items():
        mod = importlib.import_module(f"bayescal.commands.{verb}")
        p = sub.add_parser(verb, help=help_, description=help_)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None):
    """Run the command line; return the exit status.

    From the first line on, SIGINT ends it with one line and status 130,
    SIGTERM with 143 (after clean-up: no temporary file is left, an output
    folder keeps its old complete set); running out of memory or an
    unwritable path is status 2.
    """
    old = _signals.install()
    verb = "bayescal"
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        verb = f"bayescal {args.verb}"
        return int(args._run(args) or 0)
    except BayescalError as exc:
        msg = str(exc).replace("\n", " ")
        sys.stderr.write(f"{verb}: error: {msg}\n")
        return exc.exit_code
    except KeyboardInterrupt:
        sys.stderr.write(f"{verb}: interrupted (Ctrl-C)\n")
        return 130
    except Terminated:
        sys.stderr.write(f"{verb}: terminated (SIGTERM)\n")
        return 143
    except MemoryError:
        sys.stderr.write(f"{verb}: error: not enough memory for this size of input or option\n")
        return 2
    except OSError as exc:
        if exc.filename is None or os.environ.get("BAYESCAL_DEBUG"):
            return _internal(verb, exc)
        sys.stderr.write(f"{verb}: error: {exc.filename}: {exc.strerror or exc}\n")
        return 2
    except Exception as exc:  # a bug, not the user's fault: one line unless asked
        return _internal(verb, exc)
    finally:
        from bayescal.io.outdir import remove_temporaries

        remove_temporaries()
        _signals.restore(old)


def _internal(verb, exc):
    if os.environ.get("BAYESCAL_DEBUG"):
        raise exc
    sys.stderr.write(
        f"{verb}: internal error: {type(exc).__name__}: {exc} "
        "(set BAYESCAL_DEBUG=1 for the traceback and please report it)\n"
    )
    return INTERNAL_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
