"""A refined controller as a table, for use outside Python: its policy and values per cell, and its metadata.

``export_policy`` writes ``PATH.csv`` (one row per stage, DFA state and grid cell: the cell's
centre, its abstract input and its value) and ``PATH.json`` (the grid, the DFA, the horizon,
the relation, the interface, the model class the bounds hold for, and how to apply it).
Rows are written only for the DFA states whose values vary over the grid, at the stages a run
can be in them (docs/method.md §6.1); the accepting state (value 1) and the rejecting sinks
(value 0) need no policy.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..errors import ModelError
from ..io import atomic_path, header, write_json
from ..synthesis.staged import StagedArray
from .reduced import ReducedController
from .refined import RefinedController

__all__ = ["export_policy", "MAX_ROWS"]

#: Rows a table may hold unless the caller asks for more (a 1500² grid over 60 steps has 137 M).
MAX_ROWS = 5_000_000

USAGE = ("At step t (t steps taken) use the rows with steps_to_go = horizon - t (a stationary controller: "
         "steps_to_go is empty). Among the cells x̂ whose centre is related to the state x (relation in this "
         "file: (x - x̂)ᵀ D (x - x̂) <= epsilon², or the boxes/parallelotopes of step t), take the one with the "
         "largest value for the current DFA state q, apply u = û + K (x - x̂) (plus the interface's correction "
         "G⁺(f0(x̂) - f0(x)) where one is given), and after the step set q = transitions[q][letter of the new "
         "output] (letter bit i: the output lies in region i). Start with q = transitions[initial][letter of the "
         "first output]: rows exist only for the DFA states a run can be in at each stage. The value there, at "
         "the first state, is the guaranteed lower bound on the probability of satisfying the specification "
         "within the horizon.")


def _varying_states(ctl: RefinedController, k: int | None) -> list[int]:
    """The DFA states with a row at stage k: those stored (live then, docs/method.md §6.1), or all but the accepting."""
    if isinstance(ctl.value, StagedArray):
        return [int(q) for q in ctl.value.stored(k)]
    return [q for q in range(np.asarray(ctl.value).shape[-2]) if q != ctl.accepting]


def export_policy(controller: RefinedController, path: str | Path, *, stages=None, max_rows: int = MAX_ROWS) -> dict:
    """Write the controller's policy table ``PATH.csv`` and its metadata ``PATH.json``.

    Parameters
    ----------
    controller : RefinedController
    path : str or Path
        Destination without suffix.
    stages : sequence of int, optional
        Steps to go to export (default all, ``0..H``); ignored for a stationary controller.
    max_rows : int, default MAX_ROWS
        Refuse a table longer than this (name fewer stages, or raise the limit).

    Returns
    -------
    dict
        The metadata written.

    Raises
    ------
    ModelError
        If a stage is outside ``0..H``, or the table would exceed ``max_rows``; nothing is written.
    """
    tube = None
    if isinstance(controller, ReducedController):
        # the table is the reduced model's; the metadata says how the full model is driven through it
        tube, controller = controller.relation, controller.inner
    if not isinstance(controller, RefinedController):
        raise ModelError(f"controller must be a RefinedController or a ReducedController, got "
                         f"{type(controller).__name__}", argument="controller")
    ctl, path = controller, Path(path)
    H = ctl.horizon
    if H is None:
        ks = [None]
    else:
        ks = list(range(H + 1)) if stages is None else [int(k) for k in stages]
        bad = [k for k in ks if not 0 <= k <= H]
        if bad:
            raise ModelError(f"stages must lie in [0, {H}] (steps to go), got {bad}", argument="stages")
    states = {k: _varying_states(ctl, k) for k in ks}
    n_rows = sum(map(len, states.values())) * ctl.grid.n_cells
    if n_rows > max_rows:
        raise ModelError(f"the table would have {n_rows} rows (> {max_rows}): export fewer stages (e.g. the first, "
                         f"stages=[{H}]) or raise max_rows", argument="stages")
    meta = _metadata(ctl, ks, sorted(set().union(*states.values())))
    if tube is not None:
        meta["reduction"] = {"usage": REDUCED_USAGE, **tube.to_dict()}
    centers = ctl.grid.centers()
    with atomic_path(path.with_suffix(".csv")) as tmp, open(tmp, "w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(meta["columns"])
        for k in ks:
            value = np.asarray(ctl.value if k is None else ctl.value[k])
            if tube is not None:
                value = tube.bound(value)  # the reduction's δ is paid once, from the bound
            policy = np.asarray(ctl.policy if k is None else ctl.policy[k])
            for q in states[k]:
                u = ctl.inputs[policy[q]]
                block = np.column_stack([np.arange(ctl.grid.n_cells), centers, u, value[q]])
                lead = ["" if k is None else k, q]
                out.writerows(lead + [int(r[0])] + [repr(float(v)) for v in r[1:]] for r in block)
    write_json(path.with_suffix(".json"), meta)
    return meta


#: How a reduced model's table drives the full model (docs/method.md §5.8).
REDUCED_USAGE = ("the table is the reduced model's: keep a reduced state x_r, starting at argmin_x_r "
                 "sum_t |C A^t (x0 - p0 - P x_r)|^2; use the table at x_r to get u_r, apply u = u_r + Q x_r + q_c to "
                 "the full model, read the DFA's letter off the full output C x, and after each step set "
                 "x_r <- A_r x_r + B_r u_r + c_r + M (x' - A x - B u - c). The value column is already the full "
                 "model's bound (the reduction's delta subtracted); it holds for an x0 only if |C A^t (x0 - p0 - "
                 "P x_r0)| stays within 'initial' at every step t and output (else the bound is 0)")


def _metadata(ctl: RefinedController, ks: list, states: list[int]) -> dict:
    n, m = ctl.grid.dim, ctl.inputs.shape[1]
    growing = None if ctl.halfwidths is None else {
        "halfwidths": np.asarray(ctl.halfwidths).tolist(),
        "transform": None if ctl.transform is None else np.asarray(ctl.transform).tolist(),
        "zwidths": None if ctl.zwidths is None else np.asarray(ctl.zwidths).tolist()}
    return {
        **header("PolicyTable"),
        "columns": ["steps_to_go", "dfa_state", "cell"] + [f"center_{i}" for i in range(n)]
                   + [f"input_{j}" for j in range(m)] + ["value"],
        "stages": ks if ks != [None] else None,
        "dfa_states": states,
        "grid": ctl.grid.to_dict(),
        "horizon": ctl.horizon,
        "dfa": {"transitions": np.asarray(ctl.transitions).tolist(), "initial": int(ctl.initial),
                "accepting": int(ctl.accepting), "regions": {k: r.to_dict() for k, r in ctl.regions.items()}},
        "relation": {"epsilon": ctl.epsilon, "D": np.asarray(ctl.D).tolist(), "K": np.asarray(ctl.K).tolist(),
                     "output_matrix": np.asarray(ctl.output_matrix).tolist(), "growing": growing},
        "interface": None if ctl.interface is None else ctl.interface.to_dict(),
        "covers": ctl.covers,
        "usage": USAGE,
    }
