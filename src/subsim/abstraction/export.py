"""Export of the abstraction × DFA product as an explicit MDP for Storm or PRISM (docs/method.md §4).

The product MDP of a grid abstraction and the DFA of a specification is written
in Storm's explicit DRN format (:func:`write_drn`) or in PRISM's explicit
``.tra``/``.lab`` format (:func:`write_prism`), so that the value of
:func:`subsim.synthesis.synthesize` can be cross-checked with an independent
model checker at small sizes. :func:`read_drn` reads back the subset of DRN
that :func:`write_drn` writes.

Layout of the exported model
----------------------------
- State 0 is ``accept`` (label ``accept``), state 1 is ``fail`` (label
  ``fail``); both are absorbing, with one self-loop each.
- States 2, 3, ... are the product states ``(q, c)`` (DFA state ``q``, grid
  cell ``c``) reachable from the initial states, sorted by ``(q, c)``. Product
  states whose DFA state is accepting are collapsed into ``accept``, those
  whose DFA state is rejecting into ``fail``.
- Every product state has one action per abstract input ``j`` (the index into
  ``abstraction.inputs``), named ``j``. Under input ``j``, cell ``c`` goes to
  cell ``c'`` with probability ``P_j[c, c']`` (:meth:`TransitionOperator.sparse_matrix`)
  and the DFA reads the exact letter ``L(c')`` of the cell centre's output:
  the successor is ``(τ(q, L(c')), c')``. The mass missing from a row (it left
  the grid or the kernel support, docs/method.md §4) goes to ``fail``, so each row sums
  to 1 and "lost mass counts as failure" is kept.
- Initial states: the real initial condition is "DFA state ``τ(q0, L(c))`` at
  any cell ``c``", one initial state per cell. Every state ``(τ(q0, L(c)), c)``
  carries the label ``init`` (``accept`` or ``fail`` too, when some cell's
  first letter already decides the formula). Storm accepts several ``init``
  states and computes the value of every state; the returned ``initial`` array
  maps each cell to its state index. An extra artificial initial state was
  rejected: with one probabilistic ``start`` action it would average the
  cells' values, and with one action per cell it would maximise over them;
  neither is the per-cell value :func:`synthesize` reports.

The value ``Pmax=? [F "accept"]`` of state ``initial[c]`` then equals the value
``V(τ(q0, L(c)), c)`` of :func:`synthesize` with the ε = 0, δ = 0 relation (up
to the solvers' tolerances).
"""

from __future__ import annotations

import os
import re
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import sparse

from .._validation import check_positive_int
from ..errors import ModelError
from ..geometry import letters
from ..io import atomic_path
from ..spec.dfa import DFA
from .abstraction import GridAbstraction

__all__ = ["write_drn", "read_drn", "write_prism", "DRNModel"]

#: Index of the absorbing ``accept`` state in every exported model.
ACCEPT = 0
#: Index of the absorbing ``fail`` state in every exported model.
FAIL = 1

_CHUNK = 4096  # product states per block when generating rows


# ----------------------------------------------------------------------------- product


