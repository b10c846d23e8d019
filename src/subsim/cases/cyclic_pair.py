"""A small cyclic network: two scalar subsystems that feed each other (tests and examples).

``x_a⁺ = 0.8 x_a + u_a + 0.05 x_b + w_a`` and symmetrically for b, X = [−1, 1] each, the
wired outputs bounded by C = X. Each must reach its goal within the horizon while
keeping its state in X (both have a successor, so both hold their bound).
"""

from __future__ import annotations


from ..geometry import Box
from ..models.noise import GaussianMixture
from ..models.system import LinearSystem
from ..network.local import LocalDesign
from ..network.network import Network, Subsystem, Wire
from .base import NetworkCase

__all__ = ["cyclic_pair_network", "CYCLIC_PAIR"]


def _agent(goal: tuple[float, float]) -> LinearSystem:
    return LinearSystem([[0.8]], [[1.0, 0.05]], GaussianMixture([1.0], [[0.0]], [[0.05**2]]),
                        Box([-1.0], [1.0]), Box([-0.4, -1.2], [0.4, 1.2]), regions={"goal": Box(*goal)})


def cyclic_pair_network(sets: str = "known") -> Network:
    """Subsystems a and b wired in a cycle through their states."""
    return Network(
        [Subsystem("a", _agent(([0.4], [0.8])), "F goal", internal=[1]),
         Subsystem("b", _agent(([-0.8], [-0.4])), "F goal", internal=[1])],
        [Wire("a", 0, "b", 1), Wire("b", 0, "a", 1)],
        {("a", 0): (-1.0, 1.0), ("b", 0): (-1.0, 1.0)},
    )


CYCLIC_PAIR = NetworkCase(
    name="cyclic-pair",
    description="two scalar subsystems feeding each other (a cyclic network, small)",
    build_network=cyclic_pair_network,
    sets=("known",),
    designs={n: LocalDesign(grid=(400,), input_levels=(7,), epsilon=0.1, internal_levels=9,
                            feedback=(0.05,)) for n in ("a", "b")},
    horizon=10,
    x0=[{"a": (0.0,), "b": (0.0,)}, {"a": (-0.5,), "b": (0.5,)}],
    mc_runs=2000,
)
