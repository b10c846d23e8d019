"""Uniform grids of cells over a box, and finite input sets (docs/method.md §4)."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import product

import numpy as np

from .._validation import as_float_array, check_positive_int
from ..errors import ModelError
from ..geometry import Box

__all__ = ["Grid", "InputSet", "level_grid", "residual_halfwidths"]


class Grid:
    """Uniform grid of ``counts[d]`` cells per axis over a box.

    Cells are indexed in C order (last axis fastest). Cell ``i`` along axis ``d``
    covers ``[lower_d + i g_d, lower_d + (i+1) g_d]`` with centre
    ``lower_d + (i + 1/2) g_d``.

    Parameters
    ----------
    box : Box
        The gridded box (the bounding box of the state space).
    counts : sequence of int
        Number of cells per axis.

    Examples
    --------
    >>> g = Grid(Box([0, 0], [1, 2]), (2, 4))
    >>> g.n_cells, g.widths.tolist()
    (8, [0.5, 0.5])
    """

    def __init__(self, box: Box, counts: Sequence[int]):
        if not isinstance(box, Box):
            raise ModelError("box must be a Box", argument="box")
        counts = tuple(check_positive_int(c, "grid") for c in np.atleast_1d(counts).tolist())
        if len(counts) != box.dim:
            raise ModelError(
                f"grid needs one cell count per state axis ({box.dim}), got {len(counts)}",
                argument="grid",
            )
        if np.any(box.widths <= 0):
            raise ModelError("the gridded box must have positive width on every axis", argument="box")
        self.box = box
        self.counts = counts
        self.widths = box.widths / np.array(counts)
        self.widths.setflags(write=False)

    @property
    def dim(self) -> int:
        return len(self.counts)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.counts))

    def axis_centers(self, d: int) -> np.ndarray:
        """Cell centres along axis ``d``.

        Parameters
        ----------
        d : int
            Axis index.
        """
        return self.box.lower[d] + (np.arange(self.counts[d]) + 0.5) * self.widths[d]

    def centers(self) -> np.ndarray:
        """Cell centres in flat order, shape (n_cells, n)."""
        mesh = np.meshgrid(*(self.axis_centers(d) for d in range(self.dim)), indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)

    def multi_index(self, points) -> np.ndarray:
        """Integer cell coordinates of ``points`` (..., n); may lie outside [0, counts).

        Parameters
        ----------
        points : array_like of shape (..., n)
            Points of the state space.
        """
        pts = np.asarray(points, dtype=float)
        return np.floor((pts - self.box.lower) / self.widths).astype(np.int64)

    def flat_index(self, multi) -> np.ndarray:
        """Flat index of in-range cell coordinates, -1 where out of range.

        Parameters
        ----------
        multi : array_like of int, shape (..., n)
            Cell coordinates per axis.
        """
        multi = np.asarray(multi, dtype=np.int64)
        counts = np.array(self.counts)
        inside = np.all((multi >= 0) & (multi < counts), axis=-1)
        clipped = np.clip(multi, 0, counts - 1)
        flat = np.ravel_multi_index(tuple(np.moveaxis(clipped, -1, 0)), self.counts)
        return np.where(inside, flat, -1)

    def locate(self, points) -> np.ndarray:
        """Flat index of the cell containing each point (-1 outside the box).

        Points on the upper boundary belong to the last cell.

        Parameters
        ----------
        points : array_like of shape (..., n)
            Points of the state space.
        """
        pts = np.asarray(points, dtype=float)
        multi = self.multi_index(pts)
        on_top = pts == self.box.upper
        multi = np.where(on_top, np.array(self.counts) - 1, multi)
        return self.flat_index(multi)

    def to_dict(self) -> dict:
        return {"box": self.box.to_dict(), "counts": list(self.counts)}

    @classmethod
    def from_dict(cls, data: dict) -> "Grid":
        """Rebuild from the output of :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            The output of :meth:`to_dict`.
        """
        return cls(Box(**data["box"]), data["counts"])

    def __repr__(self) -> str:
        return f"Grid({' x '.join(map(str, self.counts))} = {self.n_cells} cells over {self.box!r})"


class InputSet:
    """Finite set of abstract inputs Û, possibly a product of controller and adversary levels.

    Parameters
    ----------
    points : array_like of shape (n_inputs, m)
        The input vectors. With ``adversarial = a > 1`` they are ordered
        controller-major: point ``i * a + j`` is controller choice i with
        adversary level j.
    adversarial : int, default 1
        Number of adversarial levels per controller choice (internal inputs of a
        network subsystem, docs/method.md §7); the synthesis takes the min over them.
    external : sequence of int, optional
        Components of the input vector the controller sets (default: all), in increasing order.

    Raises
    ------
    ModelError
        If the number of points is not a multiple of ``adversarial``, the controller
        part of the points is not the same across adversary levels, or ``external`` is
        not a set of distinct indices in increasing order.
    """

    def __init__(self, points, *, adversarial: int = 1, external=None):
        pts = as_float_array(points, "inputs", ndim=2)
        if pts.shape[0] == 0:
            raise ModelError("the input set is empty", argument="inputs")
        a = check_positive_int(adversarial, "adversarial")
        if pts.shape[0] % a:
            raise ModelError(f"{pts.shape[0]} inputs are not a multiple of {a} adversarial levels",
                             argument="adversarial")
        ext = tuple(range(pts.shape[1])) if external is None else tuple(int(i) for i in external)
        if any(not 0 <= i < pts.shape[1] for i in ext) or len(set(ext)) != len(ext):
            raise ModelError(f"external components {ext} are not distinct indices of the input vector",
                             argument="external")
        if list(ext) != sorted(ext):
            # the controller's inputs come out in this order and the simulation feeds them to the
            # model's components in increasing order: a permutation would drive the wrong inputs
            raise ModelError(f"external components must be in increasing order, got {ext}", argument="external")
        blocks = pts[:, ext].reshape(-1, a, len(ext))
        if not np.all(blocks == blocks[:, :1]):
            raise ModelError("the controller part of the inputs must not change across adversary levels",
                             argument="inputs")
        self.points = pts
        self.adversarial = a
        self.external = ext

    @classmethod
    def from_levels(cls, box: Box, levels: int | Sequence[int]) -> "InputSet":
        """Evenly spaced levels per axis of ``box`` (endpoints included), all combinations.

        Parameters
        ----------
        box : Box
            The input space U.
        levels : int or sequence of int
            Number of levels per axis (one number for every axis).
        """
        return cls(level_grid(box, levels))

    @classmethod
    def product(cls, controller_points, adversary_points, external, internal) -> "InputSet":
        """Every controller choice combined with every adversary level (controller-major).

        Parameters
        ----------
        controller_points : array_like of shape (k, len(external))
        adversary_points : array_like of shape (a, len(internal))
        external, internal : sequence of int
            Components of the full input vector each part fills.
        """
        c = np.atleast_2d(np.asarray(controller_points, dtype=float))
        v = np.atleast_2d(np.asarray(adversary_points, dtype=float))
        m = len(external) + len(internal)
        pts = np.empty((c.shape[0] * v.shape[0], m))
        pts[:, list(external)] = np.repeat(c, v.shape[0], axis=0)
        pts[:, list(internal)] = np.tile(v, (c.shape[0], 1))
        return cls(pts, adversarial=v.shape[0], external=external)

    @property
    def controller_points(self) -> np.ndarray:
        """The controller's choices: external components, one row per choice."""
        return self.points[:: self.adversarial][:, list(self.external)]

    def __len__(self) -> int:
        return self.points.shape[0]

    @property
    def dim(self) -> int:
        return self.points.shape[1]

    def __repr__(self) -> str:
        adv = f", {self.adversarial} adversarial levels each" if self.adversarial > 1 else ""
        return f"InputSet({len(self)} inputs of dimension {self.dim}{adv})"


