"""What ``subsim check`` estimates against what ``subsim run`` then measures, file by file (issue 17 item 3).

Usage: python benchmarks/bench_check.py [--out DIR] [--json FILE] [NAME_OR_FILE ...]

For each problem (default: every file in benchmarks/arch/ and every built-in case) the script
takes the time and peak-memory estimates of :func:`subsim.problem.check.check_problem`, then
runs ``subsim run NAME --quiet`` as the file stands (its grid, relation and Monte Carlo
settings) in a fresh process, and reads the run's own figures from its ``summary.json``
(``timings_s.total``: the run's time without start-up and writing; ``peak_rss_mb``). It prints
one Markdown row per problem (estimate, measured, ratio estimate / measured) and, with
``--json``, writes the rows. Issue 17's target: every ratio within [0.5, 2].
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import subsim
from subsim.cases import CASES
from subsim.problem.check import check_problem

ARCH = Path(__file__).parent / "arch"


def _problem(name: str):
    return CASES[name] if name in CASES else subsim.load_problem(name)


def _estimates(name: str) -> dict:
    """The check's figures, read from the lines it prints."""
    report = check_problem(_problem(name))
    seconds = re.search(r"time estimate: about ([0-9.]+) s for the whole run", report)
    peak = re.search(r"peak about ([0-9.]+) MiB for the whole run", report)
    return {"seconds": float(seconds.group(1)) if seconds else None,
            "peak_mib": float(peak.group(1)) if peak else None}


def _measure(name: str, out: Path) -> dict:
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "subsim.cli", "run", name, "--out", str(out), "--quiet"],
                          capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        return {"error": (done.stderr or done.stdout).strip().splitlines()[-1:], "wall": wall}
    summary = json.loads((out / "summary.json").read_text())
    return {"seconds": summary["timings_s"]["total"], "peak_mib": summary["peak_rss_mb"], "wall": wall}


def _figure(value, unit: str) -> str:
    return "—" if value is None else f"{value:.0f} {unit}"


def _ratio(estimate, measured) -> str:
    return "—" if not estimate or not measured else f"{estimate / measured:.2f}"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("names", nargs="*")
    p.add_argument("--out", type=Path, default=None, help="where the runs write (default: a temporary folder)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    names = args.names or [str(f) for f in sorted(ARCH.glob("*.toml"))] + sorted(CASES)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = args.out or Path(tmp)
        print("| problem | time: estimate | measured | ratio | peak: estimate | measured | ratio |")
        print("|---|---|---|---|---|---|---|")
        for name in names:
            est = _estimates(name)
            got = _measure(name, base / Path(name).stem)
            rows.append({"problem": name, "estimate": est, "measured": got})
            if "error" in got:
                print(f"| {Path(name).stem} | {_figure(est['seconds'], 's')} | failed: {got['error']} | | | | |",
                      flush=True)
                continue
            print(f"| {Path(name).stem} | {_figure(est['seconds'], 's')} | {got['seconds']:.1f} s | "
                  f"{_ratio(est['seconds'], got['seconds'])} | {_figure(est['peak_mib'], 'MiB')} | "
                  f"{got['peak_mib']:.0f} MiB | {_ratio(est['peak_mib'], got['peak_mib'])} |", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
