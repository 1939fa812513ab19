"""posterior.nc: all posterior draws as ArviZ data in netCDF; the one home of its schema.

:data:`VARIABLES` lists every posterior variable with its dimensions after
(chain, draw) and :data:`UNITS` its unit (each variable's ``units`` attribute);
:func:`posterior_tree` builds the ArviZ ``DataTree`` the engine's draws are
stored as, and :mod:`bayescal.io.draws` reads them back by the same table.

Groups:

- ``posterior``: every variable of :data:`VARIABLES` that varies over the draws;
- ``constant_data``: those that do not (e.g. ``field_total_nT`` when ``F_ref``
  fixes the field, the misalignment of a one-sensor array's upper-triangular
  matrix, tensor quantities of an array without a tensor): one value each,
  without (chain, draw), so that ``arviz.summary`` shows no NaN R-hat for them;
  a variable only some of whose entries are fixed (the zero lower triangle of
  the reference's matrix, the reference's zero misalignment) is stored in
  ``posterior`` *stacked*: ``NAME (chain, draw, NAME_entry)`` over its varying
  entries only, labelled ``"s1, x, y"`` (what ArviZ would label the unstacked
  entry, sensor first);
  its full layout is in ``constant_data`` with the fixed values and NaN where
  the posterior varies, and the fixed entries are named in the ``fixed_entries``
  attribute. :func:`unstack` rebuilds the full ``(chain, draw, sensor, ...)``;
- ``sample_stats``: ``lp``;
- ``log_likelihood``: ``readings (chain, draw, epoch)``, each epoch's log
  density under each draw (:mod:`bayescal.bayes.pointwise`), so that
  ``arviz.loo(arviz.from_netcdf("posterior.nc"))`` works; its attributes say
  what the density is of and whether the epochs are a subset;
- ``observed_data``: ``readings (epoch, sensor, axis)`` in nT, ``t (epoch)`` in
  s and, when recorded, ``F_ref (epoch)``; ``epoch`` is the index in the recording.
"""

from __future__ import annotations

import os

import numpy as np

from bayescal.errors import InputError

__all__ = ["COORDS", "UNITS", "VARIABLES", "fold_units", "posterior_tree", "read_posterior",
           "unstack", "write_posterior"]

#: Posterior variables and their dimensions after (chain, draw).
VARIABLES = {
    "offset_nT": ("sensor", "axis"),
    "matrix": ("sensor", "row", "col"),
    "noise_nT": ("sensor",),
    "field_total_nT": (),
    "scale": ("sensor", "axis"),
    "nonorthogonality_deg": ("sensor", "angle"),
    "misalignment_deg": ("sensor", "axis"),
    "tmi_rms_nT": ("sensor",),
    "tensor_rms_nT_per_m": (),
    "tensor_noise_floor_nT_per_m": (),
}

#: Unit of each posterior variable (its ``units`` attribute).
UNITS = {"offset_nT": "nT", "matrix": "1", "noise_nT": "nT", "field_total_nT": "nT",
         "scale": "1", "nonorthogonality_deg": "degree", "misalignment_deg": "degree",
         "tmi_rms_nT": "nT", "tensor_rms_nT_per_m": "nT/m", "tensor_noise_floor_nT_per_m": "nT/m"}

#: Coordinates of the fixed dimensions (``sensor`` comes from the array).
COORDS = {"axis": ["x", "y", "z"], "row": ["x", "y", "z"], "col": ["x", "y", "z"],
          "angle": ["psi", "theta", "phi"]}


def _constant(a):
    """True when every draw of ``a`` (C * D, ...) is the same (NaN counted as equal)."""
    a = np.asarray(a, float)
    return bool(np.all((a == a[:1]) | (np.isnan(a) & np.isnan(a[:1]))))


def _fixed_mask(a):
    """Entries of draws ``a`` (C * D, ...) that no draw changes (all-NaN counted as fixed)."""
    a = np.asarray(a, float)
    return np.all(a == a[:1], axis=0) | np.all(np.isnan(a), axis=0)


def _entry_parts(name, names, mask):
    """Labels of the entries of ``name`` where ``mask`` holds: one list per dimension."""
    dims = VARIABLES[name]
    labels = [list(names) if d == "sensor" else COORDS[d] for d in dims]
    idx = np.nonzero(mask)
    return [[str(labels[k][i]) for i in idx[k]] for k in range(len(dims))]


def _fixed_entries(name, fixed, names):
    """The entries of ``name`` where ``fixed`` (:func:`_fixed_mask`), as ``"s1[y,x] s1[z,x]"``."""
    if not fixed.any():
        return ""
    cols = _entry_parts(name, names, fixed)
    out = []
    for parts in zip(*cols, strict=True):
        out.append(parts[0] + (f"[{','.join(parts[1:])}]" if len(parts) > 1 else ""))
    return " ".join(out)


