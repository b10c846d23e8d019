"""Networks: validation of wiring and bounds, the wiring graph, composition of guarantees."""

import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem
from subsim.errors import ModelError, SpecificationError
from subsim.models.parameters import ParameterBox
from subsim.models.uncertain import UncertainSystem
from subsim.network import (
    Network,
    Subsystem,
    Wire,
    compose_delta,
    compose_epsilon,
    global_lower_bound,
)

TAU = 0.5
SPEC = "init & X(safe U targ)"


def leader_model(v_space=(0.95, 1.05)):
    """The platoon's leading car at its nominal parameters (docs/method.md §10)."""
    return LinearSystem(
        [[1, TAU], [0, 0.9]], [[0], [TAU / 4]],
        GaussianMixture.from_gains([0.3, 0.7], [[0.1, 0], [0, 0]], np.diag([0.05, 0.025])),
        Box([0, v_space[0]], [5, v_space[1]]), Box([0.3], [1]),
        regions={"init": Box([1.2, 0.95], [2.2, 1.05]), "targ": Box([4, 0.95], [5, 1.05]),
                 "safe": Box([1.2, 0.95], [5, 1.05])},
    )


def follower_model(v1_space=(0.95, 1.05)):
    """The following car; input 1 is the leader's velocity v¹."""
    return LinearSystem(
        [[1, 1.8 * TAU, 0], [0, 0.9, 0], [0, -TAU, 1]], [[0, 0], [TAU / 3.9, 0], [0, TAU]],
        GaussianMixture.from_gains([0.3, 0.7], [[0, 0, 0.01], [0, 0, -0.01]],
                                   np.diag([0.075, 0.025, 0.05])),
        Box([0, 0.9, 0.2], [5, 1.1, 2.2]), Box([0.5, v1_space[0]], [1.5, v1_space[1]]),
        regions={"init": Box([0, 0.9, 0.2], [1, 1.1, 2.2]), "targ": Box([2.8, 0.9, 0.2], [3.8, 1.1, 2.2]),
                 "safe": Box([1, 0.9, 0.2], [3.8, 1.1, 2.2])},
    )


def platoon(**override):
    """Arguments of the platoon network, with some replaced."""
    args = {
        "subsystems": [Subsystem("leader", leader_model(), SPEC),
                       Subsystem("follower", follower_model(), SPEC, internal=[1])],
        "wires": [Wire("leader", 1, "follower", 1)],
        "bounds": {("leader", 1): (0.95, 1.05)},
    }
    args.update(override)
    return args


def node(name, n_internal=0):
    """A scalar subsystem with one external input and ``n_internal`` internal ones."""
    m = 1 + n_internal
    model = LinearSystem([[0.5]], np.full((1, m), 0.1), GaussianMixture([1.0], [[0.0]], [[0.01]]),
                         Box([-1], [1]), Box(-np.ones(m), np.ones(m)))
    return Subsystem(name, model, "true", internal=range(1, m))


def chain(names, order=None):
    """Cascade names[0] -> names[1] -> ..., the subsystems listed in ``order``."""
    subs = {n: node(n, n_internal=int(i > 0)) for i, n in enumerate(names)}
    wires = [Wire(a, 0, b, 1) for a, b in zip(names, names[1:])]
    bounds = {(a, 0): (-1, 1) for a in names[:-1]}
    return Network([subs[n] for n in (order or names)], wires, bounds)


# -- Wire and Subsystem -------------------------------------------------------------------------


def test_wire_checks_its_fields():
    with pytest.raises(ModelError, match="Wire.output must be an integer index"):
        Wire("a", 1.0, "b", 0)
    with pytest.raises(ModelError, match="Wire.target must be a subsystem name"):
        Wire("a", 0, 3, 0)
    assert str(Wire("leader", 1, "follower", 1)) == "leader.y[1] -> follower.u[1]"


def test_subsystem_splits_inputs():
    sub = Subsystem("follower", follower_model(), SPEC, internal=[1])
    assert sub.internal == (1,) and sub.external == (0,)
    assert sub.nominal is sub.model
    assert "follower" in repr(sub) and "internal=(1,)" in repr(sub)


