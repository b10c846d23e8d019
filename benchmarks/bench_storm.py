"""Storm side by side: the same product MDP solved by Storm's value iteration and by subsim.

Usage: python benchmarks/bench_storm.py [--sizes 20 30 40] [--horizon H] [--load idle|busy|subsim] [--one N]

For each grid size N×N of package-delivery-lti (9 inputs, 3 DFA states), the ε = 0, δ = 0
product of the abstraction with the DFA is exported to DRN (the export subsim's tests
cross-check against Storm) and Storm builds it. With ``--horizon H`` (what subsim's runs
guarantee) Storm computes ``Pmax=? [F<=H "accept"]``, H products of its sparse matrix, and
subsim the same H-step synthesis: both are exact iterations, so the values must agree to
round-off. Without it, Storm computes ``Pmax=? [F "accept"]`` by value iteration to an
absolute precision of 1e-6, and subsim solves the same problem with its grid operator
(unbounded value iteration to 1e-8); neither stopping rule bounds the distance to the fixed
point. ``--load`` times Storm's check and subsim's synthesis beside other work on the
machine (benchmarks/loads.py, issue 19: a busy loop on one core, or another subsim process
synthesising on every thread), started after the export and Storm's build and stopped after
both timings. Each size runs in its own process, so its peak RSS is its own. Reports time per stage, peak memory, the transitions Storm stores, and the largest
difference of the values at the initial states.

Needs stormpy (GPL, optional): ``pip install 'subsim[storm]'``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from loads import LOADS


def one(n: int, horizon: int | None, load: str = "idle") -> dict:
    import stormpy

    from loads import start_load, stop_load

    from subsim.abstraction import abstract
    from subsim.abstraction.export import write_drn
    from subsim.cases import CASES
    from subsim.coupling import Relation
    from subsim.spec import to_dfa
    from subsim.synthesis import synthesize

    case = CASES["package-delivery-lti"]
    system = case.system
    ab = abstract(system, (n, n), case.input_levels)
    dfa = to_dfa(case.spec, system.atoms)
    row = {"grid": n, "cells": ab.n_cells}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "product.drn"
        t = time.perf_counter()
        info = write_drn(path, ab, dfa, max_states=10**7)
        row["export_s"] = time.perf_counter() - t
        t = time.perf_counter()
        model = stormpy.build_model_from_drn(str(path))
        row["storm_build_s"] = time.perf_counter() - t
    row.update(states=model.nr_states, choices=model.nr_choices, transitions=model.nr_transitions)
    bound = "" if horizon is None else f"<={horizon}"
    prop = stormpy.parse_properties(f'Pmax=? [F{bound} "accept"]')[0]
    # plain value iteration to an absolute 1e-6 (stormpy 2's default, optimistic value
    # iteration, stalls on this model: 16 s for 194 states)
    from stormpy import environments as env_module

    env = stormpy.Environment()
    minmax = env.solver().min_max()
    minmax.method = env_module.MinMaxMethod.VALUE_ITERATION
    minmax.precision = env_module.Rational(1e-6)
    minmax.relative_termination_criterion = False
    other = start_load(load)
    try:
        t = time.perf_counter()
        result = stormpy.model_checking(model, prop, environment=env)
        row["storm_check_s"] = time.perf_counter() - t
        storm = np.array(result.get_value_vector() if hasattr(result, "get_value_vector") else result.get_values())
        rss_storm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        t = time.perf_counter()
        res = synthesize(ab, dfa, Relation(0.0, np.eye(2), 0.0), tolerance=1e-8, progress=False,
                         allow_uncertified=True, horizon=horizon, value_storage="float64")
        row["subsim_s"] = time.perf_counter() - t
    finally:
        stop_load(other)
    letters = system.letters(ab.outputs)
    q_first = dfa.transitions[dfa.initial, letters]
    ours = res.final_value[q_first, np.arange(ab.n_cells)]
    row["max_difference"] = float(np.abs(storm[info["initial"]] - ours).max())
    row["peak_rss_mb"] = rss_storm
    return row


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--sizes", type=int, nargs="+", default=[20, 30, 40])
    p.add_argument("--horizon", type=int, help="bounded reachability within H steps (default: unbounded)")
    p.add_argument("--load", default="idle", choices=LOADS, help="other work while the checks are timed")
    p.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = p.parse_args()
    try:
        import stormpy  # noqa: F401
    except ImportError:
        print("bench_storm: stormpy is not installed; pip install 'subsim[storm]' (stormpy is GPL)", file=sys.stderr)
        raise SystemExit(2) from None
    if args.one is not None:
        print(json.dumps(one(args.one, args.horizon, args.load)))
        return
    print("grid  cells  product states  transitions  export  Storm build  Storm check  subsim  max |diff|  peak RSS")
    for n in args.sizes:
        extra = ["--load", args.load] + ([] if args.horizon is None else ["--horizon", str(args.horizon)])
        out = subprocess.run([sys.executable, __file__, "--one", str(n), *extra], capture_output=True, text=True)
        if out.returncode:
            print(f"{n}: failed: {out.stderr.strip().splitlines()[-1] if out.stderr else out.returncode}")
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{n:4d} {r['cells']:6d} {r['states']:15d} {r['transitions']:12d} {r['export_s']:7.1f} s "
              f"{r['storm_build_s']:9.1f} s {r['storm_check_s']:10.1f} s {r['subsim_s']:6.2f} s "
              f"{r['max_difference']:10.2e} {r['peak_rss_mb']:7.0f} MiB")
    print(f"(other load during the checks: {args.load})")


if __name__ == "__main__":
    main()
