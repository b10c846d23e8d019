"""DFAs of scLTL formulas (docs/method.md §3), checked against independent semantics.

Two oracles, neither of which uses progression or the package's normal form; both
work on this module's own tuple representation of formulas, which reaches the
package only as text (so the parser is exercised too):

* ``holds_on_lasso``: exact LTL semantics on an ultimately periodic word u·v^ω
  (positions of u·v form a finite graph; U is the least fixed point).
* ``GoodPrefixOracle``: w is a good prefix of φ iff no infinite word w·ρ satisfies
  ¬φ. Pushed to positive normal form, ¬φ uses only literals, &, |, X, G and R: it is
  a safety formula, with no eventualities to fulfil. The tableau below (the
  Gerth–Peled–Vardi–Wolper expansion of obligations into "literals now, obligations
  next") therefore accepts an infinite word iff it has an infinite run: every
  infinite run is accepting, and R/G may postpone their left operand forever.
  So w is good iff, after reading w from {¬φ}, no reachable tableau node starts an
  infinite path. This decides the good-prefix semantics exactly, for any word length.
"""

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from subsim.errors import SpecificationError
from subsim.spec import (
    DFA,
    MAX_ATOMS,
    And,
    Atom,
    Const,
    Eventually,
    Next,
    NotAtom,
    Until,
    normalize,
    parse,
    progress,
    to_dfa,
)

# --------------------------------------------------------------------------------------
# Formulas as tuples: ("true",), ("false",), ("ap", a), ("nap", a), ("and", l, r),
# ("or", l, r), ("X", f), ("U", l, r), ("F", f); negations add ("G", f), ("R", l, r).
# --------------------------------------------------------------------------------------


def text(f) -> str:
    """Fully parenthesised formula text for the package's parser."""
    tag = f[0]
    if tag in ("true", "false"):
        return tag
    if tag == "ap":
        return f[1]
    if tag == "nap":
        return "!" + f[1]
    if tag in ("X", "F"):
        return f"{tag}({text(f[1])})"
    op = {"and": "&", "or": "|", "U": "U"}[tag]
    return f"({text(f[1])} {op} {text(f[2])})"


def negate(f):
    """¬f in positive normal form."""
    tag = f[0]
    if tag == "true":
        return ("false",)
    if tag == "false":
        return ("true",)
    if tag == "ap":
        return ("nap", f[1])
    if tag == "nap":
        return ("ap", f[1])
    if tag == "and":
        return ("or", negate(f[1]), negate(f[2]))
    if tag == "or":
        return ("and", negate(f[1]), negate(f[2]))
    if tag == "X":
        return ("X", negate(f[1]))
    if tag == "U":  # ¬(l U r) = ¬l R ¬r
        return ("R", negate(f[1]), negate(f[2]))
    if tag == "F":  # ¬F f = G ¬f
        return ("G", negate(f[1]))
    raise ValueError(f)


def holds_on_lasso(f, u, v) -> bool:
    """Exact LTL semantics of f on the infinite word u·v·v·v···."""
    word = list(u) + list(v)
    m = len(word)
    nxt = list(range(1, m)) + [len(u)]

    def ev(g):
        tag = g[0]
        if tag == "true":
            return [True] * m
        if tag == "false":
            return [False] * m
        if tag == "ap":
            return [g[1] in letter for letter in word]
        if tag == "nap":
            return [g[1] not in letter for letter in word]
        if tag in ("and", "or"):
            x, y = ev(g[1]), ev(g[2])
            return [(p and q) if tag == "and" else (p or q) for p, q in zip(x, y)]
        if tag == "X":
            x = ev(g[1])
            return [x[nxt[i]] for i in range(m)]
        if tag in ("U", "F"):
            left = [True] * m if tag == "F" else ev(g[1])
            right = ev(g[-1])
            val = [False] * m
            while True:  # least fixed point of Z = right | (left & X Z)
                new = [right[i] or (left[i] and val[nxt[i]]) for i in range(m)]
                if new == val:
                    return val
                val = new
        raise ValueError(g)

    return ev(f)[0]


