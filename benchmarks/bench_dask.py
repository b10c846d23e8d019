"""Local syntheses of a platoon serially and on a Dask LocalCluster: same values, and the speed-up.

Usage: python benchmarks/bench_dask.py [--cars 8] [--workers 2] [--scheduler ADDRESS]

Needs ``pip install 'subsim[distributed]'``. The leader uses a growing relation, so it runs
first; the followers (stationary relations, coarse grids) are then independent tasks.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from subsim.cases.platoon import platoon_problem
from subsim.network.local import synthesize_network


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--cars", type=int, default=8)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scheduler", help="an existing scheduler instead of a LocalCluster")
    args = p.parse_args()
    from distributed import Client, LocalCluster

    case = platoon_problem(args.cars)
    leader = dataclasses.replace(case.designs["leader"], grid=(1000, 20), feedback=(0.2,))
    follower = dataclasses.replace(case.designs["follower1"], grid=(100, 20, 60), internal_levels=3,
                                   relation="stationary", epsilon=0.15)
    net = case.networks["Theta_tight"]
    designs = {n: leader if n == "leader" else follower for n in net.subsystems}
    t = time.perf_counter()
    serial = synthesize_network(net, designs, horizon=case.horizon)
    t_serial = time.perf_counter() - t
    if args.scheduler:
        client = Client(args.scheduler)
    else:
        # one thread per worker process: the compiled Bellman step would otherwise oversubscribe the cores
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, dashboard_address=None,
                               env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                                    "MKL_NUM_THREADS": "1", "RAYON_NUM_THREADS": "1"})
        client = Client(cluster)
    times = []
    with client:
        for _ in range(2):  # a new cluster's workers import subsim on their first task; the second run is warm
            t = time.perf_counter()
            parallel = synthesize_network(net, designs, horizon=case.horizon, client=client)
            times.append(time.perf_counter() - t)
    same = all(np.array_equal(serial.locals[n].result.value, parallel.locals[n].result.value)
               for n in net.subsystems)
    print(f"{args.cars} cars: serial {t_serial:.1f} s, Dask ({args.workers} workers) {times[0]:.1f} s on a new "
          f"cluster, {times[1]:.1f} s warm; speed-up {t_serial / times[0]:.2f}x and {t_serial / times[1]:.2f}x; "
          f"identical values: {same}")


if __name__ == "__main__":
    main()
