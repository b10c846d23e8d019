"""subsim: controllers with formal guarantees for stochastic systems with partly known models.

The package follows the pipeline of docs/method.md §1; each stage is a function a user can call
on its own, and each intermediate object can be saved and loaded back.
"""

# Threads first: the OpenMP layer reads its wait policy when it loads (subsim/threads.py)
from .threads import set_threads

# Modelling: regions, noise, systems, parameters and uncertainty
from .geometry import Box, Region
from .models import (
    GaussianMixture,
    LinearSystem,
    ParameterBox,
    ParametricMixture,
    SymbolicDynamics,
    System,
    UncertainSystem,
)

# Specification: scLTL formula -> DFA
from .spec import DFA, parse, to_dfa

# Abstraction: grid, inputs, transition operator, robust labels
from .abstraction import (Budget, Grid, GridAbstraction, InputSet, RobustLabelling, TransitionOperator, abstract,
                          choose_grid)

# Coupling: (ε, δ) relations between abstraction and model
from .coupling import (
    Certification,
    GriddingCoupling,
    GrowingRelation,
    Relation,
    coupling_delta,
    feasible_epsilon_range,
    gridding_coupling,
    growing_relation,
    joint_relation,
    nonlinear_gridding_coupling,
    parametric_delta,
    relation_for,
    CouplingReport,
)

# Synthesis: robust value iteration over the product with the DFA
from .synthesis import RobustValueIteration, SynthesisProblem, SynthesisResult, synthesize

# Design choices made for the user: ε and the feedback share
from .synthesis.design import abstract_inputs, choose_design

# Controller: refinement, closed loop, Monte Carlo validation
from .controller import MonteCarloEstimate, RefinedController, clopper_pearson, monte_carlo, simulate

# Data: parameter sets Θ and noise mixtures learned from observed transitions
from .data import fit_linear_in_parameters, fit_noise_mixture, merge_boxes

# Networks: subsystems, wires, local synthesis, global guarantee, closed loop
from .network import (
    LocalDesign,
    Network,
    NetworkResult,
    Subsystem,
    Wire,
    global_lower_bound,
    monte_carlo_network,
    simulate_network,
    synthesize_network,
)

# Problems as data: problem files and one call from a problem to a guarantee
from .problem import NetworkProblem, Problem, Solution, load_problem, make_plan, report, solve

from .errors import (
    GridTooLargeError,
    ProblemFileError,
    InfeasibleCouplingError,
    ModelError,
    SpecificationError,
    SubsimError,
)

__version__ = "0.1.0"

__all__ = [
    "set_threads",
    "Box", "Region", "GaussianMixture", "System", "LinearSystem", "SymbolicDynamics", "ParameterBox",
    "ParametricMixture", "UncertainSystem",
    "DFA", "parse", "to_dfa",
    "Grid", "InputSet", "TransitionOperator", "RobustLabelling", "GridAbstraction", "abstract", "Budget", "choose_grid",
    "GriddingCoupling", "gridding_coupling", "feasible_epsilon_range", "nonlinear_gridding_coupling",
    "coupling_delta", "parametric_delta", "joint_relation", "growing_relation", "GrowingRelation",
    "relation_for", "CouplingReport", "Relation", "Certification",
    "SynthesisProblem", "RobustValueIteration", "SynthesisResult", "synthesize",
    "abstract_inputs", "choose_design",
    "RefinedController", "simulate", "monte_carlo", "MonteCarloEstimate", "clopper_pearson",
    "fit_linear_in_parameters", "fit_noise_mixture", "merge_boxes",
    "Subsystem", "Wire", "Network", "LocalDesign", "NetworkResult", "synthesize_network",
    "global_lower_bound", "simulate_network", "monte_carlo_network",
    "Problem", "NetworkProblem", "Solution", "load_problem", "make_plan", "solve", "report",
    "SubsimError", "ModelError", "SpecificationError", "InfeasibleCouplingError", "GridTooLargeError",
    "ProblemFileError",
]