def _expand(obligations):
    """GPVW expansion: the ways (positive literals, negative literals, next obligations)
    of satisfying all of ``obligations`` now."""
    out = []

    def go(todo, pos, neg, nxt):
        if not todo:
            out.append((pos, neg, frozenset(nxt)))
            return
        g, rest = todo[0], todo[1:]
        tag = g[0]
        if tag == "true":
            go(rest, pos, neg, nxt)
        elif tag == "false":
            return
        elif tag == "ap":
            if g[1] not in neg:
                go(rest, pos | {g[1]}, neg, nxt)
        elif tag == "nap":
            if g[1] not in pos:
                go(rest, pos, neg | {g[1]}, nxt)
        elif tag == "and":
            go((g[1], g[2]) + rest, pos, neg, nxt)
        elif tag == "or":
            go((g[1],) + rest, pos, neg, nxt)
            go((g[2],) + rest, pos, neg, nxt)
        elif tag == "X":
            go(rest, pos, neg, nxt | {g[1]})
        elif tag == "G":  # G f = f & X G f
            go((g[1],) + rest, pos, neg, nxt | {g})
        elif tag == "R":  # l R r = r & (l | X(l R r))
            go((g[2], g[1]) + rest, pos, neg, nxt)
            go((g[2],) + rest, pos, neg, nxt | {g})
        else:
            raise ValueError(g)

    go(tuple(obligations), frozenset(), frozenset(), frozenset())
    return out


class GoodPrefixOracle:
    """Decides whether a finite word is a good prefix of an scLTL formula (see module
    docstring), by a looping tableau for the negated formula."""

    def __init__(self, f, atoms):
        self.letters = [
            frozenset(a for a, bit in zip(atoms, bits) if bit)
            for bits in itertools.product((0, 1), repeat=len(atoms))
        ]
        start = frozenset({negate(f)})
        self.succ = {}  # node -> {letter: set of nodes}
        todo = [start]
        while todo:
            node = todo.pop()
            if node in self.succ:
                continue
            options = _expand(sorted(node, key=repr))
            table = {}
            for letter in self.letters:
                table[letter] = {
                    nxt for pos, neg, nxt in options if pos <= letter and not (neg & letter)
                }
                todo.extend(table[letter])
            self.succ[node] = table
        # live: nodes from which an infinite path starts (greatest fixed point)
        live = set(self.succ)
        while True:
            keep = {n for n in live if any(s & live for s in self.succ[n].values())}
            if keep == live:
                break
            live = keep
        self.live = live
        self.start = start

    def after(self, nodes, letter):
        return set().union(*(self.succ[n][letter] for n in nodes))

    def good(self, nodes) -> bool:
        return not (nodes & self.live)

    def is_good_prefix(self, word) -> bool:
        nodes = {self.start}
        for letter in word:
            nodes = self.after(nodes, frozenset(letter))
        return self.good(nodes)


# --------------------------------------------------------------------------------------
# Strategies
# --------------------------------------------------------------------------------------

ATOM_SETS = [("a", "b"), ("p1", "p2", "p3")]


def formulas(atoms, max_leaves=7):
    literal = st.sampled_from([("ap", x) for x in atoms] + [("nap", x) for x in atoms])
    const = st.sampled_from([("true",), ("false",)])
    leaves = st.one_of(literal, literal, literal, const)

    def extend(children):
        return st.one_of(
            st.tuples(st.just("and"), children, children),
            st.tuples(st.just("or"), children, children),
            st.tuples(st.just("U"), children, children),
            st.tuples(st.just("X"), children),
            st.tuples(st.just("F"), children),
        )

    return st.recursive(leaves, extend, max_leaves=max_leaves)


@st.composite
def formula_and_atoms(draw):
    atoms = draw(st.sampled_from(ATOM_SETS))
    return draw(formulas(atoms)), atoms


def letters_of(atoms):
    return st.frozensets(st.sampled_from(atoms))


def all_words(atoms, length):
    letters = [
        frozenset(a for a, bit in zip(atoms, bits) if bit)
        for bits in itertools.product((0, 1), repeat=len(atoms))
    ]
    for n in range(length + 1):
        yield from itertools.product(letters, repeat=n)


# --------------------------------------------------------------------------------------
# Independent structural checks
# --------------------------------------------------------------------------------------


def distinguishable(dfa):
    """Table-filling: the pairs of states some word tells apart (by acceptance)."""
    n, t, acc = dfa.n_states, dfa.transitions, dfa.accepting
    dist = {(p, q) for p in range(n) for q in range(n) if (p == acc) != (q == acc)}
    changed = True
    while changed:
        changed = False
        for p in range(n):
            for q in range(n):
                if (p, q) not in dist and any(
                    (int(t[p, x]), int(t[q, x])) in dist for x in range(dfa.n_letters)
                ):
                    dist.add((p, q))
                    changed = True
    return dist


