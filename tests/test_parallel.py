"""Runs on a Dask cluster give the serial run's numbers (the design search and the Monte Carlo checks)."""

import dataclasses

import pytest

from subsim.cases import CASES
from subsim.problem import run


def test_case_run_on_a_local_cluster_matches_the_serial_run(tmp_path):
    distributed = pytest.importorskip("distributed")
    case = dataclasses.replace(CASES["package-delivery"], x0=[(-4.0, 4.0), (5.5, 0.0)])
    settings = dict(grid=(40, 40), mc_runs=30, vertex_runs=10, horizon=8, epsilon="auto", compare=False,
                    n_trajectories=2, progress=False)
    serial = run(case, tmp_path / "serial", **settings)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        parallel = run(case, tmp_path / "dask", client=client, **settings)
    assert serial["points"] == parallel["points"]
    for name in serial["sets"]:
        assert serial["sets"][name]["design_search"]["candidates"] == \
            parallel["sets"][name]["design_search"]["candidates"]
    assert any("mc_vertices" in p for p in serial["points"])
