"""The paper's car platoon (§V-B): a leader and a follower coupled through the leader's velocity.

Leader ``[s; v]⁺ = [[1, τ], [0, 0.9]] [s; v] + [0; τ/m₁] u + w¹``; follower
``[s; v; d]⁺ = [[1, 1.8τ, 0], [0, 0.9, 0], [0, −τ, 1]] [s; v; d] + [0; τ/m₂; 0] u + [0; 0; τ] v¹ + w²``,
τ = 0.5, noise gains diag(0.050, 0.025) and diag(0.075, 0.025, 0.050) (DESIGN §10).
The leader's velocity v¹ is wired into the follower with the bound C¹ = [0.95, 1.05].

Parameters (for ``--theta SUB.NAME=VALUE``): ``leader.m`` (m¹ ∈ [3.9, 4.1]), ``leader.a1s,
leader.a1v, leader.a2s, leader.a2v`` (means of the leader's two noise components),
``follower.m`` (m² ∈ [3.8, 4.0]), ``follower.b1s, b1v, b1d, b2s, b2v, b2d`` (the
follower's component means).

Choices (documented in docs/soundness.md): the guarantee is for a horizon of H = 8
steps; the leader keeps its velocity bound until then (``hold``), so its state space
is extended to s ∈ [0, 10] (the paper's [0, 5] would make it leave X right after its
target and void the bound the follower relies on); its own spec still confines it to
[1.2, 5] until it reaches the target.
"""

from __future__ import annotations

import numpy as np

from ..geometry import Box
from ..models.parameters import ParameterBox
from ..models.symbolic import SymbolicDynamics
from ..models.uncertain import ParametricMixture, UncertainSystem
from ..network.local import LocalDesign
from ..network.network import Network, Subsystem, Wire
from .base import NetworkCase

__all__ = ["platoon_leader", "platoon_follower", "car_platoon_network", "platoon_network", "CAR_PLATOON_DESIGNS",
           "PLATOON_SPEC", "PLATOON_HORIZON", "PLATOON_SETS", "CAR_PLATOON"]

TAU = 0.5
PLATOON_SPEC = "init & X(safe U targ)"
PLATOON_HORIZON = 8
V1_BOUND = (0.95, 1.05)


def _shrunk(box: ParameterBox, factor: float) -> ParameterBox:
    """The box scaled about its nominal by ``factor`` (a tighter set from more data)."""
    bounds = {n: (box.nominal[n] - factor * (box.nominal[n] - box.lower[n]),
                  box.nominal[n] + factor * (box.upper[n] - box.nominal[n])) for n in box.names}
    return ParameterBox(bounds, box.nominal)


LEADER_THETA = ParameterBox(
    {"m": (3.9, 4.1), "a1s": (0.09, 0.11), "a1v": (-0.01, 0.01), "a2s": (-0.01, 0.01), "a2v": (-0.01, 0.01)},
    nominal={"m": 4.0, "a1s": 0.1, "a1v": 0.0, "a2s": 0.0, "a2v": 0.0},
)
FOLLOWER_THETA = ParameterBox(
    {"m": (3.8, 4.0), "b1s": (-0.01, 0.01), "b1v": (-0.01, 0.01), "b1d": (0.009, 0.011),
     "b2s": (-0.01, 0.01), "b2v": (-0.01, 0.01), "b2d": (-0.011, -0.009)},
    nominal={"m": 3.9, "b1s": 0.0, "b1v": 0.0, "b1d": 0.01, "b2s": 0.0, "b2v": 0.0, "b2d": -0.01},
)
#: The paper's sets, and a set ten times tighter about the same nominal (as Θ̄ of the package delivery).
PLATOON_SETS = {
    "Theta": {"leader": LEADER_THETA, "follower": FOLLOWER_THETA},
    "Theta_tight": {"leader": _shrunk(LEADER_THETA, 0.1), "follower": _shrunk(FOLLOWER_THETA, 0.1)},
}


def platoon_leader(theta: ParameterBox = LEADER_THETA, s_max: float = 10.0) -> UncertainSystem:
    """The leading car: state (s, v), input u ∈ [0.3, 1], uncertain mass and noise means."""
    dyn = SymbolicDynamics(["s + 0.5*v", "0.9*v + 0.5/m*u"], ["s", "v"], ["u"], ["m"])
    noise = ParametricMixture([0.3, 0.7], [["a1s", "a1v"], ["a2s", "a2v"]], np.diag([0.050, 0.025]) ** 2)
    band = V1_BOUND
    return UncertainSystem(
        dyn, noise, Box([0, band[0]], [s_max, band[1]]), Box([0.3], [1.0]), theta,
        regions={"init": Box([1.2, band[0]], [2.2, band[1]]), "targ": Box([4, band[0]], [5, band[1]]),
                 "safe": Box([1.2, band[0]], [5, band[1]])},
        name="leader",
    )


