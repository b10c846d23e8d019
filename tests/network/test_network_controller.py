"""The controller of a network: the subsystems' controllers together, saved and loaded as one."""

import json

import numpy as np
import pytest

from subsim.cases import CASES
from subsim.errors import ModelError
from subsim.network import NetworkController, monte_carlo_network, simulate_network
from subsim.problem import solve


@pytest.fixture(scope="module")
def solved():
    return solve(CASES["cyclic-pair"], mc_runs=0, progress=False)


def test_a_solved_network_has_a_typed_controller_that_runs_on_it(solved):
    ctl = solved.controller()
    assert isinstance(ctl, NetworkController) and list(ctl) == ["a", "b"] and len(ctl) == 2
    assert ctl.horizon == CASES["cyclic-pair"].horizon and ctl.cyclic
    net = solved.runs["known"].network
    x0 = {"a": [0.0], "b": [0.0]}
    direct = monte_carlo_network(net, ctl, x0, runs=300, horizon=ctl.horizon, rng=1)
    assert ctl.monte_carlo(net, x0, runs=300, rng=1).to_dict() == direct.to_dict()
    assert solved.lower_bound(x0) <= direct.ci95[1]
    with pytest.raises(ModelError, match="no controller for subsystem 'c'"):
        ctl["c"]


def test_a_saved_network_controller_loads_back_and_acts_identically(solved, tmp_path):
    ctl = solved.controller()
    ctl.save(tmp_path / "ctl")
    back = NetworkController.load(tmp_path / "ctl")
    assert list(back) == list(ctl) and back.horizon == ctl.horizon and back.cyclic == ctl.cyclic
    net = solved.runs["known"].network
    a = simulate_network(net, ctl, {"a": [-0.5], "b": [0.5]}, ctl.horizon, runs=50, rng=3)
    b = simulate_network(net, back, {"a": [-0.5], "b": [0.5]}, ctl.horizon, runs=50, rng=3)
    for name in ("a", "b"):
        assert np.array_equal(a.states[name], b.states[name])
    # a changed file, a missing one and a folder without the index are refused
    (tmp_path / "ctl" / "b.json").write_text((tmp_path / "ctl" / "b.json").read_text() + " ")
    with pytest.raises(ModelError, match="bytes differ"):
        NetworkController.load(tmp_path / "ctl")
    (tmp_path / "ctl" / "b.npz").unlink()
    with pytest.raises(ModelError, match="missing"):
        NetworkController.load(tmp_path / "ctl")
    with pytest.raises(ModelError, match="not a saved network controller"):
        NetworkController.load(tmp_path)
    meta = json.loads((tmp_path / "ctl" / "network_controller.json").read_text())
    assert meta["type"] == "subsim.NetworkController"


def test_a_network_controller_refuses_another_network_and_what_is_not_a_controller(solved):
    ctl = solved.controller()
    from subsim.problem import load_problem
    from pathlib import Path

    chain = load_problem(Path(__file__).resolve().parents[1] / "problem" / "files" / "tank-chain.toml")
    with pytest.raises(ModelError, match="subsystems \\['a', 'b'\\]"):
        ctl.check_network(chain.networks["known"])
    with pytest.raises(ModelError, match="not RefinedControllers"):
        NetworkController({"a": object()}, horizon=3, cyclic=False)
    with pytest.raises(ModelError, match="map each subsystem"):
        NetworkController({}, horizon=3, cyclic=False)
    with pytest.raises(ModelError, match="may not be named 'network_controller'"):
        NetworkController({"network_controller": ctl["a"]}, horizon=3, cyclic=False)
