"""Problems as data (DESIGN §11): problem files, and one call from a problem to a guarantee."""

from .file import Problem, load_problem, parse_problem
from .solve import Solution, solve

__all__ = ["Problem", "load_problem", "parse_problem", "Solution", "solve"]
