"""A batch of builds: each calibrated, reported and accepted, on Dask or one after another.

:func:`run_batch` finds the builds (one sub-folder each, :func:`find_build`),
passes over those already complete (outputs present and newer than the inputs,
:func:`~bayescal.fleet.build.is_complete`), runs the others with
:func:`~bayescal.fleet.build.run_build` on a Dask client's workers (or here,
in order, without one), records every successful build in the archive as it
finishes (so a killed batch loses only the builds in progress) and writes the
fleet summary. A failing build is reported and the others finish.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

from bayescal.errors import InputError
from bayescal.fleet.build import RESULT, find_build, is_complete, run_build

__all__ = ["BatchResult", "discover", "run_batch"]


@dataclass
class BatchResult:
    """What a batch did.

    Attributes
    ----------
    results : list of dict
        One per build, in name order (see :func:`~bayescal.fleet.build.run_build`).
    resumed : list of str
        Builds found complete and not redone.
    archived : int
        Calibrations added to the archive.
    summary : dict
        Paths of ``fleet.csv``, ``fleet.md``, ``fleet.pdf`` and the outlier flags.
    """

    results: list = field(default_factory=list)
    resumed: list = field(default_factory=list)
    archived: int = 0
    summary: dict = field(default_factory=dict)

    @property
    def failed(self):
        """Names of the builds that could not be calibrated."""
        return [r["name"] for r in self.results if r["status"] != "ok"]


def discover(builds_dir):
    """The build sub-folders of ``builds_dir``, by name (hidden folders skipped)."""
    if not os.path.isdir(builds_dir):
        raise InputError("no such folder (expected one sub-folder per build)", builds_dir)
    subs = sorted(d for d in os.listdir(builds_dir)
                  if not d.startswith(".") and os.path.isdir(os.path.join(builds_dir, d)))
    if not subs:
        raise InputError("no build sub-folders", builds_dir)
    return [os.path.join(builds_dir, d) for d in subs]


def _failed(name, folder, error):
    return {"name": name, "status": "failed", "error": error, "method": None,
            "converged": None, "passed": None, "verdicts": {}, "figures": {},
            "files": {"folder": folder}}


def run_batch(builds_dir, out_dir, client=None, method="bayes", report=True, seed=0,
              max_seconds=300.0, archive=None, progress=None, on_result=None):
    """Run every build of ``builds_dir`` into ``out_dir``.

    Parameters
    ----------
    builds_dir, out_dir : str
    client : dask.distributed.Client or None
        None: the builds run here, one after another.
    method : {"bayes", "ls"}
    report : bool
        Write each build's report.pdf.
    seed : int
        Sampler seed of every build.
    max_seconds : float
        Sampling budget per build.
    archive : Archive or None
        Every successful build is recorded as it finishes.
    progress : Progress or None
        Stepped once per build.
    on_result : callable or None
        Called with each result dict as it arrives (for messages).

    Returns
    -------
    BatchResult
    """
    from bayescal.fleet.summary import write_summary

    os.makedirs(out_dir, exist_ok=True)
    out = BatchResult()
    todo, done = [], {}
    for folder in discover(builds_dir):
        name = os.path.basename(folder)
        try:
            files = find_build(folder)
        except InputError as exc:
            done[name] = _failed(name, folder, str(exc))
            continue
        bdir = os.path.join(out_dir, name)
        if is_complete(files, bdir, method, report):
            with open(os.path.join(bdir, RESULT), encoding="utf-8") as fh:
                res = json.load(fh)
            res["resumed"] = True
            done[name] = res
            out.resumed.append(name)
        else:
            todo.append(files)

    def take(res):
        done[res["name"]] = res
        if archive is not None and res.get("status") == "ok" and res.get("archive_entry"):
            if archive.record(res["archive_entry"]) is not None:
                out.archived += 1
        if progress is not None:
            progress.step(1, note=f"{res['name']} {res['status']}")
        if on_result is not None:
            on_result(res)

    for name in out.resumed:                     # archived before, unless the archive is new
        take(done[name]) if archive is not None else None
    kw = {"method": method, "report": report, "seed": seed, "max_seconds": max_seconds}
    if client is None:
        for files in todo:
            take(run_build(files, out_dir, **kw))
    else:
        from dask.distributed import as_completed

        futs = {client.submit(run_build, files, out_dir, pure=False, key=f"build-{files['name']}"
                              f"-{os.getpid()}", **kw): files for files in todo}
        for fut in as_completed(futs):
            files = futs[fut]
            try:
                res = fut.result()
            except Exception as exc:  # the worker died or the task could not run
                res = _failed(files["name"], files["folder"],
                              f"the worker failed: {type(exc).__name__}: {exc}")
            take(res)
    out.results = [done[k] for k in sorted(done)]
    out.summary = write_summary(out.results, out_dir)
    return out
