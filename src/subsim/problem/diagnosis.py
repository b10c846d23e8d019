"""Why a bound is low: the δ budget by source, how far the relation shrinks each region, the cells worth 0.

:func:`diagnose` reads a solved set (its relation, coupling report and synthesis) and, for
each initial state whose bound is below a threshold, says which of the three ways a bound is
lost dominates there (docs/problem-files.md, "When a bound is low"), and the change most
likely to help. Nothing here changes a bound: it only reads what the proof used.
"""

from __future__ import annotations

import numpy as np

from ..coupling.growing import GrowingRelation

__all__ = ["diagnose", "LOW_BOUND"]

#: Bounds below this get a diagnosis.
LOW_BOUND = 0.5


def _precision(relation) -> np.ndarray:
    """The largest per-axis precision the labels were shrunk by over the horizon."""
    if isinstance(relation, GrowingRelation):
        return relation.halfwidths.max(axis=0)
    if relation.output_precision is not None:
        return np.asarray(relation.output_precision, dtype=float)
    return np.atleast_1d(float(relation.epsilon))


def _shrinkage(regions: dict, precision: np.ndarray) -> dict[str, float]:
    """Per region: the largest fraction of a box's width along one axis that the precision removes (both sides)."""
    out = {}
    for name, region in regions.items():
        lost = 0.0
        for box in region.boxes:
            widths = np.maximum(np.asarray(box.widths, dtype=float), 1e-300)
            lost = max(lost, float(np.max(np.minimum(2 * np.broadcast_to(precision, widths.shape) / widths, 1.0))))
        out[name] = lost
    return out


def _delta_budget(relation, report, horizon: int) -> dict:
    """δ per step, its loss over the horizon (a lower bound of at most (1 − δ)^H survives), and its sources."""
    if isinstance(relation, GrowingRelation):
        steps = np.asarray(relation.delta, dtype=float)
    else:
        steps = np.full(horizon, float(relation.delta_max))
    sources = {}
    ranges = report.ranges()
    if "delta1_range" in ranges:
        sources["parameters and weights (delta1)"] = ranges["delta1_range"][1]
    if "delta2_range" in ranges:
        sources["grid (delta2)"] = ranges["delta2_range"][1]
    return {"per_step_max": float(np.max(steps, initial=0.0)),
            "over_horizon": float(1.0 - np.prod(1.0 - np.minimum(steps, 1.0))), "sources": sources}


def _advice(bound: float, budget: dict, shrink: dict, zero_share: float, growing: bool) -> str:
    """The change most likely to help, from the largest of the three losses."""
    worst_region = max(shrink, key=shrink.get) if shrink else None
    if budget["over_horizon"] >= 0.3:
        src = max(budget["sources"], key=budget["sources"].get) if budget["sources"] else ""
        if src.startswith("grid"):
            return ("the coupling pays δ = {:.3g} per step, mostly for the grid: use a finer grid, a feedback share, "
                    "or relation = \"growing\" (δ = 0 with known weights)").format(budget["per_step_max"])
        return ("the coupling pays δ = {:.3g} per step, mostly for the parameter set and the mixture weights: a "
                "tighter Θ (more data) or relation = \"growing\", which carries the parameters in its boxes"
                ).format(budget["per_step_max"])
    if worst_region is not None and shrink[worst_region] >= 0.3:
        return (f"the relation's precision removes {100 * shrink[worst_region]:.0f} % of region {worst_region!r} "
                "along its narrowest axis: a finer grid" + (", a larger feedback share or a shorter horizon (the "
                                                            "boxes grow with it)" if growing else
                                                            " or a smaller epsilon"))
    if zero_share >= 0.5 and bound == 0.0:
        return ("from this state the abstraction finds no input sequence that satisfies the specification within "
                "the horizon: a longer horizon, more input levels, or a check of the specification and regions")
    return ("none of the method's losses dominates here: the noise and the dynamics themselves limit the bound "
            "(compare the Monte Carlo estimate)")


def diagnose(run, points, horizon: int, *, threshold: float = LOW_BOUND) -> list[dict | None]:
    """A diagnosis for each initial state whose bound is below ``threshold`` (None for the others).

    Parameters
    ----------
    run : SetSolution
        A solved set.
    points : array_like of shape (P, n)
        The initial states, as ``run.bounds`` is ordered.
    horizon : int
        The synthesis horizon.
    threshold : float, default :data:`LOW_BOUND`

    Returns
    -------
    list of dict or None
        Per point: ``arbitrary`` (the bound is 0, so the controller's inputs there carry no
        guarantee), ``delta`` (per step, over the horizon, by source), ``region_shrinkage``
        (per region, the share of its narrowest width the relation removes), ``zero_cells``
        (share of cells worth 0 in the point's DFA state) and ``advice``.

    Notes
    -----
    A bound is lost in three ways (docs/method.md §5–6): the coupling's δ per step, the
    robust labels' shrinkage by the relation's precision, and the abstraction's own value.
    """
    result = run.result
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    budget = _delta_budget(run.relation, run.report, horizon)
    shrink = _shrinkage(result.regions, _precision(run.relation))
    q = result.initial_states(pts)
    values = result.final_value
    out = []
    for p, bound, qi in zip(pts, run.bounds, q):
        if bound >= threshold:
            out.append(None)
            continue
        zero_share = float(np.mean(values[qi] <= 0.0))
        out.append({"x0": p.tolist(), "bound": float(bound), "arbitrary": bool(bound == 0.0), "delta": budget,
                    "region_shrinkage": shrink, "zero_cells": zero_share,
                    "advice": _advice(float(bound), budget, shrink, zero_share,
                                      isinstance(run.relation, GrowingRelation))})
    return out
