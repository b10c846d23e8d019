"""Problem files: every built-in case as a file, and a clear error for each kind of bad input."""

import dataclasses

import numpy as np
import pytest

from subsim import LinearSystem, System, UncertainSystem
from subsim.cases import CASES, PROBLEM_FILES, problem_text
from subsim.errors import ProblemFileError
from subsim.problem import load_problem, parse_problem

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
    system = p.build_system()
    assert isinstance(system, UncertainSystem)
    assert p.grid == (50, 40) and p.input_levels == (5,) and p.horizon == 20 and p.epsilon == "auto"
    assert p.true_theta == {"k": 1.05} and list(p.parameter_sets) == ["Theta"]
    assert len(system.regions["wall"].boxes) == 2
    assert np.allclose(system.nominal.noise.covariances, np.diag([0.05**2] * 2))
    x = np.array([[0.3, -0.2]])
    assert np.allclose(system.at({"k": 1.1}).mean(x, np.array([[0.5]])),
                       [[0.3 - 0.02, -0.2 - 0.1 * np.sin(0.3) + 0.055]])


def test_a_known_linear_or_nonlinear_system_needs_no_parameters():
    lin = GOOD.replace('w - 0.1*sin(a) + 0.1*k*u', '0.9*w + 0.1*u').replace(
        'k = { range = [0.9, 1.1], nominal = 1.0 }', '').replace('true = { k = 1.05 }', '')
    assert isinstance(parse_problem(lin).build_system(), LinearSystem)
    non = lin.replace('0.9*w + 0.1*u', 'w - 0.1*sin(a) + 0.1*u')
    system = parse_problem(non).build_system()
    assert type(system) is System and system.symbolic is not None


@pytest.mark.parametrize("name", PROBLEM_FILES)
def test_built_in_cases_are_their_files(name, tmp_path):
    path = tmp_path / f"{name}.toml"
    path.write_text(problem_text(name))
    loaded, case = load_problem(path), CASES[name]
    for f in dataclasses.fields(case):
        if f.name not in ("build_system", "parameter_sets"):
            assert getattr(loaded, f.name) == getattr(case, f.name), f.name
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
]


@pytest.mark.parametrize("change, key, needle, message", BAD)
def test_bad_input_names_the_key_and_the_line(change, key, needle, message, tmp_path):
    text = GOOD.replace(*change)
    assert text != GOOD
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ProblemFileError, match=message) as err:
        load_problem(path)
    assert err.value.key == key
    assert err.value.line == _line(text, needle), str(err.value)
    assert str(err.value).startswith(f"{path}:{err.value.line}: {key}: ")
    assert list(tmp_path.iterdir()) == [path]  # nothing written


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ProblemFileError, match="cannot read"):
        load_problem(tmp_path / "missing.toml")
    with pytest.raises(ProblemFileError, match="not valid TOML"):
        parse_problem("name = ")
    with pytest.raises(ProblemFileError, match="missing key 'states'"):
        parse_problem('name = "x"')
