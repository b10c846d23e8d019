"""subsim check: the feasible ε, the memory estimate and the wording of the report, against independent computations."""

import dataclasses
from pathlib import Path
import re

import numpy as np
import pytest

from subsim.abstraction.grid import Grid, residual_halfwidths
from subsim.abstraction.memory import estimate_memory
from subsim.abstraction.sizing import RUN_BASE_MIB, monte_carlo_seconds
from subsim.cases import CASES
from subsim.coupling.levels import mean_levels, set_parameter_levels
from subsim.coupling.relate import floor
from subsim.errors import ModelError
from subsim.network.local import local_setup, local_shares
from subsim.problem.check import check_network, check_problem
from subsim.problem.plan import make_plan
from subsim.spec.dfa import to_dfa
from subsim.threads import processes_for
from subsim.synthesis.design import abstract_inputs, epsilon_floor


def line(report, start):
    found = [ln.strip() for ln in report.splitlines() if ln.strip().startswith(start)]
    assert len(found) == 1, report
    return found[0]


def reported_floor(text):
    return float(re.search(r"feasible epsilon: > ([0-9.e+-]+) ", text).group(1))


def case_floor(case, coupling="joint"):
    nominal = case.system.nominal
    share = None if case.feedback in (None, "auto") else tuple(
        np.broadcast_to(np.asarray(case.feedback, dtype=float), (nominal.n_inputs,)).tolist())
    return epsilon_floor(case.system, Grid(nominal.state_space, case.grid),
                         abstract_inputs(nominal, case.input_levels, share), case.subcells, case.coupling_regions,
                         share, coupling=coupling)


def test_linear_case_floor_is_the_residual_norm():
    case = CASES["package-delivery-lti"]
    report = check_problem(case)
    text = line(report, "feasible epsilon")
    grid = Grid(case.system.state_space, case.grid)
    closed = float(np.linalg.norm(residual_halfwidths(grid.widths, case.subcells)))
    assert text == f"feasible epsilon: > {closed:.4g} (gridding coupling) (the file's epsilon is feasible)"
    assert case_floor(case)[0] == pytest.approx(closed, rel=1e-12)
    assert line(report, "grid") == "grid (400, 400) = 160000 cells x 9 inputs, s = 1"
    assert report.splitlines()[0] == "package-delivery-lti: 2 states, 2 inputs, linear"


def test_replaced_grid_and_feedback_floor():
    case = dataclasses.replace(CASES["package-delivery-lti"], grid=(30, 50), subcells=2, feedback=0.1, epsilon=1.0)
    grid = Grid(case.system.state_space, (30, 50))
    closed = float(np.linalg.norm(residual_halfwidths(grid.widths, 2)))
    found, how = case_floor(case)
    assert found == pytest.approx(closed, rel=1e-12) and how == "gridding coupling"
    assert reported_floor(check_problem(case)) == float(f"{closed:.4g}")
    assert "grid (30, 50) = 1500 cells x 9 inputs, s = 2" in check_problem(case)


def test_epsilon_below_floor_not_feasible():
    base = CASES["package-delivery-lti"]
    found, _ = case_floor(base)
    below = line(check_problem(dataclasses.replace(base, epsilon=0.99 * found)), "feasible epsilon")
    assert below.endswith(f"(the file's epsilon = {0.99 * found} is NOT feasible)")
    # the floor itself is not feasible either: the LMIs hold only for ε > ε_min
    at = line(check_problem(dataclasses.replace(base, epsilon=found)), "feasible epsilon")
    assert "NOT feasible" in at
    above = line(check_problem(dataclasses.replace(base, epsilon=1.01 * found)), "feasible epsilon")
    assert above.endswith("(the file's epsilon is feasible)")
    auto = line(check_problem(dataclasses.replace(base, epsilon="auto")), "feasible epsilon")
    assert auto == f"feasible epsilon: > {found:.4g} (gridding coupling)"