def test_subsystem_nominal_of_uncertain_model():
    model = UncertainSystem(
        lambda x, u, th: 0.8 * x + u[:, :1] + th["b"] * u[:, 1:], GaussianMixture([1.0], [[0.0]], [[0.01]]),
        Box([-5], [5]), Box([-1, -5], [1, 5]), ParameterBox({"b": (0.4, 0.6)}, {"b": 0.5}),
    )
    sub = Subsystem("f", model, "true", internal=[1])
    assert sub.nominal is model.nominal
    assert sub.nominal.mean([[1.0]], [[0.0, 1.0]]).item() == pytest.approx(1.3)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"name": "2nd"}, ModelError, "identifiers"),
        ({"model": "car"}, ModelError, "must be a System or an UncertainSystem"),
        ({"internal": [2]}, ModelError, "internal input 2 of 'follower' is not an input index"),
        ({"internal": [1, 1]}, ModelError, "repeat an index"),
        ({"internal": [True]}, ModelError, "not an input index"),
        ({"spec": "F goal"}, SpecificationError, "goal"),
        ({"spec": None}, ModelError, "scLTL formula string"),
    ],
)
def test_subsystem_invalid(kwargs, exc, match):
    args = {"name": "follower", "model": follower_model(), "spec": SPEC, "internal": [1], **kwargs}
    name, model, spec = args.pop("name"), args.pop("model"), args.pop("spec")
    with pytest.raises(exc, match=match):
        Subsystem(name, model, spec, **args)


# -- Network validation -------------------------------------------------------------------------


def test_platoon_network():
    net = Network(**platoon())
    assert list(net.subsystems) == ["leader", "follower"]
    assert net.wires == (Wire("leader", 1, "follower", 1),)
    assert net.bounds == {("leader", 1): (0.95, 1.05)}
    assert net.internal_bounds("follower") == [(1, 0.95, 1.05)]
    assert net.internal_bounds("leader") == []
    assert not net.is_cyclic and net.order() == ["leader", "follower"]
    assert repr(net) == "Network(2 subsystems ['leader', 'follower'], 1 wire, cascaded)"


def test_network_is_immutable_through_its_attributes():
    net = Network(**platoon())
    net.subsystems.clear()
    net.bounds.clear()
    assert len(net.subsystems) == 2 and len(net.bounds) == 1


def _follower(**kw):
    return Subsystem("follower", follower_model(**kw), SPEC, internal=[1])


def _leader(**kw):
    return Subsystem("leader", leader_model(**kw), SPEC)


INVALID_NETWORKS = [
    # (override, argument, message)
    ({"wires": []}, "wires", r"unwired internal input 1 of 'follower'"),
    ({"wires": [Wire("leader", 1, "follower", 0)]}, "wires",
     r"input 0 of 'follower' is an external input; its internal inputs are \[1\]"),
    ({"wires": [Wire("leader", 2, "follower", 1)]}, "wires",
     r"a wire between mismatched dimensions: 'leader' has 2 output\(s\), the wire uses output 2"),
    ({"wires": [Wire("leader", -1, "follower", 1)]}, "wires", r"mismatched dimensions: 'leader'"),
    ({"wires": [Wire("leader", 1, "follower", 4)]}, "wires",
     r"a wire between mismatched dimensions: 'follower' has 2 input\(s\), the wire uses input 4"),
    ({"wires": [Wire("leader", 1, "follower", 1), Wire("leader", 0, "follower", 1)]}, "wires",
     r"internal input 1 of 'follower' is wired twice"),
    ({"wires": [Wire("follower", 1, "follower", 1)]}, "wires", r"self-wire"),
    ({"wires": [Wire("ghost", 0, "follower", 1)]}, "wires", r"unknown subsystem 'ghost'"),
    ({"wires": [Wire("leader", 1, "folower", 1)]}, "wires", r"unknown subsystem 'folower'"),
    ({"wires": [(("leader", 1), ("follower", 1))]}, "wires", r"Wire objects"),
    ({"bounds": {}}, "bounds", r"no bound C on output 1 of 'leader'"),
    ({"bounds": {("leader", 1): (0.95, 1.05), ("leader", 0): (0, 5)}}, "bounds",
     r"bound on \('leader', 0\), which no wire carries"),
    ({"bounds": {("leader", 1): (1.05, 0.95)}}, "bounds", r"lo < hi"),
    ({"bounds": {("leader", 1): 1.0}}, "bounds", r"must be a pair"),
    ({"bounds": [(0.95, 1.05)]}, "bounds", r"bounds must map"),
    ({"subsystems": [_leader(v_space=(0.9, 1.1)), _follower()]}, "bounds",
     r"bound C = \[0.95, 1.05\] on output 1 of 'leader' is not enforced: "
     r"its state space allows \[0.9, 1.1\]"),
    ({"subsystems": [_leader(), _follower(v1_space=(0.97, 1.05))]}, "bounds",
     r"the input space of 'follower' allows \[0.97, 1.05\] on internal input 1, "
     r"which does not contain C = \[0.95, 1.05\]"),
    ({"subsystems": [_leader(), _leader(), _follower()]}, "subsystems", r"duplicate subsystem name 'leader'"),
    ({"subsystems": []}, "subsystems", r"at least one subsystem"),
    ({"subsystems": [leader_model(), _follower()]}, "subsystems", r"Subsystem objects"),
]


