"""Run ids: every file of a calibrate run carries the run's id, and every reader checks it.

``calibration.json`` has a top-level ``"run_id"``, ``posterior.nc`` the
attribute ``run_id`` of its ``posterior`` group, the report PDF the keyword
``bayescal-run-id:<id>``. :func:`check_pair` is what ``apply``, ``accept``,
``compare`` and ``report`` call before they use a calibration: it refuses a
posterior of another run, a posterior beside a least-squares calibration, and
a Bayesian calibration without its posterior.
"""

from __future__ import annotations

import os
import uuid

from bayescal.errors import InputError

__all__ = ["check_pair", "new_run_id", "posterior_path", "posterior_run_id", "report_run_id",
           "verify_folder"]

_NONE = object()


def new_run_id():
    """A fresh run id (a random UUID as 32 hex digits; an identifier, not a random draw)."""
    return uuid.uuid4().hex


def posterior_path(cal_path):
    """``posterior.nc`` beside a calibration file (or in a calibrate folder)."""
    cal_path = os.fspath(cal_path)
    if os.path.isdir(cal_path):
        return os.path.join(cal_path, "posterior.nc")
    return os.path.join(os.path.dirname(cal_path) or ".", "posterior.nc")


def posterior_run_id(path):
    """The run id stored in ``posterior.nc`` (None when it has none).

    Reads only the attributes (h5netcdf), not the draws.

    Raises
    ------
    InputError
        When the file is not a readable netCDF posterior.
    """
    try:
        import h5netcdf

        with h5netcdf.File(os.fspath(path), "r") as f:
            grp = f.groups.get("posterior")
            if grp is None:
                raise InputError("not a bayescal posterior: no 'posterior' group", path)
            v = grp.attrs.get("run_id")
    except InputError:
        raise
    except Exception as exc:  # h5py raises OSError and others for a file that is not HDF5
        raise InputError(f"cannot read the posterior: {exc}", path) from None
    if v is None:
        return None
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    return str(v)


def check_pair(cal, cal_path=None, post_run_id=_NONE):
    """Refuse a calibration whose ``posterior.nc`` is missing or belongs to another run.

    Parameters
    ----------
    cal : Calibration
    cal_path : str, optional
        The calibration file (default ``cal.path``); ``posterior.nc`` is looked for beside it.
    post_run_id : str or None, optional
        The posterior's run id when the caller has already read it.

    Returns
    -------
    str or None
        The path of the posterior that belongs to the calibration (None for least squares).

    Raises
    ------
    InputError
        One line naming both files (exit status 2).
    """
    cal_path = os.fspath(cal_path or cal.path or "calibration.json")
    post = posterior_path(cal_path)
    have = os.path.exists(post)
    if cal.method == "bayes" and not have:
        raise InputError(f"{cal_path} is a Bayesian calibration but its posterior {post} is "
                         "missing; copy the whole calibrate folder, or run calibrate again",
                         cal_path)
    if not have:
        return None
    if cal.method != "bayes":
        raise InputError(f"{post} does not belong to {cal_path} (a {cal.method} calibration has "
                         "no posterior; it is left from another run): remove it, or run "
                         "calibrate again into this folder", cal_path)
    pid = posterior_run_id(post) if post_run_id is _NONE else post_run_id
    if pid != cal.run_id:
        raise InputError(f"{post} belongs to another run than {cal_path} (run id {pid} vs "
                         f"{cal.run_id}); the folder mixes two runs: run calibrate again",
                         cal_path)
    return post


def report_run_id(path):
    """The run id in a report PDF's Keywords (``bayescal-run-id:<id>``), or None."""
    import re

    with open(os.fspath(path), "rb") as fh:
        m = re.search(rb"bayescal-run-id:([0-9a-f]+)", fh.read())
    return None if m is None else m.group(1).decode()


def verify_folder(folder):
    """Check that a calibrate output folder holds one complete, consistent run.

    Completes an interrupted commit first (:func:`bayescal.io.outdir.settle`).

    Returns
    -------
    run_id : str or None
        The run the folder holds (None for an empty folder).
    problems : list of str
        Empty when the set is complete and consistent: every file of the
        manifest present and carrying its run id, no stale run file, no
        temporary file.
    """
    from bayescal.io.outdir import (
        _TMP_PREFIX,
        COMMIT,
        STAGING,
        STALE_FILES,
        read_manifest,
        settle,
    )

    folder = os.fspath(folder)
    settle(folder)
    problems = []
    names = os.listdir(folder)
    for n in names:
        if n.startswith(_TMP_PREFIX) or n.endswith(".tmp"):
            problems.append(f"temporary file {n}")
    if COMMIT in names:
        problems.append(f"unfinished commit {COMMIT}")
    man = read_manifest(folder)
    run_files = [n for n in STALE_FILES if n in names]
    if man is None:
        if run_files:
            problems.append(f"run files without a manifest: {', '.join(run_files)}")
        return None, problems
    rid = man.get("run_id")
    for n in man["files"]:
        if n not in names:
            problems.append(f"{n} of run {rid} is missing")
    for n in run_files:
        if n not in man["files"]:
            problems.append(f"{n} is not a file of run {rid} (stale)")
    if "calibration.json" in names:
        import json

        with open(os.path.join(folder, "calibration.json"), encoding="utf-8") as fh:
            got = json.load(fh).get("run_id")
        if got != rid:
            problems.append(f"calibration.json is of run {got}, the folder of run {rid}")
    if "posterior.nc" in names and posterior_run_id(os.path.join(folder, "posterior.nc")) != rid:
        problems.append(f"posterior.nc is not of run {rid}")
    if "report.pdf" in names and report_run_id(os.path.join(folder, "report.pdf")) != rid:
        problems.append(f"report.pdf is not of run {rid}")
    if STAGING in names and not problems:
        pass  # a SIGKILL's abandoned staging folder: hidden, removed by the next writer
    return rid, problems