def test_joint_and_transitive_reports_differ():
    case = dataclasses.replace(CASES["package-delivery"], relation="stationary", epsilon="auto")
    joint = check_problem(case)
    transitive = check_problem(case, coupling="transitive")
    assert joint != transitive
    j, t = line(joint, "feasible epsilon"), line(transitive, "feasible epsilon")
    assert "joint coupling" in j and "piecewise-linear gridding coupling" in t
    joint_floor, _ = case_floor(case, "joint")
    transitive_floor, _ = case_floor(case, "transitive")
    assert reported_floor(j) == float(f"{joint_floor:.4g}")
    assert reported_floor(t) == float(f"{transitive_floor:.4g}")
    # the transitive floor is the nominal model's own piecewise gridding floor; Θ costs the joint one
    # more; the nominal model alone, known, gets the cancelling interface (its G is invertible)
    nominal_case = dataclasses.replace(case, system=case.system.nominal, parameter_sets={})
    nominal_floor, how = case_floor(nominal_case)
    assert "cancelling interface" in how and nominal_floor <= transitive_floor
    assert transitive_floor < joint_floor
    # epsilon = "auto": no verdict on a file value
    assert "feasible)" not in j
    # the other lines do not depend on the construction (the time line times the model's evaluation, so it
    # varies from call to call: its words are compared, not its figures)
    def others(report):
        return [re.sub(r"\d+", "N", ln) if "time estimate" in ln else ln for ln in report.splitlines()
                if "feasible epsilon" not in ln and "available now" not in ln]

    assert others(joint) == others(transitive)


