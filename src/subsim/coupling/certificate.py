"""What a relation was certified for: grid, sub-cells, abstract inputs, nominal model, feedback.

A relation ``(ε, D, δ)`` is only a sub-simulation relation for the abstraction its
coupling was solved for: the residual box depends on the cell widths and the sub-cells,
δ1 on the abstract inputs and the nominal model, and the invariance on the interface
feedback K. :class:`Certification` records these facts when a coupling is certified, and
:meth:`Certification.check` refuses an abstraction that differs (DESIGN §5.3).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError

__all__ = ["Certification"]

#: Tolerances of the comparisons (the same numbers computed twice agree far better).
_RTOL, _ATOL = 1e-9, 1e-12


def _probe_points(grid) -> np.ndarray:
    """Cell centres at the first, middle and last cell of every axis (3ⁿ points, n ≤ 4)."""
    axes = []
    for d in range(grid.dim):
        c = grid.axis_centers(d)
        idx = sorted({0, len(c) // 2, len(c) - 1}) if grid.dim <= 4 else [0, len(c) - 1]
        axes.append(c[idx])
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def fingerprint(system, grid, inputs: np.ndarray) -> np.ndarray:
    """The nominal model as numbers: ``f`` at probe states × inputs, then the noise parameters."""
    x = _probe_points(grid)
    u = inputs[sorted({0, len(inputs) // 2, len(inputs) - 1})]
    xs, us = np.repeat(x, len(u), axis=0), np.tile(u, (len(x), 1))
    noise = system.noise
    return np.concatenate([system.mean(xs, us).ravel(), noise.weights.ravel(), noise.means.ravel(),
                           noise.covariances.ravel(), np.ravel(system.output_matrix)])


@dataclass(frozen=True, eq=False)
class Certification:
    """The abstraction a relation was certified for.

    Attributes
    ----------
    lower, upper : ndarray of shape (n,)
        The grid box.
    counts : tuple of int
        Cells per axis.
    subcells : int
        Sub-cell snapping factor s.
    inputs : ndarray of shape (U, m)
        The abstract input vectors (internal levels included for network subsystems).
    fingerprint : ndarray
        The nominal model at probe points (see :func:`fingerprint`).
    feedback : ndarray of shape (m_ext,) or None
        The bounds on ``|K e|`` per external input the coupling was solved with.
    external : tuple of int
        Components of the input vector the controller sets.
    gain : ndarray of shape (m_ext, n) or None
        The certified interface gain K (zeros for none); None if it was not recorded.
    """

    lower: np.ndarray
    upper: np.ndarray
    counts: tuple
    subcells: int
    inputs: np.ndarray
    fingerprint: np.ndarray
    feedback: np.ndarray | None = None
    external: tuple = ()
    gain: np.ndarray | None = None

    def with_gain(self, K, n: int) -> Certification:
        """The same certification with the interface gain the coupling certified (None: K = 0)."""
        from dataclasses import replace

        gain = np.zeros((len(self.external), n)) if K is None else np.array(K, dtype=float)
        return replace(self, gain=gain)

    @classmethod
    def of(cls, system, grid, inputs, subcells: int, feedback=None, external=None) -> Certification:
        """Record the abstraction of ``system`` on ``grid`` with ``inputs`` and ``subcells``.

        Raises
        ------
        ModelError
            If the abstract inputs, moved by the feedback bounds, leave the input space:
            the applied input ``û + K e`` must stay in U (DESIGN §5.2).
        """
        pts = np.atleast_2d(np.asarray(inputs, dtype=float))
        ext = tuple(range(pts.shape[1])) if external is None else tuple(int(i) for i in external)
        kmax = None
        if feedback is not None:
            kmax = np.asarray(feedback, dtype=float).reshape(-1)
            box = system.input_space
            lo, hi = box.lower[list(ext)], box.upper[list(ext)]
            ctrl = pts[:, list(ext)]
            if np.any(ctrl - kmax < lo - 1e-12) or np.any(ctrl + kmax > hi + 1e-12):
                raise ModelError(
                    f"abstract inputs moved by the feedback bounds {kmax.tolist()} leave the input "
                    f"space [{lo.tolist()}, {hi.tolist()}]: shrink the input levels by the feedback "
                    "share (subsim.problem.run.abstract_inputs does this)", argument="inputs")
        return cls(lower=np.array(grid.box.lower), upper=np.array(grid.box.upper),
                   counts=tuple(int(c) for c in grid.counts), subcells=int(subcells), inputs=pts.copy(),
                   fingerprint=fingerprint(system, grid, pts), feedback=kmax, external=ext)

    def check(self, abstraction, K) -> None:
        """Refuse an abstraction (or a feedback gain) this relation was not certified for.

        Raises
        ------
        ModelError
            Naming the first thing that differs: grid box, cell counts, sub-cells, the
            abstract inputs, the nominal model, or the interface feedback.
        """
        grid = abstraction.grid
        if tuple(grid.counts) != self.counts:
            raise ModelError(f"the relation was certified for a grid of {list(self.counts)} cells, the "
                             f"abstraction has {list(grid.counts)}", argument="relation")
        if not (np.allclose(grid.box.lower, self.lower, rtol=_RTOL, atol=_ATOL)
                and np.allclose(grid.box.upper, self.upper, rtol=_RTOL, atol=_ATOL)):
            raise ModelError(f"the relation was certified for the grid box [{self.lower.tolist()}, "
                             f"{self.upper.tolist()}], the abstraction grids [{grid.box.lower.tolist()}, "
                             f"{grid.box.upper.tolist()}]", argument="relation")
        if abstraction.subcells != self.subcells:
            raise ModelError(f"the relation was certified for {self.subcells} sub-cells, the abstraction "
                             f"uses {abstraction.subcells}", argument="relation")
        pts = abstraction.inputs.points
        if pts.shape != self.inputs.shape or not np.allclose(pts, self.inputs, rtol=_RTOL, atol=_ATOL):
            raise ModelError(f"the relation was certified for other abstract inputs ({self.inputs.shape[0]} "
                             f"of dimension {self.inputs.shape[1]}); the abstraction has {pts.shape[0]} of "
                             f"dimension {pts.shape[1]}", argument="relation")
        if not np.allclose(fingerprint(abstraction.system, grid, pts), self.fingerprint,
                           rtol=_RTOL, atol=_ATOL):
            raise ModelError("the relation was certified for another nominal model (its dynamics, noise "
                             "or output map differ from the abstraction's system)", argument="relation")
        if self.gain is not None:
            given = np.zeros(self.gain.shape) if K is None else np.asarray(K, dtype=float)
            if given.shape != self.gain.shape or not np.allclose(given, self.gain, rtol=_RTOL, atol=_ATOL):
                raise ModelError("the relation's feedback gain K differs from the one its coupling certified "
                                 "(a relation built by hand that drops or changes K?); build it with "
                                 "coupling.to_relation(...) or subsim.relation_for", argument="relation")
            return
        has_K = K is not None and np.any(np.asarray(K) != 0)
        if has_K and self.feedback is None:
            raise ModelError("the relation carries a feedback gain K but was certified without feedback",
                             argument="relation")
        if self.feedback is not None and np.any(self.feedback > 0) and not has_K:
            raise ModelError("the relation was certified with interface feedback but carries no gain K: "
                             "the refined controller would not apply u = û + K e; build the relation "
                             "with coupling.to_relation(...) or subsim.relation_for", argument="relation")

    def to_dict(self) -> dict:
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist(), "counts": list(self.counts),
                "subcells": self.subcells, "inputs": self.inputs.tolist(),
                "fingerprint": self.fingerprint.tolist(),
                "feedback": None if self.feedback is None else self.feedback.tolist(),
                "external": list(self.external),
                "gain": None if self.gain is None else self.gain.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping) -> Certification:
        try:
            return cls(lower=np.asarray(data["lower"], float), upper=np.asarray(data["upper"], float),
                       counts=tuple(data["counts"]), subcells=int(data["subcells"]),
                       inputs=np.atleast_2d(np.asarray(data["inputs"], float)),
                       fingerprint=np.asarray(data["fingerprint"], float),
                       feedback=None if data.get("feedback") is None else np.asarray(data["feedback"], float),
                       external=tuple(data.get("external", ())),
                       gain=None if data.get("gain") is None else np.atleast_2d(np.asarray(data["gain"], float)))
        except KeyError as exc:
            raise ModelError(f"certification dictionary lacks the key {exc}", argument="data") from exc

    def __repr__(self) -> str:
        fb = "" if self.feedback is None else f", feedback {self.feedback.tolist()}"
        return (f"Certification(grid {'x'.join(map(str, self.counts))}, s={self.subcells}, "
                f"{self.inputs.shape[0]} inputs{fb})")
