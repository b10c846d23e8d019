"""The paper's package delivery (§V-A): nonlinear dynamics, GMM noise, parametric uncertainty.

Parameters (names for ``--theta``): ``theta`` (θ̄, the input gain factor of x₁),
``m1x, m1y`` (mean of noise component 1), ``m2x, m2y`` (mean of component 2).

The relation is the joint coupling of DESIGN §5.4 (``--coupling transitive`` gives the
paper's construction), with the interface ``u = û + K (x − x̂)``; ε and the share of each
input's range reserved for ``K e`` are chosen by :func:`~subsim.design.choose_design`
(``--epsilon`` and ``--feedback`` override; ``--feedback 0`` is K = 0). The guarantee is for
60 steps, and the run also synthesises with the transitive coupling at the chosen (ε, K)
for the side-by-side figure ``couplings.png``.
"""

from __future__ import annotations

import numpy as np

from ..geometry import Box
from ..models.parameters import ParameterBox
from ..models.symbolic import SymbolicDynamics
from ..models.uncertain import ParametricMixture, UncertainSystem
from .base import Case
from .package_delivery_lti import PACKAGE_DELIVERY_REGIONS, PACKAGE_DELIVERY_SPEC

__all__ = ["PACKAGE_DELIVERY", "package_delivery_system", "THETA", "THETA_TIGHT"]

_NOMINAL_MEANS = {"m1x": 0.0, "m1y": 0.8, "m2x": -0.8, "m2y": -0.8}

#: Θ of the paper, nominal θ̂ with θ̄ = 0.99.
THETA = ParameterBox(
    {"theta": (0.95, 1.05), "m1x": (-0.01, 0.01), "m1y": (0.79, 0.81),
     "m2x": (-0.81, -0.79), "m2y": (-0.81, -0.79)},
    nominal={"theta": 0.99, **_NOMINAL_MEANS},
)

#: The tight Θ̄ (a bigger data set). The paper's θ̂ (θ̄ = 0.99) lies outside Θ̄, and subsim
#: requires θ̂ ∈ Θ, so the nominal here is the centre of Θ̄, the estimate the bigger data
#: set gives.
THETA_TIGHT = ParameterBox(
    {"theta": (0.999, 1.001), "m1x": (-0.001, 0.001), "m1y": (0.799, 0.801),
     "m2x": (-0.801, -0.799), "m2y": (-0.801, -0.799)},
    nominal={"theta": 1.0, **_NOMINAL_MEANS},
)


def package_delivery_system(parameters: ParameterBox = THETA) -> UncertainSystem:
    """``x⁺ = [0.9x₁ + 0.6 sin(0.1x₂) + 1.7θ̄u₁; 0.9x₂ + 1.7u₂] + w``, ``w ~ GMM₂``.

    Noise: π = (0.8, 0.2), means ``(m1x, m1y)`` and ``(m2x, m2y)``, covariance 0.2·I
    for both (the paper's Σ̄ = √0.2·I read as a noise gain, DESIGN §10).
    """
    dynamics = SymbolicDynamics(
        ["0.9*x1 + 0.6*sin(0.1*x2) + 1.7*theta*u1", "0.9*x2 + 1.7*u2"],
        states=["x1", "x2"], inputs=["u1", "u2"], parameters=["theta"],
    )
    noise = ParametricMixture([0.8, 0.2], [["m1x", "m1y"], ["m2x", "m2y"]], 0.2 * np.eye(2))
    return UncertainSystem(
        dynamics, noise, Box([-6, -6], [6, 6]), Box([-1, -1], [1, 1]), parameters,
        regions=PACKAGE_DELIVERY_REGIONS, name="package-delivery",
    )


PACKAGE_DELIVERY = Case(
    name="package-delivery",
    description="the paper's package delivery: nonlinear, GMM noise, uncertain gain and means (Θ and Θ̄)",
    build_system=package_delivery_system,
    spec=PACKAGE_DELIVERY_SPEC,
    grid=(400, 400),
    input_levels=(3, 3),
    epsilon="auto",
    subcells=1,
    x0=[(-4.0, 4.0), (0.0, 0.0), (3.0, 3.0), (5.5, 0.0), (-3.0, -3.5), (2.0, -4.0)],
    horizon=60,
    mc_runs=2000,
    parameter_sets={"Theta": THETA, "Theta_tight": THETA_TIGHT},
    true_theta={"theta": 1.0, **_NOMINAL_MEANS},
    coupling_regions=(1, 4),
    feedback="auto",
    compare_couplings=True,
)
