"""Runs on a Dask cluster give the serial run's numbers (the design search and the Monte Carlo checks)."""

import dataclasses

import pytest

from subsim.cases import CASES
from subsim.problem import run


def test_case_run_on_a_local_cluster_matches_the_serial_run(tmp_path):
    distributed = pytest.importorskip("distributed")
    case = dataclasses.replace(CASES["package-delivery"], x0=[(-4.0, 4.0), (5.5, 0.0)])
    settings = dict(grid=(40, 40), mc_runs=30, vertex_runs=10, horizon=8, epsilon="auto", compare=False,
                    relation="stationary", n_trajectories=2, progress=False)
    serial = run(case, tmp_path / "serial", **settings)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        parallel = run(case, tmp_path / "dask", client=client, **settings)
    assert serial["points"] == parallel["points"]
    for name in serial["sets"]:
        assert serial["sets"][name]["design_search"]["candidates"] == \
            parallel["sets"][name]["design_search"]["candidates"]
    assert any("mc_vertices" in p for p in serial["points"])


def _draws(scale, seed, n):
    import numpy as np

    return (scale * np.random.default_rng(seed).random(n)).tolist()


def test_forked_workers_give_the_serial_results_in_order():
    from subsim.parallel import run_tasks

    tasks = [(seed, n) for seed, n in ((3, 5), (1, 200), (4, 1), (1, 7), (5, 30))]
    serial = run_tasks(None, _draws, tasks, shared=(2.0,))
    assert run_tasks(None, _draws, tasks, shared=(2.0,), processes=2) == serial
    assert run_tasks(None, _draws, tasks[:1], shared=(2.0,), processes=4) == serial[:1]


class _Stubborn(Exception):
    def __init__(self, *, why):  # a keyword-only argument: pickle cannot rebuild it in the parent
        super().__init__(why)


def _fails(i):
    if i == 2:
        raise _Stubborn(why="task two")
    return i


def test_a_failing_forked_task_raises_instead_of_hanging():
    from subsim.errors import SubsimError
    from subsim.parallel import run_tasks

    with pytest.raises(SubsimError, match="task 2 failed: _Stubborn: task two"):
        run_tasks(None, _fails, [(i,) for i in range(4)], processes=2)


def test_two_threads_forking_at_once_get_their_own_results():
    import threading

    from subsim.parallel import run_tasks

    out = {}

    def call(scale):
        out[scale] = run_tasks(None, _draws, [(s, 50) for s in range(6)], shared=(scale,), processes=2)

    workers = [threading.Thread(target=call, args=(k,)) for k in (1.0, 3.0)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    for scale in (1.0, 3.0):
        assert out[scale] == [_draws(scale, s, 50) for s in range(6)]


def test_the_monte_carlo_checks_of_a_run_are_the_same_on_one_core_and_on_every_core(tmp_path, monkeypatch):
    from subsim import threads

    case = dataclasses.replace(CASES["package-delivery"], x0=[(-4.0, 4.0)])
    settings = dict(grid=(40, 40), mc_runs=300, vertex_runs=100, horizon=8, epsilon=1.0, feedback=0.1,
                    relation="stationary", compare=False, n_trajectories=2, progress=False)
    monkeypatch.setattr(threads, "MIN_PROCESS_WORK", 0)
    monkeypatch.setattr(threads, "_free_cores", lambda: 2)
    monkeypatch.setattr(threads, "available_cores", lambda: 2)
    assert threads.processes_for(10) == 2
    forked = run(case, tmp_path / "forked", **settings)
    threads.set_threads(1)
    try:
        serial = run(case, tmp_path / "serial", **settings)
    finally:
        threads.set_threads("auto")
    assert serial["points"] == forked["points"]
    assert any("mc_vertices" in p for p in serial["points"])


def _blas_threads():
    from threadpoolctl import threadpool_info

    from subsim import threads

    return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"], threads.threads_for(10**9)


def test_a_cluster_task_runs_with_one_blas_and_one_numba_thread(monkeypatch):
    """Two worker processes with BLAS's default threads each halved every task's speed on 2 cores."""
    from subsim.parallel import ENV, _on_worker

    monkeypatch.delenv(ENV, raising=False)
    blas, numba_threads = _on_worker(_blas_threads)
    assert all(n == 1 for n in blas) and numba_threads == 1


def test_forked_monte_carlo_workers_run_blas_on_one_thread():
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("forked workers are Linux-only")
    from subsim.parallel import run_tasks

    for blas, numba_threads in run_tasks(None, _blas_threads, [(), ()], processes=2):
        assert all(n == 1 for n in blas) and numba_threads == 1


def _after_sum(name, inputs):
    return name + ":" + "+".join(inputs)


@pytest.mark.parametrize("on_cluster", [False, True])
def test_tasks_run_as_ready_see_the_results_they_wait_for(on_cluster):
    from subsim.parallel import run_as_ready

    after = {"c": ["a"], "d": ["c", "b"]}
    names = ["b", "a", "c", "d", "e"]
    results: dict = {}
    ends: list = []

    def finish(name, result):
        ends.append(name)
        results[name] = result

    def arguments(name):
        assert all(p in results for p in after.get(name, ())), name  # asked only once its inputs are done
        return (name, [results[p] for p in after.get(name, ())])

    if not on_cluster:
        run_as_ready(None, _after_sum, names, after, arguments, finish)
        assert ends == names
    else:
        distributed = pytest.importorskip("distributed")
        with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                      dashboard_address=None) as cluster, distributed.Client(cluster) as client:
            run_as_ready(client, _after_sum, names, after, arguments, finish)
        # one thread: the task with the longest chain waiting on it goes first (a: c, then d)
        assert ends[0] == "a"
    assert results == {"a": "a:", "b": "b:", "c": "c:a:", "d": "d:c:a:+b:", "e": "e:"}


def _fails_on(name):
    if name == "bad":
        raise ValueError("the task named bad")
    return name


def test_a_failing_task_run_as_ready_raises_on_a_cluster():
    distributed = pytest.importorskip("distributed")
    from subsim.parallel import run_as_ready

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        with pytest.raises(ValueError, match="the task named bad"):
            run_as_ready(client, _fails_on, ["ok", "bad", "later"], {"later": ["bad"]}, lambda n: (n,),
                         lambda n, r: None)
