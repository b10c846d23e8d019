"""diagnose: which of the three losses makes a bound low, read from what the proof used."""

import dataclasses

import numpy as np
import pytest

from subsim.cases import CASES
from subsim.problem import solve
from subsim.problem.diagnosis import LOW_BOUND, diagnose
from subsim.problem.reporter import summary_of


def lti(**kw):
    return dataclasses.replace(CASES["package-delivery-lti"], x0=[(-4.0, 4.0), (5.5, 0.0)], **kw)


def test_a_stationary_relation_that_pays_for_the_grid_is_told_to_refine_it():
    solution = solve(lti(), grid=(100, 100), epsilon=0.3, horizon=10, mc_runs=0, progress=False)
    run = solution.runs["known"]
    found = diagnose(run, solution.plan.points, 10)
    low = [d for d, b in zip(found, run.bounds) if b < LOW_BOUND]
    assert low and all(d is not None for d in low)
    d = low[0]
    # the δ budget: per step, over the horizon, by source
    delta = run.relation.delta_max
    assert d["delta"]["per_step_max"] == pytest.approx(delta)
    assert d["delta"]["over_horizon"] == pytest.approx(1 - (1 - delta) ** 10)
    assert "grid (delta2)" in d["delta"]["sources"] and "finer grid" in d["advice"]
    assert d["arbitrary"] == (d["bound"] == 0.0)
    # the share of cells worth 0 in the point's DFA state, computed here from the values
    q = run.result.initial_states(np.array([d["x0"]]))[0]
    assert d["zero_cells"] == pytest.approx(np.mean(run.result.final_value[q] <= 0))
    # a point with a high bound gets none, and the summary carries the diagnosis where there is one
    rows = summary_of(solution)["points"]
    for row, b in zip(rows, run.bounds):
        assert ("diagnosis" in row) == (b < LOW_BOUND)


def test_growing_boxes_that_swallow_a_region_are_named():
    solution = solve(lti(), grid=(60, 60), relation="growing", horizon=5, mc_runs=0, progress=False)
    run = solution.runs["known"]
    d = next(x for x in diagnose(run, solution.plan.points, 5, threshold=1.01) if x is not None)
    h = run.relation.halfwidths.max(axis=0)
    # independent: the narrowest box of each region against twice the largest half-width
    for name, region in run.result.regions.items():
        expect = max(float(np.max(np.minimum(2 * h / np.asarray(b.widths), 1.0))) for b in region.boxes)
        assert d["region_shrinkage"][name] == pytest.approx(expect)
    assert d["delta"]["per_step_max"] == 0.0  # known weights: a growing relation pays no δ
    worst = max(d["region_shrinkage"].values())
    if worst >= 0.3:
        assert "finer grid" in d["advice"] and "% of region" in d["advice"]