def reachable(dfa, start=0):
    seen, todo = {start}, [start]
    while todo:
        q = todo.pop()
        for r in set(dfa.transitions[q].tolist()):
            if r not in seen:
                seen.add(r)
                todo.append(r)
    return seen


def check_well_formed(dfa, atoms):
    t = dfa.transitions
    assert dfa.atoms == tuple(atoms)
    assert t.shape == (dfa.n_states, 2 ** len(atoms)) and dfa.n_letters == 2 ** len(atoms)
    assert np.issubdtype(t.dtype, np.integer)
    assert t.min() >= 0 and t.max() < dfa.n_states  # complete and deterministic
    assert dfa.initial == 0
    assert (t[dfa.accepting] == dfa.accepting).all()  # accepting is absorbing
    assert dfa.labels[dfa.accepting] == "true"
    # rejecting: the unique state that cannot reach acceptance
    dead = [q for q in range(dfa.n_states) if dfa.accepting not in reachable(dfa, q)]
    assert dead == ([] if dfa.rejecting is None else [dfa.rejecting])
    if dfa.rejecting is not None:
        assert (t[dfa.rejecting] == dfa.rejecting).all()
    # minimal: every state reachable (q_F is kept even when it is not), all distinct
    reach = reachable(dfa)
    assert reach | {dfa.accepting} == set(range(dfa.n_states))
    dist = distinguishable(dfa)
    assert all((p, q) in dist for p in range(dfa.n_states) for q in range(p))
    # reverse topological SCC order
    comps = dfa.sccs()
    assert sorted(q for comp in comps for q in comp) == list(range(dfa.n_states))
    where = {q: i for i, comp in enumerate(comps) for q in comp}
    for q in range(dfa.n_states):
        for r in t[q].tolist():
            assert where[r] <= where[q]
    # saving and loading
    again = DFA.from_dict(json.loads(json.dumps(dfa.to_dict())))
    assert again == dfa and hash(again) == hash(dfa)
    assert np.array_equal(again.transitions, t) and again.labels == dfa.labels


# --------------------------------------------------------------------------------------
# Property-based tests against the oracles
# --------------------------------------------------------------------------------------


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(formula_and_atoms())
def test_dfa_accepts_exactly_good_prefixes(fa):
    f, atoms = fa
    dfa = to_dfa(text(f), atoms)
    check_well_formed(dfa, atoms)
    oracle = GoodPrefixOracle(f, atoms)
    # every word up to length 3 (85 words over 2 atoms, 585 over 3), sharing prefixes
    depth = 4 if len(atoms) == 2 else 3
    stack = [((), {oracle.start}, dfa.initial)]
    while stack:
        word, nodes, q = stack.pop()
        assert (q == dfa.accepting) == oracle.good(nodes), (text(f), word)
        if len(word) < depth:
            for letter in oracle.letters:
                stack.append(
                    (word + (letter,), oracle.after(nodes, letter), dfa.step(q, letter))
                )
    # the DFA accepts something iff the formula is satisfiable (q_F reachable)
    if dfa.accepting not in reachable(dfa):
        assert dfa.rejecting == 0 and dfa.n_states == 2


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(st.data())
def test_dfa_on_long_words_and_lassos(data):
    f, atoms = data.draw(formula_and_atoms())
    dfa = to_dfa(text(f), atoms)
    oracle = GoodPrefixOracle(f, atoms)
    letters = letters_of(atoms)
    word = data.draw(st.lists(letters, max_size=10))
    assert dfa.accepts(word) == oracle.is_good_prefix(word)
    # u·v^ω satisfies f iff some prefix is good (f is co-safe); the run of the DFA on
    # u·v^ω is periodic from u·v^n on, so checking u·v^(n+1) decides it
    u = data.draw(st.lists(letters, max_size=4))
    v = data.draw(st.lists(letters, min_size=1, max_size=3))
    prefix = u + v * (dfa.n_states + 1)
    assert dfa.accepts(prefix) == holds_on_lasso(f, u, v), (text(f), u, v)


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_labels_describe_states(data):
    f, atoms = data.draw(formula_and_atoms())
    dfa = to_dfa(text(f), atoms)
    for q, label in enumerate(dfa.labels):
        sub = to_dfa(label, atoms)
        for word in all_words(atoms, 2):
            assert sub.accepts(word) == (dfa.run(word, start=q) == dfa.accepting)


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(st.data())
def test_normalize_and_progress_preserve_semantics(data):
    f, atoms = data.draw(formula_and_atoms())
    letters = letters_of(atoms)
    u = data.draw(st.lists(letters, max_size=3))
    v = data.draw(st.lists(letters, min_size=1, max_size=3))
    g = parse(text(f))
    sat = holds_on_lasso(f, u, v)
    # normalize: same truth value; the oracle reads the package formula back as tuples
    assert holds_on_lasso(as_tuple(normalize(g)), u, v) == sat
    # progression: w ⊨ φ  iff  w[1:] ⊨ prog(φ, w[0])
    if u:
        assert holds_on_lasso(as_tuple(progress(g, u[0])), u[1:], v) == sat
    else:  # v^ω = v[0] · (v[1:] v[0])^ω
        assert holds_on_lasso(as_tuple(progress(g, v[0])), [], v[1:] + v[:1]) == sat