def _stack(name, a, chains, names, fixed):
    """The entries of ``a`` (C * D, ...) not ``fixed`` as ``(C, D, E)`` with their labels."""
    import xarray as xr

    a = np.asarray(a, float)
    vary = ~fixed
    cols = _entry_parts(name, names, vary)
    dim = f"{name}_entry"
    coords = {dim: [", ".join(p) for p in zip(*cols, strict=True)]}
    data = a[:, vary].reshape(chains, -1, int(vary.sum()))
    return xr.DataArray(data, dims=("chain", "draw", dim), coords=coords,
                        attrs={"units": UNITS[name],
                               "fixed_entries": _fixed_entries(name, fixed, names),
                               "layout": (f"stacked over the varying entries; the full "
                                          f"{VARIABLES[name]} layout, fixed values included, "
                                          f"is constant_data/{name}")})


def unstack(tree, name):
    """The full ``(chain, draw, *VARIABLES[name])`` draws of a variable of a posterior tree.

    Undoes the stacking of a variable with fixed entries (module docstring); a
    variable stored unstacked is returned as it is, one stored only in
    ``constant_data`` is broadcast over (chain, draw).

    Parameters
    ----------
    tree : xarray.DataTree
        The posterior tree (``arviz.from_netcdf("posterior.nc")``).
    name : str
        A variable of :data:`VARIABLES`.

    Returns
    -------
    xarray.DataArray or None
        None when the tree does not hold the variable.
    """
    import xarray as xr

    post = tree["posterior"]
    const = tree["constant_data"] if "constant_data" in tree.children else None
    full = const[name] if const is not None and name in const.data_vars else None
    dim = f"{name}_entry"
    if name not in post.data_vars:
        if full is None:
            return None
        return full.expand_dims(chain=post["chain"].values, draw=post["draw"].values).copy()
    da = post[name]
    if dim not in da.dims:
        return da
    if full is None:
        raise InputError(f"posterior variable {name} is stacked but constant_data has no "
                         f"{name} to unstack it onto")
    dims = VARIABLES[name]
    out = full.expand_dims(chain=post["chain"].values, draw=post["draw"].values).copy()
    out = out.transpose("chain", "draw", *dims)
    labels = [str(v).rsplit(", ", len(dims) - 1) for v in da[dim].values]
    if any(len(lab) != len(dims) for lab in labels):
        raise InputError(f"posterior variable {name}: an entry label is not "
                         f"{', '.join(dims)}")
    index = []
    for k, d in enumerate(dims):
        want = [str(v) for v in out[d].values]
        have = [lab[k] for lab in labels]
        if any(h not in want for h in have):
            raise InputError(f"posterior variable {name}: an entry's {d} is not in constant_data")
        index.append(np.array([want.index(h) for h in have]))
    vals = out.values
    vals[(slice(None), slice(None), *index)] = da.transpose("chain", "draw", dim).values
    return xr.DataArray(vals, dims=out.dims, coords=out.coords, attrs=dict(da.attrs))


