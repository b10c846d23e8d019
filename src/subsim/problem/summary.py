"""What every summary shares: what a bound holds for, the peak memory, and the validation's write, run, write."""

from __future__ import annotations

import resource
import time
from pathlib import Path

from ..io import write_json
from .solution import Solution

__all__ = ["holds_for", "peak_rss_mb", "validated_summary"]


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def holds_for(covers: dict | None) -> dict | None:
    """What a bound is certified for, from its result (not from the loop that produced it).

    Parameters
    ----------
    covers : dict or None
        A synthesis result's ``covers``.

    Returns
    -------
    dict or None
        The parameter box and the noise the bound holds for.
    """
    if covers is None:
        return None
    params = covers.get("parameters")
    return {"parameters": None if params is None else params["bounds"], "noise": covers["noise"]}


def validated_summary(out: Path, summary: dict, solution: Solution, validate) -> dict:
    """Write ``summary`` with the validation "running", run ``validate()``, and write how it ended.

    Parameters
    ----------
    out : Path
    summary : dict
        The summary before validation; ``validate`` fills in its Monte Carlo rows.
    solution : Solution
    validate : callable
        Runs the Monte Carlo checks and draws the figures.

    Returns
    -------
    dict
        The summary, with the validation "done" (or "skipped"), its time and the peak memory.
    """
    # the summary (and a monolithic run's arrays) are on disk before validation starts: a failure keeps them
    write_json(out / "summary.json", summary)
    t = time.perf_counter()
    try:
        validate()
    except Exception as exc:
        summary["validation"] = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
        write_json(out / "summary.json", summary)
        raise
    summary["timings_s"]["validation"] = time.perf_counter() - t
    summary["timings_s"]["total"] = solution.timings["total"] + summary["timings_s"]["validation"]
    summary["peak_rss_mb"] = peak_rss_mb()
    summary["validation"] = {"status": "done" if solution.plan.mc_runs > 0 else "skipped"}
    write_json(out / "summary.json", summary)
    return summary
