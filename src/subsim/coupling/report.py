"""What a relation construction says of the relation it built: :class:`CouplingReport`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CouplingReport"]

#: The δ ranges of a report, by field, under the names summaries give them.
_RANGES = (("delta", "delta_range"), ("delta_joint", "delta_joint_range"),
           ("delta_transitive", "delta_transitive_range"), ("delta1", "delta1_range"), ("delta2", "delta2_range"))


def _range(values) -> tuple[float, float] | None:
    if values is None:
        return None
    values = np.asarray(values, dtype=float)
    return float(values.min()), float(values.max())


@dataclass(frozen=True, eq=False)
class CouplingReport:
    """The account of one relation construction: which one ran, why, and its δ over cells and inputs.

    What :func:`~subsim.coupling.relate.relate` and
    :func:`~subsim.coupling.relate.relation_for` return beside the relation. The relation
    alone carries the guarantee; the report explains it (summaries, logs, the design search).

    Attributes
    ----------
    construction : str
        The construction that built the relation (``"gridding"``, ``"transitive"``, ``"joint"``,
        ``"growing"``, or a registered one); differs from the one asked for when it fell back.
    why : str
        Why this construction, in a sentence.
    delta : tuple of float, optional
        ``(min, max)`` of the relation's δ over the cells and inputs.
    delta1, delta2 : tuple of float, optional
        Ranges of the parametric δ1 and of the gridding δ2 (transitive and joint).
    delta_joint, delta_transitive : tuple of float, optional
        The joint coupling's own δ and the transitive δ1 + δ2 it is compared with.
    choices : dict, optional
        The joint coupling's count of (piece, input) pairs per choice.
    residual : ndarray, optional
        The residual half-widths the gridding coupling pays for.
    gridding : GriddingCoupling, optional
        The gridding coupling the relation is built on.
    candidates : list of dict, optional
        The candidates a construction tried (a growing relation's feedback search).
    details : dict
        The construction's own numbers, JSON-ready (a joint coupling's carried shares,
        a growing relation's first and last boxes, ...).
    """

    construction: str
    why: str = ""
    delta: tuple[float, float] | None = None
    delta1: tuple[float, float] | None = None
    delta2: tuple[float, float] | None = None
    delta_joint: tuple[float, float] | None = None
    delta_transitive: tuple[float, float] | None = None
    choices: dict | None = None
    residual: np.ndarray | None = None
    gridding: object | None = None
    candidates: list | None = None
    details: dict = field(default_factory=dict)

    def __post_init__(self):
        for name, _ in _RANGES:
            object.__setattr__(self, name, _range(getattr(self, name)))
        if self.residual is not None:
            object.__setattr__(self, "residual", np.asarray(self.residual, dtype=float))

    def ranges(self) -> dict[str, list[float]]:
        """The δ ranges present, as ``{"delta_range": [lo, hi], "delta1_range": ..., ...}``."""
        return {key: list(getattr(self, name)) for name, key in _RANGES if getattr(self, name) is not None}

    def with_candidates(self, candidates: list) -> CouplingReport:
        """This report with the candidates a search tried.

        Parameters
        ----------
        candidates : list of dict
            The candidates tried, one dict per candidate; they replace the report's ``candidates``.

        Returns
        -------
        CouplingReport
            A new report, equal to this one but for ``candidates``; this one is unchanged.
        """
        return CouplingReport(**{**self.__dict__, "candidates": candidates})
