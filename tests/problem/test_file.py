"""Problem files: every built-in case as a file, and a clear error for each kind of bad input."""

import dataclasses

import numpy as np
import pytest

from subsim import LinearSystem, System, UncertainSystem
from subsim.cases import CASES, PROBLEM_FILES, problem_text
from subsim.problem import NetworkProblem
from subsim.errors import ProblemFileError
from subsim.problem import load_problem, parse_problem
from subsim.problem.plan import make_plan
from subsim.network import Wire

GOOD = """
name = "pendulum"
states = ["a", "w"]
inputs = ["u"]

[dynamics]
a = "a + 0.1*w"
w = "w - 0.1*sin(a) + 0.1*k*u"

[[noise]]
weight = 1.0
mean = [0.0, 0.0]
std = [0.05, 0.05]

[parameters]
k = { range = [0.9, 1.1], nominal = 1.0 }

[spaces]
state = [[-1, 1], [-1, 1]]
input = [[-1, 1]]

[regions]
goal = [[0.5, 1], [-0.2, 0.2]]
wall = [[[-1, -0.9], [-1, 1]], [[0.95, 1], [-1, 1]]]

[specification]
formula = "!wall U goal"
horizon = 20

[initial]
states = [[0.0, 0.0]]

[abstraction]
grid = [50, 40]
inputs = [5]

[validation]
runs = 100
true = { k = 1.05 }
"""


def test_a_good_file_builds_the_objects():
    p = parse_problem(GOOD)
    system = p.system
    assert isinstance(system, UncertainSystem)
    assert p.grid == (50, 40) and p.input_levels == (5,) and p.horizon == 20 and p.epsilon == "auto"
    assert p.true_theta == {"k": 1.05} and list(p.parameter_sets) == ["Theta"]
    assert len(system.regions["wall"].boxes) == 2
    assert np.allclose(system.nominal.noise.covariances, np.diag([0.05**2] * 2))
    x = np.array([[0.3, -0.2]])
    assert np.allclose(system.at({"k": 1.1}).mean(x, np.array([[0.5]])),
                       [[0.3 - 0.02, -0.2 - 0.1 * np.sin(0.3) + 0.055]])


def test_epsilon_may_be_given_per_state():
    p = parse_problem(GOOD.replace("grid = [50, 40]", "grid = [50, 40]\nepsilon = [0.02, 0.08]"))
    assert p.epsilon == (0.02, 0.08)
    assert make_plan(p, progress=False).epsilon == (0.02, 0.08)


def test_what_a_file_leaves_out_is_chosen_automatically_within_its_budget():
    p = parse_problem(GOOD.replace("grid = [50, 40]\n", ""))
    assert p.grid == "auto" and p.relation == "auto" and p.budget is None
    p = parse_problem(GOOD.replace("grid = [50, 40]", 'grid = "auto"\nbudget_seconds = 30\nbudget_mib = 512'))
    assert p.grid == "auto" and p.budget.seconds == 30.0 and p.budget.memory == 512 * 2**20


def test_a_known_linear_or_nonlinear_system_needs_no_parameters():
    lin = GOOD.replace('w - 0.1*sin(a) + 0.1*k*u', '0.9*w + 0.1*u').replace(
        'k = { range = [0.9, 1.1], nominal = 1.0 }', '').replace('true = { k = 1.05 }', '')
    assert isinstance(parse_problem(lin).system, LinearSystem)
    non = lin.replace('0.9*w + 0.1*u', 'w - 0.1*sin(a) + 0.1*u')
    system = parse_problem(non).system
    assert type(system) is System and system.symbolic is not None


@pytest.mark.parametrize("name", PROBLEM_FILES)
def test_built_in_cases_are_their_files(name, tmp_path):
    from importlib import resources

    # the files a problem refers to (a CSV, the true system's file) sit next to it
    for other in resources.files("subsim.cases").joinpath("problems").iterdir():
        (tmp_path / other.name).write_bytes(other.read_bytes())
    path = tmp_path / f"{name}.toml"
    assert path.read_text() == problem_text(name)
    loaded, case = load_problem(path), CASES[name]
    for f in dataclasses.fields(case):
        if f.name not in ("system", "networks", "parameter_sets", "true_system"):
            assert getattr(loaded, f.name) == getattr(case, f.name), f.name
    if isinstance(case, NetworkProblem):
        for set_name in case.sets:
            a, b = loaded.networks[set_name], case.networks[set_name]
            assert a.wires == b.wires and a.bounds == b.bounds and list(a.subsystems) == list(b.subsystems)
        return
    assert {k: v.to_dict() for k, v in loaded.parameter_sets.items()} == \
        {k: v.to_dict() for k, v in case.parameter_sets.items()}