def as_tuple(g):
    """A package formula as this module's tuples (n-ary &/| nest to the right)."""
    if isinstance(g, Const):
        return ("true",) if g.value else ("false",)
    if isinstance(g, Atom):
        return ("ap", g.name)
    if isinstance(g, NotAtom):
        return ("nap", g.name)
    if isinstance(g, Next):
        return ("X", as_tuple(g.operand))
    if isinstance(g, Eventually):
        return ("F", as_tuple(g.operand))
    if isinstance(g, Until):
        return ("U", as_tuple(g.left), as_tuple(g.right))
    tag = "and" if isinstance(g, And) else "or"
    ops = [as_tuple(op) for op in g.operands]
    out = ops[-1]
    for op in reversed(ops[:-1]):
        out = (tag, op, out)
    return out


def test_oracle_sanity():
    # the tableau oracle itself, on cases decided by hand
    a, b = ("ap", "a"), ("ap", "b")
    o = GoodPrefixOracle(("or", ("X", a), ("X", ("nap", "a"))), ("a",))
    assert o.is_good_prefix([])  # valid formula: the empty word is good
    o = GoodPrefixOracle(("F", a), ("a", "b"))
    assert not o.is_good_prefix([{"b"}] * 5) and o.is_good_prefix([{"b"}, {"a"}])
    o = GoodPrefixOracle(("U", ("nap", "b"), a), ("a", "b"))
    assert not o.is_good_prefix([set()]) and o.is_good_prefix([set(), {"a", "b"}])
    assert holds_on_lasso(("F", b), [], [set(), {"b"}])
    assert not holds_on_lasso(("U", a, b), [{"a"}], [set(), {"b"}])


# --------------------------------------------------------------------------------------
# Known automata
# --------------------------------------------------------------------------------------

P = ("p1", "p2", "p3")


def test_package_delivery_has_three_states():
    dfa = to_dfa("F(p1 & (!p2 U p3))", P)  # docs/method.md §3
    assert dfa.n_states == 3 and dfa.rejecting is None and dfa.accepting == 2
    assert dfa.labels == ("F(p1 & (!p2 U p3))", "F(p1 & (!p2 U p3)) | (!p2 U p3)", "true")
    assert repr(dfa) == "DFA(3 states, atoms=('p1', 'p2', 'p3'), accepting=2)"
    accepted = [[{"p1", "p3"}], [{"p1"}, {"p3"}], [{"p1"}, set(), {"p1", "p3"}],
                [{"p1"}, {"p2"}, {"p1"}, {"p3"}], [{"p1", "p3"}, {"p2"}],
                [{"p1"}, {"p2", "p3"}]]  # p3 completes the until even with p2
    rejected = [[], [{"p3"}], [{"p1"}], [{"p1"}, {"p2"}, {"p3"}], [{"p2"}, {"p1"}, {"p2"}]]
    assert all(dfa.accepts(w) for w in accepted)
    assert not any(dfa.accepts(w) for w in rejected)
    # p1 and p2 together: the package is lost at once unless p3 holds too
    assert dfa.step(0, {"p1", "p2"}) == 0 and dfa.step(0, {"p1", "p2", "p3"}) == 2
    assert dfa.sccs() == [[2], [0, 1]]