@dataclass
class _Product:
    """The reachable product, with the rows generated on demand (see :meth:`rows`)."""

    index: np.ndarray  # (n_dfa_states, n_cells) state index, -1 where unreachable
    initial: np.ndarray  # (n_cells,) state index of (τ(q0, L(c)), c)
    successors: np.ndarray  # (n_dfa_states, n_cells) τ(q, L(c))
    matrices: list  # one csr (n_cells, n_cells) per input
    product_q: np.ndarray  # DFA state of product state 2 + k
    product_cell: np.ndarray  # cell of product state 2 + k
    n_inputs: int

    @property
    def n_states(self) -> int:
        return 2 + self.product_q.size

    @property
    def n_choices(self) -> int:
        return 2 + self.product_q.size * self.n_inputs

    def state_map(self) -> list:
        """State index → ``"accept"``, ``"fail"`` or ``(q, cell)``."""
        return ["accept", "fail"] + list(zip(self.product_q.tolist(), self.product_cell.tolist()))

    def state_labels(self) -> list[list[str]]:
        labels: list[list[str]] = [["accept"], ["fail"]] + [[] for _ in range(self.product_q.size)]
        for s in np.unique(self.initial).tolist():
            labels[s].insert(0, "init")
        return labels

    def rows(self):
        """Yield ``(state, [(targets, probabilities) per action])`` in state order.

        Targets are ascending, without duplicates or zeros, and each row sums to 1
        (the missing mass is added to ``fail``).
        """
        yield ACCEPT, [(np.array([ACCEPT]), np.array([1.0]))]
        yield FAIL, [(np.array([FAIL]), np.array([1.0]))]
        n_states = self.n_states
        for lo in range(0, self.product_q.size, _CHUNK):
            qs = self.product_q[lo : lo + _CHUNK]
            cells = self.product_cell[lo : lo + _CHUNK]
            k = qs.size
            blocks = []
            for P in self.matrices:
                sub = P[cells]
                counts = np.diff(sub.indptr)
                row = np.repeat(np.arange(k), counts)
                cols = sub.indices
                target = self.index[self.successors[qs[row], cols], cols]
                missing = 1.0 - np.asarray(sub.sum(axis=1)).ravel()
                lost = missing > 0
                M = sparse.csr_matrix(
                    (
                        np.concatenate([sub.data, missing[lost]]),
                        (np.concatenate([row, np.flatnonzero(lost)]),
                         np.concatenate([target, np.full(int(lost.sum()), FAIL)])),
                    ),
                    shape=(k, n_states),
                )  # COO -> CSR sums the entries that collapse into accept/fail
                M.eliminate_zeros()
                M.sort_indices()
                blocks.append(M)
            for i in range(k):
                actions = []
                for M in blocks:
                    a, b = M.indptr[i], M.indptr[i + 1]
                    actions.append((M.indices[a:b], M.data[a:b]))
                yield 2 + lo + i, actions


def _check_arguments(abstraction, dfa, epsilon, delta, max_states) -> int:
    if not isinstance(abstraction, GridAbstraction):
        raise ModelError("abstraction must be a GridAbstraction", argument="abstraction")
    if not isinstance(dfa, DFA):
        raise ModelError("dfa must be a DFA", argument="dfa")
    if abstraction.level_systems is not None:
        raise ModelError("an abstraction over dynamics levels of Θ takes the worst level at every step (a game, "
                         "docs/method.md §5.9), not one MDP: export an abstraction without level_systems",
                         argument="abstraction")
    try:
        eps = float(epsilon)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"epsilon must be a number, got {epsilon!r}", argument="epsilon") from exc
    if not (np.isfinite(eps) and eps >= 0):
        raise ModelError(f"epsilon must be a finite number >= 0, got {epsilon!r}", argument="epsilon")
    if eps > 0:
        raise ModelError(
            f"epsilon = {eps:g} > 0: with the robust labels L_eps a cell may read several letters "
            "and the adversary picks one (docs/method.md §6), so the product is a stochastic game, not an "
            "MDP; only the epsilon = 0 product (exact labels) is exported",
            argument="epsilon",
        )
    try:
        d = np.asarray(delta, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"delta must be numeric, got {delta!r}", argument="delta") from exc
    if d.size and np.any(d != 0):
        raise ModelError(
            "delta != 0 cannot be exported: the synthesis subtracts delta from each expected value "
            "and clips at 0 (docs/method.md §6), which no transition probability can express (moving delta "
            "of mass to 'fail' is a different, non-equivalent model); export with delta = 0 and "
            "account for delta separately",
            argument="delta",
        )
    max_states = check_positive_int(max_states, "max_states", minimum=3)
    missing = [a for a in dfa.atoms if a not in abstraction.system.regions]
    if missing:
        raise ModelError(
            f"the specification uses atoms {missing} that are not regions of the system "
            f"(regions: {list(abstraction.system.regions)})",
            argument="dfa",
        )
    return max_states


def _too_many(count: int, max_states: int, what: str) -> ModelError:
    return ModelError(
        f"the product MDP would have {what}{count} states > max_states = {max_states}; "
        "use a coarser grid, or raise max_states",
        argument="max_states",
    )


