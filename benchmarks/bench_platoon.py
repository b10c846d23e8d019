"""Cost of the compositional synthesis for platoons of 2 and 4 cars: time and memory per subsystem.

Usage: python benchmarks/bench_platoon.py [--cars 2 4] [--full] [--follower-grid NS NV ND] [--set Theta|Theta_tight]

The cost grows with the number of subsystems (one local abstraction each), not with the
product of their state spaces: a monolithic 4-car abstraction at the same resolution would
have (leader cells) x (follower cells)^3 states. Default grids are coarse so the script
runs in a minute or two; --full uses the case's designs (2-car paper platoon).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from subsim.cases.platoon import platoon_problem
from subsim.network.local import local_synthesis
from subsim.problem.summary import peak_rss_mb


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--cars", type=int, nargs="+", default=[2, 4])
    p.add_argument("--full", action="store_true", help="use the car-platoon case's grids")
    p.add_argument("--follower-grid", type=int, nargs=3, help="follower grid (s, v, d), e.g. 800 40 625")
    p.add_argument("--set", default="Theta_tight", choices=("Theta", "Theta_tight"), help="parameter set")
    args = p.parse_args()
    case = platoon_problem(2)
    horizon = case.horizon
    leader = case.designs["leader"]
    follower = case.designs["follower"]
    if not args.full:
        leader = dataclasses.replace(leader, grid=(1000, 20))
        follower = dataclasses.replace(follower, grid=(100, 20, 60), internal_levels=3, epsilon=0.15)
    if args.follower_grid:
        follower = dataclasses.replace(follower, grid=tuple(args.follower_grid))
    for n in args.cars:
        net = platoon_problem(n).networks[args.set]
        eps = {name: (leader if name == "leader" else follower).epsilon for name in net.subsystems}
        total = 0.0
        print(f"platoon of {n} cars ({' -> '.join(net.order())}), horizon {horizon}")
        cells = []
        for name in net.order():
            design = leader if name == "leader" else follower
            t = time.perf_counter()
            r = local_synthesis(net, name, design, horizon=horizon, source_epsilon=eps)
            if design.relation == "growing":  # successors see its largest precision over the horizon
                eps[name] = tuple(r.output_precision)
            dt = time.perf_counter() - t
            total += dt
            cells.append(r.n_cells)
            print(f"  {name:10s} {r.n_cells:8d} cells x {r.n_inputs:3d} inputs  {dt:6.1f} s "
                  f"(coupling {r.seconds['coupling']:.1f} + abstraction {r.seconds['abstraction']:.1f} + "
                  f"synthesis {r.seconds['synthesis']:.1f})  delta max {r.relation.delta_max:.3g} "
                  f"({r.report.construction})  hold={r.hold}  peak RSS so far {peak_rss_mb():.0f} MiB")
            if n == 2:
                x0s = [p[name] for p in case.x0]
                print(f"             local bounds at the case's initial states: "
                      f"{[round(float(r.result.lower_bound(np.array(x))), 4) for x in x0s]}")
            if design.relation == "growing":
                print(f"             h_0 {np.round(r.relation.halfwidths[0], 4).tolist()} -> "
                      f"h_{horizon} {np.round(r.relation.halfwidths[-1], 4).tolist()}")
        mono = float(np.prod(np.array(cells, dtype=float)))
        print(f"  total {total:.1f} s; a monolithic abstraction would have {mono:.3g} states")


if __name__ == "__main__":
    main()
