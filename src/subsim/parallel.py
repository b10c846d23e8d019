"""Independent work across a Dask cluster, or serially without one (docs/method.md §4.1, "Past one machine").

Local syntheses of a network are independent once the bounds C are fixed, and so are the
Monte Carlo checks at the vertices of Θ. :func:`run_tasks` runs a list of such tasks on
a ``dask.distributed`` client when one is given, and in this process otherwise, with the
same results either way (every task carries its own inputs and seed).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from .errors import SubsimError

__all__ = ["as_client", "run_tasks"]

#: Seconds to wait for a scheduler before giving up.
CONNECT_TIMEOUT_S = 10


def as_client(client):
    """A ``dask.distributed.Client`` from a client, a scheduler address, or None (serial).

    Parameters
    ----------
    client : dask.distributed.Client, str or None
        A client, a scheduler address, or None.

    Raises
    ------
    SubsimError
        If dask is not installed (``pip install subsim[distributed]``), or the scheduler
        at the address cannot be reached in :data:`CONNECT_TIMEOUT_S` seconds.
    """
    if client is None:
        return None
    try:
        from distributed import Client
    except ImportError as exc:
        raise SubsimError("running on a cluster needs dask: pip install 'subsim[distributed]'") from exc
    if isinstance(client, Client):
        return client
    if isinstance(client, str):
        try:
            return Client(client, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise SubsimError(f"no Dask scheduler answers at {client!r} within {CONNECT_TIMEOUT_S} s: start one "
                              "(dask scheduler; dask worker ADDRESS) or check the address") from exc
    raise SubsimError(f"client must be a dask.distributed.Client, a scheduler address or None, got "
                      f"{type(client).__name__}")


def run_tasks(client, function: Callable, arguments: Sequence[tuple], shared: tuple = ()) -> list:
    """``[function(*shared, *args) for args in arguments]``, on the cluster's workers when a client is given.

    ``shared`` holds arguments common to every task (a controller, a model): on a cluster
    they are sent to the workers once, not once per task.

    Parameters
    ----------
    client : dask.distributed.Client or None
        Where to run (None: serially, here).
    function : callable
        The task; picklable for a cluster.
    arguments : sequence of tuple
        The arguments of each task.
    shared : tuple, default ()
        Leading arguments common to every task.
    """
    client = as_client(client)
    if client is None:
        return [function(*shared, *args) for args in arguments]
    # hash=False: scattered values get keys of their own; keyed by content, a small value
    # (an int) shared by two calls could be released by the first while the second needs it
    common = client.scatter(list(shared), broadcast=True, hash=False) if shared else []
    futures = [client.submit(function, *common, *args, pure=False) for args in arguments]
    return client.gather(futures)