def test_until_has_init_accept_reject():
    dfa = to_dfa("!p2 U p1", ["p1", "p2"])
    assert dfa.n_states == 3
    assert (dfa.initial, dfa.accepting, dfa.rejecting) == (0, 1, 2)
    assert dfa.labels == ("!p2 U p1", "true", "false")
    assert dfa.transitions.tolist() == [[0, 1, 2, 1], [1, 1, 1, 1], [2, 2, 2, 2]]
    assert dfa.accepts([set(), set(), {"p1"}]) and dfa.accepts([{"p1", "p2"}])
    assert dfa.run([{"p2"}, {"p1"}]) == 2 and not dfa.accepts([{"p2"}, {"p1"}])
    assert dfa.sccs() == [[1], [2], [0]]
    assert repr(dfa) == "DFA(3 states, atoms=('p1', 'p2'), accepting=1, rejecting=2)"


def test_next_until():
    dfa = to_dfa("p1 & X(p2 U p3)", P)
    assert dfa.n_states == 4
    assert dfa.labels[dfa.rejecting] == "false"
    assert "p2 U p3" in dfa.labels
    assert dfa.accepts([{"p1"}, {"p3"}]) and dfa.accepts([{"p1"}, {"p2"}, {"p2"}, {"p3"}])
    assert not dfa.accepts([{"p1", "p3"}])
    assert dfa.run([{"p1"}, set()]) == dfa.rejecting and dfa.run([set()]) == dfa.rejecting


@pytest.mark.parametrize(
    "formula, atoms, n_states, rejecting",
    [
        ("true", (), 1, False),
        ("false", ("a",), 2, True),  # q0 = rejecting; q_F is kept, unreachable
        ("a", ("a",), 3, True),
        ("F a", ("a",), 2, False),
        ("X a | X !a", ("a",), 1, False),  # valid: the empty word is a good prefix
        ("F(X a | X !a)", ("a",), 1, False),
        ("X a & X !a", ("a",), 2, True),
        ("F(X a & X !a)", ("a",), 2, True),  # unsatisfiable without reaching `false`
        ("a U (b U c)", ("a", "b", "c"), 4, True),
        ("(a U b) U (c U d)", ("a", "b", "c", "d"), 6, True),
        ("F(a & X F(b & X F c))", ("a", "b", "c"), 4, False),
        ("(X F a) U (X F b)", ("a", "b"), 3, False),  # grows without absorption
        ("X X X a", ("a",), 6, True),
        ("F a & F b", ("a", "b"), 4, False),
        ("a U b | c U d", ("a", "b", "c", "d"), 5, True),
    ],
)
def test_state_counts(formula, atoms, n_states, rejecting):
    dfa = to_dfa(formula, atoms)
    assert dfa.n_states == n_states
    assert (dfa.rejecting is not None) == rejecting
    check_well_formed(dfa, atoms)


def test_valid_formula_accepts_empty_word():
    dfa = to_dfa("X a | X !a", ["a"])
    assert dfa.accepts([]) and dfa.accepting == dfa.initial == 0


def test_unused_atoms_and_formula_objects():
    dfa = to_dfa(parse("F p1"), ["p0", "p1"])
    assert dfa.atoms == ("p0", "p1") and dfa.n_letters == 4
    assert dfa.letter_index({"p1"}) == 2 and dfa.letter_set(3) == {"p0", "p1"}
    assert dfa.accepts([{"p0"}, {"p1"}]) and dfa.accepts([1, 2]) and not dfa.accepts([1, 1])


def test_many_atoms_stays_fast():
    atoms = [f"a{i}" for i in range(MAX_ATOMS)]
    dfa = to_dfa("F(a0 & X F(a11 & X F a5)) | a3 U a7", atoms)
    assert dfa.n_letters == 2**MAX_ATOMS
    assert dfa.sccs()[0] in ([dfa.accepting], [dfa.rejecting])
    assert dfa.accepts([{"a3"}, {"a7"}])
    assert dfa.accepts([{"a0"}, {"a11"}, {"a5"}]) and not dfa.accepts([{"a0"}, {"a5"}])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from(["a", "b", "c"]), min_size=1, max_size=5), st.integers(0, 2))
