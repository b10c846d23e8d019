"""Synthesis time by thread count, on an idle machine and beside other work (issue 19).

Usage: python benchmarks/bench_threads.py [--grids 60 400] [--states idle busy subsim] [--repeat 2]

For each load state the script starts the load itself, waits for it to run, times
``synthesize(..., horizon=60)`` of package-delivery-lti (ε = 0.3 on 60², the case's ε on the
larger grids, 9 inputs) best of ``--repeat`` calls in this process, and stops the load:

- ``idle``: nothing else;
- ``busy``: a pure-Python busy loop on one core;
- ``subsim``: another process running a 300² synthesis in a loop with every numba thread
  (what a Monte Carlo check or a second run next to this one does).

Each state is timed with subsim's own choice (``threads="auto"``: the work, the cores the
process may use and those the others leave free) and with 1 and 2 threads fixed. Issue 19's
targets on the 2-core machine: the automatic choice never above 1.1x the one-thread time in
the same state, 60² at most 0.1 s in every state, 400² at most 1.0 s idle (the core:
coupling + abstraction + synthesis; this script times the synthesis, the bulk of it).
"""

from __future__ import annotations

import argparse
import time

from subsim import threads
from subsim.abstraction import Grid, abstract
from subsim.cases import CASES
from subsim.coupling import relation_for
from subsim.spec import to_dfa
from subsim.synthesis import synthesize
from subsim.synthesis.design import abstract_inputs

from loads import LOADS, start_load, stop_load

def _setup(cells: int):
    case = CASES["package-delivery-lti"]
    s = case.system
    inputs = abstract_inputs(s, case.input_levels, None)
    eps = 0.3 if cells <= 60 else 0.1
    rel, _ = relation_for(s, Grid(s.state_space, (cells, cells)), inputs, 1, eps)
    ab = abstract(s, (cells, cells), inputs, horizon=60, n_dfa_states=3)
    return ab, to_dfa(case.spec, s.atoms), rel


def _time(setup, setting, repeat: int) -> float:
    ab, dfa, rel = setup
    threads.set_threads(setting)
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        synthesize(ab, dfa, rel, horizon=60, progress=False)
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--grids", type=int, nargs="+", default=[60, 400])
    p.add_argument("--states", nargs="+", default=list(LOADS), choices=LOADS)
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args()
    setups = {g: _setup(g) for g in args.grids}
    for g in args.grids:  # compile and warm every path before timing
        _time(setups[g], 1, 1)
        _time(setups[g], 2, 1)
    print("| other load | grid | auto (threads chosen) | 1 thread | 2 threads | auto / 1 thread |")
    print("|---|---|---|---|---|---|")
    for state in args.states:
        proc = start_load(state)
        try:
            for g in args.grids:
                auto = _time(setups[g], "auto", args.repeat)
                chosen = threads.last_choice()
                one = _time(setups[g], 1, args.repeat)
                two = _time(setups[g], 2, args.repeat)
                print(f"| {state} | {g}² | {auto:.3f} s ({chosen}) | {one:.3f} s | {two:.3f} s | {auto / one:.2f} |",
                      flush=True)
        finally:
            stop_load(proc)


if __name__ == "__main__":
    main()
