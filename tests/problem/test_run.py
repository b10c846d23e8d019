"""run: a monolithic problem end to end (growing relations, failing validation)."""

import pytest


@pytest.mark.slow
def test_growing_relation_for_a_monolithic_case(tmp_path):
    import dataclasses

    from subsim.cases import CASES
    from subsim.problem import run

    case = dataclasses.replace(CASES["package-delivery-lti"], x0=[(-4.0, 4.0), (3.0, -1.0)])
    settings = dict(grid=(120, 120), mc_runs=400, horizon=30, progress=False)
    grown = run(case, tmp_path / "g", relation="growing", feedback="auto", **settings)
    fixed = run(case, tmp_path / "s", epsilon=0.3, feedback=0.1, **settings)
    assert grown["coupling"] == "growing" and grown["delta_max"] == 0.0
    rows = grown["sets"]["known"]["feedback_candidates"]
    # every share of the search and no feedback, each interface synthesised: the chosen one has the best mean bound
    assert len({None if r["feedback"] is None else tuple(r["feedback"]) for r in rows}) == 4
    best = max(r["bound"] for r in rows if "bound" in r)
    assert abs(best - sum(p["lower_bound"] for p in grown["points"]) / len(grown["points"])) < 1e-12
    for g, f in zip(grown["points"], fixed["points"]):
        assert g["lower_bound"] <= g["mc"]["ci95"][1]
        assert g["lower_bound"] >= f["lower_bound"]
    assert min(p["lower_bound"] for p in grown["points"]) > 0.8


def test_a_failing_validation_keeps_the_synthesis_summary(tmp_path, monkeypatch):
    import dataclasses
    import json

    from subsim.problem import reporter, run
    from subsim.cases import CASES
    from subsim.errors import DynamicsError

    def broken(*args, **kwargs):
        raise DynamicsError("simulated failure", argument="dynamics")

    monkeypatch.setattr(reporter, "monte_carlo", broken)
    case = dataclasses.replace(CASES["package-delivery-lti"], x0=[(-4.0, 4.0)])
    with pytest.raises(DynamicsError, match="simulated failure"):
        run(case, tmp_path / "r", grid=(60, 60), mc_runs=20, horizon=10, epsilon=0.3, feedback=0.1,
            progress=False)
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["validation"]["status"] == "failed" and "simulated failure" in summary["validation"]["error"]
    assert summary["points"][0]["lower_bound"] >= 0 and "mc" not in summary["points"][0]
    assert (tmp_path / "r" / "controller.npz").exists() and (tmp_path / "r" / "synthesis.json").exists()
    assert not list((tmp_path / "r").glob(".*.tmp"))
