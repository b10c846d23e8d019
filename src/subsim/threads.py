"""How many threads subsim's parallel kernels use: never more than the work, the cores the process
may use, and the cores other processes leave free (docs/architecture.md, "Threads").

A parallel region ends in a barrier. On a machine where another process keeps a core busy, a
thread of ours waits for that core a whole scheduler slice at every barrier, and a synthesis
of many short regions becomes tens of times slower than one thread. So each kernel call asks
:func:`threads_for` for its thread count:

- a user setting wins: :func:`set_threads` (``threads=`` in the API, ``--threads`` on the
  command line) or the environment variable ``SUBSIM_THREADS`` (a number or ``auto``);
- otherwise the count is the smallest of the numba pool, the cores this process may run
  on (its CPU affinity), the cores the other runnable tasks leave free (``/proc/loadavg``'s
  count of runnable tasks, sampled at most every :data:`RECHECK_S` seconds), and the work
  divided by :data:`MIN_WORK_PER_THREAD`.

The OpenMP layer numba uses here waits passively (``OMP_WAIT_POLICY=PASSIVE``, set before it
loads unless the user set it): idle threads sleep instead of spinning, so they neither
steal a busy core nor count as runnable. Results do not depend on the count: every
kernel writes each output element from one iteration, with no reduction across threads.
"""

from __future__ import annotations

import os
import threading
import time
import warnings
from contextlib import contextmanager

from .errors import ModelError

__all__ = ["set_threads", "get_threads", "override_threads", "threads_for", "processes_for", "parallel_threads",
           "last_choice", "available_cores", "ENV", "MIN_WORK_PER_THREAD", "MIN_PROCESS_WORK"]

#: The environment variable that sets the thread count ("auto" or a positive integer).
ENV = "SUBSIM_THREADS"
#: Elementary updates per thread below which a parallel region costs more than it saves.
MIN_WORK_PER_THREAD = 50_000
#: Simulated steps (runs times horizon) below which forking Monte Carlo workers costs more than it saves.
MIN_PROCESS_WORK = 100_000
#: Seconds between two looks at how many cores the other processes leave free.
RECHECK_S = 0.25

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_setting: int | str = "auto"
_free = {"at": -float("inf"), "cores": 1}
_last = {"threads": 1}
#: A count fixed for the calling thread only (a Dask task running in a worker thread).
_local = threading.local()


def _parsed(value, source: str) -> int | str:
    if isinstance(value, str) and value.strip().lower() == "auto":
        return "auto"
    try:
        n = int(value)
    except (TypeError, ValueError, OverflowError):
        n = 0
    if isinstance(value, bool) or n < 1 or (not isinstance(value, str) and n != value):
        raise ModelError(f"{source} must be a positive integer or 'auto', got {value!r}", argument="threads")
    return n


def set_threads(threads: int | str | None) -> None:
    """Fix the thread count of subsim's parallel kernels (a positive integer), or let it choose (``"auto"``).

    Parameters
    ----------
    threads : int, "auto" or None
        None is ``"auto"``. A count above numba's pool (``NUMBA_NUM_THREADS``) is capped at it.

    Raises
    ------
    ModelError
        If ``threads`` is neither a positive integer nor "auto".
    """
    global _setting
    _setting = "auto" if threads is None else _parsed(threads, "threads")


def get_threads() -> int | str:
    """The current setting: a fixed count or ``"auto"`` (this thread's override, if one is in force)."""
    return getattr(_local, "threads", None) or _setting


@contextmanager
def override_threads(threads: int):
    """Fix the thread count for the calling thread only, while the block runs.

    Parameters
    ----------
    threads : int
        A positive count.
    """
    n = _parsed(threads, "threads")
    before = getattr(_local, "threads", None)
    _local.threads = n
    try:
        yield
    finally:
        _local.threads = before


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system reports one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _free_cores() -> int:
    """Cores the other runnable tasks leave to this process, looked at every :data:`RECHECK_S` seconds."""
    now = time.monotonic()
    if now - _free["at"] >= RECHECK_S:
        cores = available_cores()
        try:
            with open("/proc/loadavg") as fh:
                running = int(fh.read().split()[3].split("/")[0])
            # the machine's idle cores, of which this process may use at most its own; the thread
            # reading the file is one of the runnable tasks, and our pool's threads sleep between regions
            idle = (os.cpu_count() or cores) - max(0, running - 1)
            cores = max(1, min(cores, idle))
        except (OSError, ValueError, IndexError):
            pass
        _free.update(at=now, cores=cores)
    return _free["cores"]


def threads_for(work: int) -> int:
    """The thread count for a parallel region of ``work`` elementary updates.

    Parameters
    ----------
    work : int
        Updates in the region (e.g. cells times inputs of a Bellman step).
    """
    import numba

    pool = int(numba.get_num_threads())  # numba's pool, or less if the caller lowered it
    setting = get_threads()
    if setting != "auto":
        return max(1, min(int(setting), pool))
    by_work = max(1, int(work) // MIN_WORK_PER_THREAD)
    if by_work == 1:
        return 1
    return max(1, min(pool, available_cores(), _free_cores(), by_work))


def processes_for(work: int) -> int:
    """Worker processes for independent tasks of ``work`` simulated steps in all (the Monte Carlo checks).

    The same rules as :func:`threads_for`: a fixed setting is the count (at most the cores the
    process may use); otherwise the free cores, once the work pays for forking.

    Parameters
    ----------
    work : int
        Simulated steps over all the tasks.
    """
    setting = get_threads()
    if setting != "auto":
        return max(1, min(int(setting), available_cores()))
    if int(work) < MIN_PROCESS_WORK:
        return 1
    return max(1, min(available_cores(), _free_cores()))


@contextmanager
def parallel_threads(work: int):
    """Run the enclosed numba kernel with :func:`threads_for` ``(work)`` threads, then restore the count.

    Parameters
    ----------
    work : int
        Updates in the region.
    """
    import numba

    n = threads_for(work)
    _last["threads"] = n
    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield n
    finally:
        numba.set_num_threads(before)


def last_choice() -> int:
    """The thread count the last parallel region ran with (for benchmarks and logs)."""
    return _last["threads"]


try:
    _setting = _parsed(os.environ.get(ENV, "auto"), f"the environment variable {ENV}")
except ModelError as exc:  # a bad environment must not stop `import subsim` (nor `subsim --help`)
    warnings.warn(f"{exc}; subsim chooses the thread count itself", RuntimeWarning, stacklevel=1)