@pytest.mark.parametrize("override, argument, match", INVALID_NETWORKS)
def test_network_invalid(override, argument, match):
    with pytest.raises(ModelError, match=match) as info:
        Network(**platoon(**override))
    assert info.value.argument == argument


def test_bound_checked_through_the_output_row():
    # The follower's output row 0.5 s + 0.5 d over its state space spans [0.1, 3.6].
    foll = follower_model()
    mixed = LinearSystem(foll.A, foll.B, foll.noise, foll.state_space, foll.input_space,
                         output_matrix=[[0.5, 0, 0.5]])
    sink_model = LinearSystem([[0.5]], [[0.1, 0.1]], GaussianMixture([1.0], [[0.0]], [[0.01]]),
                              Box([-1], [1]), Box([-1, 0], [1, 4]))
    sink = Subsystem("sink", sink_model, "true", internal=[1])
    src = Subsystem("src", mixed, "true", internal=[1])
    lead = Subsystem("leader", leader_model(), SPEC)
    wires = [Wire("leader", 1, "src", 1), Wire("src", 0, "sink", 1)]
    ok = {("leader", 1): (0.95, 1.05), ("src", 0): (0.1, 3.6)}
    Network([lead, src, sink], wires, ok)
    with pytest.raises(ModelError, match=r"state space allows \[0.1, 3.6\]"):
        Network([lead, src, sink], wires, {**ok, ("src", 0): (0.2, 3.6)})


# -- graph ----------------------------------------------------------------------------------------


def test_cascade_of_two():
    net = chain(["a", "b"], order=["b", "a"])
    assert not net.is_cyclic
    assert net.order() == ["a", "b"]
    assert net.predecessors("b") == ["a"] and net.successors("a") == ["b"]
    assert net.predecessors("a") == [] and net.successors("b") == []


def test_chain_of_four_in_any_order():
    net = chain(["a", "b", "c", "d"], order=["d", "b", "a", "c"])
    assert not net.is_cyclic
    assert net.order() == ["a", "b", "c", "d"]
    assert list(net.subsystems) == ["d", "b", "a", "c"]
    assert net.predecessors("c") == ["b"] and net.successors("c") == ["d"]
    assert repr(net) == "Network(4 subsystems ['d', 'b', 'a', 'c'], 3 wires, cascaded)"


def test_diamond_is_acyclic_and_ordered():
    subs = [node("d", 2), node("c", 1), node("b", 1), node("a")]
    wires = [Wire("a", 0, "b", 1), Wire("a", 0, "c", 1), Wire("b", 0, "d", 1), Wire("c", 0, "d", 2)]
    bounds = {(n, 0): (-1, 1) for n in "abc"}
    net = Network(subs, wires, bounds)
    assert not net.is_cyclic
    assert net.order() == ["a", "c", "b", "d"]  # ties broken by the given order
    assert net.predecessors("d") == ["c", "b"] and net.successors("a") == ["c", "b"]
    assert net.internal_bounds("d") == [(1, -1.0, 1.0), (2, -1.0, 1.0)]


