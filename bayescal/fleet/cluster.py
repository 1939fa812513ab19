"""Dask clients: a local cluster by default, a scheduler address for a real one.

The same code runs on both: :func:`get_client` returns a
``dask.distributed.Client`` and, when it started one, the ``LocalCluster``
to close after it.
"""

from __future__ import annotations

from bayescal.errors import InputError, MissingDependencyError

__all__ = ["get_client"]


def get_client(address=None, n_workers=2):
    """A Dask client: on ``address`` (``tcp://host:port``), else on a new local cluster.

    Parameters
    ----------
    address : str or None
        A running scheduler; None starts a ``LocalCluster`` of ``n_workers``
        single-threaded worker processes on 127.0.0.1 (no dashboard).
    n_workers : int

    Returns
    -------
    client : dask.distributed.Client
    cluster : LocalCluster or None
        The cluster started here (close it after the client), None for ``address``.

    Raises
    ------
    InputError
        When the scheduler cannot be reached.
    MissingDependencyError
        When dask.distributed is not installed.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise MissingDependencyError("Dask is needed: pip install 'dask[distributed]'") from None
    if address:
        try:
            return Client(address, timeout="10s"), None
        except (OSError, TimeoutError) as exc:
            raise InputError(f"cannot reach the Dask scheduler {address}: {exc}") from None
    cluster = LocalCluster(n_workers=int(n_workers), threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=None)
    return Client(cluster), cluster
