"""Problems as data, and the runners (DESIGN §11).

``file`` reads problem files, ``solve`` is the one call from a problem to a guarantee,
``check`` estimates a problem's cost; ``run`` and ``run_network`` run a monolithic or a
network problem end to end (coupling, abstraction, synthesis, Monte Carlo validation,
summary.json), with their figures in ``plotting`` and ``plotting_network``.
"""

from .file import Problem, load_problem, parse_problem
from .solve import Solution, solve

__all__ = ["Problem", "load_problem", "parse_problem", "Solution", "solve"]
