"""Deterministic finite automata of scLTL formulas (docs/method.md §3).

A :class:`DFA` reads letters of the alphabet :math:`2^{AP}`; a letter is stored as
the bitmask over ``atoms`` (bit ``i`` set iff ``atoms[i]`` holds). It has one
accepting state, which is absorbing, and at most one rejecting sink. :func:`to_dfa`
builds the minimal such automaton of a formula by formula progression.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from ..errors import SpecificationError
from ..io import FORMAT_VERSION, header
from .progression import (
    _DNF_FALSE,
    _DNF_TRUE,
    dnf,
    dnf_now_atoms,
    dnf_to_formula,
    normal_form,
    _prog_dnf,
)
from .scltl import FALSE, TRUE, Formula, check_atom_name, parse

__all__ = ["DFA", "to_dfa", "MAX_ATOMS", "MAX_STATES"]

#: Most atoms a DFA may have: its table has ``2**len(atoms)`` columns.
MAX_ATOMS = 12
#: Most states :func:`to_dfa` explores before giving up.
MAX_STATES = 10_000

_DICT_TYPE = header("DFA")["type"]
_DICT_VERSION = FORMAT_VERSION


def _check_atoms(atoms) -> tuple[str, ...]:
    if isinstance(atoms, str) or not isinstance(atoms, Iterable):
        raise SpecificationError(
            f"atoms must be a sequence of atom names, got {atoms!r}"
        )
    atoms = tuple(atoms)
    for a in atoms:
        check_atom_name(a, "name in atoms")
    dup = sorted({a for a in atoms if atoms.count(a) > 1})
    if dup:
        raise SpecificationError(f"atoms must be distinct, but {', '.join(dup)} repeat(s)")
    if len(atoms) > MAX_ATOMS:
        raise SpecificationError(
            f"too many atoms: {len(atoms)} given, at most {MAX_ATOMS} are supported "
            f"(the transition table has 2**{len(atoms)} = {2 ** len(atoms)} columns per state)"
        )
    return atoms


def _check_state(value, name: str, n_states: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise SpecificationError(f"{name} must be a state index (int), got {value!r}")
    if not 0 <= value < n_states:
        raise SpecificationError(
            f"{name} must be a state index in [0, {n_states}), got {value}"
        )
    return int(value)


def _check_absorbing(table: np.ndarray, q: int, name: str):
    bad = np.flatnonzero(table[q] != q)
    if bad.size:
        raise SpecificationError(
            f"{name} state {q} must be absorbing, but letter {bad[0]} leads to "
            f"state {table[q, bad[0]]}"
        )


class DFA:
    """A complete deterministic automaton over the letters :math:`2^{AP}`.

    Parameters
    ----------
    atoms : sequence of str
        The atomic propositions, at most :data:`MAX_ATOMS`. Their order fixes the
        letter encoding: letter index ``sum(2**i for i, a in enumerate(atoms) if a holds)``.
    transitions : array_like of int, shape (n_states, 2**len(atoms))
        ``transitions[q, letter]`` is the successor of state ``q``.
    accepting : int
        The accepting state; it must be absorbing.
    rejecting : int or None, optional
        The rejecting sink (absorbing, not the accepting state), if there is one.
    labels : sequence of str, optional
        A description of each state (for :func:`to_dfa`, the normal-form formula
        the rest of the word must satisfy). Default ``"q0"``, ``"q1"``, ...

    Attributes
    ----------
    atoms : tuple of str
    n_states : int
    n_letters : int
        ``2**len(atoms)``.
    initial : int
        Always 0.
    accepting : int
    rejecting : int or None
    transitions : numpy.ndarray of int, shape (n_states, n_letters)
        Read-only.
    labels : tuple of str

    Raises
    ------
    SpecificationError
        If an argument is malformed: wrong shape or dtype, a successor out of range,
        a non-absorbing accepting or rejecting state, repeated or invalid atoms.

    Notes
    -----
    docs/method.md §3. State 0 is the initial state. A finite word is accepted iff its run
    ends in ``accepting``; since that state is absorbing, a word is accepted iff some
    prefix is. The object is immutable.

    Examples
    --------
    >>> dfa = DFA(["p"], [[1, 0], [1, 1]], accepting=1)
    >>> dfa
    DFA(2 states, atoms=('p',), accepting=1)
    >>> dfa.accepts([set(), {"p"}])
    True
    """

    __slots__ = ("_atoms", "_bits", "_transitions", "_accepting", "_rejecting", "_labels")

    def __init__(
        self,
        atoms: Sequence[str],
        transitions,
        *,
        accepting: int,
        rejecting: int | None = None,
        labels: Sequence[str] | None = None,
    ):
        atoms = _check_atoms(atoms)
        table = np.array(transitions)
        n_letters = 2 ** len(atoms)
        if table.ndim != 2 or table.shape[1] != n_letters or table.shape[0] < 1:
            raise SpecificationError(
                f"Incompatible dimensions of transitions; expected (n_states >= 1, "
                f"{n_letters}) for {len(atoms)} atom(s) but found {table.shape}"
            )
        if table.dtype == bool or not np.issubdtype(table.dtype, np.integer):
            raise SpecificationError(
                f"transitions must be an integer array, got dtype {table.dtype}"
            )
        n_states = table.shape[0]
        if table.min() < 0 or table.max() >= n_states:
            q, letter = np.argwhere((table < 0) | (table >= n_states))[0]
            raise SpecificationError(
                f"transitions must hold state indices in [0, {n_states}), but "
                f"transitions[{q}, {letter}] = {table[q, letter]}"
            )
        table = table.astype(np.intp)
        table.setflags(write=False)
        accepting = _check_state(accepting, "accepting", n_states)
        _check_absorbing(table, accepting, "accepting")
        if rejecting is not None:
            rejecting = _check_state(rejecting, "rejecting", n_states)
            if rejecting == accepting:
                raise SpecificationError(
                    f"rejecting must differ from accepting, both are {accepting}"
                )
            _check_absorbing(table, rejecting, "rejecting")
        if labels is None:
            labels = tuple(f"q{i}" for i in range(n_states))
        else:
            if isinstance(labels, str):
                raise SpecificationError("labels must be a sequence of strings, not a string")
            labels = tuple(labels)
            if len(labels) != n_states or not all(isinstance(s, str) for s in labels):
                raise SpecificationError(
                    f"labels must be {n_states} strings (one per state), got {labels!r}"
                )
        self._atoms = atoms
        self._bits = {a: i for i, a in enumerate(atoms)}
        self._transitions = table
        self._accepting = accepting
        self._rejecting = rejecting
        self._labels = labels

    # -- attributes -------------------------------------------------------------------

    @property
    def atoms(self) -> tuple[str, ...]:
        return self._atoms

    @property
    def n_states(self) -> int:
        return self._transitions.shape[0]

    @property
    def n_letters(self) -> int:
        return self._transitions.shape[1]

    @property
    def initial(self) -> int:
        return 0

    @property
    def accepting(self) -> int:
        return self._accepting

    @property
    def rejecting(self) -> int | None:
        return self._rejecting

    @property
    def n_varying_states(self) -> int:
        """States whose values change over a synthesis: neither the accepting nor the rejecting one."""
        return self.n_states - 1 - (self._rejecting is not None)

    def live_states(self, horizon: int) -> list[frozenset[int]]:
        """The states a run can be in at each time t = 0..horizon, whatever the labels.

        Time t is after reading the labels of x₀..x_t (``live[0]`` holds ``τ(q₀, σ)`` for
        every letter σ). A bounded operator's counter states are live at one time each.

        Parameters
        ----------
        horizon : int
            Last time.

        Notes
        -----
        docs/method.md §6.1: a finite-horizon synthesis needs the value of state q at time
        t only where q is live at t.
        """
        live = [frozenset(int(q) for q in self._transitions[self.initial])]
        for _ in range(horizon):
            live.append(frozenset(int(q) for q in np.unique(self._transitions[sorted(live[-1])])))
        return live

    def continuing_letters(self) -> list[int]:
        """Letters on which some varying state moves to a varying state.

        A run whose state is varying after reading a letter read one of these (the initial
        state is varying itself, or the run starts decided). A point whose letter is not
        among them therefore ends every undecided run: it is rejected or accepted there.
        """
        varying = [q for q in range(self.n_states) if q not in (self._accepting, self._rejecting)]
        if not varying:
            return []
        moves = self._transitions[varying]
        return [int(s) for s in np.flatnonzero(np.any(np.isin(moves, varying), axis=0))]

    def decided_by(self) -> int | None:
        """The first time by which every run is accepted or rejected, whatever the labels (None: no such time).

        A formula of bounded operators only is decided by its longest window (``G[0,10] p``: time
        10). Searched up to ``2 · n_states`` steps: a DFA whose runs can stay undecided that long
        can stay undecided for ever.
        """
        fixed = {self._accepting, self._rejecting}
        for t, live in enumerate(self.live_states(2 * self.n_states)):
            if not live - fixed:
                return t
        return None

    def varying_per_step(self, horizon: int | None) -> float:
        """Mean number of varying states live at the times a synthesis updates (t = 0..H − 1).

        The work of a finite-horizon synthesis, per step, in DFA rows;
        :attr:`n_varying_states` for an unbounded one (``horizon`` None).

        Parameters
        ----------
        horizon : int or None
            The synthesis's horizon.
        """
        if horizon is None:
            return float(self.n_varying_states)
        fixed = {self._accepting, self._rejecting}
        return float(np.mean([len(live - fixed) for live in self.live_states(horizon)[:horizon]]))

    @property
    def transitions(self) -> np.ndarray:
        return self._transitions

    @property
    def labels(self) -> tuple[str, ...]:
        return self._labels

    # -- letters and runs -------------------------------------------------------------

    def letter_index(self, letter) -> int:
        """Return the index of a letter.

        Parameters
        ----------
        letter : iterable of str or int
            The atoms that hold (all others are false), or an index in
            ``[0, n_letters)``, which is returned unchanged.

        Returns
        -------
        int
            ``sum(2**i for i, a in enumerate(atoms) if a in letter)``.

        Raises
        ------
        SpecificationError
            For an unknown atom, an index out of range, or a string (write
            ``{"p1"}`` for the letter in which only ``p1`` holds).
        """
        if isinstance(letter, (int, np.integer)) and not isinstance(letter, bool):
            if not 0 <= letter < self.n_letters:
                raise SpecificationError(
                    f"letter index must lie in [0, {self.n_letters}), got {letter}"
                )
            return int(letter)
        if isinstance(letter, str) or not isinstance(letter, Iterable):
            raise SpecificationError(
                f"a letter must be a set of atom names or an int index, got {letter!r}"
                + (f"; write {{{letter!r}}}" if isinstance(letter, str) else "")
            )
        index = 0
        for name in letter:
            bit = self._bits.get(name)
            if bit is None:
                raise SpecificationError(
                    f"unknown atom {name!r} in letter; known atoms: "
                    f"{', '.join(self._atoms) or '(none)'}"
                )
            index |= 1 << bit
        return index

    def letter_set(self, index: int) -> frozenset[str]:
        """Return the atoms that hold in the letter with the given index.

        Parameters
        ----------
        index : int
            In ``[0, n_letters)``.

        Returns
        -------
        frozenset of str
        """
        index = self.letter_index(index)
        return frozenset(a for i, a in enumerate(self._atoms) if index >> i & 1)

    def step(self, q: int, letter) -> int:
        """Return the successor of state ``q`` on ``letter``.

        Parameters
        ----------
        q : int
            A state.
        letter : iterable of str or int
            See :meth:`letter_index`.

        Returns
        -------
        int
        """
        q = _check_state(q, "q", self.n_states)
        return int(self._transitions[q, self.letter_index(letter)])

    def run(self, word: Iterable, *, start: int = 0) -> int:
        """Return the state reached by reading ``word``.

        Parameters
        ----------
        word : iterable of letters
            Each letter a set of atom names or an int index.
        start : int, optional
            The state to start from (default the initial state 0).

        Returns
        -------
        int
        """
        q = _check_state(start, "start", self.n_states)
        for letter in word:
            q = int(self._transitions[q, self.letter_index(letter)])
        return q

    def accepts(self, word: Iterable) -> bool:
        """Whether the finite ``word`` is accepted (its run ends in ``accepting``).

        Parameters
        ----------
        word : iterable of letters
            Each letter a set of atom names or an int index.

        Returns
        -------
        bool
            For :func:`to_dfa`, whether ``word`` is a good prefix of the formula:
            every infinite continuation satisfies it.
        """
        return self.run(word) == self._accepting

    # -- structure --------------------------------------------------------------------

    def sccs(self) -> list[list[int]]:
        """Strongly connected components in reverse topological order.

        Returns
        -------
        list of list of int
            Each component sorted; a component comes after every component it can
            reach, so sinks (the accepting and rejecting states) come first. This is
            the order in which the robust value iteration processes DFA states.

        Notes
        -----
        Tarjan's algorithm, which emits components in this order. docs/method.md §6.
        """
        n = self.n_states
        succ = [np.unique(row).tolist() for row in self._transitions]
        index = [-1] * n
        low = [0] * n
        on_stack = [False] * n
        stack: list[int] = []
        components: list[list[int]] = []
        counter = 0
        for root in range(n):
            if index[root] != -1:
                continue
            index[root] = low[root] = counter
            counter += 1
            stack.append(root)
            on_stack[root] = True
            work = [(root, 0)]
            while work:
                v, i = work[-1]
                if i < len(succ[v]):
                    work[-1] = (v, i + 1)
                    w = succ[v][i]
                    if index[w] == -1:
                        index[w] = low[w] = counter
                        counter += 1
                        stack.append(w)
                        on_stack[w] = True
                        work.append((w, 0))
                    elif on_stack[w]:
                        low[v] = min(low[v], index[w])
                    continue
                work.pop()
                if work:
                    u = work[-1][0]
                    low[u] = min(low[u], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack[w] = False
                        comp.append(w)
                        if w == v:
                            break
                    components.append(sorted(comp))
        return components

    # -- saving and loading -----------------------------------------------------------

    def to_dict(self) -> dict:
        """Return a JSON-serialisable dictionary; :meth:`from_dict` inverts it.

        Returns
        -------
        dict
            Keys ``type``, ``version``, ``atoms``, ``transitions`` (nested lists),
            ``accepting``, ``rejecting`` and ``labels``.
        """
        return {
            "type": _DICT_TYPE,
            "version": _DICT_VERSION,
            "atoms": list(self._atoms),
            "transitions": self._transitions.tolist(),
            "accepting": self._accepting,
            "rejecting": self._rejecting,
            "labels": list(self._labels),
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> DFA:
        """Build a DFA from the output of :meth:`to_dict`.

        Parameters
        ----------
        data : mapping

        Returns
        -------
        DFA

        Raises
        ------
        SpecificationError
            If a key is missing, the type or version is not ours, or the contents
            fail the constructor's checks.
        """
        if not isinstance(data, Mapping):
            raise SpecificationError(f"data must be a mapping, got {type(data).__name__}")
        if data.get("type", _DICT_TYPE) != _DICT_TYPE:
            raise SpecificationError(f"data has type {data['type']!r}, expected {_DICT_TYPE!r}")
        if data.get("version", _DICT_VERSION) != _DICT_VERSION:
            raise SpecificationError(
                f"unsupported DFA format version {data['version']!r}; "
                f"this subsim reads version {_DICT_VERSION}"
            )
        for key in ("atoms", "transitions", "accepting"):
            if key not in data:
                raise SpecificationError(f"DFA dictionary is missing the key {key!r}")
        return cls(
            data["atoms"],
            data["transitions"],
            accepting=data["accepting"],
            rejecting=data.get("rejecting"),
            labels=data.get("labels"),
        )

    # -- dunder -----------------------------------------------------------------------

    def __eq__(self, other) -> bool:
        if not isinstance(other, DFA):
            return NotImplemented
        return (
            self._atoms == other._atoms
            and self._accepting == other._accepting
            and self._rejecting == other._rejecting
            and self._labels == other._labels
            and np.array_equal(self._transitions, other._transitions)
        )

    def __hash__(self) -> int:
        return hash((self._atoms, self._accepting, self._rejecting, self._transitions.tobytes()))

    def __repr__(self) -> str:
        rej = "" if self._rejecting is None else f", rejecting={self._rejecting}"
        return (
            f"DFA({self.n_states} states, atoms={self._atoms}, "
            f"accepting={self._accepting}{rej})"
        )


# --------------------------------------------------------------------------------------
# Construction by progression
# --------------------------------------------------------------------------------------


def to_dfa(formula: str | Formula, atoms: Sequence[str]) -> DFA:
    """Translate an scLTL formula into its minimal complete DFA.

    Parameters
    ----------
    formula : str or Formula
        The formula (see :func:`subsim.spec.parse` for the syntax).
    atoms : sequence of str
        The atomic propositions, at most :data:`MAX_ATOMS`; their order fixes the
        letter encoding. The formula may use a subset of them.

    Returns
    -------
    DFA
        Accepts exactly the good prefixes of ``formula``: the finite words all of
        whose infinite continuations satisfy it. State 0 is initial; ``accepting``
        is the unique accepting (absorbing) state, labelled ``true``; ``rejecting``
        is the unique state from which acceptance is impossible, if one is
        reachable. The accepting state is kept even when it is unreachable (for an
        unsatisfiable formula), so a DFA always has one.

    Raises
    ------
    SpecificationError
        If the formula does not parse, is not co-safe, uses an atom not in
        ``atoms``, or if ``atoms`` is invalid or too long.

    Notes
    -----
    docs/method.md §3. States are formulas in the normal form of
    :func:`subsim.spec.progression.normalize`, explored breadth-first from the input; the
    letter :math:`\\sigma` rewrites a state by progression. Progression alone accepts
    only once the state has become ``true``, which for a formula such as
    ``X a | X !a`` happens a letter later than the good prefix ends; so every state
    from which all continuations reach ``true`` within a bounded number of letters
    (the states whose formula is valid) is merged into the accepting state. Every
    satisfying infinite word of an scLTL formula has a prefix that progresses to
    ``true``, so these are exactly the valid states. Moore partition refinement then
    merges equivalent states, and states are numbered breadth-first from the
    initial state, letters in index order.

    Examples
    --------
    >>> dfa = to_dfa("F(p1 & (!p2 U p3))", ["p1", "p2", "p3"])
    >>> dfa
    DFA(3 states, atoms=('p1', 'p2', 'p3'), accepting=2)
    >>> dfa.labels
    ('F(p1 & (!p2 U p3))', 'F(p1 & (!p2 U p3)) | (!p2 U p3)', 'true')
    >>> dfa.accepts([{"p1"}, set(), {"p3"}]), dfa.accepts([{"p1"}, {"p2"}, {"p3"}])
    (True, False)
    """
    atoms = _check_atoms(atoms)
    if isinstance(formula, str):
        ast = parse(formula, atoms)
    elif isinstance(formula, Formula):
        unknown = sorted(formula.atoms() - set(atoms))
        if unknown:
            raise SpecificationError(
                f"unknown atom {unknown[0]!r}; known atoms: {', '.join(atoms) or '(none)'}"
            )
        ast = formula
    else:
        raise SpecificationError(
            f"formula must be a string or a Formula, got {type(formula).__name__}"
        )

    states, table = _explore(dnf(normal_form(ast)), atoms)
    if _DNF_TRUE not in states:
        states.append(_DNF_TRUE)
        table = np.vstack([table, np.full((1, table.shape[1]), len(states) - 1)])
    index = {d: i for i, d in enumerate(states)}
    acc = index[_DNF_TRUE]

    # Merge the valid states (all continuations reach `true`) into `true`.
    valid = _closure(table, acc, every=True)
    table = np.where(valid[table], acc, table)
    init = acc if valid[0] else 0

    block, n_blocks = _refine(table, acc)
    quotient = np.empty((n_blocks, table.shape[1]), dtype=np.intp)
    quotient[block] = block[table]
    members: list[list[int]] = [[] for _ in range(n_blocks)]
    for q, b in enumerate(block):
        members[b].append(q)

    # Number the blocks breadth-first from the initial state.
    order = [int(block[init])]
    number = {order[0]: 0}
    i = 0
    while i < len(order):
        for b in quotient[order[i]].tolist():
            if b not in number:
                number[b] = len(order)
                order.append(b)
        i += 1
    if block[acc] not in number:  # unsatisfiable formula: keep q_F all the same
        number[int(block[acc])] = len(order)
        order.append(int(block[acc]))
    relabel = np.full(n_blocks, -1, dtype=np.intp)
    for b, k in number.items():
        relabel[b] = k
    final = relabel[quotient[order]]
    accepting = int(relabel[block[acc]])

    # The rejecting state: the one from which `accepting` cannot be reached.
    reaches = _closure(final, accepting, every=False)
    dead = np.flatnonzero(~reaches)
    rejecting = int(dead[0]) if dead.size else None

    labels = []
    for b in order:
        if b == block[acc]:
            labels.append(str(TRUE))
            continue
        names = [str(dnf_to_formula(states[q])) for q in members[b]]
        labels.append(min(names, key=lambda s: (len(s), s)))
    if rejecting is not None and _DNF_FALSE in index and int(block[index[_DNF_FALSE]]) in number:
        labels[rejecting] = str(FALSE)
    return DFA(atoms, final, accepting=accepting, rejecting=rejecting, labels=labels)


def _explore(init, atoms: tuple[str, ...]) -> tuple[list, np.ndarray]:
    """Breadth-first progression from ``init``: the states and the transition table."""
    bit = {a: i for i, a in enumerate(atoms)}
    letters = np.arange(2 ** len(atoms))
    states = [init]
    index = {init: 0}
    rows = []
    i = 0
    while i < len(states):
        d = states[i]
        # Only the atoms the state reads now matter: progress once per assignment
        # of those, then spread the result over the full letters by projection.
        now = sorted(dnf_now_atoms(d), key=bit.__getitem__)
        projection = np.zeros(letters.size, dtype=np.intp)
        for j, a in enumerate(now):
            projection |= ((letters >> bit[a]) & 1) << j
        targets = np.empty(2 ** len(now), dtype=np.intp)
        for s in range(targets.size):
            sigma = frozenset(a for j, a in enumerate(now) if s >> j & 1)
            nxt = _prog_dnf(d, sigma)
            k = index.get(nxt)
            if k is None:
                k = index[nxt] = len(states)
                states.append(nxt)
                if len(states) > MAX_STATES:
                    raise SpecificationError(
                        f"the formula needs more than {MAX_STATES} progression states; "
                        "simplify it or split it into subformulas"
                    )
            targets[s] = k
        rows.append(targets[projection])
        i += 1
    return states, np.array(rows, dtype=np.intp).reshape(len(states), letters.size)


def _refine(table: np.ndarray, acc: int) -> tuple[np.ndarray, int]:
    """Moore partition refinement: block index of each state and the number of blocks.

    Starts from {accepting}, {the rest} and splits blocks by the blocks of the
    successors until stable; the result is the coarsest partition compatible with
    acceptance, i.e. Nerode equivalence. Unreachable states are harmless here (they
    are dropped when the quotient is numbered from the initial state).
    """
    block = np.where(np.arange(table.shape[0]) == acc, 0, 1)
    n_blocks = len(np.unique(block))
    block = np.unique(block, return_inverse=True)[1].reshape(-1)
    while True:
        signature = np.column_stack([block, block[table]])
        _, new = np.unique(signature, axis=0, return_inverse=True)
        new = new.reshape(-1)
        n_new = int(new.max()) + 1
        if n_new == n_blocks:
            return new, n_new
        block, n_blocks = new, n_new


def _closure(table: np.ndarray, target: int, *, every: bool) -> np.ndarray:
    """States from which every (``every=True``) or some letter's successor leads to ``target``, iterated."""
    mark = np.zeros(table.shape[0], dtype=bool)
    mark[target] = True
    while True:
        step = mark[table].all(axis=1) if every else mark[table].any(axis=1)
        grown = mark | step
        if np.array_equal(grown, mark):
            return mark
        mark = grown