def posterior_tree(values, chains, names, log_prob, attrs, pointwise=None, observed=None):
    """The ArviZ ``DataTree`` of a posterior.

    Parameters
    ----------
    values : dict of str to ndarray
        Per variable of :data:`VARIABLES`, draws flattened over chains, ``(C * D, ...)``.
    chains : int
        Number of chains C.
    names : list of str
        Sensor names (the ``sensor`` coordinate).
    log_prob : ndarray (C, D)
        Log posterior density of each draw (``sample_stats.lp``).
    attrs : dict
        Attributes of the posterior group.
    pointwise : Pointwise, optional
        Per-epoch log likelihoods (:class:`bayescal.bayes.pointwise.Pointwise`)
        of the draws: the ``log_likelihood`` group.
    observed : dict, optional
        ``readings`` (n, S, 3) nT, ``t`` (n,) s and optionally ``F_ref`` (n,) nT
        of the stored epochs: the ``observed_data`` group (with ``pointwise``).

    Returns
    -------
    xarray.DataTree
    """
    import arviz as az
    import xarray as xr

    coords = {"sensor": list(names), **COORDS}
    varying = {k: v for k, v in values.items() if not _constant(v)}
    fixed = {k: np.asarray(v, float)[0] for k, v in values.items() if k not in varying}
    resh = {k: v.reshape((chains, -1, *v.shape[1:])) for k, v in varying.items()}
    dims = {k: list(VARIABLES[k]) for k in resh}
    tree = az.from_dict({"posterior": resh, "sample_stats": {"lp": log_prob}}, dims=dims,
                        coords=coords, attrs={"posterior": attrs})
    post = tree["posterior"]
    partial = {}
    for k in resh:
        post[k].attrs["units"] = UNITS[k]
        mask = _fixed_mask(varying[k])
        if mask.any():
            post[k] = _stack(k, varying[k], chains, names, mask)
            partial[k] = np.where(mask, np.asarray(varying[k], float)[0], np.nan)
    if fixed or partial:
        ds = xr.Dataset({k: (list(VARIABLES[k]), v, {"units": UNITS[k]})
                         for k, v in {**fixed, **partial}.items()},
                        coords={d: coords[d] for k in (*fixed, *partial) for d in VARIABLES[k]})
        for k in partial:
            ds[k].attrs["note"] = (f"the entries of posterior/{k} fixed by construction; NaN "
                                   f"where it varies (there, posterior/{k} holds the draws)")
        ds.attrs["note"] = ("posterior variables that are the same in every draw (fixed by "
                            "the model or the data), stored once")
        tree["constant_data"] = xr.DataTree(ds)
    if pointwise is not None:
        ep = np.asarray(pointwise.epochs, int)
        ll = np.asarray(pointwise.loglik, float).reshape(chains, -1, len(ep))
        ds = xr.Dataset({"readings": (["chain", "draw", "epoch"], ll.astype(np.float32))},
                        coords={"chain": post["chain"].values, "draw": post["draw"].values,
                                "epoch": ep})
        ds["readings"].attrs["units"] = "log density (natural log)"
        ds.attrs.update({"datum": pointwise.datum, "datum_dims": int(pointwise.datum_dims),
                         "epochs_total": int(pointwise.n_epochs), "epochs_stored": len(ep),
                         "thinned": int(pointwise.thinned),
                         "note": ("an evenly spaced subset of the epochs (the file's size is "
                                  "bounded): arviz.loo gives the elpd of these epochs"
                                  if pointwise.thinned else "every epoch of the recording")})
        tree["log_likelihood"] = xr.DataTree(ds)
        if observed is not None:
            obs = {"readings": (["epoch", "sensor", "axis"], np.asarray(observed["readings"],
                                                                        float), {"units": "nT"}),
                   "t": (["epoch"], np.asarray(observed["t"], float), {"units": "s"})}
            if observed.get("F_ref") is not None:
                obs["F_ref"] = (["epoch"], np.asarray(observed["F_ref"], float), {"units": "nT"})
            ods = xr.Dataset(obs, coords={"epoch": ep, "sensor": list(names),
                                          "axis": COORDS["axis"]})
            ods.attrs["note"] = "the raw readings of the epochs in the log_likelihood group"
            tree["observed_data"] = xr.DataTree(ods)
    return tree


def fold_units(tree, g):
    """The posterior tree of readings ``g`` times smaller (a calibration made on scaled data).

    Scales ``offset_nT`` by ``1/g``, ``matrix`` by ``g``, ``scale`` by ``1/g`` (in
    ``posterior`` or ``constant_data``), the observed readings by ``1/g`` and
    adds the Jacobian ``datum_dims log g`` to every pointwise log density. In place.
    """
    for group in ("posterior", "constant_data"):
        if group not in tree.children:
            continue
        ds = tree[group]
        for key, f in (("offset_nT", 1.0 / g), ("matrix", g), ("scale", 1.0 / g)):
            if key in ds.data_vars:
                attrs = dict(ds[key].attrs)
                tree[group][key] = ds[key] * f
                tree[group][key].attrs.update(attrs)
    if "log_likelihood" in tree.children:
        ll = tree["log_likelihood"]
        k = int(ll.attrs.get("datum_dims", 0))
        attrs = dict(ll["readings"].attrs)
        tree["log_likelihood"]["readings"] = (ll["readings"] + np.float32(k * np.log(g))).astype(
            np.float32)
        tree["log_likelihood"]["readings"].attrs.update(attrs)
    if "observed_data" in tree.children:
        attrs = dict(tree["observed_data"]["readings"].attrs)
        tree["observed_data"]["readings"] = tree["observed_data"]["readings"] / g
        tree["observed_data"]["readings"].attrs.update(attrs)


def write_posterior(tree, path):
    """Write an ArviZ DataTree to netCDF (``arviz.from_netcdf`` opens it), atomically."""
    from bayescal.io.outdir import atomic_path

    with atomic_path(path) as tmp:
        tree.to_netcdf(tmp, engine="h5netcdf")


def read_posterior(path):
    """The posterior beside a calibration (a folder, calibration.json or posterior.nc).

    Returns None when there is none (``--method ls``).
    """
    import arviz as az

    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "posterior.nc")
    elif not path.endswith(".nc"):
        path = os.path.join(os.path.dirname(path) or ".", "posterior.nc")
    if not os.path.exists(path):
        return None
    try:
        return az.from_netcdf(path)
    except Exception as exc:
        raise InputError(f"cannot read the posterior: {exc}", path) from None
