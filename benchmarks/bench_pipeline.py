"""Time and peak memory per stage of coupling + abstraction + synthesis for a built-in case.

Usage: python benchmarks/bench_pipeline.py [CASE] [--grid N1 N2] [--epsilon E] [--feedback SHARE]
                                           [--coupling joint|transitive] [--horizon H] [--search]
                                           [--repeat R] [--load idle|busy|subsim]

Synthesis over the case's horizon (time-indexed, as the case runs do). ``--search`` also times
the ε/feedback search (subsim.synthesis.design.choose_design) and prints its cost next to one synthesis.
Defaults for a case whose ε or feedback is "auto": ε = 0.19 and 0.06 (package delivery, Θ and Θ̄,
the search's choices), feedback 0.08.

Targets on the 2-core CI machine:
- issue 2: package-delivery-lti at 400x400 x 9 inputs, abstraction + coupling + synthesis
  in <= 10 s, peak RSS <= 2 GB;
- issue 3: package-delivery at 400x400 x 9 inputs, both Θ and Θ̄, coupling + synthesis <= 30 s,
  peak RSS <= 2 GB;
- issue 7: the search adds at most 3x the time of one synthesis.
No Monte Carlo here (that is the case run's job). ``--load`` times it beside other work
(benchmarks/loads.py: a busy loop on one core, or another subsim process), started after
the setup and stopped at the end (issue 19: report both states).
"""

from __future__ import annotations

import argparse
import time

from subsim.abstraction import Grid, abstract, estimate_memory
from subsim.cases import CASES
from subsim.coupling import relation_for
from subsim.synthesis.design import abstract_inputs, choose_design
from subsim.models.uncertain import UncertainSystem
from subsim.problem.summary import peak_rss_mb
from subsim.spec import to_dfa
from subsim.synthesis import synthesize

from loads import LOADS, start_load, stop_load

#: ε per set where the case says "auto" (what the search chose at 400x400).
AUTO_EPSILON = {"Theta": 0.19, "Theta_tight": 0.06, "known": 0.1}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("case", nargs="?", default="package-delivery-lti")
    p.add_argument("--grid", type=int, nargs="+")
    p.add_argument("--epsilon", type=float)
    p.add_argument("--feedback", type=float, help="input share for u = û + K e (0: none; default: the case's)")
    p.add_argument("--coupling", default="joint", choices=("joint", "transitive"))
    p.add_argument("--horizon", type=int)
    p.add_argument("--search", action="store_true", help="also time the epsilon/feedback search")
    p.add_argument("--repeat", type=int, default=1,
                   help="run the stages this many times in one process (later runs: numba already started); "
                        "the totals are the last run's")
    p.add_argument("--load", default="idle", choices=LOADS, help="other work on the machine while timing")
    args = p.parse_args()
    load = start_load(args.load)
    try:
        _run(args)
    finally:
        stop_load(load)
    print(f"(other load: {args.load})")


def _run(args) -> None:
    case = CASES[args.case]
    model = case.system
    uncertain = isinstance(model, UncertainSystem)
    sets = {n: model.with_parameters(b) for n, b in case.parameter_sets.items()} if uncertain else {"known": model}
    share = case.feedback if args.feedback is None else (None if args.feedback == 0 else (args.feedback,) * 2)
    if share == "auto":
        share = (0.08, 0.08)
    horizon = args.horizon or case.horizon
    grid = tuple(args.grid or case.grid)
    rss0 = peak_rss_mb()
    total = {"coupling": 0.0, "abstraction": 0.0, "synthesis": 0.0}
    estimate = 0.0
    for name, m in sets.items():
        nominal = m.nominal if uncertain else m
        dfa = to_dfa(case.spec, nominal.atoms)
        inputs = abstract_inputs(nominal, case.input_levels, share)
        eps = args.epsilon or (AUTO_EPSILON[name] if case.epsilon == "auto" else case.epsilon)
        estimate += estimate_memory(nominal, grid, len(inputs), subcells=case.subcells,
                                    n_dfa_states=dfa.n_states, horizon=horizon) / 2**20
        for run in range(args.repeat):
            t0 = time.perf_counter()
            rel, info = relation_for(m, Grid(nominal.state_space, grid), inputs, case.subcells, eps,
                                     regions=case.coupling_regions, feedback=share, coupling=args.coupling)
            t1 = time.perf_counter()
            ab = abstract(nominal, grid, inputs, subcells=case.subcells, horizon=horizon,
                          n_dfa_states=dfa.n_states)
            t2 = time.perf_counter()
            synthesize(ab, dfa, rel, horizon=horizon, progress=False)
            t3 = time.perf_counter()
            if args.repeat > 1:
                print(f"  run {run + 1}: {t1 - t0:.2f} + {t2 - t1:.2f} + {t3 - t2:.2f} = {t3 - t0:.2f} s")
        if args.search:
            search = choose_design(m, dfa, grid, case.input_levels, case.x0, horizon=horizon,
                                   subcells=case.subcells, regions=case.coupling_regions, coupling=args.coupling)
            sec = search.seconds
            print(f"{case.name} / {name}: search {sec['total']:.2f} s (surrogates {sec['surrogates']:.2f} s, "
                  f"finalist {sec['finalists']:.2f} s) = {sec['total'] / (t3 - t2):.1f} x one synthesis "
                  f"({t3 - t2:.2f} s); chose epsilon {search.best.epsilon:.4g}, feedback {search.best.feedback}")
        total["coupling"] += t1 - t0
        total["abstraction"] += t2 - t1
        total["synthesis"] += t3 - t2
        ranges = ", ".join(f"{k} [{v[0]:.3g}, {v[1]:.3g}]" for k, v in info.ranges().items())
        print(f"{case.name} / {name}: grid {grid} = {ab.n_cells} cells x {ab.n_inputs} inputs x "
              f"{dfa.n_states} DFA states; epsilon {rel.epsilon:g}, {ranges}")
        print(f"  coupling    {t1 - t0:7.2f} s")
        print(f"  abstraction {t2 - t1:7.2f} s   (bandwidth {ab.operator.bandwidth}, FFT {ab.operator.fft_shape})")
        print(f"  synthesis   {t3 - t2:7.2f} s   ({horizon} steps)")
    print(f"total: coupling {total['coupling']:.2f} s + abstraction {total['abstraction']:.2f} s + "
          f"synthesis {total['synthesis']:.2f} s = {sum(total.values()):.2f} s")
    print(f"peak RSS {peak_rss_mb():.0f} MiB (interpreter and imports: {rss0:.0f} MiB); "
          f"estimate {estimate:.0f} MiB + interpreter = {estimate + rss0:.0f} MiB")


if __name__ == "__main__":
    main()
