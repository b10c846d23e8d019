"""Write a transitions CSV for a ``[data]`` problem (how the shipped files were made).

Usage: python benchmarks/make_transitions.py [--problem FILE] [--rows 1000] [--seed 0] [--out PATH]

States uniform over X, inputs uniform over U, one step of the true system per row: the
package-delivery case's (its [validation] true parameters, the two-component mixture noise)
by default, or the problem file's at its ``[validation] true`` parameters
(benchmarks/user/drift-transitions.csv: ``--problem benchmarks/user/drift-truth.toml --rows 500
--out benchmarks/user/drift-transitions.csv``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from subsim.cases import CASES
from subsim.problem.file import load_problem

OUT = Path(__file__).parents[1] / "src/subsim/cases/problems/package-delivery-transitions.csv"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--rows", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--problem", type=Path, help="a problem file with [parameters] and [validation] true")
    args = p.parse_args()
    case = CASES["package-delivery"] if args.problem is None else load_problem(args.problem)
    model = case.system
    true = model.at(case.true_theta)
    rng = np.random.default_rng(args.seed)
    X, U = true.state_space, true.input_space
    x = X.lower + rng.random((args.rows, X.dim)) * X.widths
    u = U.lower + rng.random((args.rows, U.dim)) * U.widths
    nxt = true.step(x, u, rng)
    states, inputs = model.dynamics.state_names, model.dynamics.input_names
    header = [*states, *inputs, *(f"next_{s}" for s in states)]
    rows = [",".join(header)] + [",".join(f"{v:.12g}" for v in r) for r in np.c_[x, u, nxt]]
    args.out.write_text("\n".join(rows) + "\n")
    print(f"wrote {args.rows} transitions to {args.out}")


if __name__ == "__main__":
    main()
