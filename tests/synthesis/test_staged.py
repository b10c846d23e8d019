"""Per-stage arrays with constant rows, and rounding down to float32."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from subsim.errors import ModelError
from subsim.synthesis.staged import StagedArray, npz_fields, round_down


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, 50, elements=st.floats(0, 1, allow_subnormal=True)))
def test_round_down_is_below_and_within_one_ulp(v):
    r = round_down(v, np.float32)
    assert r.dtype == np.float32
    assert np.all(r.astype(np.float64) <= v)
    assert np.all(np.nextafter(r, np.float32(np.inf)).astype(np.float64) >= v)


def test_staged_array_rows_fill_and_round_trip(tmp_path):
    a = StagedArray(3, 4, 5, rows=[2, 0], fill=[0.0, 0.0, 0.0, 1.0], dtype=np.float32)
    assert a.shape == (3, 4, 5) and a.data.shape == (6, 5)
    a.set_row(1, 2, np.full(5, 0.1))
    stage = a[1]
    assert stage.dtype == np.float64 and stage.shape == (4, 5)
    assert np.all(stage[3] == 1.0) and np.all(stage[1] == 0.0)
    assert np.all(stage[2] <= 0.1) and np.all(stage[2] > 0.1 - 1e-8)
    full = np.asarray(a)
    assert full.shape == (3, 4, 5)
    np.testing.assert_array_equal(full[1], stage)
    np.testing.assert_array_equal(a[:, 2], full[:, 2])
    np.savez(tmp_path / "a.npz", **npz_fields("v", a))
    with np.load(tmp_path / "a.npz") as f:
        b = StagedArray.from_arrays(dict(f), "v")
    np.testing.assert_array_equal(np.asarray(b), full)
    with pytest.raises(ModelError, match="constant row"):
        a.set_row(0, 3, np.zeros(5))
    with pytest.raises(ModelError, match="fill"):
        StagedArray(3, 4, 5, rows=[0], fill=[0.0], dtype=np.float32)


def test_take_reads_the_entries_of_the_full_stage():
    rng = np.random.default_rng(4)
    a = StagedArray(3, 4, 6, rows=[1, 3], fill=[0.0, 0.0, 1.0, 0.0], dtype=np.float32)
    for k in range(3):
        for q in (1, 3):
            a.set_row(k, q, rng.uniform(size=6))
    states, cells = rng.integers(4, size=40), rng.integers(6, size=40)
    for k in range(3):
        got = a.take(k, states, cells)
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, a[k][states, cells])
    policy = StagedArray(2, 3, 5, rows=[0], fill=[0, 2, 1], dtype=np.int16)
    policy.set_row(1, 0, np.arange(5, dtype=np.int16))
    np.testing.assert_array_equal(policy.take(1, [0, 0, 1, 2], [4, 1, 3, 0]), [4, 1, 2, 1])


def test_rows_per_stage_store_only_those_and_read_back(tmp_path):
    rng = np.random.default_rng(7)
    a = StagedArray(3, 4, 5, rows=[[0], [1, 2], []], fill=[0.0, 0.0, 0.0, 1.0], dtype=np.float32)
    assert a.data.shape == (3, 5)
    assert a.stored(1).tolist() == [1, 2] and a.stored(2).tolist() == []
    a.set_row(0, 0, rng.uniform(size=5))
    a.set_row(1, 2, rng.uniform(size=5))
    full = np.asarray(a)
    assert np.all(full[2, :3] == 0.0) and np.all(full[:, 3] == 1.0)
    np.testing.assert_array_equal(full[1, 0], 0.0)  # not stored at stage 1: its constant
    np.testing.assert_array_equal(a.take(1, [2, 0, 3], [4, 4, 4]), [full[1, 2, 4], 0.0, 1.0])
    with pytest.raises(ModelError, match="stage 2"):
        a.row(2, 0)
    np.savez(tmp_path / "a.npz", **npz_fields("v", a))
    with np.load(tmp_path / "a.npz") as f:
        np.testing.assert_array_equal(np.asarray(StagedArray.from_arrays(dict(f), "v")), full)
    with pytest.raises(ModelError, match="one per stage"):
        StagedArray(3, 4, 5, rows=[[0], [1]], fill=[0.0] * 4, dtype=np.float32)


def test_files_with_the_same_rows_at_every_stage_still_load():
    data = np.arange(3 * 2 * 5, dtype=np.float32).reshape(3, 2, 5)
    old = {"v_data": data, "v_rows": np.array([0, 2]), "v_fill": np.array([0.0, 0.5, 0.0]),
           "v_shape": np.array([3, 3, 5])}
    a = StagedArray.from_arrays(old, "v")
    full = np.asarray(a)
    np.testing.assert_array_equal(full[:, 0], data[:, 0])
    np.testing.assert_array_equal(full[:, 2], data[:, 1])
    assert np.all(full[:, 1] == 0.5)


def test_hold_reads_no_accepting_value_of_1_where_the_accepting_state_is_not_live():
    from subsim import Box, GaussianMixture, LinearSystem, abstract, to_dfa
    from subsim.coupling.relation import Relation
    from subsim.synthesis import synthesize

    system = LinearSystem(0.9 * np.eye(2), 0.5 * np.eye(2), GaussianMixture([1.0], [[0, 0]], 0.05 * np.eye(2)),
                          Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]), regions={"a": Box([1, -0.5], [2, 0.5])})
    ab = abstract(system, (10, 9), 3)
    dfa = to_dfa("F[2,4] a", system.atoms)
    res = synthesize(ab, dfa, Relation(0.1, np.eye(2), 0.0), horizon=6, hold=True, progress=False,
                     allow_uncertified=True)
    live = dfa.live_states(6)
    for k in range(7):
        if dfa.accepting not in live[6 - k]:
            assert np.all(res.value[k][dfa.accepting] == 0.0)  # not the 1 of an accepting state without hold
    assert np.all(res.value[0][dfa.accepting] == 1.0)