def level_grid(box: Box, levels) -> np.ndarray:
    """The product grid of ``levels[d]`` evenly spaced values per axis of ``box`` (its centre for 1).

    Parameters
    ----------
    box : Box
    levels : int or sequence of int
        Values per axis (one number for all axes).

    Returns
    -------
    ndarray of shape (prod(levels), box.dim)
        Rows in C order (last axis fastest).
    """
    lv = np.broadcast_to(np.atleast_1d(levels), (box.dim,))
    axes = []
    for d, k in enumerate(lv.tolist()):
        k = check_positive_int(k, "input levels")
        axes.append(np.array([box.center[d]]) if k == 1 else np.linspace(box.lower[d], box.upper[d], k))
    return np.array(list(product(*axes)), dtype=float)


def residual_halfwidths(cell_widths, subcells: int) -> np.ndarray:
    r"""Half-widths of the abstraction's residual box (docs/method.md §4).

    .. math:: b_d = \tfrac{g_d}{2} \left(1 + \tfrac{1}{s}\right)

    (projection to the cell plus snapping of the mean to the sub-cell lattice).

    Parameters
    ----------
    cell_widths : array_like of shape (n,)
        Cell widths g_d, positive.
    subcells : int
        Sub-cell lattice points per cell per axis, s ≥ 1.

    Returns
    -------
    ndarray of shape (n,)

    Examples
    --------
    >>> residual_halfwidths([0.5, 1.0], 1).tolist()
    [0.5, 1.0]
    """
    g = as_float_array(cell_widths, "cell_widths", ndim=1)
    if np.any(g <= 0):
        raise ModelError("cell_widths must be positive", argument="cell_widths")
    s = check_positive_int(subcells, "subcells")
    return 0.5 * g * (1.0 + 1.0 / s)
