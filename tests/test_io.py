"""Saved artefacts carry one header, a type and a format version, checked on load."""

import dataclasses
import json

import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem, abstract, synthesize, to_dfa
from subsim.abstraction.grid import Grid
from subsim.controller.refined import RefinedController
from subsim.coupling import Relation
from subsim.coupling.relate import relation_for
from subsim.errors import ModelError
from subsim.io import FORMAT_VERSION, SHUFFLE_BYTES, check_header, header, read_npz, write_npz
from subsim.synthesis.design import abstract_inputs
from subsim.synthesis.value_iteration import SynthesisResult


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    system = LinearSystem(0.8 * np.eye(2), np.eye(2), GaussianMixture([1.0], [[0.0, 0.0]], 0.04 * np.eye(2)),
                          Box([-2, -2], [2, 2]), Box([-1, -1], [1, 1]), regions={"goal": Box([1, -0.5], [2, 0.5])})
    inputs = abstract_inputs(system, (3, 3))
    relation, _ = relation_for(system, Grid(system.state_space, (20, 20)), inputs, 1, 0.4)
    result = synthesize(abstract(system, (20, 20), inputs), to_dfa("F goal", system.atoms), relation, horizon=3,
                        progress=False)
    out = tmp_path_factory.mktemp("saved")
    relation.save(out / "rel")
    result.save(out / "syn")
    RefinedController.from_result(result).save(out / "ctl")
    result.save(out / "syn_by_reference", arrays_in=out / "ctl")
    return out


def test_each_artefact_round_trips_with_its_header(saved):
    assert json.loads((saved / "syn.json").read_text())["type"] == "subsim.SynthesisResult"
    assert json.loads((saved / "ctl.json").read_text())["version"] == FORMAT_VERSION
    assert Relation.load(saved / "rel").certified_for is not None
    assert SynthesisResult.load(saved / "syn").horizon == 3
    assert RefinedController.load(saved / "ctl").horizon == 3


def test_a_result_saved_with_its_controllers_arrays_loads_the_same(saved, tmp_path):
    assert not (saved / "syn_by_reference.npz").exists()
    own, shared = SynthesisResult.load(saved / "syn"), SynthesisResult.load(saved / "syn_by_reference")
    for name in ("inputs", "D", "value", "policy", "output_matrix"):
        assert np.array_equal(np.asarray(getattr(own, name)), np.asarray(getattr(shared, name))), name
    assert np.array_equal(own.K, shared.K) and shared.horizon == own.horizon
    x0 = np.array([[0.5, 0.0], [1.2, 0.1]])
    assert np.array_equal(own.lower_bound(x0), shared.lower_bound(x0))
    # another controller file in its place is refused, as is a missing one
    meta = json.loads((saved / "syn_by_reference.json").read_text())
    (tmp_path / "syn.json").write_text(json.dumps(meta))
    with pytest.raises(ModelError, match="missing"):
        SynthesisResult.load(tmp_path / "syn")
    (tmp_path / "ctl.npz").write_bytes((saved / "ctl.npz").read_bytes() + b"\0")
    with pytest.raises(ModelError, match="bytes differ"):
        SynthesisResult.load(tmp_path / "syn")


def test_a_result_is_not_saved_with_another_results_arrays(saved, tmp_path):
    other = SynthesisResult.load(saved / "syn")
    shorter = dataclasses.replace(other, value=np.asarray(other.value)[:2], policy=np.asarray(other.policy)[:2],
                                  horizon=1)
    with pytest.raises(ModelError) as err:
        shorter.save(tmp_path / "r", arrays_in=saved / "ctl")
    assert err.value.argument == "arrays_in" and not (tmp_path / "r.json").exists()


def test_large_float_arrays_are_stored_shuffled_and_read_back_exactly(tmp_path):
    rng = np.random.default_rng(0)
    big = rng.random((3, SHUFFLE_BYTES // 8)).astype(np.float32)
    arrays = {"big": big, "wide": rng.random(SHUFFLE_BYTES // 4), "ints": np.arange(7), "scalar": np.float64(2.5),
              "text": np.array("x")}
    write_npz(tmp_path / "a.npz", **arrays)
    with np.load(tmp_path / "a.npz") as raw:
        assert "big" not in raw.files and "ints" in raw.files
    back = read_npz(tmp_path / "a.npz")
    assert set(back) == set(arrays)
    for k, v in arrays.items():
        assert back[k].dtype == np.asarray(v).dtype and back[k].shape == np.shape(v) and np.array_equal(back[k], v)


@pytest.mark.parametrize("change, match", [
    ({"version": FORMAT_VERSION + 1}, "format version"),
    ({"type": "subsim.RefinedController"}, "not a 'subsim.SynthesisResult'"),
    ({"type": None}, "no subsim format header"),
])
def test_a_file_of_another_type_or_version_is_refused(saved, tmp_path, change, match):
    meta = json.loads((saved / "syn.json").read_text())
    meta.update(change)
    if meta["type"] is None:
        del meta["type"]
    (tmp_path / "syn.json").write_text(json.dumps(meta))
    (tmp_path / "syn.npz").write_bytes((saved / "syn.npz").read_bytes())
    with pytest.raises(ModelError, match=match):
        SynthesisResult.load(tmp_path / "syn")


def test_a_relation_without_header_is_refused(saved, tmp_path):
    with np.load(saved / "rel.npz") as f:
        arrays = {k: f[k] for k in f.files if k != "format"}
    np.savez(tmp_path / "old.npz", **arrays)
    with pytest.raises(ModelError, match="no subsim format header"):
        Relation.load(tmp_path / "old.npz")


def test_the_header_is_one_shape():
    assert header("DFA") == {"type": "subsim.DFA", "version": FORMAT_VERSION}
    check_header(header("DFA"), "DFA", "here")
