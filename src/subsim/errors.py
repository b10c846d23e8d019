"""Exceptions raised by subsim.

Every error subclasses a built-in exception (mostly :class:`ValueError`) so that
callers can catch it the usual way, and carries the offending data as attributes.
"""

from __future__ import annotations

__all__ = [
    "SubsimError",
    "ModelError",
    "DynamicsError",
    "SpecificationError",
    "InfeasibleCouplingError",
    "GridTooLargeError",
    "ProblemFileError",
]


class SubsimError(Exception):
    """Base class of all subsim errors."""


class ModelError(SubsimError, ValueError):
    """A model, region, noise or parameter argument is invalid.

    Parameters
    ----------
    message : str
        What is wrong.

    Attributes
    ----------
    argument : str or None
        Name of the argument that is wrong.
    """

    def __init__(self, message: str, *, argument: str | None = None):
        super().__init__(message)
        self.argument = argument


class DynamicsError(ModelError):
    """The dynamics returned values that cannot be used (NaN, inf, wrong shape).

    Parameters
    ----------
    message : str
        What is wrong.
    argument : str, optional
        Name of the argument that is wrong.
    """


class SpecificationError(SubsimError, ValueError):
    """An scLTL formula cannot be parsed or is not co-safe.

    Parameters
    ----------
    message : str
        What is wrong; the position and the formula are appended.

    Attributes
    ----------
    formula : str
        The formula as given.
    position : int or None
        0-based character offset of the problem in ``formula``.
    """

    def __init__(self, message: str, *, formula: str = "", position: int | None = None):
        if position is not None and formula:
            pointer = " " * position + "^"
            message = f"{message} (at position {position})\n  {formula}\n  {pointer}"
        super().__init__(message)
        self.formula = formula
        self.position = position


class InfeasibleCouplingError(SubsimError, ValueError):
    """No coupling exists for the requested precision ε.

    Parameters
    ----------
    message : str
        What is wrong; the feasible range is appended when known.

    Attributes
    ----------
    epsilon : float
        The requested ε.
    feasible_range : tuple of float or None
        ``(eps_min, eps_max)``: the ε values for which a coupling exists
        (``eps_max`` may be ``inf``), when it could be determined.
    """

    def __init__(self, message: str, *, epsilon: float, feasible_range=None):
        if feasible_range is not None:
            lo, hi = feasible_range
            message = f"{message}; feasible range of epsilon is [{lo:.6g}, {hi:.6g}]"
        super().__init__(message)
        self.epsilon = epsilon
        self.feasible_range = feasible_range


class GridTooLargeError(SubsimError, MemoryError):
    """The requested abstraction would not fit in the memory budget.

    Parameters
    ----------
    message : str
        What is wrong; the two sizes are appended.

    Attributes
    ----------
    required_bytes : int
        Estimated memory the abstraction and synthesis would need.
    limit_bytes : int
        The budget it was compared against.
    """

    def __init__(self, message: str, *, required_bytes: int, limit_bytes: int):
        message = (
            f"{message}: needs about {required_bytes / 2**30:.2f} GiB, "
            f"limit is {limit_bytes / 2**30:.2f} GiB"
        )
        super().__init__(message)
        self.required_bytes = required_bytes
        self.limit_bytes = limit_bytes


class ProblemFileError(ModelError):
    """A problem file (docs/method.md §11) has an unknown, missing or invalid key.

    Parameters
    ----------
    message : str
        What is wrong; the file, line and key are prepended.

    Attributes
    ----------
    path : str
        The file (or ``"<string>"``).
    key : str
        The dotted key, e.g. ``"noise[1].std"``.
    line : int or None
        1-based line of the key in the file, where it could be found.
    """

    def __init__(self, message: str, *, path: str = "<string>", key: str = "", line: int | None = None):
        where = f"{path}:{line}" if line else path
        super().__init__(f"{where}: {key + ': ' if key else ''}{message}", argument=key or None)
        self.path = path
        self.key = key
        self.line = line
