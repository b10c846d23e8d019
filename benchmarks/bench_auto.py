"""Automatic design: each problem with ``grid="auto"`` and ``relation="auto"``, against its file's own choices.

Usage:
    python benchmarks/bench_auto.py [--mc-runs 300] [--budget-seconds 120] [--out runs/bench-auto] [--as-written]
                                    [NAME ...]

NAME is a built-in case, a file stem in benchmarks/arch/ or a problem file's path (default:
package-delivery, package-delivery-lti, pendulum, van-der-pol, patrol-robot). For each, the
run with what the grid and relation settings leave to subsim (the time budget as given), then
the run with the file's own grid and relation; each with its Monte Carlo check at the true
system. ``--as-written`` makes only the second run: the files of benchmarks/user/, which leave
every choice to subsim, as a user runs them (``subsim run FILE``). Prints one
row per set and initial state: the grid, what limited it, the relation chosen, the bound, the
Monte Carlo estimate with its 95 % interval, and the estimated and measured seconds of the
solve (the figures of docs/benchmarks.md, "Automatic design").
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ARCH = Path(__file__).parent / "arch"
DEFAULT = ("package-delivery", "package-delivery-lti", "pendulum", "van-der-pol", "patrol-robot")


def _problem(name):
    from subsim.cases import CASES
    from subsim.problem.file import load_problem

    if name in CASES:
        return CASES[name]
    return load_problem(Path(name) if name.endswith(".toml") else ARCH / f"{name}.toml")


def _run(problem, out: Path, mc_runs: int, vertex_runs: int, **options) -> tuple:
    from subsim.problem import make_plan, report, solve

    plan = make_plan(problem, mc_runs=mc_runs, vertex_runs=vertex_runs, compare=False, progress=False, **options)
    start = time.perf_counter()
    solution = solve(plan)
    seconds = time.perf_counter() - start
    summary = report(solution, out)
    return plan, summary, seconds


def main(argv=None) -> int:
    from subsim.abstraction.sizing import Budget

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(DEFAULT))
    parser.add_argument("--mc-runs", type=int, default=300)
    parser.add_argument("--budget-seconds", type=float, default=120.0)
    parser.add_argument("--out", default="runs/bench-auto")
    parser.add_argument("--as-written", action="store_true", help="only the run with the file's own settings")
    parser.add_argument("--vertex-runs", type=int, default=0, help="Monte Carlo runs at each vertex of a set")
    args = parser.parse_args(argv)
    print("| problem | design | grid (limited by) | relation | set | x0 | bound | Monte Carlo [95 %] | vertices: lowest "
          "upper end | solve s (estimated) | peak MiB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.names:
        problem = _problem(name)
        designs = (("auto", dict(grid="auto", relation="auto", budget=Budget(args.budget_seconds))), ("file", {}))
        for label, options in designs[1:] if args.as_written else designs:
            plan, summary, seconds = _run(problem, Path(args.out) / problem.name / label, args.mc_runs,
                                          args.vertex_runs, **options)
            choice = plan.grid_choice
            limit = f" ({choice.limited_by})" if choice is not None else ""
            estimate = f" ({choice.seconds:.0f})" if choice is not None else ""
            for row in summary["points"]:
                set_name = row.get("set", "known")
                relation = summary["sets"][set_name]["coupling"]
                mc = row.get("mc", {})
                ci = mc.get("ci95", [np.nan, np.nan])
                vertex = min((v["ci95"][1] for v in row.get("mc_vertices") or []), default=np.nan)
                print(f"| {problem.name} | {label} | {'x'.join(map(str, plan.grid))}{limit} | {relation} | {set_name} | "
                      f"{row['x0']} | {row['lower_bound']:.4f} | {mc.get('estimate', np.nan):.3f} "
                      f"[{ci[0]:.3f}, {ci[1]:.3f}] | {vertex:.3f} | {seconds:.1f}{estimate} | "
                      f"{summary['peak_rss_mb']:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
