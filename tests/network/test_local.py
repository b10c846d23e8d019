"""Local synthesis with internal inputs, the global bound, and Monte Carlo of the network."""

import dataclasses

import numpy as np
import pytest

from subsim import Box, GaussianMixture, LinearSystem
from subsim.cases import get_case
from subsim.errors import ModelError
from subsim.network import Network, Subsystem, Wire, monte_carlo_network
from subsim.network.local import LocalDesign, internal_levels, local_synthesis, synthesize_network


def agent(goal, b_int=0.05):
    return LinearSystem([[0.8]], [[1.0, b_int]], GaussianMixture([1.0], [[0.0]], [[0.05**2]]),
                        Box([-1.0], [1.0]), Box([-0.4, -1.2], [0.4, 1.2]), regions={"goal": Box(*goal)})


def cyclic_pair():
    case = get_case("cyclic-pair")
    return case.networks[case.sets[0]]


def cascade():
    leader = LinearSystem([[0.8]], [[1.0]], GaussianMixture([1.0], [[0.0]], [[0.05**2]]),
                          Box([-1.0], [1.0]), Box([-0.4], [0.4]), regions={"goal": Box([0.4], [0.8])})
    return Network([Subsystem("leader", leader, "F goal"),
                    Subsystem("follower", agent(([-0.8], [-0.4]), b_int=0.1), "F goal", internal=[1])],
                   [Wire("leader", 0, "follower", 1)], {("leader", 0): (-1.0, 1.0)})


BASE_LOCAL = LocalDesign(grid=(200,), input_levels=(9,), epsilon=0.1, internal_levels=9, feedback=(0.05,))


def test_internal_levels_cover_the_interval():
    lv, h = internal_levels(-1.0, 1.0, 4)
    assert np.allclose(lv, [-0.75, -0.25, 0.25, 0.75]) and h == 0.25
    x = np.linspace(-1, 1, 1001)
    assert np.all(np.min(np.abs(x[:, None] - lv[None]), axis=1) <= h + 1e-15)


@pytest.mark.parametrize("build", [cascade, cyclic_pair])
def test_monte_carlo_of_the_network_is_never_below_the_global_bound(build):
    net = build()
    designs = {n: BASE_LOCAL for n in net.subsystems}
    nr = synthesize_network(net, designs, horizon=10)
    rng = np.random.default_rng(0)
    informative = 0
    for xa, xb in [(0.0, 0.0), (-0.5, 0.5), (0.6, -0.6), (0.9, 0.2)]:
        x0 = dict(zip(net.subsystems, ([xa], [xb])))
        bound = nr.lower_bound(x0)
        mc = monte_carlo_network(net, nr.controllers, x0, runs=1500, horizon=10, rng=rng)
        assert bound <= mc.ci95[1], (x0, bound, mc)
        informative += bound > 0.5
    assert informative >= 2
    assert nr.epsilon == pytest.approx(sum(r.relation.epsilon for r in nr.locals.values()))
    assert 0 <= nr.delta <= 1


def test_hold_and_adversary_only_lower_the_bound():
    net = cascade()
    with_hold = local_synthesis(net, "leader", BASE_LOCAL, horizon=10)
    assert with_hold.hold
    alone = Network([Subsystem("leader", net.subsystems["leader"].model, "F goal")], [], {})
    free = local_synthesis(alone, "leader", BASE_LOCAL, horizon=10)
    xs = np.linspace(-0.9, 0.9, 19)[:, None]
    assert np.all(with_hold.lower_bound(xs) <= free.lower_bound(xs) + 1e-12)
    assert np.any(with_hold.lower_bound(xs) < free.lower_bound(xs) - 1e-7)
    # a wider range of internal inputs (the bound widened by the source's epsilon) only lowers the bound
    wide = local_synthesis(net, "follower", BASE_LOCAL, horizon=10, source_epsilon={"leader": 0.15})
    narrow = local_synthesis(net, "follower", BASE_LOCAL, horizon=10, source_epsilon={"leader": 0.0})
    assert np.all(wide.lower_bound(xs) <= narrow.lower_bound(xs) + 1e-3)
    assert wide.report.residual[0] > narrow.report.residual[0]


def test_widened_bound_must_fit_the_input_space():
    net = cascade()
    with pytest.raises(ModelError, match="outside the input space"):
        local_synthesis(net, "follower", BASE_LOCAL, horizon=5, source_epsilon={"leader": 0.5})