def test_nested_untils_terminate(names, nexts):
    # a1 U (a2 U (... U an)), alternating nesting on both sides, with X and F inside
    f = names[-1]
    for i, name in enumerate(reversed(names[:-1])):
        inner = "X " * nexts + f"F {name}"
        f = f"({inner}) U ({f})" if i % 2 else f"({f}) U ({inner})"
    dfa = to_dfa(f, ["a", "b", "c"])
    assert dfa.n_states < 64


# --------------------------------------------------------------------------------------
# Bad inputs
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "formula, atoms, match",
    [
        ("F a", [f"a{i}" for i in range(13)], r"too many atoms: 13 given, at most 12"),
        ("F a", ["a", "a"], r"atoms must be distinct, but a repeat"),
        ("F a", "a", r"atoms must be a sequence of atom names"),
        ("F a", ["a", "X"], r"invalid name in atoms 'X': it is a keyword"),
        ("F a", ["a", "2b"], r"invalid name in atoms '2b'"),
        ("F p9", ["p1", "p2"], r"unknown atom 'p9'; known atoms: p1, p2"),
        (parse("F p9"), ["p1", "p2"], r"unknown atom 'p9'; known atoms: p1, p2"),
        ("G p1", ["p1"], r"'G' \(globally\) is not co-safe"),
        ("!(p1 | p2)", ["p1", "p2"], r"negation is allowed on atoms only"),
        (42, ["p1"], r"formula must be a string or a Formula"),
    ],
)
def test_to_dfa_rejects(formula, atoms, match):
    with pytest.raises(SpecificationError, match=match):
        to_dfa(formula, atoms)


GOOD_TABLE = [[1, 0], [1, 1]]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(atoms=["p"], transitions=[[0, 0, 0]], accepting=0),
         r"Incompatible dimensions of transitions; expected \(n_states >= 1, 2\) .* \(1, 3\)"),
        (dict(atoms=["p"], transitions=[0, 0], accepting=0), r"Incompatible dimensions"),
        (dict(atoms=["p"], transitions=np.zeros((0, 2), int), accepting=0),
         r"Incompatible dimensions"),
        (dict(atoms=["p"], transitions=[[1.0, 0.0], [1.0, 1.0]], accepting=1),
         r"integer array, got dtype float64"),
        (dict(atoms=["p"], transitions=[[2, 0], [1, 1]], accepting=1),
         r"transitions\[0, 0\] = 2"),
        (dict(atoms=["p"], transitions=[[1, 0], [0, 1]], accepting=1),
         r"accepting state 1 must be absorbing, but letter 0 leads to state 0"),
        (dict(atoms=["p"], transitions=GOOD_TABLE, accepting=2), r"accepting must be a state"),
        (dict(atoms=["p"], transitions=GOOD_TABLE, accepting=True), r"accepting must be a state"),
        (dict(atoms=["p"], transitions=GOOD_TABLE, accepting=1, rejecting=1),
         r"rejecting must differ from accepting"),
        (dict(atoms=["p"], transitions=GOOD_TABLE, accepting=1, rejecting=0),
         r"rejecting state 0 must be absorbing"),
        (dict(atoms=["p"], transitions=GOOD_TABLE, accepting=1, labels=["x"]),
         r"labels must be 2 strings"),
        (dict(atoms=["p", "p"], transitions=GOOD_TABLE, accepting=1), r"distinct"),
    ],
)
def test_dfa_constructor_invalid(kwargs, match):
    with pytest.raises(SpecificationError, match=match):
        DFA(**kwargs)


def test_dfa_is_immutable():
    dfa = DFA(["p"], GOOD_TABLE, accepting=1)
    with pytest.raises(ValueError):
        dfa.transitions[0, 0] = 0
    with pytest.raises(AttributeError):
        dfa.accepting = 0
    assert dfa.labels == ("q0", "q1") and dfa.rejecting is None


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda d: d.letter_index({"p", "zz"}), r"unknown atom 'zz' in letter; known atoms: p"),
        (lambda d: d.letter_index("p"), r"a letter must be a set .*; write \{'p'\}"),
        (lambda d: d.letter_index(2), r"letter index must lie in \[0, 2\)"),
        (lambda d: d.step(5, 0), r"q must be a state index in \[0, 2\), got 5"),
        (lambda d: d.run([0], start=-1), r"start must be a state index"),
        (lambda d: DFA.from_dict({"atoms": ["p"]}), r"missing the key 'transitions'"),
        (lambda d: DFA.from_dict({**d.to_dict(), "version": 9}), r"unsupported DFA format"),
        (lambda d: DFA.from_dict({**d.to_dict(), "type": "x"}), r"expected 'subsim.DFA'"),
        (lambda d: DFA.from_dict([1]), r"data must be a mapping"),
    ],
)
def test_dfa_usage_errors(call, match):
    with pytest.raises(SpecificationError, match=match):
        call(DFA(["p"], GOOD_TABLE, accepting=1))


