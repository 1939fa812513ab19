"""Calibration of a whole array: the seed paper's two stages, and the entry point.

:func:`calibrate_ls` is the seed paper's method (per-sensor ellipsoid fit, then
misalignment onto the reference by orthogonal Procrustes). :func:`calibrate`
runs it, and for ``method="bayes"`` uses it to seed the joint posterior of
:mod:`bayescal.bayes`. Both return a :class:`~bayescal.calibfile.Calibration`
with residuals, coverage diagnostics and warnings.
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os
import time
from dataclasses import dataclass

import numpy as np

from .calibfile import Calibration
from .coverage import coverage_report, unit
from .ellipsoid import fit_ellipsoid
from .errors import InputError
from .misalignment import procrustes_rotation
from .tensor import tensor_operator_or_none, tensor_rms

__all__ = ["LSResult", "calibrate", "calibrate_ls", "field_for", "misfit_warnings", "residuals",
           "static_noise"]

MISFIT_RATIO = 1.5   # posterior noise above this many times the static noise is a misfit


@dataclass
class LSResult:
    """Point estimates of the two-stage method, arrays over sensors."""

    offsets: np.ndarray   # (S, 3)
    uppers: np.ndarray    # (S, 3, 3)
    matrices: np.ndarray  # (S, 3, 3)
    noise: np.ndarray     # (S,)


def field_for(recording, array):
    """The total field per epoch: ``F_ref`` when recorded, else the site value.

    Returns
    -------
    F : ndarray (N,)
    source : str
        ``"F_ref"``, ``"value"`` or ``"IGRF"``.
    """
    if recording.f_ref is not None:
        return np.asarray(recording.f_ref, float), "F_ref"
    src = "value" if array.field.total_nT is not None else "IGRF"
    return np.full(recording.n, array.field.total()), src


def calibrate_ls(readings, F, ref_index=0, names=None, loss="linear"):
    """The seed paper's two-stage least-squares calibration.

    Parameters
    ----------
    readings : ndarray (N, S, 3)
        Raw readings, nT.
    F : ndarray (N,) or float
        Total field per epoch.
    ref_index : int
        The reference sensor (its frame is the output frame).
    names : list of str, optional
        For messages.
    loss : str
        ``"linear"`` or a robust loss of scipy's least_squares (``"soft_l1"``).

    Returns
    -------
    LSResult
    """
    x = np.asarray(readings, float)
    S = x.shape[1]
    names = names or [f"sensor {i + 1}" for i in range(S)]
    F = np.broadcast_to(np.asarray(F, float), (x.shape[0],))
    fits = []
    for i in range(S):
        f0 = fit_ellipsoid(x[:, i], F, where=names[i])
        if loss != "linear":
            f0 = fit_ellipsoid(x[:, i], F, where=names[i], loss=loss,
                               f_scale=3.0 * max(f0.noise, 1e-6 * float(np.mean(F))))
        fits.append(f0)
    offsets = np.array([f.offset for f in fits])
    uppers = np.array([f.upper for f in fits])
    b = np.einsum("sij,nsj->nsi", uppers, x - offsets[None])
    keep = np.ones((x.shape[0], S), bool)
    if loss != "linear":  # the rotation stage is robust too: without the rejected epochs
        r = np.abs(np.linalg.norm(b, axis=2) - F[:, None])
        keep = r <= 5.0 * np.maximum([f.noise for f in fits], 1e-9)[None]
    matrices = uppers.copy()
    for i in range(S):
        if i != ref_index:
            w = (keep[:, i] & keep[:, ref_index]).astype(float)
            matrices[i] = procrustes_rotation(b[:, i], b[:, ref_index], weights=w) @ uppers[i]
    return LSResult(offsets, uppers, matrices, np.array([f.noise for f in fits]))


def residuals(readings, offsets, matrices, F, positions=None, tensor_op=None):
    """Total-field and uniform-field tensor residuals, raw and calibrated.

    Returns
    -------
    dict
        ``tmi_rms_nT`` {``raw``, ``calibrated``} per sensor index and, when the
        geometry allows it, ``tensor_rms_nT_per_m`` {``raw``, ``calibrated``}.
    """
    x = np.asarray(readings, float)
    F = np.broadcast_to(np.asarray(F, float), (x.shape[0],))
    b = np.einsum("sij,nsj->nsi", matrices, x - offsets[None])
    raw = np.sqrt(np.mean((np.linalg.norm(x, axis=2) - F[:, None]) ** 2, axis=0))
    cal = np.sqrt(np.mean((np.linalg.norm(b, axis=2) - F[:, None]) ** 2, axis=0))
    out = {"tmi_rms_nT": {"raw": raw, "calibrated": cal}}
    if tensor_op is not None:
        out["tensor_rms_nT_per_m"] = {"raw": tensor_rms(tensor_op(x)),
                                      "calibrated": tensor_rms(tensor_op(b))}
    return out


def coverage_warnings(readings, offsets, uppers, names):
    """Per-sensor coverage diagnostics and the warnings they call for."""
    reports, warns = {}, []
    for i, s in enumerate(names):
        u = unit(np.einsum("ij,nj->ni", uppers[i], readings[:, i] - offsets[i]))
        rep = coverage_report(u)
        reports[s] = rep
        if not rep["adequate"]:
            warns.append(
                f"coverage: sensor {s} saw {100 * rep['fraction']:.0f} % of the sphere of field "
                f"directions; poorly determined: {', '.join(rep['poorly_determined'])}"
                + (f"; missing directions: {' '.join(rep['missing_directions'][:6])}"
                   if rep["missing_directions"] else "")
            )
    return reports, warns


def _openblas_thread_controls():
    """(get, set) pairs of every OpenBLAS bundled with numpy and scipy (Linux wheels)."""
    out = []
    for mod in ("numpy", "scipy"):
        try:
            pkg = __import__(mod)
        except ImportError:  # pragma: no cover
            continue
        libdir = os.path.join(os.path.dirname(os.path.dirname(pkg.__file__)), f"{mod}.libs")
        for path in glob.glob(os.path.join(libdir, "*openblas*.so*")):
            try:
                lib = ctypes.CDLL(path)
            except OSError:  # pragma: no cover
                continue
            for get, set_ in (("scipy_openblas_get_num_threads64_",
                               "scipy_openblas_set_num_threads64_"),
                              ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                              ("openblas_get_num_threads", "openblas_set_num_threads")):
                if hasattr(lib, get) and hasattr(lib, set_):
                    out.append((getattr(lib, get), getattr(lib, set_)))
                    break
    return out


@contextlib.contextmanager
def single_thread_blas():
    """Run the block with OpenBLAS on one thread (restored afterwards).

    The engine's linear algebra is many small problems (3 x 3 to ~60 x 60
    matrices, batched over walkers, and moments of the epochs with ~40
    columns): threads only add synchronisation, and on a loaded 2-core machine
    OpenBLAS's spinning threads made the calibration of 100,000 epochs 3x
    slower. A no-op where OpenBLAS is not found (or ``BAYESCAL_BLAS_THREADS``
    is set, to keep the threads as they are).
    """
    ctl = [] if os.environ.get("BAYESCAL_BLAS_THREADS") else _openblas_thread_controls()
    saved = []
    for get, set_ in ctl:
        try:
            saved.append((set_, int(get())))
            set_(1)
        except Exception:  # pragma: no cover - foreign ABI
            continue
    try:
        yield
    finally:
        for set_, n in saved:
            with contextlib.suppress(Exception):
                set_(n)


def static_noise(static, names, where=None):
    """Per-sensor, per-axis noise sd (nT) of a recording at rest, after a linear detrend.

    Parameters
    ----------
    static : Recording
        The same sensors, not moved (e.g. ten minutes on a table).
    names : list of str

    Returns
    -------
    ndarray (S, 3)
    """
    x = static.stacked(names)
    if len(x) < 10:
        raise InputError(f"the static recording has {len(x)} rows; at least 10 are needed", where)
    t = np.asarray(static.t, float)
    A = np.column_stack([np.ones_like(t), t - t.mean()])
    flat = x.reshape(len(x), -1)
    coef, *_ = np.linalg.lstsq(A, flat, rcond=None)
    res = flat - A @ coef
    return (res.std(axis=0, ddof=2)).reshape(x.shape[1], 3)


def misfit_warnings(cal, static_sd):
    """Warnings where the calibration's noise clearly exceeds the noise at rest.

    The static per-axis sds are taken into the output frame through the
    calibration matrix (``M diag(s^2) M^T``) and compared, as an rms over the
    axes, with the calibration's isotropic noise sd.

    Returns
    -------
    at_rest : ndarray (S,)
        The static noise in the output frame (nT).
    warnings : list of str
    """
    at_rest = np.empty(len(cal.names))
    warns = []
    noise = cal.noise
    for i, s in enumerate(cal.names):
        M = cal.matrices[i]
        at_rest[i] = float(np.sqrt(np.trace(M @ np.diag(static_sd[i] ** 2) @ M.T) / 3.0))
        if np.isfinite(noise[i]) and noise[i] > MISFIT_RATIO * at_rest[i]:
            warns.append(
                f"misfit: sensor {s}: the calibration leaves {noise[i]:.3g} nT of noise, the "
                f"sensor shows {at_rest[i]:.3g} nT at rest; unmodelled errors (nonlinearity, "
                "temperature, timing, field not uniform)")
    return at_rest, warns


def calibrate(recording, array, method="bayes", seed=0, progress=False, static=None,
              **bayes_options):
    """Calibrate an array from a recording (see :func:`_calibrate`).

    ``static`` (a :class:`~bayescal.recording.Recording` of the same sensors at
    rest, optional) gives each sensor's noise independently of any fit: stored
    as ``diagnostics["static_noise_nT"]`` (per axis, detrended) and compared with
    the calibration's noise; a calibration that leaves more than
    :data:`MISFIT_RATIO` times the noise at rest gets a ``misfit`` warning.
    """
    with single_thread_blas():
        cal, posterior = _calibrate(recording, array, method, seed, progress, **bayes_options)
        if static is not None:
            sd = static_noise(static, array.names, getattr(static, "path", None))
            at_rest, warns = misfit_warnings(cal, sd)
            cal.diagnostics["static_noise_nT"] = {
                s: [float(v) for v in sd[i]] for i, s in enumerate(array.names)}
            cal.diagnostics["noise_vs_static"] = {
                s: {"calibration_nT": float(cal.noise[i]), "at_rest_nT": float(at_rest[i]),
                    "ratio": float(cal.noise[i] / at_rest[i]), "threshold": MISFIT_RATIO}
                for i, s in enumerate(array.names)}
            cal.warnings = list(cal.warnings) + warns
    return cal, posterior


def _calibrate(recording, array, method="bayes", seed=0, progress=False, **bayes_options):
    """Calibrate an array from a recording.

    Parameters
    ----------
    recording : Recording
    array : ArrayConfig
    method : {"bayes", "ls"}
    seed : int
        Seed of the sampler (``bayes``).
    progress : bool
        Show a progress bar while sampling.
    **bayes_options
        Passed to :func:`bayescal.bayes.sample_posterior`.

    Returns
    -------
    calibration : Calibration
    posterior : xarray.DataTree or None
        The ArviZ posterior (``bayes`` only).
    """
    if method not in ("bayes", "ls"):
        raise InputError(f"unknown method {method!r} (bayes or ls)")
    t0 = time.perf_counter()
    names = array.names
    x = recording.stacked(names)
    F, fsrc = field_for(recording, array)
    ref = array.ref_index
    ls = calibrate_ls(x, F, ref, names)
    cov, warns = coverage_warnings(x, ls.offsets, ls.uppers, names)
    op, _ = tensor_operator_or_none(array.positions)
    posterior = None
    if method == "ls":
        cal = Calibration.from_point(array.name, array.reference, names, array.positions,
                                     ls.offsets, ls.matrices, float(np.mean(F)), noise=ls.noise)
        diag = {"method": "ls", "converged": True}
    else:
        from .bayes import sample_posterior

        cal, posterior, diag, bwarns = sample_posterior(
            x, F, array, ls, f_source=fsrc, seed=seed, progress=progress, **bayes_options)
        warns += bwarns
    F_res = F
    if fsrc != "F_ref" and cal.field_total.get("mean") is not None:
        F_res = np.full(len(F), float(cal.field_total["mean"]))  # the estimated site field
    res = residuals(x, cal.offsets, cal.matrices, F_res, tensor_op=op)
    cal.residuals = {"tmi_rms_nT": {k: dict(zip(names, map(float, v), strict=True))
                                    for k, v in res["tmi_rms_nT"].items()}}
    if op is not None:
        cal.residuals["tensor_rms_nT_per_m"] = res["tensor_rms_nT_per_m"]
        cal.residuals["tensor_noise_floor_nT_per_m"] = float(op.noise_floor(cal.noise))
        cal.residuals["tensor_method"] = op.method
    diag.update({"seconds": round(time.perf_counter() - t0, 3), "epochs": int(recording.n),
                 "field_source": fsrc, "coverage": cov})
    if recording.skipped:
        diag["skipped_rows"] = len(recording.skipped)
        warns.append(f"input: {len(recording.skipped)} bad rows skipped")
    cal.diagnostics = {**diag, **{k: v for k, v in cal.diagnostics.items() if k not in diag}}
    cal.warnings = warns
    return cal, posterior