def _line(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), start=1) if needle in line)


BAD = [
    # (change to the good file, key named, text on the offending line, message)
    (("[validation]", "[validation]\nrun = 3"), "validation.run", "run = 3", "unknown key"),
    (('state = [[-1, 1], [-1, 1]]', 'state = [[-1, 1]]'), "spaces.state", "state = [[-1, 1]]", "2 intervals"),
    (('std = [0.05, 0.05]', 'std = [0.05, 0.05]\ncovariance = [[1, 0], [0, 1]]'), "noise[1].std", "std =",
     "exactly one"),
    (('std = [0.05, 0.05]', 'covariance = [[1, 2], [2, 1]]'), "noise[1].covariance", "covariance =",
     "positive definite"),
    (('goal = [[0.5, 1], [-0.2, 0.2]]', 'goal = [[0.5, 3], [-0.2, 0.2]]'), "regions.goal", "goal =", "goal"),
    (('formula = "!wall U goal"', 'formula = "!wall U home"'), "specification.formula", "formula =", "home"),
    (('formula = "!wall U goal"', 'formula = "G !wall"'), "specification.formula", "formula =",
     "not co-safe unless bounded"),
    (('k = { range = [0.9, 1.1], nominal = 1.0 }', 'k = { range = [0.9, 1.1] }'), "parameters.k", "k = {",
     "nominal"),
    (('k = { range = [0.9, 1.1], nominal = 1.0 }', 'k = { range = [0.9, 1.1], nominal = 1.5 }'), "parameters.k",
     "k = {", "nominal"),
    (('mean = [0.0, 0.0]', 'mean = [0.0]'), "noise[1].mean", "mean =", "2 entries"),
    (('grid = [50, 40]', 'grid = [50, 40, 3]'), "abstraction.grid", "grid =", "2 positive integers"),
    (('w = "w - 0.1*sin(a) + 0.1*k*u"', ''), "dynamics", "[dynamics]", "missing an expression for state 'w'"),
    (('grid = [50, 40]', 'grid = "fine"'), "abstraction.grid", "grid =", "2 positive integers"),
    # a parameter multiplying a term nonlinear in the state is refused where it is written
    (('w = "w - 0.1*sin(a) + 0.1*k*u"', 'w = "w - 0.1*k*sin(a) + 0.1*u"'), "dynamics.w", 'w = "w',
     "parameter 'k' multiplies a term that is not affine in the state"),
    # a misspelt table is named as unknown, with the one it was meant to be (not as that one missing)
    (('[[noise]]', '[[nosie]]'), "nosie", "[[nosie]]", "unknown key \\(did you mean 'noise'\\?\\)"),
    (('k = { range = [0.9, 1.1], nominal = 1.0 }', 'k = { range = [0.9, 1.1], nominal = 1.0 }\nc = { range = [0, 1], '
      'nominal = 0.5 }'), "parameters.c", "c = {", "declared but neither the dynamics nor the noise uses it"),
    (('grid = [50, 40]', 'grid = [50, 40]\nrelation = "best"'), "abstraction.relation", "relation =",
     "'stationary', 'growing', 'auto'"),
    (('grid = [50, 40]', 'grid = "auto"\nbudget_seconds = 0'), "abstraction.budget_seconds", "budget_seconds",
     "positive number"),
    (('grid = [50, 40]', 'grid = "auto"\nbudget_mib = -1'), "abstraction.budget_mib", "budget_mib",
     "positive number"),
    # a per-axis epsilon has one entry per state, each positive
    (('grid = [50, 40]', 'grid = [50, 40]\nepsilon = [0.1]'), "abstraction.epsilon", "epsilon =", "2 entries"),
    (('grid = [50, 40]', 'grid = [50, 40]\nepsilon = [0.1, 0]'), "abstraction.epsilon", "epsilon =",
     "one per output"),
]


