"""Thread counts of the parallel kernels: from the work, the cores and a user setting; results that do not depend on them."""

import numpy as np
import pytest

from subsim import threads
from subsim.abstraction import Grid, abstract
from subsim.cases import CASES
from subsim.coupling import relation_for
from subsim.errors import ModelError
from subsim.spec import to_dfa
from subsim.synthesis import synthesize
from subsim.synthesis.design import abstract_inputs


@pytest.fixture
def auto():
    yield
    threads.set_threads("auto")


def test_small_work_runs_on_one_thread_and_a_setting_wins(auto, monkeypatch):
    import numba

    assert threads.threads_for(threads.MIN_WORK_PER_THREAD) == 1
    monkeypatch.setattr(threads, "_free_cores", lambda: 1)
    assert threads.threads_for(100 * threads.MIN_WORK_PER_THREAD) == 1  # the other processes hold the cores
    monkeypatch.setattr(threads, "_free_cores", lambda: 64)
    monkeypatch.setattr(threads, "available_cores", lambda: 64)
    pool = numba.config.NUMBA_NUM_THREADS
    assert threads.threads_for(100 * threads.MIN_WORK_PER_THREAD) == min(pool, 100)
    threads.set_threads(1)
    assert threads.threads_for(10**9) == 1 and threads.processes_for(10**9) == 1
    threads.set_threads(10**6)
    assert threads.threads_for(1) == pool and threads.get_threads() == 10**6
    for bad in (0, -2, 1.5, "many", True, float("inf")):
        with pytest.raises(ModelError) as err:
            threads.set_threads(bad)
        assert err.value.argument == "threads"


def test_the_free_cores_come_from_the_runnable_tasks(monkeypatch, tmp_path):
    import builtins

    real_open = builtins.open

    def fake(path, *a, **k):
        if path == "/proc/loadavg":
            return real_open(tmp_path / "loadavg", *a, **k)
        return real_open(path, *a, **k)

    monkeypatch.setattr(builtins, "open", fake)
    monkeypatch.setattr(threads, "available_cores", lambda: 4)
    monkeypatch.setattr(threads.os, "cpu_count", lambda: 4)
    for running, free in ((1, 4), (2, 3), (9, 1)):
        (tmp_path / "loadavg").write_text(f"1.0 1.0 1.0 {running}/300 12345\n")
        threads._free["at"] = -float("inf")
        assert threads._free_cores() == free
    # pinned to 4 of a host's 64 cores, 40 tasks running elsewhere leave our 4 free
    monkeypatch.setattr(threads.os, "cpu_count", lambda: 64)
    (tmp_path / "loadavg").write_text("30.0 30.0 30.0 41/900 12345\n")
    threads._free["at"] = -float("inf")
    assert threads._free_cores() == 4
    threads._free["at"] = -float("inf")


def test_a_synthesis_is_the_same_on_one_thread_and_on_two(auto):
    case = CASES["package-delivery-lti"]
    s = case.system
    inputs = abstract_inputs(s, case.input_levels, None)
    rel, _ = relation_for(s, Grid(s.state_space, (80, 80)), inputs, 1, 0.3)
    dfa = to_dfa(case.spec, s.atoms)
    results = []
    for n in (1, 2):
        threads.set_threads(n)
        ab = abstract(s, (80, 80), inputs, horizon=12, n_dfa_states=dfa.n_states)
        results.append(synthesize(ab, dfa, rel, horizon=12, progress=False))
    a, b = results
    assert np.array_equal(np.asarray(a.value), np.asarray(b.value))
    assert np.array_equal(np.asarray(a.policy), np.asarray(b.policy))


def test_an_override_holds_for_its_thread_only(auto):
    import threading

    seen = {}
    with threads.override_threads(1):
        assert threads.get_threads() == 1 and threads.threads_for(10**9) == 1
        t = threading.Thread(target=lambda: seen.update(other=threads.get_threads()))
        t.start()
        t.join()
    assert seen["other"] == "auto" and threads.get_threads() == "auto"


def test_a_cluster_task_runs_on_one_thread_without_changing_the_setting(auto):
    from subsim.parallel import _on_worker

    assert _on_worker(threads.get_threads) == 1
    assert threads.get_threads() == "auto"