def _build_product(abstraction: GridAbstraction, dfa: DFA, max_states: int) -> _Product:
    N = abstraction.n_cells
    regions = abstraction.system.regions
    cell_letters = letters({a: regions[a] for a in dfa.atoms}, abstraction.outputs)  # DFA atom order
    succ = np.asarray(dfa.transitions)[:, cell_letters]  # (n_dfa_states, N): τ(q, L(c))
    terminal = np.zeros(dfa.n_states, dtype=bool)
    terminal[dfa.accepting] = True
    if dfa.rejecting is not None:
        terminal[dfa.rejecting] = True

    first = succ[dfa.initial]
    reach = np.zeros((dfa.n_states, N), dtype=bool)
    reach[first, np.arange(N)] = True
    reach[terminal] = False
    if 2 + int(reach.sum()) > max_states:
        raise _too_many(2 + int(reach.sum()), max_states, "at least ")

    matrices = [
        abstraction.operator.sparse_matrix(j, max_cells=max(N, 1)).tocsr()
        for j in range(abstraction.n_inputs)
    ]
    pattern = matrices[0].astype(bool)
    for P in matrices[1:]:
        pattern = pattern + P.astype(bool)
    pattern = pattern.tocsr()
    pattern.eliminate_zeros()

    frontier = reach.copy()
    while frontier.any():
        new = np.zeros_like(reach)
        for q in np.flatnonzero(frontier.any(axis=1)):
            cols = np.unique(pattern[np.flatnonzero(frontier[q])].indices)
            new[succ[q, cols], cols] = True
        new[terminal] = False
        new &= ~reach
        reach |= new
        frontier = new
        if 2 + int(reach.sum()) > max_states:
            raise _too_many(2 + int(reach.sum()), max_states, "at least ")

    index = np.full((dfa.n_states, N), -1, dtype=np.int64)
    index[dfa.accepting] = ACCEPT
    if dfa.rejecting is not None:
        index[dfa.rejecting] = FAIL
    product_q, product_cell = np.nonzero(reach)  # row-major: sorted by (q, cell)
    index[product_q, product_cell] = 2 + np.arange(product_q.size)
    return _Product(
        index=index,
        initial=index[first, np.arange(N)],
        successors=succ,
        matrices=matrices,
        product_q=product_q.astype(np.int64),
        product_cell=product_cell.astype(np.int64),
        n_inputs=abstraction.n_inputs,
    )


def _summary(product: _Product, path, n_transitions: int) -> dict:
    return {
        "path": os.fspath(path),
        "states": product.state_map(),
        "n_states": product.n_states,
        "n_choices": product.n_choices,
        "n_transitions": int(n_transitions),
        "initial": product.initial.copy(),
        "index": product.index.copy(),
    }


# ----------------------------------------------------------------------------- DRN


