"""The small exception hierarchy of bayescal.

Every error a user can cause is a :class:`BayescalError` whose message is one
line naming what is wrong and where. The command line turns it into that line
on stderr and the exception's ``exit_code``; it never shows a traceback.
"""

from __future__ import annotations

__all__ = [
    "AcquisitionError",
    "BayescalError",
    "CalibrationError",
    "InputError",
    "MissingDependencyError",
    "Terminated",
]


class BayescalError(Exception):
    """Base class of all errors raised on purpose by bayescal."""

    exit_code = 1


class InputError(BayescalError, ValueError):
    """Bad input: a file, a cell, an option. Exit status 2.

    Parameters
    ----------
    message : str
        What is wrong.
    path : str or os.PathLike, optional
        The file it is in.
    line : int, optional
        1-based line number in that file.
    column : str or int, optional
        Column name (or 1-based number).
    """

    exit_code = 2

    def __init__(self, message, path=None, line=None, column=None):
        self.path = None if path is None else str(path)
        self.line = line
        self.column = column
        where = ""
        if self.path is not None:
            where = self.path
            if line is not None:
                where += f":{line}"
            if column is not None:
                where += f": column {column!s}"
            where += ": "
        super().__init__(where + message)


class CalibrationError(BayescalError):
    """The data cannot define the calibration asked for (exit status 2)."""

    exit_code = 2


class AcquisitionError(BayescalError):
    """The device or port failed in a way that stops acquisition (exit status 2)."""

    exit_code = 2


class MissingDependencyError(BayescalError, ImportError):
    """An optional dependency is missing; the message says how to install it."""

    exit_code = 2


class Terminated(BaseException):
    """Raised by the command line's SIGTERM handler, so that clean-up runs (exit status 143)."""
