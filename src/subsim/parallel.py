"""Independent work across a Dask cluster, this machine's cores, or serially (docs/method.md §4.1, "Past one machine").

Local syntheses of a network are independent once the bounds C are fixed, and so are the
Monte Carlo checks at the vertices of Θ. :func:`run_tasks` runs a list of such tasks on
a ``dask.distributed`` client when one is given, on forked worker processes of this one when
``processes > 1`` (Linux), and in this process otherwise, with the same results every way (every
task carries its own inputs and seed, and the results come back in the tasks' order).
:func:`run_as_ready` runs tasks whose inputs come from other tasks (a cascade's growing
relations), each as soon as what it waits for is done.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from threadpoolctl import threadpool_limits

from .errors import SubsimError
from .threads import ENV, override_threads, set_threads

__all__ = ["as_client", "run_as_ready", "run_tasks"]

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


def run_tasks(client, function: Callable, arguments: Sequence[tuple], shared: tuple = (), processes: int = 1) -> list:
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
    processes : int, default 1
        Without a client, on Linux: worker processes forked from this one (they inherit the
        tasks without a copy; elsewhere the tasks run here). For tasks that run no compiled
        parallel kernel (OpenMP does not survive a fork), such as the Monte Carlo checks.

    Raises
    ------
    SubsimError
        If a forked worker dies (killed, out of memory), or a task raises an error that
        cannot be sent back (its type and message are kept).

    Notes
    -----
    A cluster's tasks run with one numba thread each unless the worker's environment sets
    ``SUBSIM_THREADS``: the workers of a machine share its cores already.
    """
    client = as_client(client)
    if client is None:
        if processes > 1 and len(arguments) > 1 and sys.platform.startswith("linux"):
            return _forked(function, list(arguments), tuple(shared), min(int(processes), len(arguments)))
        return [function(*shared, *args) for args in arguments]
    # hash=False: scattered values get keys of their own; keyed by content, a small value
    # (an int) shared by two calls could be released by the first while the second needs it
    common = client.scatter(list(shared), broadcast=True, hash=False) if shared else []
    futures = [client.submit(_on_worker, function, *common, *args, pure=False) for args in arguments]
    return client.gather(futures)


def run_as_ready(client, function: Callable, names: Sequence[str], after: Mapping[str, Sequence[str]],
                 arguments: Callable[[str], tuple], finish: Callable[[str, object], None], shared: tuple = ()) -> None:
    """Run ``function(*shared, *arguments(name))`` for every name once the names it waits for have finished.

    Parameters
    ----------
    client : dask.distributed.Client or None
        Where to run (None: one task at a time, here, in the order of ``names``).
    function : callable
        The task; picklable for a cluster.
    names : sequence of str
        The tasks, in an order where each comes after those it waits for.
    after : mapping of str to sequence of str
        The names each task waits for (missing: none).
    arguments : callable
        The arguments of a task, called when it is ready (after ``finish`` of all it waits for).
    finish : callable
        Called with a task's name and result, in this process, as each task ends.
    shared : tuple, default ()
        Leading arguments common to every task, sent to a cluster's workers once.

    Notes
    -----
    On a cluster, the client keeps no more tasks in flight than the workers have threads and
    hands a free thread the ready task with the longest chain of tasks waiting on it (then the
    earliest in ``names``): a task that others wait for is never queued behind one that none
    does, which the scheduler's own queue on each worker does not promise. A result comes back
    as soon as its task ends, while the others run.
    """
    waiting = list(names)
    chain = _chains(waiting, after)
    if client is None:
        for name in waiting:
            finish(name, function(*shared, *arguments(name)))
        return
    client = as_client(client)  # before the import: without dask, the error says how to install it
    from distributed import wait

    common = client.scatter(list(shared), broadcast=True, hash=False) if shared else []
    running: dict = {}
    try:
        while waiting or running:
            ready = sorted((n for n in waiting if all(p not in waiting and p not in running.values()
                                                    for p in after.get(n, ()))),
                           key=lambda n: -chain[n])
            slots = max(1, sum(client.nthreads().values())) - len(running)
            for name in ready[:max(slots, 0)]:
                running[client.submit(_on_worker, function, *common, *arguments(name), pure=False)] = name
                waiting.remove(name)
            for future in wait(list(running), return_when="FIRST_COMPLETED").done:
                finish(running.pop(future), future.result())
    finally:
        if running:
            client.cancel(list(running))


def _chains(names: list[str], after: Mapping[str, Sequence[str]]) -> dict[str, int]:
    """For each task, the length of the longest chain of tasks that wait on it, directly or not."""
    chain = dict.fromkeys(names, 0)
    for name in reversed(names):
        for before in after.get(name, ()):
            chain[before] = max(chain[before], chain[name] + 1)
    return chain


def _on_worker(function: Callable, *args):
    """Run a task on a cluster worker with its share of the cores: one thread, unless its environment says.

    BLAS gets the same count as the compiled kernels: two worker processes with OpenBLAS's
    default two threads each on two cores ran each task at half speed (the platoon's local
    syntheses, docs/benchmarks.md, "Dask").
    """
    if ENV in os.environ:
        return function(*args)
    with override_threads(1), threadpool_limits(limits=1):
        return function(*args)


#: The tasks of this forked worker (set in the worker only, by :func:`_install`).
_TASKS: dict = {}


def _install(function: Callable, shared: tuple, arguments: list) -> None:
    _TASKS["tasks"] = (function, shared, arguments)
    set_threads(1)
    # the workers share the cores: BLAS one thread each too (its threads spin while they wait)
    threadpool_limits(limits=1)


def _forked_task(i: int):
    function, shared, arguments = _TASKS["tasks"]
    try:
        return function(*shared, *arguments[i])
    except Exception as exc:  # an error whose type cannot be rebuilt in the parent would lose the task
        raise SubsimError(f"task {i} failed: {type(exc).__name__}: {exc}") from None


def _forked(function: Callable, arguments: list, shared: tuple, processes: int) -> list:
    """The tasks on ``processes`` forked workers, one task at a time each (they differ in size), in order.

    The tasks reach the workers as the initializer's arguments, which a fork inherits (no
    copy, and nothing shared with another call running in this process).
    """
    context = multiprocessing.get_context("fork")
    try:
        with ProcessPoolExecutor(processes, mp_context=context, initializer=_install,
                                 initargs=(function, shared, arguments)) as pool:
            return list(pool.map(_forked_task, range(len(arguments))))
    except BrokenProcessPool as exc:
        raise SubsimError(f"a worker process died while running {len(arguments)} tasks (killed, or out of "
                          "memory?); run with --threads 1 to run them in this process") from exc