def write_drn(path, abstraction: GridAbstraction, dfa: DFA, *, epsilon: float = 0.0,
              delta=0.0, max_states: int = 200_000) -> dict:
    """Write the product MDP of a grid abstraction and a DFA in Storm's DRN format.

    Parameters
    ----------
    path : str or path-like
        The ``.drn`` file to write (atomically: an error leaves no file behind).
    abstraction : GridAbstraction
        The abstraction; its explicit matrices are built with
        :meth:`TransitionOperator.sparse_matrix`, so keep it small.
    dfa : DFA
        Automaton of the specification; its atoms must be regions of the system.
    epsilon : float, default 0.0
        Output precision of the relation. Only 0 is exported (exact labels).
    delta : float or array_like, default 0.0
        δ of the relation. Only 0 is exported.
    max_states : int, default 200000
        Largest number of states (``accept`` and ``fail`` included) to write.

    Returns
    -------
    dict
        ``states``: list, state index → ``"accept"``, ``"fail"`` or ``(q, cell)``;
        ``initial``: ndarray of shape (n_cells,), the state of ``(τ(q0, L(c)), c)``
        per cell; ``index``: ndarray of shape (n_dfa_states, n_cells), the state of
        ``(q, c)`` (-1 where unreachable); ``n_states``, ``n_choices``,
        ``n_transitions`` and ``path``.

    Raises
    ------
    ModelError
        If ε > 0 (the robust-label product is a stochastic game, not an MDP), if
        δ ≠ 0 (the synthesis subtracts δ and clips at 0, which no probability
        expresses), if the DFA uses atoms that are not regions, or if the product
        has more than ``max_states`` states (checked before anything is written).

    Notes
    -----
    docs/method.md §4 (export) and §6. The layout (``accept`` = 0, ``fail`` = 1, product
    states sorted by ``(q, c)``, one action per abstract input, lost mass to
    ``fail``, one ``init`` state per cell) is described in the module docstring.
    Probabilities are written with ``repr``, which round-trips every double
    exactly (at most 17 significant digits). The file has about
    ``n_states * n_inputs * (2 b + 1)**n`` transition lines (``b`` the kernel
    bandwidth in cells, :attr:`TransitionOperator.bandwidth`), which
    ``max_states`` does not bound: fine grids with wide noise give files of
    gigabytes. In Storm::

        model = stormpy.build_model_from_drn(path)
        prop = stormpy.parse_properties('Pmax=? [F "accept"]')[0]
        values = stormpy.model_checking(model, prop).get_values()
        bound_of_cell = np.asarray(values)[info["initial"]]
    """
    max_states = _check_arguments(abstraction, dfa, epsilon, delta, max_states)
    product = _build_product(abstraction, dfa, max_states)
    labels = product.state_labels()
    n_transitions = 0
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="ascii", newline="\n") as fh:
            fh.write(
                "// Exported by subsim: product MDP of a grid abstraction and a DFA\n"
                f"// {abstraction.n_cells} cells, {abstraction.n_inputs} inputs, "
                f"{dfa.n_states} DFA states, atoms {' '.join(dfa.atoms) or '(none)'}\n"
                "// state 0 = accept, state 1 = fail, others = (DFA state, cell) sorted;\n"
                "// action j = abstract input j; init = (tau(q0, L(c)), c) for every cell c\n"
                "@type: MDP\n@parameters\n\n@reward_models\n\n"
                f"@nr_states\n{product.n_states}\n@nr_choices\n{product.n_choices}\n@model\n"
            )
            for state, actions in product.rows():
                lines = [f"state {state} {' '.join(labels[state])}".rstrip()]
                single = state in (ACCEPT, FAIL)
                for j, (targets, probs) in enumerate(actions):
                    lines.append("\taction __NOLABEL__" if single else f"\taction {j}")
                    lines.extend(f"\t\t{t} : {p!r}" for t, p in zip(targets.tolist(), probs.tolist()))
                    n_transitions += targets.size
                fh.write("\n".join(lines) + "\n")
    return _summary(product, path, n_transitions)


@dataclass
class DRNModel:
    """An explicit MDP read from a DRN file (see :func:`read_drn`).

    Attributes
    ----------
    model_type : str
        As in ``@type`` (``"MDP"``, ``"DTMC"``).
    transitions : scipy.sparse.csr_matrix of shape (n_choices, n_states)
        One row per choice, in state order.
    row_groups : ndarray of int, shape (n_states + 1,)
        The choices of state ``s`` are rows ``row_groups[s]:row_groups[s + 1]``.
    actions : tuple of str
        Action name of each choice (``"__NOLABEL__"`` where it has none).
    state_labels : tuple of tuple of str
        Labels of each state.
    """

    model_type: str
    transitions: sparse.csr_matrix
    row_groups: np.ndarray
    actions: tuple[str, ...]
    state_labels: tuple[tuple[str, ...], ...]
    _by_label: dict = field(default_factory=dict, repr=False)

    @property
    def n_states(self) -> int:
        return self.row_groups.size - 1

    @property
    def n_choices(self) -> int:
        return self.transitions.shape[0]

    @property
    def labels(self) -> dict[str, np.ndarray]:
        """Label → sorted array of the states that carry it."""
        if not self._by_label:
            by: dict[str, list[int]] = {}
            for s, labs in enumerate(self.state_labels):
                for lab in labs:
                    by.setdefault(lab, []).append(s)
            self._by_label.update({k: np.array(v, dtype=np.int64) for k, v in by.items()})
        return self._by_label

    def states_with(self, label: str) -> np.ndarray:
        """States labelled ``label`` (empty if none).

        Parameters
        ----------
        label : str
            A state label of the DRN file.
        """
        return self.labels.get(label, np.zeros(0, dtype=np.int64))

    @property
    def initial(self) -> np.ndarray:
        """States labelled ``init``."""
        return self.states_with("init")

    def choices(self, state: int) -> sparse.csr_matrix:
        """Rows of the choices of ``state``.

        Parameters
        ----------
        state : int
            A state of the model.
        """
        return self.transitions[self.row_groups[state] : self.row_groups[state + 1]]

    def __repr__(self) -> str:
        return (f"DRNModel({self.model_type}, {self.n_states} states, {self.n_choices} choices, "
                f"{self.transitions.nnz} transitions, labels={sorted(self.labels)})")