def test_cyclic_pair_case_runs(tmp_path):
    from subsim.problem import run

    s = run(get_case("cyclic-pair"), tmp_path, mc_runs=300, progress=False)
    assert s["cyclic"] and s["points"]
    for p in s["points"]:
        assert p["lower_bound"] <= p["mc"]["ci95"][1]
        assert set(p["local_bounds"]) == {"a", "b"}
        assert p["lower_bound"] == pytest.approx(np.prod(list(p["local_bounds"].values())))
    assert (tmp_path / "bounds_known.png").stat().st_size > 0


def test_uncertain_cascade_is_checked_at_corners_and_interior_points():
    from subsim import ParameterBox, SymbolicDynamics, UncertainSystem
    from subsim.models.uncertain import ParametricMixture
    from subsim.problem.reporter_network import validation_thetas

    def uncertain_agent(name, goal, internal):
        inputs = ["u", "v"] if internal else ["u"]
        expr = "0.8*x + g*u" + (" + 0.1*v" if internal else "")
        dyn = SymbolicDynamics([expr], ["x"], inputs, ["g"])
        box = ParameterBox({"g": (0.99, 1.01), "m": (-0.002, 0.002)}, {"g": 1.0, "m": 0.0})
        space = Box([-0.4, -1.2], [0.4, 1.2]) if internal else Box([-0.4], [0.4])
        return UncertainSystem(dyn, ParametricMixture([1.0], [["m"]], [[0.05**2]]), Box([-1.0], [1.0]),
                               space, box, regions={"goal": Box(*goal)}, name=name)

    net = Network([Subsystem("leader", uncertain_agent("leader", ([0.4], [0.8]), False), "F goal"),
                   Subsystem("follower", uncertain_agent("follower", ([-0.8], [-0.4]), True), "F goal",
                             internal=[1])],
                  [Wire("leader", 0, "follower", 1)], {("leader", 0): (-1.0, 1.0)})
    nr = synthesize_network(net, {n: BASE_LOCAL for n in net.subsystems}, horizon=10)
    rng = np.random.default_rng(1)
    thetas = validation_thetas(net, rng, n_vertices=4, n_interior=2)
    assert len(thetas) == 6 and thetas[0]["leader"]["g"] == 0.99 and thetas[1]["follower"]["g"] == 1.01
    x0 = {"leader": [0.0], "follower": [0.2]}
    bound = nr.lower_bound(x0)
    assert bound > 0.3
    for th in thetas:
        mc = monte_carlo_network(net, nr.controllers, x0, runs=600, horizon=10, theta=th, rng=rng)
        assert bound <= mc.ci95[1], th
    assert all(r.report.delta1[1] > 0 for r in nr.locals.values())


@pytest.mark.slow
def test_reduced_platoon_with_both_constructions_is_sound(tmp_path):
    import dataclasses

    from subsim.problem import run

    platoon = get_case("car-platoon")
    designs = {"leader": dataclasses.replace(platoon.designs["leader"], grid=(1000, 20)),
               "follower": dataclasses.replace(platoon.designs["follower"], grid=(100, 20, 60),
                                               internal_levels=3, epsilon=0.15)}
    case = dataclasses.replace(platoon, designs=designs, x0=platoon.x0[:1], mc_runs=400)
    s = run(case, tmp_path / "p", vertex_runs=150, progress=False)
    assert {p["coupling"] for p in s["points"]} == {"joint", "transitive"}
    by = {(p["set"], p["coupling"]): p for p in s["points"]}
    for p in s["points"]:
        assert p["lower_bound"] <= p["mc"]["ci95"][1]
        for v in p["mc_vertices"]:
            assert p["lower_bound"] <= v["ci95"][1], (p["set"], p["coupling"], v["theta"])
    for name in ("Theta", "Theta_tight"):
        assert by[(name, "joint")]["lower_bound"] >= by[(name, "transitive")]["lower_bound"]
    assert by[("Theta_tight", "joint")]["lower_bound"] > 0.1
    growing = s["sets"]["Theta_tight"]["subsystems"]["follower"]
    assert growing["coupling"] == "growing" and growing["delta_max"] == 0.0
    assert s["sets"]["Theta_tight/transitive"]["subsystems"]["follower"]["delta_max"] > 0.1


