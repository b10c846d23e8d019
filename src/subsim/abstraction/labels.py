"""Robust labelling of grid cells: the letters L_ε(x̂) some ε-close output could carry (docs/method.md §3)."""

from __future__ import annotations

from collections.abc import Mapping
from itertools import product

import numpy as np

from ..errors import ModelError
from ..geometry import Box, Region, as_region

__all__ = ["RobustLabelling", "live_box"]

_NO, _YES, _MAYBE = 0, 1, 2


class RobustLabelling:
    """Letters that outputs within distance ε of each cell's output may carry.

    Parameters
    ----------
    regions : mapping of str to Region
        Labelled output regions, in atom order.
    outputs : ndarray of shape (N, p)
        Abstract outputs ``ĥ(x̂)`` of the cells.
    epsilon : float or array_like of shape (p,)
        Output precision of the relation: a Euclidean radius, or one precision per
        output axis (docs/method.md §5.6).

    Notes
    -----
    An atom is certain to hold if the ε-ball around the output lies in its region,
    certain not to hold if the ball misses the region, and undecided otherwise;
    L_ε(x̂) is every combination of the undecided atoms (docs/method.md §3). With ε = 0
    the labelling is exact.
    """

    def __init__(self, regions: Mapping[str, Region], outputs: np.ndarray, epsilon: float):
        self.atoms = tuple(regions)
        eps = np.asarray(epsilon, dtype=float)
        self.epsilon = float(eps) if eps.ndim == 0 else eps
        outputs = np.asarray(outputs, dtype=float)
        status = []
        for region in regions.values():
            meets = region.intersects_ball(outputs, self.epsilon)
            inside = region.contains_ball(outputs, self.epsilon) if np.any(eps > 0) else meets
            status.append(np.where(inside, _YES, np.where(meets, _MAYBE, _NO)).astype(np.int8))
        self._signatures(status, outputs.shape[0])

    @classmethod
    def on_axes(cls, regions: Mapping[str, Region], axes, shape, epsilon) -> "RobustLabelling":
        """The labelling of the outputs of a tensor grid, computed axis by axis.

        Each output axis j takes the values ``axes[j][1]`` along grid axis ``axes[j][0]``; the
        cells are the grid's, in flat (C) order. A box test is a conjunction of one test per
        axis, so it is made on the axis values and broadcast, instead of on (N, p) outputs.

        Parameters
        ----------
        regions : mapping of str to Region
            Labelled output regions, in atom order.
        axes : sequence of (int, ndarray)
            For each output axis, the grid axis it reads and that axis's cell centres.
        shape : tuple of int
            Cells per grid axis.
        epsilon : float or array_like of shape (p,)
            As for the constructor.

        Notes
        -----
        The same letters as the constructor on the grid's outputs: per-axis radii and the
        "inside" tests are the same comparisons; the Euclidean "meets" compares the squared
        distance with a radius widened by a relative 1e-12, so it reports "meets" at least as
        often (the safe direction, :meth:`Region.intersects_ball`).
        """
        self = cls.__new__(cls)
        self.atoms = tuple(regions)
        eps = np.asarray(epsilon, dtype=float)
        if eps.ndim > 1 or (eps.ndim == 1 and eps.size != len(axes)):
            raise ModelError(f"epsilon must be one number or one per output axis ({len(axes)}), got shape {eps.shape}",
                             argument="epsilon")
        self.epsilon = float(eps) if eps.ndim == 0 else eps
        status = []
        for region in regions.values():
            meets = np.zeros(shape, dtype=bool)
            inside = np.zeros(shape, dtype=bool)
            for box in as_region(region).boxes:
                m, i = _box_tests(box, axes, shape, eps)
                meets |= m
                inside |= i if np.any(eps > 0) else m
            status.append(np.where(inside, _YES, np.where(meets, _MAYBE, _NO)).astype(np.int8).ravel())
        self._signatures(status, int(np.prod(shape)))
        return self

    def _signatures(self, status: list, n_cells: int) -> None:
        """Each cell's signature (its atoms' codes) from the per-atom status, and each signature's letters."""
        wide = np.int32 if 3 ** len(status) < np.iinfo(np.int32).max else np.int64
        codes = np.zeros(n_cells, dtype=wide)
        for a, st in enumerate(status):
            codes += st.astype(wide) * wide(3**a)
        # the codes are small (< 3**atoms): count them instead of sorting N of them
        self.signatures = np.flatnonzero(np.bincount(codes, minlength=1))
        small = np.int16 if self.signatures.size <= np.iinfo(np.int16).max else np.int32
        lookup = np.zeros(int(self.signatures[-1]) + 1 if self.signatures.size else 1, dtype=small)
        lookup[self.signatures] = np.arange(self.signatures.size)
        self.signature_of_cell = lookup[codes]
        self.letter_sets = [self._letters(int(c)) for c in self.signatures]

    def _letters(self, code: int) -> np.ndarray:
        fixed = 0
        free = []
        for a in range(len(self.atoms)):
            st = (code // 3**a) % 3
            if st == _YES:
                fixed |= 1 << a
            elif st == _MAYBE:
                free.append(a)
        letters = [fixed | sum(bit << a for bit, a in zip(bits, free))
                   for bits in product((0, 1), repeat=len(free))]
        return np.array(sorted(letters), dtype=np.int64)

    @property
    def n_cells(self) -> int:
        return self.signature_of_cell.size

    def successor_groups(self, transitions: np.ndarray, q: int) -> list[tuple[np.ndarray, tuple[int, ...]]]:
        """Cells grouped by the set of DFA states ``{τ(q, σ) : σ ∈ L_ε(x̂)}``.

        Parameters
        ----------
        transitions : ndarray of shape (n_states, n_letters)
            DFA transition table.
        q : int
            Current DFA state.

        Returns
        -------
        list of (cell indices, successor states)
        """
        group, table = self.successor_table(transitions, q)
        return [(np.flatnonzero(group == g), tuple(int(v) for v in row[row >= 0])) for g, row in enumerate(table)]

    def successor_table(self, transitions: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`successor_groups` as arrays: each cell's group, and each group's DFA states.

        Parameters
        ----------
        transitions : ndarray of shape (n_states, n_letters)
            DFA transition table.
        q : int
            Current DFA state.

        Returns
        -------
        group : ndarray of int8 (int32 beyond 127 groups) of shape (N,)
        table : ndarray of int64 of shape (n_groups, max_successors)
            The successor states of each group, padded with -1.
        """
        by_set: dict[tuple[int, ...], int] = {}
        group_of_signature = np.empty(len(self.letter_sets), dtype=np.int32)
        for sig, letters in enumerate(self.letter_sets):
            succ = tuple(sorted(set(transitions[q, letters].tolist())))
            group_of_signature[sig] = by_set.setdefault(succ, len(by_set))
        table = np.full((len(by_set), max(len(succ) for succ in by_set)), -1, dtype=np.int64)
        for succ, g in by_set.items():
            table[g, :len(succ)] = succ
        # one byte per cell where the groups allow it (they are few: sets of DFA states)
        small = np.int8 if len(by_set) <= np.iinfo(np.int8).max else np.int32
        return group_of_signature.astype(small)[self.signature_of_cell], table

    def worst_case(self, values: np.ndarray, transitions: np.ndarray, q: int) -> np.ndarray:
        """``min_{σ ∈ L_ε(x̂)} values[τ(q, σ), x̂]`` for every cell (docs/method.md §6).

        Parameters
        ----------
        values : ndarray of shape (n_states, N)
            Value of each DFA state in each cell.
        transitions : ndarray of shape (n_states, n_letters)
            DFA transition table.
        q : int
            Current DFA state.
        """
        out = np.empty(self.n_cells)
        for cells, succ in self.successor_groups(transitions, q):
            out[cells] = values[list(succ)][:, cells].min(axis=0)
        return out

    def __repr__(self) -> str:
        return (
            f"RobustLabelling({self.n_cells} cells, atoms={self.atoms}, "
            f"epsilon={np.array2string(np.asarray(self.epsilon), precision=4)}, "
            f"{len(self.signatures)} distinct letter sets)"
        )


def live_box(dfa, regions: Mapping[str, Region]) -> Box | None:
    """A box outside which every output ends an undecided run of ``dfa`` (None: no such box).

    An output whose letter is not a continuing one (:meth:`~subsim.spec.dfa.DFA.continuing_letters`)
    sends every varying state to the rejecting or the accepting one. The outputs with a continuing letter σ
    lie in the intersection of the regions of σ's atoms; the box is the bounding box of
    those intersections. A continuing letter without atoms holds outside every region, so
    then there is no such box.

    Parameters
    ----------
    dfa : DFA
        The specification's automaton.
    regions : mapping of str to Region
        The labelled regions, by atom name.

    Notes
    -----
    docs/method.md §5.5: a relation only has to hold while the run is undecided, so its
    parametric deviation and Jacobian enclosures may be taken over this box instead of
    all of X (docs/soundness.md, "Relations that hold only where the run goes on").
    """
    corners = []
    for letter in dfa.continuing_letters():
        atoms = dfa.letter_set(letter)
        if not atoms:
            return None
        boxes = [as_region(regions[a], a).bounding_box() for a in atoms]
        lower = np.max([b.lower for b in boxes], axis=0)
        upper = np.min([b.upper for b in boxes], axis=0)
        if np.all(lower <= upper):
            corners.append((lower, upper))
    if not corners:
        return None
    return Box(np.min([c[0] for c in corners], axis=0), np.max([c[1] for c in corners], axis=0))


def _box_tests(box: Box, axes, shape, eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether each cell's ε-ball meets ``box``, and whether it lies inside it, on a tensor grid."""
    n = len(shape)

    def spread(j: int, values: np.ndarray) -> np.ndarray:
        view = [1] * n
        view[axes[j][0]] = values.size
        return values.reshape(view)

    meets = np.ones(shape, dtype=bool)
    inside = np.ones(shape, dtype=bool)
    if eps.ndim == 0:  # Euclidean ball: meets by the squared distance, inside axis by axis
        r = float(eps)
        dist2 = np.zeros(shape)
        for j, (_, c) in enumerate(axes):
            gap = np.maximum(box.lower[j] - c, 0.0) + np.maximum(c - box.upper[j], 0.0)
            dist2 = dist2 + spread(j, gap**2)
            inside &= spread(j, np.minimum(c - box.lower[j], box.upper[j] - c) >= r)
        meets = dist2 <= (r * (1 + 1e-12)) ** 2
        return meets, inside
    for j, (_, c) in enumerate(axes):
        r = eps[j]
        meets &= spread(j, (c + r >= box.lower[j]) & (c - r <= box.upper[j]))
        inside &= spread(j, (c - r >= box.lower[j]) & (c + r <= box.upper[j]))
    return meets, inside
