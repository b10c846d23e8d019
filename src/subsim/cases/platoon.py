"""Platoons of any length, from the car-platoon problem file (one source of truth for the cars)."""

from __future__ import annotations

import copy
import tomllib
from importlib import resources

from ..problem.problem import NetworkProblem
from ..problem.file import problem_from_dict

__all__ = ["platoon_problem"]

#: Bound on a follower's velocity when a car behind it is wired to it: its state space's v range.
FOLLOWER_V_BOUND = [0.9, 1.1]


def platoon_problem(n_cars: int) -> NetworkProblem:
    """The car-platoon problem with ``n_cars`` cars: the leader, then followers each wired to the car ahead.

    Every follower is the file's follower; one with a car behind it keeps its velocity
    bound until the horizon, so its road is extended to s ∈ [0, 10] like the leader's.
    The file's initial states are kept for two cars only.

    Parameters
    ----------
    n_cars : int
        Number of cars (at least 2).
    """

    if n_cars < 2:
        raise ValueError(f"a platoon has at least two cars, got n_cars={n_cars}")
    path = resources.files(__package__).joinpath("problems", "car-platoon.toml")
    text = path.read_text()
    data = tomllib.loads(text)
    if n_cars == 2:
        return problem_from_dict(data, path=str(path), text=text)
    leader, follower = data["subsystem"]
    (wire,) = data["wire"]
    names = ["leader"] + [f"follower{k}" for k in range(1, n_cars)]
    subsystems, wires = [leader], []
    for k, name in enumerate(names[1:], start=1):
        car = copy.deepcopy(follower)
        car["name"] = name
        if k < n_cars - 1:
            car["spaces"]["state"][0] = list(leader["spaces"]["state"][0])
        subsystems.append(car)
        wires.append({**wire, "source": names[k - 1], "target": name,
                      "bound": wire["bound"] if k == 1 else FOLLOWER_V_BOUND})
    data.update(name=f"platoon-{n_cars}", description=f"a platoon of {n_cars} cars", subsystem=subsystems,
                wire=wires, initial={}, figures={"reference": data["figures"]["reference"],
                                                 "slice": {names[-1]: data["figures"]["slice"]["follower"]}})
    return problem_from_dict(data, path=str(path))
