"""Posterior draws of a calibration as plain arrays, for reports, comparisons and acceptance.

A calibrate output folder holds ``calibration.json`` and, for ``--method
bayes``, ``posterior.nc`` (interfaces.md 3). :func:`load_result` reads both;
:class:`Draws` gives every posterior variable flattened over chains as an
array ``(D, ...)`` with its sensor axis in the calibration's sensor order. A
least-squares result (no ``posterior.nc``) gives one "draw", the point
estimate, so the same code serves both (``Draws.sampled`` says which).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from bayescal.calib.result import derived_quantities
from bayescal.errors import InputError
from bayescal.io.calibfile import read_calibration
from bayescal.io.posterior import VARIABLES, read_posterior, unstack
from bayescal.io.runid import check_pair

__all__ = [
    "Draws",
    "LoadedResult",
    "draws_from_point",
    "draws_from_posterior",
    "load_result",
]

@dataclass
class Draws:
    """Draws of the posterior variables, flattened over chains.

    Attributes
    ----------
    names : list of str
        Sensor names, the order of every sensor axis.
    values : dict of str to ndarray
        Per variable of :data:`VARIABLES` (and ``lp``), shape ``(D, ...)``.
    chains : int
        Number of chains; draw ``d`` of chain ``c`` is row ``c * D / chains + d``.
    sampled : bool
        False when the "draws" are the single point estimate of a ``ls`` result.
    """

    names: list
    values: dict = field(default_factory=dict)
    chains: int = 1
    sampled: bool = True

    @property
    def n(self):
        """Number of draws D."""
        return len(next(iter(self.values.values()))) if self.values else 0

    def has(self, var):
        """True when the variable is available."""
        return var in self.values

    def __getitem__(self, var):
        return self.values[var]

    def by_chain(self, var):
        """The draws of ``var`` as ``(chains, D / chains, ...)``."""
        v = self.values[var]
        return v.reshape((self.chains, -1, *v.shape[1:]))

    def subsample(self, k, seed=0):
        """Indices of at most ``k`` draws chosen at random (seeded), sorted."""
        n = self.n
        if n <= k:
            return np.arange(n)
        return np.sort(np.random.default_rng(seed).choice(n, size=k, replace=False))


@dataclass
class LoadedResult:
    """A calibrate output folder: calibration, posterior (if any), draws and notes."""

    calibration: object
    posterior: object
    draws: Draws
    folder: str
    notes: list = field(default_factory=list)


def draws_from_posterior(posterior, names, path=None):
    """Flatten an ArviZ posterior into :class:`Draws` in the sensor order ``names``.

    Variables stored once in ``constant_data`` (the same in every draw) are
    repeated over the draws; a variable stacked over its varying entries is
    rebuilt in full (:func:`bayescal.io.posterior.unstack`). Variables missing
    from both are missing from the result, except ``scale``,
    ``nonorthogonality_deg`` and ``misalignment_deg``, which are derived from
    ``matrix`` when absent.

    Raises
    ------
    InputError
        When the posterior has no ``posterior`` group, lacks a sensor, or a
        variable has unexpected dimensions.
    """
    try:
        post = posterior["posterior"]
    except KeyError:
        raise InputError("the posterior has no 'posterior' group", path) from None
    chains = None
    values = {}
    const = {}
    for var, dims in VARIABLES.items():
        if var not in post.data_vars:
            if "constant_data" in posterior.children and var in posterior["constant_data"]:
                const[var] = posterior["constant_data"][var]   # the same in every draw
            continue
        da = post[var]
        if f"{var}_entry" in da.dims:          # stacked over its varying entries
            da = unstack(posterior, var)
        want = ("chain", "draw", *dims)
        if set(da.dims) != set(want):
            raise InputError(f"posterior variable {var} has dims {da.dims}, expected {want}", path)
        if "sensor" in dims:
            have = [str(s) for s in da["sensor"].values]
            missing = [s for s in names if s not in have]
            if missing:
                raise InputError(f"posterior variable {var} lacks sensor {missing[0]!r}", path)
            da = da.sel(sensor=list(names))
        a = np.asarray(da.transpose(*want).values, float)
        chains = a.shape[0]
        values[var] = a.reshape((-1, *a.shape[2:]))
    if not values:
        raise InputError("the posterior holds none of the calibration's variables", path)
    n = len(next(iter(values.values())))
    for var, da in const.items():
        dims = VARIABLES[var]
        if set(da.dims) != set(dims):
            raise InputError(f"constant_data variable {var} has dims {da.dims}, expected {dims}",
                             path)
        if "sensor" in dims:
            da = da.sel(sensor=list(names))
        a = np.asarray(da.transpose(*dims).values, float)
        values[var] = np.broadcast_to(a, (n, *a.shape)).copy()
    if "matrix" in values and not all(k in values for k in
                                      ("scale", "nonorthogonality_deg", "misalignment_deg")):
        for k, v in derived_quantities(values["matrix"]).items():
            values.setdefault(k, v)
    try:
        lp = posterior["sample_stats"]["lp"]
        values["lp"] = np.asarray(lp.transpose("chain", "draw").values, float).reshape(-1)
    except KeyError:
        pass
    return Draws(names=list(names), values=values, chains=int(chains), sampled=True)


def _mean(cal, s, q, shape):
    d = cal.sensors[s].get(q, {}).get("mean")
    return np.full(shape, np.nan) if d is None else np.asarray(d, float).reshape(shape)


def draws_from_point(cal):
    """One "draw": the point estimate of a calibration (``sampled`` is False)."""
    names = list(cal.names)
    v = {"offset_nT": cal.offsets[None], "matrix": cal.matrices[None],
         "noise_nT": np.asarray(cal.noise, float)[None]}
    for q in ("scale", "nonorthogonality_deg", "misalignment_deg"):
        v[q] = np.array([_mean(cal, s, q, (3,)) for s in names])[None]
    ft = (cal.field_total or {}).get("mean")
    v["field_total_nT"] = np.array([np.nan if ft is None else float(ft)])
    res = cal.residuals or {}
    tmi = (res.get("tmi_rms_nT") or {}).get("calibrated")
    if tmi:
        v["tmi_rms_nT"] = np.array([[float(tmi.get(s, np.nan)) for s in names]])
    ten = (res.get("tensor_rms_nT_per_m") or {}).get("calibrated")
    if ten is not None:
        v["tensor_rms_nT_per_m"] = np.array([float(ten)])
    floor = res.get("tensor_noise_floor_nT_per_m")
    if floor is not None:
        v["tensor_noise_floor_nT_per_m"] = np.array([float(floor)])
    return Draws(names=names, values=v, chains=1, sampled=False)


def load_result(path):
    """Read a calibrate output folder (or its ``calibration.json``) and its draws.

    Returns
    -------
    LoadedResult
        ``draws`` are the posterior draws when ``posterior.nc`` is there, else
        the point estimate; ``notes`` say in words when a fallback was used.

    Raises
    ------
    InputError
        When the folder or file is missing or unreadable, or its
        ``posterior.nc`` is missing (a Bayesian calibration) or belongs to
        another run (:func:`bayescal.io.runid.check_pair`).
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("no such folder or file (expected a calibrate output folder)", path)
    cal = read_calibration(path)
    folder = path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
    check_pair(cal, cal.path)
    post = read_posterior(folder)
    notes = []
    if post is None:
        draws = draws_from_point(cal)
    else:
        draws = draws_from_posterior(post, cal.names, os.path.join(folder, "posterior.nc"))
    return LoadedResult(calibration=cal, posterior=post, draws=draws, folder=folder, notes=notes)