# --- bounded operators: the DFA against a direct reading of their semantics ---------------

_BOUNDED = st.recursive(
    st.sampled_from([("atom", "a"), ("atom", "b"), ("not", "a")]),
    lambda inner: st.one_of(
        st.tuples(st.just("and"), inner, inner),
        st.tuples(st.just("or"), inner, inner),
        st.tuples(st.just("X"), inner),
        st.tuples(st.sampled_from(["F", "G"]), st.integers(0, 3), st.integers(0, 2), inner),
        st.tuples(st.just("U"), st.integers(0, 3), st.integers(0, 2), inner, inner),
    ),
    max_leaves=5,
)


def _text(f) -> str:
    kind = f[0]
    if kind == "atom":
        return f[1]
    if kind == "not":
        return "!" + f[1]
    if kind in ("and", "or"):
        return f"({_text(f[1])} {'&' if kind == 'and' else '|'} {_text(f[2])})"
    if kind == "X":
        return f"X({_text(f[1])})"
    if kind in ("F", "G"):
        return f"{kind}[{f[1]},{f[1] + f[2]}]({_text(f[3])})"
    return f"({_text(f[3])}) U[{f[1]},{f[1] + f[2]}] ({_text(f[4])})"


def _holds(f, word, i) -> bool:
    """LTL semantics at position i of a word long enough for every bound of f."""
    kind = f[0]
    if kind == "atom":
        return f[1] in word[i]
    if kind == "not":
        return f[1] not in word[i]
    if kind == "and":
        return _holds(f[1], word, i) and _holds(f[2], word, i)
    if kind == "or":
        return _holds(f[1], word, i) or _holds(f[2], word, i)
    if kind == "X":
        return _holds(f[1], word, i + 1)
    lo, hi = f[1], f[1] + f[2]
    if kind == "F":
        return any(_holds(f[3], word, i + k) for k in range(lo, hi + 1))
    if kind == "G":
        return all(_holds(f[3], word, i + k) for k in range(lo, hi + 1))
    return any(_holds(f[4], word, i + k) and all(_holds(f[3], word, i + j) for j in range(k))
               for k in range(lo, hi + 1))


def _depth(f) -> int:
    kind = f[0]
    if kind in ("atom", "not"):
        return 0
    if kind in ("and", "or"):
        return max(_depth(f[1]), _depth(f[2]))
    if kind == "X":
        return 1 + _depth(f[1])
    return f[1] + f[2] + max(_depth(g) for g in f[3:])


@settings(max_examples=150, deadline=None)
@given(_BOUNDED, st.data())
def test_bounded_operators_match_their_semantics(f, data):
    atoms = ("a", "b")
    dfa = to_dfa(_text(f), atoms)
    length = _depth(f) + 1  # every bound is decided within this prefix
    word = data.draw(st.lists(st.sets(st.sampled_from(atoms)), min_size=length, max_size=length))
    q = dfa.initial
    for letter in word:
        q = dfa.transitions[q, sum(1 << atoms.index(x) for x in letter)]
    # a bounded formula is decided by then: the DFA sits in its accepting or its rejecting state
    expected = _holds(f, word, 0)
    assert (q == dfa.accepting) == expected
    if not expected:
        assert q == dfa.rejecting


def test_unbounded_globally_is_refused_and_bounds_are_checked():
    from subsim.errors import SpecificationError

    with pytest.raises(SpecificationError, match="not co-safe unless bounded"):
        to_dfa("G safe", ("safe",))
    with pytest.raises(SpecificationError, match="empty"):
        to_dfa("F[3,1] safe", ("safe",))
    with pytest.raises(SpecificationError, match="expected a number"):
        to_dfa("F[1,] safe", ("safe",))
    assert to_dfa("G[0,5] safe", ("safe",)).n_states == 8  # 6 steps to count, accept, reject