def platoon_follower(theta: ParameterBox = FOLLOWER_THETA, s_max: float = 5.0,
                     name: str = "follower") -> UncertainSystem:
    """A following car: state (s, v, d), inputs (u, v_ahead) with u ∈ [0.5, 1.5] and v_ahead ∈ [0.7, 1.3].

    The v_ahead range covers the bound on the car ahead widened by its ε (see
    :func:`~subsim.network.local.local_synthesis`). ``s_max`` > 5 extends the road for a
    follower that has a car behind it and must keep its velocity bound until the horizon.
    """
    dyn = SymbolicDynamics(["s + 0.9*v", "0.9*v + 0.5/m*u", "d - 0.5*v + 0.5*vl"],
                           ["s", "v", "d"], ["u", "vl"], ["m"])
    noise = ParametricMixture([0.3, 0.7], [["b1s", "b1v", "b1d"], ["b2s", "b2v", "b2d"]],
                              np.diag([0.075, 0.025, 0.050]) ** 2)
    rest = ([0.9, 0.2], [1.1, 2.2])
    return UncertainSystem(
        dyn, noise, Box([0, 0.9, 0.2], [s_max, 1.1, 2.2]), Box([0.5, 0.7], [1.5, 1.3]), theta,
        regions={"init": Box([0, *rest[0]], [1, *rest[1]]), "targ": Box([2.8, *rest[0]], [3.8, *rest[1]]),
                 "safe": Box([1, *rest[0]], [3.8, *rest[1]])},
        name=name,
    )


def car_platoon_network(sets: str = "Theta") -> Network:
    """Leader → follower, wired through v¹ with the bound C¹ = [0.95, 1.05]."""
    return platoon_network(2, sets)


def platoon_network(n_cars: int, sets: str = "Theta") -> Network:
    """A chain of ``n_cars``: the leader, then followers each wired to the velocity of the car ahead.

    The car ahead's velocity is bounded by its state space: C¹ = [0.95, 1.05] for the
    leader, [0.9, 1.1] for a follower. Cars with a car behind them get an extended road.
    """
    if n_cars < 2:
        raise ValueError("a platoon has at least two cars")
    boxes = PLATOON_SETS[sets]
    names = ["leader"] + (["follower"] if n_cars == 2 else [f"follower{k}" for k in range(1, n_cars)])
    subs = [Subsystem("leader", platoon_leader(boxes["leader"]), PLATOON_SPEC)]
    wires, bounds = [], {("leader", 1): V1_BOUND}
    for k, name in enumerate(names[1:], start=1):
        last = k == n_cars - 1
        model = platoon_follower(boxes["follower"], s_max=5.0 if last else 10.0, name=name)
        subs.append(Subsystem(name, model, PLATOON_SPEC, internal=[1]))
        wires.append(Wire(names[k - 1], 1, name, 1))
        if not last:
            bounds[(name, 1)] = (0.9, 1.1)
    return Network(subs, wires, bounds)


#: Growing box relations (DESIGN §5.5): the residual is carried over the 8 steps instead of
#: being paid by the noise coupling at each step. The transitive comparison run
#: (``compare_couplings``) uses stationary relations with ε = (0.02) and (0.05).
CAR_PLATOON_DESIGNS = {
    "leader": LocalDesign(grid=(2000, 40), input_levels=(8,), epsilon=0.02, feedback=(0.15,),
                          relation="growing"),
    "follower": LocalDesign(grid=(400, 40, 250), input_levels=(5,), epsilon=0.05, internal_levels=5,
                            feedback=(0.15,), relation="growing"),
}

CAR_PLATOON = NetworkCase(
    name="car-platoon",
    description="the paper's platoon: leader (2-D) -> follower (3-D) through v1, uncertain masses and means",
    build_network=car_platoon_network,
    sets=("Theta", "Theta_tight"),
    designs=CAR_PLATOON_DESIGNS,
    horizon=PLATOON_HORIZON,
    x0=[{"leader": (1.5, 1.05), "follower": (0.5, 1.0, 1.0)},
        {"leader": (1.5, 1.0), "follower": (0.8, 1.0, 1.5)},
        {"leader": (2.0, 1.0), "follower": (0.5, 1.0, 0.5)}],
    mc_runs=2000,
    true_theta={"leader": {"m": 4.0}, "follower": {"m": 3.9}},
    figure_reference={"leader": (1.5, 1.05), "follower_velocity": 1.0},
    compare_couplings=True,
)
