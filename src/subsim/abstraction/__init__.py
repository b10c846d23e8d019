"""Finite grid abstraction: grid, transition operator, robust labels, export."""

from .abstraction import GridAbstraction, abstract
from .export import read_drn, write_drn, write_prism
from .grid import Grid, InputSet
from .labels import RobustLabelling
from .memory import check_memory, estimate_memory
from .operator import TransitionOperator
from .sizing import Budget, GridChoice, choose_grid

__all__ = [
    "Grid",
    "InputSet",
    "TransitionOperator",
    "RobustLabelling",
    "GridAbstraction",
    "abstract",
    "estimate_memory",
    "check_memory",
    "Budget",
    "GridChoice",
    "choose_grid",
    "write_drn",
    "read_drn",
    "write_prism",
]
