"""Problems as data, and the pipeline from a problem to a guarantee (docs/architecture.md).

``problem`` holds the :class:`Problem` and :class:`NetworkProblem` types and ``file`` reads
them from problem files; ``plan`` merges a caller's options in and checks them; ``solve``
(and ``solve_network``) computes the bounds and controllers and writes nothing, and returns a
``solution``; ``reporter``
(and ``reporter_network``) runs the Monte Carlo checks and writes ``summary.json``, the
arrays and the figures (``plotting``, ``plotting_network``); ``pipeline.run`` is the three in
a row, as ``subsim run`` does it; ``check`` estimates a problem's cost.
"""

from .file import load_problem, parse_problem
from .plan import NetworkPlan, Plan, make_plan
from .problem import NetworkProblem, Problem
from .reporter import report
from .pipeline import run
from .solution import NetworkRun, SetSolution, Solution
from .simulate import simulate_saved
from .solve import solve

__all__ = ["Problem", "NetworkProblem", "load_problem", "parse_problem", "Plan", "NetworkPlan", "make_plan",
           "Solution", "SetSolution", "NetworkRun", "solve", "report", "run", "simulate_saved"]
