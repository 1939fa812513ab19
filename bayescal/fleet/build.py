"""One build of a batch: find its files, calibrate, report, accept; a plain-data result.

A build folder holds one recording (``*.csv``), its array file (a ``*.toml``
other than ``spec.toml``) and, optionally, ``spec.toml`` (interfaces.md 7).
:func:`run_build` writes ``OUT/<build>/`` as ``calibrate -o`` does (plus the
certificate with a spec) and, last, ``batch.json`` with the result: its
presence, newer than every input, is what makes the build complete
(:func:`is_complete`). The result is plain data (dicts, lists, numbers), so it
travels back from a Dask worker.
"""

from __future__ import annotations

import glob
import json
import os
import time
import traceback

import numpy as np

from bayescal.errors import BayescalError, InputError

__all__ = ["BuildFiles", "archive_entry", "find_build", "is_complete", "outputs_of", "run_build"]

RESULT = "batch.json"
QUANTILES = np.linspace(0.0, 1.0, 101)


class BuildFiles(dict):
    """The files of one build: ``name``, ``folder``, ``recording``, ``array``, ``spec``."""


def find_build(folder):
    """The files of a build folder.

    Raises
    ------
    InputError
        When the folder does not hold exactly one recording and one array file.
    """
    name = os.path.basename(os.path.normpath(folder))
    csvs = sorted(glob.glob(os.path.join(folder, "*.csv")))
    tomls = sorted(p for p in glob.glob(os.path.join(folder, "*.toml"))
                   if os.path.basename(p) != "spec.toml")
    if len(csvs) != 1:
        raise InputError(f"build {name!r}: expected one recording (*.csv), found {len(csvs)}",
                         folder)
    if len(tomls) != 1:
        raise InputError(f"build {name!r}: expected one array file (*.toml other than "
                         f"spec.toml), found {len(tomls)}", folder)
    spec = os.path.join(folder, "spec.toml")
    return BuildFiles(name=name, folder=folder, recording=csvs[0], array=tomls[0],
                      spec=spec if os.path.exists(spec) else None)


def outputs_of(files, out_dir, method="bayes", report=True):
    """The files a complete build has in ``out_dir``."""
    out = [os.path.join(out_dir, "calibration.json")]
    if method == "bayes":
        out.append(os.path.join(out_dir, "posterior.nc"))
    if report:
        out.append(os.path.join(out_dir, "report.pdf"))
    if files.get("spec"):
        out.append(os.path.join(out_dir, "certificate.pdf"))
    return [*out, os.path.join(out_dir, RESULT)]


def is_complete(files, out_dir, method="bayes", report=True):
    """True when every output exists, the result says ok, and all are newer than the inputs."""
    outs = outputs_of(files, out_dir, method, report)
    if not all(os.path.exists(p) for p in outs):
        return False
    inputs = [files[k] for k in ("recording", "array", "spec") if files.get(k)]
    newest_in = max(os.path.getmtime(p) for p in inputs)
    if min(os.path.getmtime(p) for p in outs) < newest_in:
        return False
    try:
        with open(os.path.join(out_dir, RESULT), encoding="utf-8") as fh:
            res = json.load(fh)
    except (OSError, ValueError):
        return False
    return res.get("status") == "ok" and res.get("method") == method


def _figures(loaded):
    from bayescal.qa.compare import figures_of_merit

    out = {}
    for key, (label, unit, v) in figures_of_merit(loaded).items():
        v = np.asarray(v, float)
        v = v[np.isfinite(v)]
        if not len(v):
            continue
        lo, med, hi = np.quantile(v, [0.05, 0.5, 0.95])
        out[key] = {"label": label, "unit": unit, "median": float(med), "lo": float(lo),
                    "hi": float(hi), "quantiles": [float(q) for q in np.quantile(v, QUANTILES)]}
    return out