_LABEL = re.compile(r'"([^"]+)"|(\S+)')


def read_drn(path) -> DRNModel:
    """Read an explicit DRN file of the kind :func:`write_drn` writes.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    DRNModel

    Raises
    ------
    ModelError
        If the file is malformed or uses DRN features outside that subset
        (parameters, placeholders, rewards, exit rates, observations).

    Notes
    -----
    Reads ``@type``, ``@parameters`` and ``@reward_models`` (both must be empty),
    ``@nr_states``, ``@nr_choices``, and under ``@model`` the ``state i labels``,
    ``action name`` and ``target : probability`` lines; ``//`` lines are comments.
    """
    path = Path(path)

    def fail(lineno: int, message: str) -> ModelError:
        return ModelError(f"{path}:{lineno}: {message}", argument="path")

    with open(path, encoding="utf-8") as fh:
        text = fh.read().splitlines()
    header: dict[str, str] = {}
    pos = 0
    while pos < len(text):
        line = text[pos]
        pos += 1
        if not line.strip() or line.startswith("//"):
            continue
        if line.startswith("@type:"):
            header["type"] = line[len("@type:"):].strip()
        elif line in ("@parameters", "@reward_models", "@nr_states", "@nr_choices"):
            value = text[pos].strip() if pos < len(text) else ""
            pos += 1
            if line in ("@parameters", "@reward_models") and value:
                raise fail(pos, f"read_drn reads models without {line[1:]}, found {value!r}")
            header[line[1:]] = value
        elif line == "@model":
            break
        else:
            raise fail(pos, f"unsupported header line {line!r}")
    else:
        raise fail(pos, "no @model section")
    if "type" not in header:
        raise fail(pos, "@type is missing")
    try:
        n_states = int(header["nr_states"])
        n_choices = int(header["nr_choices"]) if header.get("nr_choices") else None
    except (KeyError, ValueError) as exc:
        raise fail(pos, "@nr_states (and @nr_choices) must give integers") from exc

    rows = array("q")  # compact buffers: a list of Python floats costs ~4x the memory
    cols = array("q")
    vals = array("d")
    groups = [0]
    actions: list[str] = []
    labels: list[tuple[str, ...]] = []
    for lineno in range(pos + 1, len(text) + 1):
        raw = text[lineno - 1]
        if not raw.strip() or raw.startswith("//"):
            continue
        line = raw.strip()
        if line.startswith("state "):
            parts = line[6:].split(maxsplit=1)
            try:
                sid = int(parts[0])
            except ValueError as exc:
                raise fail(lineno, f"bad state id {parts[0]!r}") from exc
            if sid != len(labels):
                raise fail(lineno, f"state ids must be consecutive: expected {len(labels)}, got {sid}")
            rest = parts[1] if len(parts) > 1 else ""
            if rest[:1] in ("[", "!", "{"):
                raise fail(lineno, "state rewards, exit rates and observations are not supported")
            if labels:
                groups.append(len(actions))
            labels.append(tuple(m.group(1) or m.group(2) for m in _LABEL.finditer(rest)))
        elif line.startswith("action "):
            if not labels:
                raise fail(lineno, "action before the first state")
            parts = line[7:].split()
            if len(parts) != 1:
                raise fail(lineno, "action rewards and choice labels are not supported")
            actions.append(parts[0])
        else:
            target, sep, value = line.partition(":")
            if not sep or not actions:
                raise fail(lineno, f"expected 'target : probability' after an action, got {line!r}")
            try:
                t, p = int(target), float(value)
            except ValueError as exc:
                raise fail(lineno, f"bad transition {line!r}") from exc
            if not 0 <= t < n_states:
                raise fail(lineno, f"target {t} is not a state in [0, {n_states})")
            rows.append(len(actions) - 1)
            cols.append(t)
            vals.append(p)
    groups.append(len(actions))
    if len(labels) != n_states:
        raise fail(len(text), f"@nr_states says {n_states} states, the model has {len(labels)}")
    if n_choices is not None and len(actions) != n_choices:
        raise fail(len(text), f"@nr_choices says {n_choices} choices, the model has {len(actions)}")
    matrix = sparse.csr_matrix(
        (np.frombuffer(vals, dtype=float), (np.frombuffer(rows, dtype=np.int64),
                                            np.frombuffer(cols, dtype=np.int64))),
        shape=(len(actions), n_states),
    )
    return DRNModel(
        model_type=header["type"],
        transitions=matrix,
        row_groups=np.array(groups, dtype=np.int64),
        actions=tuple(actions),
        state_labels=tuple(labels),
    )


