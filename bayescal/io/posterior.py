"""posterior.nc: all posterior draws as ArviZ data in netCDF; the one home of its schema.

:data:`VARIABLES` lists every posterior variable with its dimensions after
(chain, draw); :func:`posterior_tree` builds the ArviZ ``DataTree`` the engine's
draws are stored as, and :mod:`bayescal.io.draws` reads them back by the same table.
"""

from __future__ import annotations

import os

from bayescal.errors import InputError

__all__ = ["COORDS", "VARIABLES", "posterior_tree", "read_posterior", "write_posterior"]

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

#: Coordinates of the fixed dimensions (``sensor`` comes from the array).
COORDS = {"axis": ["x", "y", "z"], "row": ["x", "y", "z"], "col": ["x", "y", "z"],
          "angle": ["psi", "theta", "phi"]}


def posterior_tree(values, chains, names, log_prob, attrs):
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

    Returns
    -------
    xarray.DataTree
    """
    import arviz as az

    resh = {k: v.reshape((chains, -1, *v.shape[1:])) for k, v in values.items()}
    dims = {k: list(VARIABLES[k]) for k in resh}
    coords = {"sensor": list(names), **COORDS}
    return az.from_dict({"posterior": resh, "sample_stats": {"lp": log_prob}}, dims=dims,
                        coords=coords, attrs={"posterior": attrs})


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
