"""Couplings and the sub-simulation relation (docs/method.md §5).

Gridding (ε2, δ2): :func:`gridding_coupling` (linear, LMI) and
:func:`nonlinear_gridding_coupling` (piecewise linearisation with a rigorous remainder).
Mixture and parameters (δ1): :func:`coupling_delta` (corrected overlap) and
:func:`parametric_delta` (sup over Θ by vertex enumeration where exact).
Beyond the paper: :func:`joint_relation` (one coupling for grid and parameters, docs/method.md
§5.4), :func:`growing_relation` (box relations that grow over a horizon, §5.5) and
:func:`reduction_relation` (the output error between a full linear model and its reduced
model over a horizon, §5.8), and :func:`mean_levels` and :func:`parameter_levels` (levels of the uncertain noise means
and sub-boxes of Θ that a growing relation couples with, §5.9).
Relation: :class:`Relation` (ε, D, δ over cells and inputs; transitivity by ``compose``),
carrying the :class:`Certification` of the abstraction it holds for;
:func:`relation_for` builds the one a model needs.
"""

from .gridding import GriddingCoupling, feasible_epsilon_range, gridding_coupling
from .mixture import component_overlap, coupling_delta, mahalanobis_shift, robust_coupling_delta
from .nonlinear import nonlinear_epsilon_min, nonlinear_gridding_coupling
from .parametric import parametric_delta
from .certificate import Certification
from .growing import GrowingRelation, growing_relation
from .levels import MeanLevels, ParameterLevels, mean_levels, parameter_levels
from .joint import joint_epsilon_min, joint_relation
from .relate import relation_for
from .report import CouplingReport
from .relation import Relation
from .reduction import ReductionRelation, reduction_relation

__all__ = [
    "GriddingCoupling",
    "gridding_coupling",
    "feasible_epsilon_range",
    "nonlinear_gridding_coupling",
    "nonlinear_epsilon_min",
    "component_overlap",
    "coupling_delta",
    "robust_coupling_delta",
    "mahalanobis_shift",
    "parametric_delta",
    "Relation",
    "Certification",
    "MeanLevels",
    "mean_levels",
    "ParameterLevels",
    "parameter_levels",
    "joint_relation",
    "joint_epsilon_min",
    "growing_relation",
    "GrowingRelation",
    "relation_for",
    "CouplingReport",
    "ReductionRelation",
    "reduction_relation",
]
