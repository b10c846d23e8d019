"""Normal form and progression of scLTL formulas (the DFA's states and transitions).

docs/method.md §3 translates a specification to a DFA by *formula progression*: a DFA state
is a formula in a normal form, reading a letter :math:`\\sigma \\subseteq AP`
rewrites it, ``true`` is the accepting and ``false`` the rejecting state, and the
normal form (flatten, sort and deduplicate ``&``/``|``, simplify with ``true`` and
``false``) keeps the set of states finite. This module is that rewriting, on the
syntax trees of :mod:`subsim.spec.scltl`:

* :func:`normalize` gives the normal form of a formula (the DFA state labels);
* :func:`progress` rewrites a formula by one letter.

The private DNF helpers (``normal_form``, ``dnf``, ``_prog_dnf``, ``dnf_to_formula``,
``dnf_now_atoms``, ``_DNF_TRUE``, ``_DNF_FALSE``) are what
:func:`subsim.spec.to_dfa` explores directly, without going back to formulas at each
step.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable
from functools import lru_cache

from ..errors import SpecificationError
from .scltl import (
    FALSE,
    TRUE,
    And,
    Atom,
    Const,
    Eventually,
    Formula,
    Next,
    NotAtom,
    Or,
    Until,
    _check_formula,
)

__all__ = ["normalize", "progress"]

# --------------------------------------------------------------------------------------
# Normal form
# --------------------------------------------------------------------------------------
#
# Two levels. Inside temporal operators, formulas are in "ACI form" (`normal_form`):
# &/| flattened, operands sorted and deduplicated, constants simplified, and
# complementary literals absorbed. At the top level, a state formula is kept in
# disjunctive normal form over "elements" -- literals and X/F/U nodes in ACI form --
# with clauses that contain another clause removed (absorption). The DNF is what
# makes progression terminate: every element is a subterm of the ACI form of the
# input, so there are finitely many sets of sets of them. ACI form alone does not
# suffice: ((X F a) U (X F b)) progresses, on letters without a or b, to
# Fb | (Fa & (Fb | (Fa & U))), which grows one level per letter.

Dnf = frozenset  # frozenset[frozenset[Formula]]: OR of ANDs of elements

_DNF_TRUE: Dnf = frozenset({frozenset()})
_DNF_FALSE: Dnf = frozenset()


@lru_cache(maxsize=65536)
def _key(f: Formula) -> tuple:
    """Total order on formulas: constants, literals (by name, a before !a), X, F, U, &, |."""
    if isinstance(f, Const):
        return (0, f.value)
    if isinstance(f, Atom):
        return (1, f.name, 0)
    if isinstance(f, NotAtom):
        return (1, f.name, 1)
    if isinstance(f, Next):
        return (2, _key(f.operand))
    if isinstance(f, Eventually):
        return (3, _key(f.operand))
    if isinstance(f, Until):
        return (4, _key(f.left), _key(f.right))
    if isinstance(f, And):
        return (5, tuple(_key(op) for op in f.operands))
    return (6, tuple(_key(op) for op in f.operands))


@lru_cache(maxsize=65536)
def normal_form(f: Formula) -> Formula:
    """ACI form: flatten, sort, deduplicate, simplify constants and literals."""
    if isinstance(f, (Const, Atom, NotAtom)):
        return f
    if isinstance(f, Next):
        a = normal_form(f.operand)
        return a if isinstance(a, Const) else Next(a)  # X true = true, X false = false
    if isinstance(f, Eventually):
        a = normal_form(f.operand)
        if isinstance(a, (Const, Eventually)):  # F const = const, F F a = F a
            return a
        return Eventually(a)
    if isinstance(f, Until):
        left, right = normal_form(f.left), normal_form(f.right)
        if isinstance(right, Const) or left == FALSE or left == right:
            return right  # a U true = true, a U false = false, false U b = b, a U a = a
        if left == TRUE:
            return normal_form(Eventually(right))
        return Until(left, right)
    cls = type(f)
    unit, zero = (TRUE, FALSE) if cls is And else (FALSE, TRUE)
    flat = []
    for op in f.operands:
        n = normal_form(op)
        flat.extend(n.operands if type(n) is cls else (n,))
    ops = set(flat) - {unit}
    if zero in ops:
        return zero
    if any(isinstance(op, NotAtom) and Atom(op.name) in ops for op in ops):
        return zero  # a & !a = false, a | !a = true
    if not ops:
        return unit
    if len(ops) == 1:
        return ops.pop()
    return cls(tuple(sorted(ops, key=_key)))


def _simplify(clauses: Iterable[frozenset]) -> Dnf:
    kept = [
        c
        for c in set(clauses)
        if not any(isinstance(e, NotAtom) and Atom(e.name) in c for e in c)
    ]
    if not kept:
        return _DNF_FALSE
    singles = {e for c in kept if len(c) == 1 for e in c}
    if frozenset() in kept or any(
        isinstance(e, Atom) and NotAtom(e.name) in singles for e in singles
    ):
        return _DNF_TRUE
    kept.sort(key=len)
    result: list[frozenset] = []
    for c in kept:
        if not any(d <= c for d in result):
            result.append(c)
    return frozenset(result)


def _dnf_or(parts: Iterable[Dnf]) -> Dnf:
    clauses: set = set()
    for p in parts:
        if p == _DNF_TRUE:
            return _DNF_TRUE
        clauses.update(p)
    return _simplify(clauses)


def _dnf_and(parts: Iterable[Dnf]) -> Dnf:
    acc = _DNF_TRUE
    for p in parts:
        if not p:
            return _DNF_FALSE
        if p == _DNF_TRUE:
            continue
        acc = _simplify(c | d for c in acc for d in p)
        if not acc:
            return _DNF_FALSE
    return acc


def _element(f: Formula) -> Dnf:
    return frozenset({frozenset({f})})


@lru_cache(maxsize=65536)
def dnf(f: Formula) -> Dnf:
    """DNF of a formula in ACI form."""
    if isinstance(f, Const):
        return _DNF_TRUE if f.value else _DNF_FALSE
    if isinstance(f, Or):
        return _dnf_or(dnf(op) for op in f.operands)
    if isinstance(f, And):
        return _dnf_and(dnf(op) for op in f.operands)
    return _element(f)


def dnf_to_formula(d: Dnf) -> Formula:
    if not d:
        return FALSE
    if frozenset() in d:
        return TRUE
    clauses = []
    for c in d:
        elems = sorted(c, key=_key)
        clauses.append(elems[0] if len(elems) == 1 else And(tuple(elems)))
    clauses.sort(key=_key)
    return clauses[0] if len(clauses) == 1 else Or(tuple(clauses))


# --------------------------------------------------------------------------------------
# Progression
# --------------------------------------------------------------------------------------


@lru_cache(maxsize=65536)
def _now_atoms(f: Formula) -> frozenset[str]:
    """Atoms whose value in the current letter the progression of ``f`` reads."""
    if isinstance(f, (Atom, NotAtom)):
        return frozenset({f.name})
    if isinstance(f, (And, Or)):
        return frozenset().union(*(_now_atoms(op) for op in f.operands))
    if isinstance(f, Eventually):
        return _now_atoms(f.operand)
    if isinstance(f, Until):
        return _now_atoms(f.left) | _now_atoms(f.right)
    return frozenset()  # constants and X: nothing now


def dnf_now_atoms(d: Dnf) -> frozenset[str]:
    return frozenset().union(*(_now_atoms(e) for c in d for e in c))


@lru_cache(maxsize=262144)
def _prog_element(e: Formula, sigma: frozenset[str]) -> Dnf:
    """Progression of an element; ``sigma`` is restricted to ``_now_atoms(e)``."""
    if isinstance(e, Atom):
        return _DNF_TRUE if e.name in sigma else _DNF_FALSE
    if isinstance(e, NotAtom):
        return _DNF_FALSE if e.name in sigma else _DNF_TRUE
    if isinstance(e, Next):
        return dnf(e.operand)
    if isinstance(e, Eventually):  # prog(F a) = prog(a) | F a
        return _dnf_or((_prog_formula(e.operand, sigma), _element(e)))
    if isinstance(e, Until):  # prog(a U b) = prog(b) | (prog(a) & (a U b))
        now = _prog_formula(e.left, sigma)
        return _dnf_or((_prog_formula(e.right, sigma), _dnf_and((now, _element(e)))))
    raise TypeError(f"not a DNF element: {e!r}")


def _prog_formula(f: Formula, sigma: frozenset[str]) -> Dnf:
    if isinstance(f, Const):
        return _DNF_TRUE if f.value else _DNF_FALSE
    if isinstance(f, And):
        return _dnf_and(_prog_formula(op, sigma) for op in f.operands)
    if isinstance(f, Or):
        return _dnf_or(_prog_formula(op, sigma) for op in f.operands)
    return _prog_element(f, sigma & _now_atoms(f))


def _prog_dnf(d: Dnf, sigma: frozenset[str]) -> Dnf:
    """Progression of a DNF state through the letter ``sigma`` (set of true atoms)."""
    return _dnf_or(
        _dnf_and(_prog_element(e, sigma & _now_atoms(e)) for e in clause) for clause in d
    )


def normalize(formula: Formula) -> Formula:
    """Return the normal form of a formula (the form of the DFA state labels).

    Parameters
    ----------
    formula : Formula

    Returns
    -------
    Formula
        An equivalent formula: a disjunction of conjunctions of literals and
        ``X``/``F``/``U`` subformulas, with ``&``/``|`` flattened, operands sorted
        and deduplicated, constants simplified (``true U a`` becomes ``F a``),
        complementary literals absorbed (``a & !a`` is ``false``, ``a | !a`` is
        ``true``), and conjunctions that contain another disjunct removed. Inside
        ``X``, ``F`` and ``U`` the same simplifications apply except the
        distribution into disjunctive form.

    Notes
    -----
    docs/method.md §3. ``normalize`` is idempotent. Distributing into disjunctive form can
    grow a formula exponentially in the number of nested ``&``-over-``|``; it is what
    keeps the number of progression states finite.

    Examples
    --------
    >>> from subsim.spec import parse
    >>> str(normalize(parse("b & (a | c) & true")))
    'a & b | b & c'
    >>> str(normalize(parse("true U (a | !a)")))
    'true'
    """
    _check_formula(formula, "formula")
    return dnf_to_formula(dnf(normal_form(formula)))


def progress(formula: Formula, letter: Collection[str]) -> Formula:
    """Rewrite ``formula`` by reading one letter (formula progression).

    Parameters
    ----------
    formula : Formula
    letter : collection of str
        The atoms that hold in the letter; all others are false.

    Returns
    -------
    Formula
        The normal form of the formula the rest of the word must satisfy:
        :math:`w \\models \\varphi \\iff w_{1:} \\models \\mathrm{prog}(\\varphi, w_0)`.

    Notes
    -----
    docs/method.md §3: ``prog(p) = true`` iff ``p`` is in the letter, ``prog(!p)`` dually,
    ``prog`` distributes over ``&`` and ``|``, ``prog(X a) = a``,
    ``prog(a U b) = prog(b) | (prog(a) & (a U b))`` and ``F a = true U a``.

    Examples
    --------
    >>> from subsim.spec import parse
    >>> f = parse("!p2 U p1")
    >>> str(progress(f, set())), str(progress(f, {"p1"})), str(progress(f, {"p2"}))
    ('!p2 U p1', 'true', 'false')
    """
    _check_formula(formula, "formula")
    if isinstance(letter, str):
        raise SpecificationError("letter must be a collection of atom names, not a string")
    sigma = frozenset(letter)
    return dnf_to_formula(_prog_dnf(dnf(normal_form(formula)), sigma))
