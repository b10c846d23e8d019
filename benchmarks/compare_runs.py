"""Run the shipped cases and the ARCH files at reduced sizes, and compare two such runs.

Usage:
    python benchmarks/compare_runs.py run OUT [--scale 0.25] [--mc-runs 100] [NAME ...]
    python benchmarks/compare_runs.py diff A B [--ignore KEY,KEY]

``run`` writes OUT/NAME/ for each case (every built-in case but the slow from-data one, and
every file in benchmarks/arch/), with each grid axis scaled by ``--scale`` (at least 8 cells)
and few Monte Carlo runs: a tree to hold against another after a restructuring. To run an
older checkout, run that checkout's copy of this script with its ``src`` first on PYTHONPATH.

``diff`` compares every summary.json of A with the one at the same place in B, field by
field (timings, memory figures and the output folder aside), and every .npz array exactly;
it prints each difference and exits 1 if there is one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

ARCH = Path(__file__).parent / "arch"

#: Fields that differ between two identical runs: wall times, memory, the output folder.
VOLATILE = {"timings_s", "peak_rss_mb", "memory_estimate_mb", "seconds", "solve_time_s", "coupling_s",
            "abstraction_s", "synthesis_s", "out"}


def _cases(names):
    from subsim.cases import CASES
    from subsim.problem.file import load_problem

    cases = {n: CASES[n] for n in CASES if n != "package-delivery-from-data"}
    cases.update({f"arch-{p.stem}": load_problem(p) for p in sorted(ARCH.glob("*.toml"))})
    return {n: c for n, c in cases.items() if not names or n in names}


def run(out: Path, scale: float, mc_runs: int, names) -> None:
    from subsim.errors import InfeasibleCouplingError, ModelError
    from subsim.problem import NetworkProblem, run as run_problem

    for name, case in _cases(names).items():
        target = out / name
        factor = scale
        while True:  # a fixed ε, or an interface's share, may not fit the coarse grid: double it until it does
            try:
                if isinstance(case, NetworkProblem):
                    designs = {n: dataclasses.replace(d, grid=tuple(max(8, int(g * factor)) for g in d.grid))
                               for n, d in case.designs.items()}
                    run_problem(dataclasses.replace(case, designs=designs), target, mc_runs=mc_runs,
                                vertex_runs=max(10, mc_runs // 5), progress=False)
                else:
                    grid = tuple(max(8, int(g * factor)) for g in case.grid)
                    run_problem(case, target, grid=grid, mc_runs=mc_runs, vertex_runs=max(10, mc_runs // 5),
                                progress=False)
                break
            except (InfeasibleCouplingError, ModelError) as exc:
                # an infeasible ε, or an interface whose share a coarse grid's boxes outgrow
                if factor >= 1 or not (isinstance(exc, InfeasibleCouplingError) or exc.argument == "feedback"):
                    raise
                factor = min(1.0, 2 * factor)
        print(f"{name}: done at scale {factor:g}", flush=True)


def _walk(a, b, path: str, out: list, skip: set) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key in skip:
                continue
            if key not in a or key not in b:
                out.append(f"{path}/{key}: only in {'B' if key not in a else 'A'}")
            else:
                _walk(a[key], b[key], f"{path}/{key}", out, skip)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: {len(a)} items against {len(b)}")
        for i, (x, y) in enumerate(zip(a, b)):
            _walk(x, y, f"{path}[{i}]", out, skip)
    elif a != b and not (isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b)):
        out.append(f"{path}: {a!r} against {b!r}")


def _same_array(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal shapes and entries, NaN equal to NaN where the type has one (byte and integer arrays have not)."""
    floating = np.issubdtype(a.dtype, np.inexact) and np.issubdtype(b.dtype, np.inexact)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=floating)


def diff(a: Path, b: Path, ignore=()) -> int:
    problems = []
    files = sorted({p.relative_to(a) for p in a.rglob("*") if p.suffix in (".json", ".npz")}
                   | {p.relative_to(b) for p in b.rglob("*") if p.suffix in (".json", ".npz")})
    for rel in files:
        pa, pb = a / rel, b / rel
        if not pa.exists() or not pb.exists():
            problems.append(f"{rel}: only in {'B' if not pa.exists() else 'A'}")
            continue
        if rel.suffix == ".json":
            _walk(json.loads(pa.read_text()), json.loads(pb.read_text()), str(rel), problems, VOLATILE | set(ignore))
            continue
        with np.load(pa) as fa, np.load(pb) as fb:
            for key in sorted(set(fa.files) | set(fb.files)):
                if key not in fa.files or key not in fb.files:
                    problems.append(f"{rel}:{key}: only in {'B' if key not in fa.files else 'A'}")
                elif not _same_array(fa[key], fb[key]):
                    problems.append(f"{rel}:{key}: arrays differ")
    for line in problems:
        print(line)
    print(f"{len(files)} files compared, {len(problems)} differences")
    return 1 if problems else 0


def main() -> None:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run")
    r.add_argument("out", type=Path)
    r.add_argument("names", nargs="*")
    r.add_argument("--scale", type=float, default=0.25)
    r.add_argument("--mc-runs", type=int, default=100)
    d = sub.add_parser("diff")
    d.add_argument("a", type=Path)
    d.add_argument("b", type=Path)
    d.add_argument("--ignore", default="", help="comma-separated keys to leave out of the comparison")
    args = p.parse_args()
    if args.command == "run":
        run(args.out, args.scale, args.mc_runs, args.names)
    else:
        sys.exit(diff(args.a, args.b, [k for k in args.ignore.split(",") if k]))


if __name__ == "__main__":
    main()