def archive_entry(build, cal, array, out_dir, recording_path=None, acceptance=None,
                  loaded=None, figures=None):
    """The archive entry of a calibration written to ``out_dir``: what ``batch`` records.

    The headline figures with their 90 % intervals (:func:`figures_of_merit` of
    the posterior, or of the point calibration without one) and, with an
    ``acceptance``, the verdicts and their probabilities.

    Parameters
    ----------
    build : str
    cal : Calibration
    array : ArrayConfig
    out_dir : str
        The folder holding calibration.json (and posterior.nc).
    recording_path : str, optional
    acceptance : Acceptance, optional
    loaded : LoadedResult, optional
        ``load_result(out_dir)`` when already made.
    figures : dict, optional
        The figures when already made (as :func:`_figures` returns them).

    Returns
    -------
    dict
        For :meth:`bayescal.fleet.archive.Archive.record`.
    """
    from bayescal.fleet.archive import entry_from_calibration

    if figures is None:
        if loaded is None:
            from bayescal.io.draws import load_result

            loaded = load_result(out_dir)
        figures = _figures(loaded)
    keep = ("label", "unit", "median", "lo", "hi")
    return entry_from_calibration(
        build, cal, array, os.path.join(out_dir, "calibration.json"), recording_path,
        acceptance=acceptance, figures={k: {kk: v[kk] for kk in keep} for k, v in figures.items()})


def run_build(files, out_root, method="bayes", report=True, seed=0, max_seconds=300.0,
              max_steps=200_000):
    """Calibrate, report and accept one build; write ``out_root/<name>/``.

    Never raises for a problem of the build itself: the result says
    ``status: "failed"`` with the one-line error (an internal error carries
    its traceback too).

    Returns
    -------
    dict
        ``name, status, error, method, converged, passed, verdicts, figures,
        seconds, out_dir`` and the files used.
    """
    t0 = time.perf_counter()
    name = files["name"]
    out_dir = os.path.join(out_root, name)
    res = {"name": name, "status": "failed", "error": None, "method": method,
           "converged": None, "passed": None, "verdicts": {}, "figures": {},
           "out_dir": out_dir, "files": dict(files)}
    try:
        res.update(_run(files, out_dir, method, report, seed, max_seconds, max_steps))
        res["status"] = "ok"
    except BayescalError as exc:
        res["error"] = str(exc).replace("\n", " ")
    except Exception as exc:  # a bug: report it, finish the other builds
        res["error"] = f"internal error: {type(exc).__name__}: {exc}"
        res["traceback"] = traceback.format_exc()
    res["seconds"] = time.perf_counter() - t0
    if res["status"] == "ok":
        tmp = os.path.join(out_dir, RESULT + ".tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(res, fh, indent=1)
        os.replace(tmp, os.path.join(out_dir, RESULT))
    return res


def _run(files, out_dir, method, report, seed, max_seconds, max_steps):
    from bayescal.io.arrayfile import read_array
    from bayescal.io.calibfile import write_calibration
    from bayescal.io.draws import load_result
    from bayescal.io.posterior import write_posterior
    from bayescal.io.recording import read_recording
    from bayescal.pipeline import calibrate, single_thread_blas

    array = read_array(files["array"])
    rec = read_recording(files["recording"], sensors=array.names)
    spec = None
    if files.get("spec"):
        from bayescal.qa.accept import read_spec

        spec = read_spec(files["spec"])
    os.makedirs(out_dir, exist_ok=True)
    stale = os.path.join(out_dir, RESULT)
    if os.path.exists(stale):
        os.remove(stale)
    opts = {}
    if method == "bayes":
        opts = {"max_seconds": max_seconds, "max_steps": max_steps}
    with single_thread_blas():
        cal, posterior = calibrate(rec, array, method=method, seed=seed, **opts)
    write_calibration(cal, os.path.join(out_dir, "calibration.json"))
    if posterior is not None:
        write_posterior(posterior, os.path.join(out_dir, "posterior.nc"))
    if report:
        from bayescal.report.calibration import write_report

        write_report(os.path.join(out_dir, "report.pdf"), cal, posterior=posterior,
                     recording=rec, array=array)
    loaded = load_result(out_dir)
    out = {"converged": bool(cal.converged), "warnings": list(cal.warnings),
           "figures": _figures(loaded), "array": cal.array}
    acc = None
    if spec is not None:
        from bayescal.qa.accept import evaluate
        from bayescal.report.certificate import write_certificate

        acc = evaluate(loaded, spec)
        write_certificate(acc, os.path.join(out_dir, "certificate.pdf"))
        out["passed"] = bool(acc.passed)
        out["verdicts"] = {r.key: {"passed": bool(r.passed), "probability": float(r.probability),
                                   "limit": float(r.limit)} for r in acc.results}
    out["archive_entry"] = archive_entry(files["name"], cal, array, out_dir, files["recording"],
                                         acceptance=acc, figures=out["figures"])
    if not os.path.isdir(out_dir):
        raise InputError("the output folder vanished", out_dir)
    return out
