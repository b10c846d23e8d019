"""Built-in case studies, by command-line name.

Every case is a problem file (docs/method.md §11) shipped as package data in ``problems/``;
``subsim show NAME`` prints one.
"""

from importlib import resources

from ..problem.problem import Problem, NetworkProblem
from ..problem.file import parse_problem

__all__ = ["CASES", "get_case", "problem_text", "PROBLEM_FILES"]

#: The built-in problem files, in the order ``subsim list`` shows them.
PROBLEM_FILES = ("package-delivery", "package-delivery-from-data", "package-delivery-lti", "carpark2d", "car-platoon",
                 "cyclic-pair")


def problem_text(name: str) -> str:
    """The text of a built-in problem file.

    Parameters
    ----------
    name : str
        Name of a built-in problem file, without the ``.toml`` suffix.
    """
    return resources.files(__package__).joinpath("problems", f"{name}.toml").read_text()


def _load(name: str) -> Problem | NetworkProblem:
    # the real path, so that a [data] csv next to the file is found
    return parse_problem(problem_text(name), path=str(resources.files(__package__).joinpath("problems",
                                                                                          f"{name}.toml")))


def __getattr__(name: str):
    # CASES is read from the problem files on first use (the from-data case fits its Θ when read)
    if name == "CASES":
        globals()["CASES"] = {name: _load(name) for name in PROBLEM_FILES}
        return globals()["CASES"]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def get_case(name: str) -> Problem | NetworkProblem:
    """Look up a built-in case by name.

    Parameters
    ----------
    name : str
        Name of a built-in problem file (see :data:`PROBLEM_FILES`).
    """
    cases = globals().get("CASES") or __getattr__("CASES")
    try:
        return cases[name]
    except KeyError:
        raise KeyError(f"unknown case {name!r}; known cases: {', '.join(cases)}") from None
