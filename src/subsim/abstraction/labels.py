"""Robust labelling of grid cells: the letters L_ε(x̂) some ε-close output could carry (docs/method.md §3)."""

from __future__ import annotations

from collections.abc import Mapping
from itertools import product

import numpy as np

from ..geometry import Region

__all__ = ["RobustLabelling"]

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
        status = np.empty((outputs.shape[0], len(self.atoms)), dtype=np.int8)
        for a, region in enumerate(regions.values()):
            meets = region.intersects_ball(outputs, self.epsilon)
            inside = region.contains_ball(outputs, self.epsilon) if np.any(eps > 0) else meets
            status[:, a] = np.where(inside, _YES, np.where(meets, _MAYBE, _NO))
        weights = 3 ** np.arange(len(self.atoms), dtype=np.int64)
        codes = status.astype(np.int64) @ weights if self.atoms else np.zeros(len(outputs), np.int64)
        # the codes are small (< 3**atoms): count them instead of sorting N of them
        self.signatures = np.flatnonzero(np.bincount(codes, minlength=1))
        lookup = np.zeros(int(self.signatures[-1]) + 1 if self.signatures.size else 1, dtype=np.int64)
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
