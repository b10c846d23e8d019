"""Parameter sets Θ: boxes over named parameters with a nominal point θ̂ (docs/method.md §2)."""

from __future__ import annotations

from collections.abc import Mapping
from itertools import product

import numpy as np

from ..errors import ModelError

__all__ = ["ParameterBox"]


class ParameterBox:
    """Box ``Θ = Π_j [lower_j, upper_j]`` over named scalar parameters, with a nominal θ̂ ∈ Θ.

    Parameters
    ----------
    bounds : mapping of str to (float, float)
        Interval of each parameter; a single float is a known (fixed) value.
    nominal : mapping of str to float
        Nominal value of each parameter; must lie in its interval.

    Raises
    ------
    ModelError
        If a bound is empty or not finite, a nominal value is missing or outside
        its interval, or the nominal names an unknown parameter.

    Examples
    --------
    >>> box = ParameterBox({"a": (0.95, 1.05), "b": 0.5}, nominal={"a": 0.99, "b": 0.5})
    >>> len(box.vertices())
    2
    """

    def __init__(self, bounds: Mapping[str, object], nominal: Mapping[str, float]):
        self.lower: dict[str, float] = {}
        self.upper: dict[str, float] = {}
        for name, b in bounds.items():
            if not isinstance(name, str) or not name.isidentifier():
                raise ModelError(f"parameter names must be identifiers, got {name!r}", argument="bounds")
            lo, hi = (b, b) if np.isscalar(b) else tuple(b)
            lo, hi = float(lo), float(hi)
            if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
                raise ModelError(f"parameter {name!r} has an empty or non-finite interval [{lo}, {hi}]",
                                 argument="bounds")
            self.lower[name], self.upper[name] = lo, hi
        unknown = set(nominal) - set(self.lower)
        if unknown:
            raise ModelError(f"nominal names unknown parameters {sorted(unknown)}", argument="nominal")
        self.nominal: dict[str, float] = {}
        for name in self.lower:
            if name not in nominal:
                raise ModelError(f"nominal value of parameter {name!r} is missing", argument="nominal")
            v = float(nominal[name])
            if not self.lower[name] <= v <= self.upper[name]:
                raise ModelError(
                    f"nominal {name} = {v} lies outside Θ: [{self.lower[name]}, {self.upper[name]}]",
                    argument="nominal",
                )
            self.nominal[name] = v

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.lower)

    @property
    def uncertain(self) -> tuple[str, ...]:
        """Names of the parameters whose interval has positive width."""
        return tuple(n for n in self.lower if self.upper[n] > self.lower[n])

    def complete(self, theta: Mapping[str, float] | None) -> dict[str, float]:
        """``theta`` with missing parameters filled from the nominal; unknown names refused.

        Parameters
        ----------
        theta : mapping of str to float, or None
            Values of some of the parameters.
        """
        theta = dict(theta or {})
        unknown = set(theta) - set(self.lower)
        if unknown:
            raise ModelError(
                f"unknown parameters {sorted(unknown)}; the model's parameters are {list(self.names)}",
                argument="theta",
            )
        return {**self.nominal, **{k: float(v) for k, v in theta.items()}}

    def contains(self, theta: Mapping[str, float], *, tol: float = 1e-12) -> bool:
        """Whether ``theta`` (completed from the nominal) lies in the box.

        Parameters
        ----------
        theta : mapping of str to float
            Values of some of the parameters (the others nominal).
        tol : float, default 1e-12
            Slack allowed on every bound.
        """
        full = self.complete(theta)
        return all(self.lower[k] - tol <= v <= self.upper[k] + tol for k, v in full.items())

    def vertices(self, names=None) -> list[dict[str, float]]:
        """All vertices over the uncertain parameters in ``names`` (default all); others nominal.

        Parameters
        ----------
        names : sequence of str, optional
            The parameters to vary (default all).
        """
        names = [n for n in (names or self.names) if n in self.uncertain]
        out = []
        for corner in product(*((self.lower[n], self.upper[n]) for n in names)):
            out.append({**self.nominal, **dict(zip(names, corner))})
        return out

    def to_dict(self) -> dict:
        return {"bounds": {k: [self.lower[k], self.upper[k]] for k in self.names}, "nominal": self.nominal}

    def __repr__(self) -> str:
        parts = ", ".join(
            f"{k}={self.nominal[k]:g}" if k not in self.uncertain
            else f"{k}∈[{self.lower[k]:g}, {self.upper[k]:g}] (nominal {self.nominal[k]:g})"
            for k in self.names
        )
        return f"ParameterBox({parts})"
