"""Write the transitions CSV of the package-delivery-from-data case (how the shipped file was made).

Usage: python benchmarks/make_transitions.py [--rows 1000] [--seed 0] [--out PATH]

States uniform over X, inputs uniform over U, one step of the true package-delivery system
(its [validation] true parameters, the two-component mixture noise) per row.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from subsim.cases import CASES

OUT = Path(__file__).parents[1] / "src/subsim/cases/problems/package-delivery-transitions.csv"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--rows", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args()
    case = CASES["package-delivery"]
    model = case.system
    true = model.at(case.true_theta)
    rng = np.random.default_rng(args.seed)
    X, U = true.state_space, true.input_space
    x = X.lower + rng.random((args.rows, 2)) * X.widths
    u = U.lower + rng.random((args.rows, 2)) * U.widths
    nxt = true.step(x, u, rng)
    rows = ["x1,x2,u1,u2,next_x1,next_x2"] + [",".join(f"{v:.12g}" for v in r) for r in np.c_[x, u, nxt]]
    args.out.write_text("\n".join(rows) + "\n")
    print(f"wrote {args.rows} transitions to {args.out}")


if __name__ == "__main__":
    main()