def assert_refused(text: str, folder, key: str, needle: str, message: str) -> None:
    """Loading ``text`` fails with ``message``, naming ``key`` and the line holding ``needle``; nothing is written."""
    path = folder / "bad.toml"
    path.write_text(text)
    with pytest.raises(ProblemFileError, match=message) as err:
        load_problem(path)
    assert err.value.key == key
    assert err.value.line == _line(text, needle), str(err.value)
    assert str(err.value).startswith(f"{path}:{err.value.line}: {key}: ")
    assert list(folder.iterdir()) == [path]  # nothing written


@pytest.mark.parametrize("change, key, needle, message", BAD)
def test_bad_input_names_the_key_and_the_line(change, key, needle, message, tmp_path):
    text = GOOD.replace(*change)
    assert text != GOOD
    assert_refused(text, tmp_path, key, needle, message)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ProblemFileError, match="cannot read"):
        load_problem(tmp_path / "missing.toml")
    with pytest.raises(ProblemFileError, match="not valid TOML"):
        parse_problem("name = ")
    with pytest.raises(ProblemFileError, match="missing key 'states'"):
        parse_problem('name = "x"')


DATA = """
name = "learned"
states = ["x1", "x2"]
inputs = ["u1"]

[dynamics]
x1 = "a*x1 + 0.5*u1"
x2 = "0.8*x2 + b*u1"

[data]
csv = "transitions.csv"
parameters = ["a", "b"]
confidence = 0.9
components = 1

[spaces]
state = [[-2, 2], [-2, 2]]
input = [[-1, 1]]

[regions]
goal = [[1, 2], [-1, 1]]

[specification]
formula = "F goal"
horizon = 10

[abstraction]
grid = [30, 30]
inputs = [3]
"""


def _write_transitions(path, rows=400, seed=1):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, (rows, 2))
    u = rng.uniform(-1, 1, (rows, 1))
    nxt = np.c_[0.9 * x[:, 0] + 0.5 * u[:, 0], 0.8 * x[:, 1] + 0.3 * u[:, 0]] + rng.normal(0, 0.1, (rows, 2))
    lines = ["x1,x2,u1,next_x1,next_x2"] + [",".join(f"{v:.10g}" for v in r) for r in np.c_[x, u, nxt]]
    path.write_text("\n".join(lines) + "\n")


def test_theta_learned_from_a_csv(tmp_path):
    _write_transitions(tmp_path / "transitions.csv")
    (tmp_path / "p.toml").write_text(DATA)
    problem = load_problem(tmp_path / "p.toml")
    system = problem.system
    box = problem.parameter_sets["Theta"]
    assert box.lower["a"] < 0.9 < box.upper["a"] and box.lower["b"] < 0.3 < box.upper["b"]
    assert box.upper["a"] - box.lower["a"] < 0.05
    assert problem.theta_source["transitions"] == 400 and problem.theta_source["confidence"] == 0.9
    assert isinstance(system, UncertainSystem) and system.nominal.noise.n_components == 1


@pytest.mark.parametrize("change, message", [
    (('csv = "transitions.csv"', 'csv = "missing.csv"'), "cannot read the CSV"),
    (('parameters = ["a", "b"]', 'parameters = ["a", "b", "c"]'), r"\['c'\] do not occur"),
    (('x1 = "a*x1 + 0.5*u1"', 'x1 = "a*a*x1 + 0.5*u1"'), "parameter 'a' enters non-linearly"),
    # linear along each parameter axis, not jointly: probing one axis at a time misses it (issue 14)
    (('x1 = "a*x1 + 0.5*u1"', 'x1 = "a*x1 + a*b*u1"'), "the product of 'a' and 'b' appears"),
    # a constant parameter is the noise's mean in disguise: its box would not hold its value
    (('x1 = "a*x1 + 0.5*u1"', 'x1 = "0.9*x1 + 0.5*u1 + a"'), "enters the equation of 'x1' as a constant"),
    (("[data]", "[parameters]\nk = { range = [0, 1], nominal = 0.5 }\n\n[data]"), "learned from"),
])
def test_bad_data_tables(change, message, tmp_path):
    _write_transitions(tmp_path / "transitions.csv")
    (tmp_path / "p.toml").write_text(DATA.replace(*change))
    with pytest.raises(ProblemFileError, match=message):
        load_problem(tmp_path / "p.toml")