def test_dask_cluster_gives_the_serial_results():
    distributed = pytest.importorskip("distributed")
    net = cascade()
    # the leader's growing relation makes the follower wait for its precision
    designs = {n: BASE_LOCAL for n in net.subsystems}
    designs[net.order()[0]] = dataclasses.replace(BASE_LOCAL, relation="growing")
    serial = synthesize_network(net, designs, horizon=6)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        parallel = synthesize_network(net, designs, horizon=6, client=client)
    for n in net.subsystems:
        np.testing.assert_array_equal(serial.locals[n].result.value, parallel.locals[n].result.value)
        np.testing.assert_array_equal(serial.locals[n].result.policy, parallel.locals[n].result.policy)
    assert serial.locals[net.order()[1]].relation.epsilon == parallel.locals[net.order()[1]].relation.epsilon


def test_cluster_errors_name_the_fix(monkeypatch):
    import builtins

    from subsim.errors import SubsimError
    from subsim.parallel import as_client

    real_import = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name.startswith("distributed"):
            raise ImportError("no dask here")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(SubsimError, match="subsim\\[distributed\\]"):
        as_client("tcp://127.0.0.1:1")


def test_unreachable_scheduler_is_a_clear_error(monkeypatch):
    pytest.importorskip("distributed")
    from subsim.errors import SubsimError
    from subsim.parallel import as_client

    monkeypatch.setattr("subsim.parallel.CONNECT_TIMEOUT_S", 1)
    with pytest.raises(SubsimError, match="no Dask scheduler answers"):
        as_client("tcp://127.0.0.1:1")


def test_the_checked_epsilon_floor_is_where_the_local_coupling_becomes_feasible():
    import dataclasses
    import re

    from subsim.errors import SubsimError
    from subsim.problem.check import check_network

    case = get_case("cyclic-pair")
    report = check_network(case)
    floor = float(re.search(r"feasible epsilon: > ([0-9.e-]+)", report).group(1))
    net = case.networks[case.sets[0]]
    # the floor is for the predecessor's ε of the file (it widens the internal bound)
    source = {"b": case.designs["b"].epsilon}
    with pytest.raises(SubsimError, match="epsilon"):
        local_synthesis(net, "a", dataclasses.replace(case.designs["a"], epsilon=floor * 0.97), horizon=3,
                        source_epsilon=source)
    r = local_synthesis(net, "a", dataclasses.replace(case.designs["a"], epsilon=floor * 1.05), horizon=3,
                        source_epsilon=source)
    assert r.relation.epsilon == pytest.approx(floor * 1.05)


@pytest.mark.parametrize("relation", ["stationary", "growing"])
def test_repeated_controller_levels_keep_their_adversarial_structure(relation):
    # a feedback share that uses up the whole input range leaves one controller level, repeated:
    # the certification takes the adversarial count from the input set, not from the order of rows
    design = dataclasses.replace(BASE_LOCAL, grid=(60,), feedback=(0.4,), epsilon=0.3, relation=relation)
    result = local_synthesis(cascade(), "follower", design, horizon=5)
    assert result.relation.certified_for.adversarial == BASE_LOCAL.internal_levels


def test_feedback_auto_keeps_the_share_with_the_best_mean_local_bound():
    from subsim.network.local import LOCAL_SHARES, local_shares

    platoon = get_case("car-platoon")
    net = platoon.networks["Theta"]
    design = dataclasses.replace(platoon.designs["leader"], grid=(500, 20), feedback="auto")
    points = [p["leader"] for p in platoon.x0]
    found = local_synthesis(net, "leader", design, horizon=platoon.horizon, points=points)
    rows = found.feedback_search
    # the first fractions, then the two midpoints beside the best of them
    assert [r["fraction"] for r in rows[:len(LOCAL_SHARES)]] == list(LOCAL_SHARES) and len(rows) == 6
    chosen = [r for r in rows if r["chosen"]]
    assert len(chosen) == 1 and chosen[0]["mean_bound"] == max(r["mean_bound"] for r in rows if "mean_bound" in r)
    assert list(found.feedback) == chosen[0]["feedback"]
    assert local_shares(net, "leader", [chosen[0]["fraction"]])[0] == found.feedback
    # the kept result is exactly the synthesis at that share
    alone = local_synthesis(net, "leader", dataclasses.replace(design, feedback=found.feedback),
                            horizon=platoon.horizon)
    np.testing.assert_array_equal(found.lower_bound(np.array(points)), alone.lower_bound(np.array(points)))
    with pytest.raises(ModelError) as err:
        local_synthesis(net, "leader", design, horizon=platoon.horizon)
    assert err.value.argument == "points"
    with pytest.raises(ModelError, match="shares, 'none' or 'auto'"):
        local_synthesis(net, "leader", dataclasses.replace(design, feedback="best"), horizon=platoon.horizon,
                        points=points)