# ----------------------------------------------------------------------------- PRISM


def write_prism(path, abstraction: GridAbstraction, dfa: DFA, *, epsilon: float = 0.0,
                delta=0.0, max_states: int = 200_000) -> dict:
    """Write the same product MDP as :func:`write_drn` in PRISM's explicit format.

    Parameters
    ----------
    path : str or path-like
        Base name: writes ``path`` with ``.tra`` (transitions) and ``.lab``
        (labels ``init``, ``accept``, ``fail``) appended, both atomically (a
        given ``.tra`` or ``.lab`` suffix is replaced).
    abstraction, dfa, epsilon, delta, max_states
        As for :func:`write_drn`.

    Returns
    -------
    dict
        As for :func:`write_drn`; ``path`` is the ``.tra`` file.

    Raises
    ------
    ModelError
        As for :func:`write_drn`.

    Notes
    -----
    The ``.tra`` file starts with ``n_states n_choices n_transitions`` and has one
    line ``state choice target probability`` per transition; the choice index of a
    product state is the abstract input. Import with, e.g.,
    ``prism -importtrans m.tra -importlabels m.lab -mdp``. Since the header needs the
    number of transitions, the rows are generated twice (count, then write).
    """
    max_states = _check_arguments(abstraction, dfa, epsilon, delta, max_states)
    product = _build_product(abstraction, dfa, max_states)
    base = Path(path)
    if base.suffix in (".tra", ".lab"):
        base = base.with_suffix("")
    tra = base.with_name(base.name + ".tra")
    lab = base.with_name(base.name + ".lab")
    n_transitions = sum(t.size for _, actions in product.rows() for t, _ in actions)
    names = ["init", "accept", "fail"]
    labels = product.state_labels()
    with atomic_path(tra) as tmp_tra, atomic_path(lab) as tmp_lab:
        with open(tmp_tra, "w", encoding="ascii", newline="\n") as fh:
            fh.write(f"{product.n_states} {product.n_choices} {n_transitions}\n")
            for state, actions in product.rows():
                fh.write("".join(
                    f"{state} {j} {t} {p!r}\n"
                    for j, (targets, probs) in enumerate(actions)
                    for t, p in zip(targets.tolist(), probs.tolist())
                ))
        with open(tmp_lab, "w", encoding="ascii", newline="\n") as fh:
            fh.write(" ".join(f'{i}="{n}"' for i, n in enumerate(names)) + "\n")
            for state, labs in enumerate(labels):
                if labs:
                    fh.write(f"{state}: {' '.join(str(names.index(x)) for x in labs)}\n")
    return _summary(product, tra, n_transitions)
