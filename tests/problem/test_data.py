"""Θ learned from data with a drifting noise, end to end (issue 14, docs/method.md §9).

The true system x⁺ = 0.9x + 0.5u + w has a noise with mean 0.4 (a two-component mixture
with means 0.2 and 0.6): without an intercept the least-squares box missed the true
(a, b) in every data set, and the bound from x₀ = 0.5 was 0.14 where the true system
succeeds in 0 of 4000 runs.
"""

import numpy as np
import pytest

from subsim import GaussianMixture
from subsim.errors import ProblemFileError
from subsim.problem.file import load_problem
from subsim.problem import run

#: the whole module runs the pipeline end to end: the slow step of CI
pytestmark = pytest.mark.slow

COMMON = '''
[spaces]
state = [[-1, 3]]
input = [[0, 1]]

[regions]
goal = GOAL

[specification]
formula = "F goal"
horizon = 6
'''

TRUE = '''
name = "drift-true"
states = ["x"]
inputs = ["u"]

[dynamics]
x = "0.9*x + 0.5*u"

[[noise]]
weight = 0.5
mean = [0.2]
std = [0.05]

[[noise]]
weight = 0.5
mean = [0.6]
std = [0.05]
''' + COMMON

LEARNED = '''
name = "drift-learned"
states = ["x"]
inputs = ["u"]

[dynamics]
x = "a*x + b*u"

[data]
csv = "transitions.csv"
parameters = ["a", "b"]
confidence = 0.95
components = 2
''' + COMMON + '''
[initial]
states = [[0.5], [0.1], [1.0], [1.6]]

[abstraction]
grid = [200]
inputs = [5]
feedback = "auto"
relation = "growing"

[validation]
runs = 1000
system = "true.toml"
'''

NOISE = GaussianMixture([0.5, 0.5], [[0.2], [0.6]], [[0.05**2]])


def _write(tmp_path, goal: str, transitions: int = 2000, seed: int = 0):
    rng = np.random.default_rng(seed)
    x, u = rng.uniform(0, 2, transitions), rng.uniform(0, 1, transitions)
    nxt = 0.9 * x + 0.5 * u + NOISE.sample(transitions, rng)[:, 0]
    rows = ["x,u,next_x"] + [f"{a:.12g},{b:.12g},{c:.12g}" for a, b, c in zip(x, u, nxt)]
    (tmp_path / "transitions.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "true.toml").write_text(TRUE.replace("GOAL", goal))
    (tmp_path / "learned.toml").write_text(LEARNED.replace("GOAL", goal))
    return tmp_path / "learned.toml"


@pytest.mark.parametrize("goal", ["[[0, 0.3]]", "[[2.0, 2.4]]"])
def test_bounds_learned_with_drifting_noise_hold_on_the_true_system(tmp_path, goal):
    case = load_problem(_write(tmp_path, goal))
    box = case.parameter_sets["Theta"]
    # the truth, with the mixture's components in the fit's order (sorted by mean)
    assert box.contains({"a": 0.9, "b": 0.5, "w0": 0.5, "mu0_0": 0.2, "mu1_0": 0.6})
    assert case.theta_source["dynamics"]["intercept"][0] == pytest.approx(0.4, abs=0.03)
    summary = run(case, tmp_path / "out", progress=False, vertex_runs=100)
    for row in summary["points"]:
        assert row["lower_bound"] <= row["mc"]["ci95"][1], row
        assert row["holds_for"]["parameters"]["a"] == [box.lower["a"], box.upper["a"]]
    bounds = {tuple(r["x0"]): r["lower_bound"] for r in summary["points"]}
    if goal == "[[0, 0.3]]":
        assert bounds[(0.5,)] < 0.01 and bounds[(0.1,)] == 1.0  # the old estimator claimed 0.14 at 0.5
    else:
        assert max(bounds.values()) > 0.1  # a bound that is not trivially 0 where the goal is reachable
    parts = summary["theta_from_data"]["confidence_parts"]
    assert any("Student-t" in p for p in parts) and any("BIC" in p for p in parts)
    assert any("covariances" in p for p in parts)


def test_a_commented_header_is_read_and_a_true_system_with_other_states_is_refused(tmp_path):
    path = _write(tmp_path, "[[0, 0.3]]", transitions=400)
    csv_file = tmp_path / "transitions.csv"
    csv_file.write_text("# " + csv_file.read_text())  # numpy.savetxt's header
    assert load_problem(path).parameter_sets["Theta"].contains({"a": 0.9, "b": 0.5})
    (tmp_path / "true.toml").write_text((tmp_path / "true.toml").read_text().replace('states = ["x"]', 'states = ["y"]')
                                        .replace('x = "0.9*x + 0.5*u"', 'y = "0.9*y + 0.5*u"'))
    with pytest.raises(ProblemFileError, match="same, in the same order"):
        load_problem(path)