def test_uncertain_case_sets_and_runs():
    case = CASES["package-delivery"]
    report = check_problem(case)
    assert report.splitlines()[0].startswith("package-delivery: 2 states, 2 inputs, uncertain, Θ = Theta: ")
    assert "Theta_tight: " in report.splitlines()[0]
    # two sets, each run with the growing relation and compared with the joint and the transitive coupling:
    # the Monte Carlo checks simulate 6 points x (2 x 2000 + 64 x 200 runs) x 3 constructions x 60 steps
    text = line(report, "time estimate")
    assert "for the whole run" in text and "6 initial state(s) x 2000 runs at the truth and 200 at each of 64" in text
    steps = 6 * (2 * 2000 + 64 * 200) * 3 * 60
    cores = processes_for(steps // 6)
    assert f"{monte_carlo_seconds(steps, cores):.0f} s for the Monte Carlo checks" in text
    lti = line(check_problem(CASES["package-delivery-lti"]), "time estimate")
    assert "1 synthesis(es)" in lti and "vertices" not in lti


def test_growing_relation_does_not_use_epsilon():
    case = dataclasses.replace(CASES["package-delivery-lti"], relation="growing", epsilon=1e-9)
    report = check_problem(case)
    assert "epsilon is not used" in line(report, "relation: boxes growing")
    assert "feasible epsilon" not in report and "NOT feasible" not in report


@pytest.mark.parametrize("name", ["package-delivery-lti", "package-delivery"])
def test_memory_line(name):
    case = dataclasses.replace(CASES[name], grid=(120, 90), horizon=25)
    nominal = case.system.nominal
    dfa = to_dfa(case.spec, nominal.atoms)
    levels = set_parameter_levels(case.system, make_plan(case, progress=False).parameter_levels)
    # the growing relation gathers every input once per level of Θ (method §5.9)
    n_levels = 1 if levels is None else levels.n_levels
    need = estimate_memory(nominal, (120, 90), int(np.prod(case.input_levels)), subcells=case.subcells,
                           n_dfa_states=dfa.n_states, horizon=25, varying_dfa_states=dfa.varying_per_step(25),
                           n_levels=n_levels)
    text = line(check_problem(case), "memory estimate")
    assert text.startswith(f"memory estimate: {need / 2**20:.0f} MiB for one abstraction and synthesis, ")
    # the whole run: the interpreter and its libraries, and one abstraction (two where relation = "auto"), its
    # correlation sized by the sampled span of the means and a growing relation's δ one number per step
    copies = 2 if case.relation == "auto" else 1
    likely = estimate_memory(nominal, (120, 90), int(np.prod(case.input_levels)), subcells=case.subcells,
                             n_dfa_states=dfa.n_states, horizon=25, pair_delta=case.relation != "growing",
                             sampled=True, varying_dfa_states=dfa.varying_per_step(25), n_levels=n_levels)
    assert likely <= need
    assert f"peak about {RUN_BASE_MIB + copies * likely / 2**20:.0f} MiB for the whole run" in text


def test_unknown_coupling_is_refused():
    with pytest.raises(ModelError) as info:
        check_problem(CASES["package-delivery"], coupling="gridding-ish")
    assert info.value.argument == "coupling"


def test_network_problem_goes_to_check_network():
    case = CASES["cyclic-pair"]
    assert "feasible epsilon" in check_problem(case)
    assert _strip_available(check_problem(case)) == _strip_available(check_network(case))


def _strip_available(report):
    # the available memory is read anew on each call
    return re.sub(r"available memory now: \d+ MiB", "", report)


def network_floors(case):
    net = case.networks[case.sets[0]]
    eps = {n: d.epsilon for n, d in case.designs.items()}
    out = {}
    for name, design in case.designs.items():
        setup = local_setup(net, name, design, source_epsilon=eps)
        out[name] = (setup, floor(setup, design.coupling if setup.uncertain else "gridding"))
    return out


def test_cyclic_pair_floors():
    case = CASES["cyclic-pair"]
    report = check_network(case)
    lines = [ln.strip() for ln in report.splitlines() if ln.strip().startswith("feasible epsilon")]
    floors = network_floors(case)
    assert len(lines) == len(floors) == 2
    for text, (name, (setup, (found, how))) in zip(lines, floors.items()):
        assert how == "gridding coupling with the internal inputs' residual"
        assert text == f"feasible epsilon: > {found:.4g} ({how}) (the file's epsilon is feasible)"
        # 1-D, C = 1: the floor is the residual itself, the grid's plus |B_int| h
        _, B = setup.affine_parts()
        residual = residual_halfwidths(setup.grid.widths, setup.subcells) + np.abs(B) @ setup.half
        assert found == pytest.approx(float(residual[0]), rel=1e-12)
        assert found > residual_halfwidths(setup.grid.widths, setup.subcells)[0]
    assert report.splitlines()[0].startswith("cyclic-pair: cyclic network of 2 subsystems (a, b), 2 wire(s)")


def test_network_epsilon_below_floor():
    case = CASES["cyclic-pair"]
    found = network_floors(case)["a"][1][0]
    designs = dict(case.designs, a=dataclasses.replace(case.designs["a"], epsilon=0.9 * found))
    report = check_network(dataclasses.replace(case, designs=designs))
    a, b = [ln.strip() for ln in report.splitlines() if ln.strip().startswith("feasible epsilon")]
    assert a.endswith(f"(the file's epsilon = {0.9 * found} is NOT feasible)")
    # a's smaller ε narrows the bound b's internal input is placed in, so b's floor moves with it
    assert b.endswith("(the file's epsilon is feasible)")
    replaced = network_floors(dataclasses.replace(case, designs=designs))
    assert reported_floor(a) == float(f"{replaced['a'][1][0]:.4g}")
    assert reported_floor(b) == float(f"{replaced['b'][1][0]:.4g}")
    assert replaced["b"][1][0] < network_floors(case)["b"][1][0]


def test_car_platoon_growing_relations():
    report = check_network(CASES["car-platoon"])
    assert report.count("relation: boxes growing over the horizon (docs/method.md §5.5); epsilon is not used") == 2
    assert "feasible epsilon" not in report
    assert "sets Theta, Theta_tight" in report.splitlines()[0]
    assert "wire leader.y[1] -> follower.u[1], C = [0.95, 1.05]" in report


def test_successor_of_growing_waits():
    case = CASES["car-platoon"]
    # a stationary design carries no levels of Θ (method §5.9)
    designs = dict(case.designs, follower=dataclasses.replace(case.designs["follower"], relation="stationary",
                                                              mean_levels=None))
    report = check_network(dataclasses.replace(case, designs=designs))
    assert "feasible epsilon: known once its predecessors with growing relations are synthesised" in report


def test_stationary_uncertain_subsystem_floor():
    case = CASES["car-platoon"]
    designs = dict(case.designs, leader=dataclasses.replace(case.designs["leader"], relation="stationary",
                                                            grid=(200, 20), feedback=(0.15,), mean_levels=None))
    changed = dataclasses.replace(case, designs=designs)
    report = check_network(changed)
    setup, (found, how) = network_floors(changed)["leader"]
    assert how == "joint coupling (docs/method.md §5.4)" and np.isfinite(found)
    assert line(report, "feasible epsilon").startswith(f"feasible epsilon: > {found:.4g} (joint coupling")
    # the follower keeps its growing relation
    assert report.count("epsilon is not used") == 1
    # with feedback "auto", the floor of every share the run will try
    designs["leader"] = dataclasses.replace(designs["leader"], feedback="auto")
    searched = line(check_network(dataclasses.replace(case, designs=designs)), "feasible epsilon")
    assert searched.count("at feedback") == len(local_shares(case.networks["Theta"], "leader"))


def test_network_memory_lines():
    case = CASES["car-platoon"]
    report = check_network(case)
    lines = [ln.strip() for ln in report.splitlines() if ln.strip().startswith("memory estimate")]
    net = case.networks[case.sets[0]]
    needs = []
    for text, (name, sub) in zip(lines, net.subsystems.items()):
        design = case.designs[name]
        levels = np.broadcast_to(np.atleast_1d(design.internal_levels), (len(sub.internal),))
        n_inputs = int(np.prod(design.input_levels) * np.prod(levels))
        dfa = to_dfa(sub.spec, sub.nominal.atoms)
        # the noise means' levels: one spectrum per component and level (method §5.9)
        offsets = None if design.mean_levels is None else mean_levels(sub.model, design.mean_levels).offsets
        needs.append(estimate_memory(sub.nominal, design.grid, n_inputs, subcells=design.subcells,
                                     n_dfa_states=dfa.n_states, horizon=case.horizon, pair_delta=False,
                                     varying_dfa_states=dfa.varying_per_step(case.horizon), mean_offsets=offsets))
        assert text.startswith(f"memory estimate: {needs[-1] / 2**20:.0f} MiB;")
    # the whole run keeps every subsystem's controller
    assert lines[2].startswith(f"memory estimate: peak about {RUN_BASE_MIB + sum(needs) / 2**20:.0f} MiB for the whole run")
    assert len(lines) == 3
    # its Monte Carlo checks: the runs kept, the points, the truth and 8 points of Θ, every step of each subsystem
    plan = make_plan(case, progress=False)
    kept = len(case.sets) * (2 if case.compare_couplings else 1)
    steps = kept * len(plan.points) * (plan.mc_runs + 8 * plan.vertex_runs) * case.horizon * 2
    assert f"{monte_carlo_seconds(steps, 1):.0f} s for the Monte Carlo checks (on one core)" in report


def test_the_report_says_whether_and_how_a_growing_relation_applies():
    from subsim import load_problem

    vdp = load_problem(Path(__file__).resolve().parents[2] / "benchmarks" / "arch" / "van-der-pol.toml")
    assert "applies: the cancelling interface" in line(check_problem(vdp), "growing relation")
    # without a share no interface cancels: the Jacobian is enclosed, and the boxes must settle
    no_share = dataclasses.replace(vdp, feedback=None)
    assert "state-dependent Jacobian over X grown by the boxes" in line(check_problem(no_share), "growing relation")
    assert "applies: dynamics affine" in line(check_problem(CASES["package-delivery-lti"]), "growing relation")


def test_a_true_value_outside_a_set_and_a_grid_run_would_refuse_are_said():
    case = dataclasses.replace(CASES["package-delivery"], true_theta={"theta": 1.2})
    warning = line(check_problem(case), "WARNING")
    # 1.2 lies outside both sets
    assert "lie outside Theta, Theta_tight" in warning and "no soundness checks" in warning
    assert "WARNING" not in check_problem(CASES["package-delivery"])
    huge = dataclasses.replace(CASES["package-delivery-lti"], grid=(100000, 100000))
    assert "`subsim run` refuses this grid" in line(check_problem(huge), "memory estimate")
    assert "refuses" not in line(check_problem(CASES["package-delivery-lti"]), "memory estimate")


def test_an_automatic_grid_and_relation_are_described():
    case = dataclasses.replace(CASES["package-delivery-lti"], grid="auto", relation="auto")
    report = check_problem(case)
    assert line(report, "grid [").startswith("grid [") and "chosen" in line(report, "grid [")
    assert "relation auto:" in report


def test_an_auto_relation_whose_growing_search_fits_no_share_counts_the_stationary_design():
    from subsim import load_problem

    pendulum = load_problem(Path(__file__).resolve().parents[2] / "benchmarks" / "user" / "cold" / "pendulum.toml")
    # the cancelling interface needs more than 1 of the torque range [-8, 8] on this grid: the run designs
    # the stationary relation, whose per-cell delta the estimate must then count
    case = dataclasses.replace(pendulum, grid=(200, 100), input_levels=(5,), feedback=(0.05,), relation="auto")
    time_line = line(check_problem(case), "time estimate")
    assert " 0 synthesis(es)" not in time_line
    assert re.search(r"[1-9][0-9]* relation\(s\) with a per-cell delta", time_line), time_line