def test_a_csv_too_short_for_the_confidence_is_refused_naming_the_key(tmp_path):
    # one component, two states: 2 means boxed at the noise box's level 0.95 need 2 * 2 / 0.05 = 80 transitions
    _write_transitions(tmp_path / "transitions.csv", rows=60)
    (tmp_path / "p.toml").write_text(DATA)
    with pytest.raises(ProblemFileError, match="60 samples are too few .* at least 80") as err:
        load_problem(tmp_path / "p.toml")
    assert err.value.key == "data.csv" and err.value.line == _line(DATA, 'csv = "transitions.csv"')
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.toml", "transitions.csv"]  # nothing written


def test_an_unreadable_csv_names_the_column(tmp_path):
    (tmp_path / "transitions.csv").write_text("x1,x2,u1,next_x1\n0,0,0,0\n")
    (tmp_path / "p.toml").write_text(DATA)
    with pytest.raises(ProblemFileError, match="no column 'next_x2'") as err:
        load_problem(tmp_path / "p.toml")
    assert err.value.key == "data.csv"
    # a bad entry or a short row is named by its row and column
    (tmp_path / "transitions.csv").write_text("x1,x2,u1,next_x1,next_x2\n0,0,0,0,0\n0,zero,0,0,0\n")
    with pytest.raises(ProblemFileError, match="row 3, column 'x2': 'zero' is not a number"):
        load_problem(tmp_path / "p.toml")
    (tmp_path / "transitions.csv").write_text("x1,x2,u1,next_x1,next_x2\n0,0,0,0,0\n0,0,0\n")
    with pytest.raises(ProblemFileError, match="row 3, has 3 entries; the header has 5"):
        load_problem(tmp_path / "p.toml")


@pytest.mark.slow
def test_a_learned_problem_solves_and_its_summary_carries_the_confidence(tmp_path):
    from subsim import solve

    _write_transitions(tmp_path / "transitions.csv")
    (tmp_path / "p.toml").write_text(DATA.replace("[abstraction]", "[initial]\nstates = [[0.0, 0.0]]\n\n"
                                                                    "[abstraction]\nepsilon = 0.3"))
    from subsim import report

    s = report(solve(load_problem(tmp_path / "p.toml"), mc_runs=50, vertex_runs=10, progress=False), tmp_path / "out")
    assert s["theta_from_data"]["confidence"] == 0.9 and s["theta_from_data"]["transitions"] == 400
    assert s["points"][0]["lower_bound"] <= s["points"][0]["mc"]["ci95"][1]


NETWORK = """
name = "pair"

[specification]
horizon = 6

[[subsystem]]
name = "lead"
states = ["x"]
inputs = ["u"]
dynamics = { x = "0.8*x + k*u" }
spaces = { state = [[-1, 1]], input = [[-0.4, 0.4]] }
regions = { goal = [[0.4, 0.8]] }
specification = { formula = "F goal" }
parameters = { k = { range = [0.9, 1.1], nominal = 1.0 } }
abstraction = { grid = [100], inputs = [5], epsilon = 0.1 }

[[subsystem.noise]]
weight = 1.0
mean = [0.0]
std = [0.05]

[[subsystem]]
name = "follow"
states = ["x"]
inputs = ["u", "ahead"]
dynamics = { x = "0.8*x + u + 0.05*ahead" }
spaces = { state = [[-1, 1]], input = [[-0.4, 0.4], [-1.2, 1.2]] }
regions = { goal = [[-0.8, -0.4]] }
specification = { formula = "F goal" }

[subsystem.abstraction]
grid = [100]
inputs = [5]
epsilon = 0.1
internal_levels = 5

[[subsystem.noise]]
weight = 1.0
mean = [0.0]
std = [0.05]

[[wire]]
source = "lead"
output = "x"
target = "follow"
input = "ahead"
bound = [-1, 1]

[initial]
states = [{ lead = [0.0], follow = [0.2] }]

[validation]
runs = 100
"""


def test_a_network_file_builds_its_network():
    case = parse_problem(NETWORK)
    assert isinstance(case, NetworkProblem) and case.sets == ("Theta",) and case.horizon == 6
    net = case.networks["Theta"]
    assert net.wires == (Wire("lead", 0, "follow", 1),) and net.bounds == {("lead", 0): (-1.0, 1.0)}
    assert net.subsystems["follow"].internal == (1,) and net.subsystems["follow"].external == (0,)
    assert case.designs["follow"].internal_levels == 5 and case.designs["lead"].input_levels == (5,)
    assert case.x0 == [{"lead": (0.0,), "follow": (0.2,)}]
    # wires may also use indices from 0
    indexed = NETWORK.replace('output = "x"', "output = 0").replace('input = "ahead"', "input = 1")
    assert parse_problem(indexed).networks["Theta"].wires == net.wires


