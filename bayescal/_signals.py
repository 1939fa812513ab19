"""Interrupts of the command line: one line and exit status 130 (SIGINT) or 143 (SIGTERM).

Two stages. :func:`install_early` runs when this module is imported, which
``bayescal/__init__.py`` does first (before numpy and the rest), and acts only
when the process is the ``bayescal`` command: until :func:`install` takes over, SIGINT and
SIGTERM print one line and end the process at once (there is nothing to
clean up yet). :func:`install` (``bayescal.cli.main``) then makes SIGINT raise
``KeyboardInterrupt`` and SIGTERM raise :class:`~bayescal.errors.Terminated`,
so that every ``finally`` runs (temporary files removed, an output folder
left as it was) and ``main`` prints one line. Standard library only.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

__all__ = ["EXIT_STATUS", "install", "install_early", "is_command_line", "restore"]

#: Exit status per signal (128 + the signal number, as a shell reports it).
EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}
_WORDS = {signal.SIGINT: "interrupted (Ctrl-C)", signal.SIGTERM: "terminated (SIGTERM)"}


def is_command_line():
    """True when this process is the ``bayescal`` command (console script or ``python -m``)."""
    argv0 = sys.argv[0] if sys.argv else ""
    return argv0 == "-m" or os.path.basename(argv0) in ("bayescal", "bayescal.exe")


def _exit_now(signum, frame):
    os.write(2, f"bayescal: {_WORDS.get(signum, f'signal {signum}')}\n".encode())
    os._exit(EXIT_STATUS.get(signum, 128 + int(signum)))


def install_early():
    """Exit with one line on SIGINT/SIGTERM, when this process is the command line."""
    if not is_command_line() or threading.current_thread() is not threading.main_thread():
        return
    for sig in EXIT_STATUS:
        try:
            signal.signal(sig, _exit_now)
        except (ValueError, OSError):
            pass


def _terminated(signum, frame):
    from bayescal.errors import Terminated

    raise Terminated(signum)


def install():
    """SIGINT raises KeyboardInterrupt, SIGTERM raises Terminated; return the old handlers."""
    old = {}
    if threading.current_thread() is not threading.main_thread():
        return old
    for sig, h in ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, _terminated)):
        try:
            old[sig] = signal.signal(sig, h)
        except (ValueError, OSError):
            pass
    return old


def restore(old):
    """Put back the handlers :func:`install` returned."""
    for sig, h in old.items():
        try:
            signal.signal(sig, h if h is not None else signal.SIG_DFL)
        except (ValueError, OSError):
            pass


install_early()  # on import: the package imports this module before anything heavy