def test_two_cycle_is_cyclic():
    subs = [node("a", 1), node("b", 1)]
    wires = [Wire("a", 0, "b", 1), Wire("b", 0, "a", 1)]
    net = Network(subs, wires, {("a", 0): (-1, 1), ("b", 0): (-1, 1)})
    assert net.is_cyclic
    assert net.order() == ["a", "b"]
    assert net.predecessors("a") == ["b"] and net.successors("a") == ["b"]
    assert "cyclic" in repr(net)


def test_cycle_behind_a_tail_is_found():
    # src -> a -> b -> c -> a: the cycle is not reachable back to the first node.
    subs = [node("src"), node("a", 2), node("b", 1), node("c", 1)]
    wires = [Wire("src", 0, "a", 1), Wire("c", 0, "a", 2), Wire("a", 0, "b", 1), Wire("b", 0, "c", 1)]
    net = Network(subs, wires, {(n, 0): (-1, 1) for n in ["src", "a", "b", "c"]})
    assert net.is_cyclic
    assert net.order() == ["src", "a", "b", "c"]


def test_unknown_name_in_queries():
    net = chain(["a", "b"])
    for query in (net.predecessors, net.successors, net.internal_bounds):
        with pytest.raises(ModelError, match="unknown subsystem 'z'"):
            query("z")


# -- composition of guarantees ------------------------------------------------------------------


def test_compose_epsilon():
    assert compose_epsilon([0.006, 0.030]) == pytest.approx(0.036)
    assert compose_epsilon([0.1]) == 0.1
    assert compose_epsilon([]) == 0.0
    with pytest.raises(ModelError, match=r"epsilons\[1\] must be a non-negative"):
        compose_epsilon([0.1, -0.01])
    with pytest.raises(ModelError, match="non-negative finite"):
        compose_epsilon([np.inf])


def test_compose_delta():
    # The platoon's δ₂ values (docs/method.md §10).
    assert compose_delta([0.002, 0.007]) == pytest.approx(1 - 0.998 * 0.993, rel=1e-12)
    assert compose_delta([0.1, 0.2, 0.5]) == pytest.approx(1 - 0.9 * 0.8 * 0.5)
    assert compose_delta([0.3]) == pytest.approx(0.3)
    assert compose_delta([]) == 0.0
    assert compose_delta([1.0, 0.5]) == 1.0
    assert compose_delta([1e-17, 1e-17]) == pytest.approx(2e-17, rel=1e-6)  # digits kept
    for bad in ([0.1, 1.5], [-0.1]):
        with pytest.raises(ModelError, match=r"deltas\[\d\] must lie in \[0, 1\]"):
            compose_delta(bad)


def test_global_lower_bound_cascaded_is_the_product():
    leader = np.array([0.9, 0.7, 0.0])[:, None]
    follower = np.array([1.0, 0.8, 0.5, 0.2])[None, :]
    bound = global_lower_bound([leader, follower], cyclic=False)
    assert bound.shape == (3, 4)
    np.testing.assert_allclose(bound, leader * follower)
    assert float(global_lower_bound([0.9, 0.8, 0.5], cyclic=False)) == pytest.approx(0.36)


def test_global_lower_bound_is_the_product_for_both_structures():
    assert float(global_lower_bound([0.9, 0.8], cyclic=True)) == pytest.approx(0.72)
    np.testing.assert_allclose(global_lower_bound([[0.95, 0.6], 0.9], cyclic=True), [0.855, 0.54])
    p = [np.linspace(0, 1, 5), 0.7]
    np.testing.assert_array_equal(global_lower_bound(p, cyclic=True), global_lower_bound(p, cyclic=False))


@pytest.mark.parametrize(
    "bounds, match",
    [
        ([], "at least one bound"),
        ([0.5, 1.2], r"local_bounds\[1\] must lie in \[0, 1\]"),
        ([np.nan], r"local_bounds\[0\]"),
        ([np.ones(3), np.ones(2)], "do not broadcast"),
    ],
)
def test_global_lower_bound_invalid(bounds, match):
    with pytest.raises(ModelError, match=match):
        global_lower_bound(bounds, cyclic=False)