NETWORK_BAD = [
    (('source = "lead"', 'source = "leader"'), "wire[1].source", 'source = "leader"', "unknown subsystem 'leader'"),
    (('input = "ahead"', 'input = "u2"'), "wire[1].input", 'input = "u2"', "not one of the 'follow' inputs"),
    (('output = "x"', "output = 3"), "wire[1].output", "output = 3", "index 0..0"),
    (("bound = [-1, 1]", "bound = [-0.5, 0.5]"), "wire[1]", "[[wire]]", "not enforced"),
    # a bound the target's input space does not hold is refused where it is written, not at run
    (("bound = [-1, 1]", "bound = [-1, 1.5]"), "wire[1].bound", "bound = [-1, 1.5]",
     "leaves the range \\[-1.2, 1.2\\] of follow's input 'ahead'"),
    (("horizon = 6", ""), "specification", "[specification]", "missing key 'horizon'"),
    (('name = "follow"', 'name = "lead"'), "subsystem[2].name", 'name = "lead"', "a second subsystem"),
    (("std = [0.05]\n\n[[wire]]", "std = [0.05]\ncovariance = [[1.0]]\n\n[[wire]]"), "subsystem[2].noise[1].std",
     "std = [0.05]", "exactly one"),
    (("internal_levels = 5", "internal_levels = 5\nlevels = 3"), "subsystem[2].abstraction.levels", "levels = 3",
     "unknown key"),
    (("inputs = [5]\nepsilon", "inputs = [5, 5]\nepsilon"), "subsystem[2].abstraction.inputs", "inputs = [5, 5]",
     "1 positive integers"),
    (('specification = { formula = "F goal" }\nparameters', 'specification = { formula = "F home" }\nparameters'),
     "subsystem[1].specification.formula", 'formula = "F home"', "home"),
    (("{ lead = [0.0], follow = [0.2] }", "{ lead = [0.0] }"), "initial.states", "states = [{", "one state per"),
    (("{ lead = [0.0], follow = [0.2] }", "{ lead = [0.0], follow = [3.0] }"), "initial.states", "states = [{",
     "outside its state space"),
    # mean levels: for growing relations, and for noise whose means Θ leaves uncertain
    (("epsilon = 0.1 }", "epsilon = 0.1, mean_levels = 3 }"), "subsystem[1].abstraction.mean_levels",
     "mean_levels = 3", "growing relations"),
    (("epsilon = 0.1 }", 'relation = "growing", mean_levels = 3 }'), "subsystem[1].abstraction.mean_levels",
     "mean_levels = 3", "every mean of this model's noise is known"),
]


@pytest.mark.parametrize("change, key, needle, message", NETWORK_BAD)
def test_bad_network_input_names_the_key_and_the_line(change, key, needle, message):
    text = NETWORK.replace(*change, 1)
    assert text != NETWORK
    with pytest.raises(ProblemFileError, match=message) as err:
        parse_problem(text, path="net.toml")
    assert err.value.key == key
    last = max(i for i, line in enumerate(text.splitlines(), start=1) if needle in line)
    assert err.value.line == last, str(err.value)


def test_a_network_file_solves_in_one_call():
    from subsim import monte_carlo_network, solve
    from subsim.problem.reporter import summary_of

    case = parse_problem(NETWORK)
    sol = solve(case, progress=False)
    x0 = {"lead": [0.0], "follow": [0.2]}
    bound = sol.lower_bound(x0)
    assert bound == pytest.approx(summary_of(sol)["points"][0]["lower_bound"]) and bound > 0.3
    assert set(sol.controller()) == {"lead", "follow"} and set(sol.relation()) == {"lead", "follow"}
    net = case.networks["Theta"]
    for theta in ({"lead": {"k": 0.9}}, {"lead": {"k": 1.1}}):
        mc = monte_carlo_network(net, sol.controller(), x0, runs=400, horizon=case.horizon, theta=theta, rng=0)
        assert bound <= mc.ci95[1], theta
