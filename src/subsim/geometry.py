"""Regions of the state and output spaces: axis-aligned boxes and unions of boxes.

Labels of a specification are regions of the output space; the robust synthesis
needs, for every grid cell, whether *all*, *some* or *none* of the outputs within
distance ε of the cell's output lie in a region (docs/method.md §3, "Labels").
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from itertools import product

import numpy as np

from ._validation import as_float_array
from .errors import ModelError

__all__ = ["Box", "Region", "as_region", "letters"]


class Box:
    """Closed axis-aligned box ``{x : lower <= x <= upper}``.

    Parameters
    ----------
    lower, upper : array_like of shape (n,)
        Corner coordinates; ``lower <= upper`` elementwise.

    Examples
    --------
    >>> b = Box([0, 0], [1, 2])
    >>> b.contains([[0.5, 1.0], [2.0, 0.0]]).tolist()
    [True, False]
    """

    def __init__(self, lower: Sequence[float], upper: Sequence[float]):
        lo = as_float_array(lower, "lower", ndim=1)
        hi = as_float_array(upper, "upper", shape=lo.shape)
        if lo.size == 0:
            raise ModelError("a Box needs at least one dimension", argument="lower")
        if np.any(lo > hi):
            bad = int(np.argmax(lo > hi))
            raise ModelError(
                f"Box lower bound exceeds upper bound on axis {bad}: {lo[bad]} > {hi[bad]}",
                argument="lower",
            )
        self.lower = lo
        self.upper = hi

    @property
    def dim(self) -> int:
        """Number of dimensions."""
        return self.lower.size

    @property
    def widths(self) -> np.ndarray:
        """Side lengths ``upper - lower``."""
        return self.upper - self.lower

    @property
    def center(self) -> np.ndarray:
        """Centre point."""
        return 0.5 * (self.lower + self.upper)

    def vertices(self) -> np.ndarray:
        """All ``2**n`` corners, array of shape (2**n, n)."""
        return np.array(list(product(*zip(self.lower, self.upper))), dtype=float)

    def _points(self, points) -> np.ndarray:
        pts = np.asarray(points, dtype=float)
        if pts.shape[-1] != self.dim:
            raise ModelError(
                f"points must have last dimension {self.dim}, found shape {pts.shape}",
                argument="points",
            )
        return pts

    def contains(self, points) -> np.ndarray:
        """Boolean array: which of ``points`` (shape (..., n)) lie in the closed box.

        Parameters
        ----------
        points : array_like of shape (..., n)
            Points to test.
        """
        pts = self._points(points)
        return np.all((pts >= self.lower) & (pts <= self.upper), axis=-1)

    def distance(self, points) -> np.ndarray:
        """Euclidean distance from each point to the box (0 inside).

        Parameters
        ----------
        points : array_like of shape (..., n)
            Points to measure.
        """
        pts = self._points(points)
        gap = np.maximum(self.lower - pts, 0.0) + np.maximum(pts - self.upper, 0.0)
        return np.sqrt(np.sum(gap**2, axis=-1))

    def depth(self, points) -> np.ndarray:
        """Distance from each point to the complement of the box (<= 0 outside).

        Parameters
        ----------
        points : array_like of shape (..., n)
            Points to measure.
        """
        pts = self._points(points)
        return np.min(np.minimum(pts - self.lower, self.upper - pts), axis=-1)

    def contains_box(self, points, halfwidths) -> np.ndarray:
        """Whether the box ``point ± halfwidths`` lies in this box, per point.

        Negative half-widths test whether the point lies in the box inflated by them.

        Parameters
        ----------
        points : array_like of shape (..., n)
            Centres of the boxes to test.
        halfwidths : array_like of shape (n,) or (..., n)
            Half-widths of those boxes.
        """
        pts = self._points(points)
        h = np.asarray(halfwidths, dtype=float)
        return np.all((pts - h >= self.lower) & (pts + h <= self.upper), axis=-1)

    def is_subset_of(self, other: "Box") -> bool:
        """Whether this box lies inside ``other``.

        Parameters
        ----------
        other : Box
            The enclosing candidate.
        """
        return bool(np.all(self.lower >= other.lower) and np.all(self.upper <= other.upper))

    def to_dict(self) -> dict:
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist()}

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Box)
            and np.array_equal(self.lower, other.lower)
            and np.array_equal(self.upper, other.upper)
        )

    def __hash__(self) -> int:
        return hash((self.lower.tobytes(), self.upper.tobytes()))

    def __repr__(self) -> str:
        sides = " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(self.lower, self.upper))
        return f"Box({sides})"


class Region:
    """Finite union of closed boxes of one dimension.

    Parameters
    ----------
    boxes : iterable of Box
        The boxes; at least one.
    """

    def __init__(self, boxes: Iterable[Box]):
        self.boxes = tuple(boxes)
        if not self.boxes:
            raise ModelError("a Region needs at least one box", argument="boxes")
        if not all(isinstance(b, Box) for b in self.boxes):
            raise ModelError("a Region is made of Box objects", argument="boxes")
        dims = {b.dim for b in self.boxes}
        if len(dims) != 1:
            raise ModelError(f"all boxes of a Region must have one dimension, found {sorted(dims)}",
                             argument="boxes")

    @property
    def dim(self) -> int:
        return self.boxes[0].dim

    def contains(self, points) -> np.ndarray:
        """Which points lie in the union.

        Parameters
        ----------
        points : array_like of shape (..., n)
            Points to test.
        """
        return np.any([b.contains(points) for b in self.boxes], axis=0)

    def intersects_ball(self, points, radius) -> np.ndarray:
        """Whether the closed ball of ``radius`` around each point meets the region.

        A scalar radius is the Euclidean ball (exact for a union of boxes). An array of
        per-axis radii ε_i (docs/method.md §5.6) is the box ``∏ [−ε_i, ε_i]``, which contains the
        relation's output ellipse: "meets" is then reported at least as often as for the
        ellipse, the safe direction for robust labelling.

        Parameters
        ----------
        points : array_like of shape (..., n)
            Centres of the balls.
        radius : float or array_like of shape (n,)
            Radius, or one radius per axis.
        """
        r = np.asarray(radius, dtype=float)
        if r.ndim == 0:
            return np.any([b.distance(points) <= r for b in self.boxes], axis=0)
        return np.any([b.contains_box(points, -r) for b in self.boxes], axis=0)

    def contains_ball(self, points, radius) -> np.ndarray:
        """Whether the ball of ``radius`` around each point lies in one box of the region.

        Conservative for unions (a ball covered only by several boxes together
        reports False), which is the safe direction for robust labelling. Per-axis radii
        test the box ``∏ [−ε_i, ε_i]`` (exact for the box, conservative for the ellipse
        inside it).

        Parameters
        ----------
        points : array_like of shape (..., n)
            Centres of the balls.
        radius : float or array_like of shape (n,)
            Radius, or one radius per axis.
        """
        r = np.asarray(radius, dtype=float)
        if r.ndim == 0:
            return np.any([b.depth(points) >= r for b in self.boxes], axis=0)
        return np.any([b.contains_box(points, r) for b in self.boxes], axis=0)

    def bounding_box(self) -> Box:
        lo = np.min([b.lower for b in self.boxes], axis=0)
        hi = np.max([b.upper for b in self.boxes], axis=0)
        return Box(lo, hi)

    def is_subset_of(self, box: Box) -> bool:
        """Whether every box of the region lies inside ``box``.

        Parameters
        ----------
        box : Box
            The enclosing candidate.
        """
        return all(b.is_subset_of(box) for b in self.boxes)

    def to_dict(self) -> dict:
        return {"boxes": [b.to_dict() for b in self.boxes]}

    @classmethod
    def from_dict(cls, data: dict) -> "Region":
        """Rebuild from the output of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            The output of :meth:`to_dict`.
        """
        return cls(Box(b["lower"], b["upper"]) for b in data["boxes"])

    def __repr__(self) -> str:
        return "Region(" + " | ".join(repr(b) for b in self.boxes) + ")"


def as_region(value, name: str = "region") -> Region:
    """Accept a Region, a Box, a list of Boxes or a ``(lower, upper)`` pair.

    Parameters
    ----------
    value : Region, Box, list of Box, or (lower, upper)
        The region to accept.
    name : str, default 'region'
        Name of the argument, for the error message.
    """
    if isinstance(value, Region):
        return value
    if isinstance(value, Box):
        return Region([value])
    if isinstance(value, (list, tuple)) and value and all(isinstance(b, Box) for b in value):
        return Region(value)
    try:
        lower, upper = value
        return Region([Box(lower, upper)])
    except (TypeError, ValueError) as exc:
        raise ModelError(
            f"{name} must be a Region, a Box, a list of Boxes or a (lower, upper) pair, got {value!r}",
            argument=name,
        ) from exc


def letters(regions, points) -> np.ndarray:
    """Letter of each point: the bitmask over ``regions`` (in their order) of the regions containing it.

    Parameters
    ----------
    regions : mapping of str to Region
        Labelled regions; bit i stands for the i-th.
    points : array_like of shape (..., p)

    Returns
    -------
    ndarray of int, shape (...)
    """
    pts = np.asarray(points, dtype=float)
    code = np.zeros(pts.shape[:-1], dtype=np.int64)
    for bit, region in enumerate(regions.values()):
        code |= region.contains(pts).astype(np.int64) << bit
    return code
