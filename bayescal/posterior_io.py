"""posterior.nc: all posterior draws as ArviZ data in netCDF."""

from __future__ import annotations

import os

from .errors import InputError

__all__ = ["read_posterior", "write_posterior"]


def write_posterior(tree, path):
    """Write an ArviZ DataTree to netCDF (``arviz.from_netcdf`` opens it)."""
    tmp = f"{path}.tmp"
    tree.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)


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
