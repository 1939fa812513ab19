"""Find the calibration recording beside a calibration, when the user did not name it.

``calibration.json`` does not name its recording, but its diagnostics say how
many epochs it was calibrated on. A CSV in the same folder that reads as a
recording of the calibration's sensors with exactly that many epochs is taken
to be it (``bayescal demo`` writes ``calibration-run.csv`` there); when no
file or more than one matches, there is no guess.
"""

from __future__ import annotations

import glob
import os

from bayescal.errors import InputError

__all__ = ["find_recording"]


def _data_lines(path, limit):
    """Non-comment, non-empty lines of a text file (stops counting past ``limit``)."""
    n = 0
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.strip() and not line.startswith("#"):
                    n += 1
                    if n > limit:
                        break
    except OSError:
        return -1
    return n


def find_recording(cal):
    """The one recording beside ``cal.path`` with its sensors and epoch count, or None.

    Parameters
    ----------
    cal : Calibration
        Read from a file (``cal.path``), with ``diagnostics["epochs"]``.

    Returns
    -------
    (str, Recording) or None
    """
    from bayescal.io.recording import read_recording

    epochs = cal.diagnostics.get("epochs")
    if not cal.path or not isinstance(epochs, int) or epochs <= 0:
        return None
    skipped = int(cal.diagnostics.get("skipped_rows", 0) or 0)
    found = []
    for path in sorted(glob.glob(os.path.join(os.path.dirname(cal.path), "*.csv"))):
        n = _data_lines(path, epochs + skipped + 1)
        if n < epochs + 1:  # the header line and at least the epochs
            continue
        try:
            rec = read_recording(path, sensors=cal.names, skip_bad=skipped > 0)
        except InputError:
            continue
        if rec.n == epochs:
            found.append((path, rec))
    return found[0] if len(found) == 1 else None
