"""scLTL formulas: syntax tree, parser and printer.

This module is the *syntax* of the specifications of docs/method.md §3: the immutable,
hashable syntax-tree nodes (:class:`Formula` and its subclasses, :data:`TRUE`,
:data:`FALSE`), the tokenizer and recursive-descent :func:`parse`, and printing
(``str(formula)``, which :func:`parse` reads back). What formulas *mean* for the
automaton -- their normal form and progression through a letter -- is in
:mod:`subsim.spec.progression`.

Syntactically co-safe LTL (scLTL) is the fragment of LTL in positive normal form
without ``G``, ``R`` and ``W``: every formula that holds on an infinite word already
holds on one of its finite prefixes (a *good prefix*). The grammar accepted by
:func:`parse` is, from loosest to tightest binding::

    phi ::= phi | phi              disjunction (n-ary, flattened)
          | phi & phi              conjunction (n-ary, flattened)
          | phi U phi              until (right-associative)
          | phi U[a,b] phi         bounded until: phi2 at some step k in [a, b], phi1 before
          | X phi | F phi          next, eventually (F phi = true U phi)
          | F[a,b] phi             phi at some step k in [a, b]
          | G[a,b] phi             phi at every step k in [a, b] (bounded safety is co-safe)
          | !atom | !true | !false negation, on atoms and constants only
          | atom | true | false | ( phi )

The bounded operators (``a <= b`` non-negative integers, steps counted from the
current position) are expanded when parsed into ``X``, ``&`` and ``|``, e.g.
``F[1,2] p = X(p | X p)``, so the DFA construction (formula progression) needs
nothing new and the DFA counts the steps. ``G`` without bounds is rejected.

Atoms are identifiers ``[A-Za-z_][A-Za-z0-9_]*`` other than the keywords
``true``, ``false``, ``X``, ``F``, ``U``, ``G``, ``R`` and ``W``. Operators must be
separated from atoms by a space or a parenthesis (``F p1``, ``F(p1)``; ``Fp1`` is an
atom). As docs/method.md §3 asks, formulas outside scLTL (``G``, ``R``, ``W``, implication,
negation of a non-atom) are rejected with an error that says why and where.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

from ..errors import SpecificationError

__all__ = [
    "Formula",
    "Const",
    "Atom",
    "NotAtom",
    "And",
    "Or",
    "Next",
    "Eventually",
    "Until",
    "TRUE",
    "FALSE",
    "KEYWORDS",
    "parse",
]

#: Words that cannot be used as atom names.
KEYWORDS = frozenset({"true", "false", "X", "F", "U", "G", "R", "W"})
#: Largest bound b of F[a,b], G[a,b] and U[a,b] (each step adds DFA states).
MAX_BOUND = 1000

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_ALLOWED = "scLTL allows only !, &, |, X, U, F and the bounded F[a,b], G[a,b], U[a,b]"


def check_atom_name(name, what: str = "atom name") -> str:
    if not isinstance(name, str) or not _IDENT.fullmatch(name):
        raise SpecificationError(
            f"invalid {what} {name!r}: expected an identifier [A-Za-z_][A-Za-z0-9_]*"
        )
    if name in KEYWORDS:
        raise SpecificationError(f"invalid {what} {name!r}: it is a keyword of scLTL")
    return name


# --------------------------------------------------------------------------------------
# Syntax tree
# --------------------------------------------------------------------------------------


class Formula:
    """Base class of scLTL syntax-tree nodes (immutable and hashable).

    ``str(formula)`` gives the formula in the syntax accepted by :func:`parse`, with
    the fewest parentheses, so that ``parse(str(f)) == f``.
    """

    __slots__ = ()

    def atoms(self) -> frozenset[str]:
        """Return the names of the atoms that occur in the formula.

        Returns
        -------
        frozenset of str
        """
        return _atoms(self)

    def __str__(self) -> str:
        return _format(self)


@dataclass(frozen=True, slots=True)
class Const(Formula):
    """The constant ``true`` or ``false``.

    Parameters
    ----------
    value : bool
    """

    value: bool

    def __post_init__(self):
        if not isinstance(self.value, bool):
            raise SpecificationError(f"Const value must be a bool, got {self.value!r}")


@dataclass(frozen=True, slots=True)
class Atom(Formula):
    """An atomic proposition that holds in the letters containing ``name``.

    Parameters
    ----------
    name : str
        An identifier that is not a keyword.
    """

    name: str

    def __post_init__(self):
        check_atom_name(self.name)


@dataclass(frozen=True, slots=True)
class NotAtom(Formula):
    """The negation ``!name`` of an atomic proposition (scLTL negates atoms only).

    Parameters
    ----------
    name : str
        An identifier that is not a keyword.
    """

    name: str

    def __post_init__(self):
        check_atom_name(self.name)


def _check_operands(node, operands):
    operands = tuple(operands)
    if len(operands) < 2:
        raise SpecificationError(
            f"{type(node).__name__} needs at least 2 operands, got {len(operands)}"
        )
    for op in operands:
        _check_formula(op, f"{type(node).__name__} operand")
    object.__setattr__(node, "operands", operands)


def _check_formula(value, name: str):
    if not isinstance(value, Formula):
        raise SpecificationError(f"{name} must be a Formula, got {value!r}")


@dataclass(frozen=True, slots=True)
class And(Formula):
    """Conjunction of two or more formulas.

    Parameters
    ----------
    operands : tuple of Formula
        At least two operands.
    """

    operands: tuple[Formula, ...]

    def __post_init__(self):
        _check_operands(self, self.operands)


@dataclass(frozen=True, slots=True)
class Or(Formula):
    """Disjunction of two or more formulas.

    Parameters
    ----------
    operands : tuple of Formula
        At least two operands.
    """

    operands: tuple[Formula, ...]

    def __post_init__(self):
        _check_operands(self, self.operands)


@dataclass(frozen=True, slots=True)
class Next(Formula):
    """``X operand``: the operand holds from the next position on.

    Parameters
    ----------
    operand : Formula
    """

    operand: Formula

    def __post_init__(self):
        _check_formula(self.operand, "Next operand")


@dataclass(frozen=True, slots=True)
class Eventually(Formula):
    """``F operand``: the operand holds at some position (``true U operand``).

    Parameters
    ----------
    operand : Formula
    """

    operand: Formula

    def __post_init__(self):
        _check_formula(self.operand, "Eventually operand")


@dataclass(frozen=True, slots=True)
class Until(Formula):
    """``left U right``: ``right`` holds at some position and ``left`` at every one before.

    Parameters
    ----------
    left, right : Formula
    """

    left: Formula
    right: Formula

    def __post_init__(self):
        _check_formula(self.left, "Until left operand")
        _check_formula(self.right, "Until right operand")


TRUE = Const(True)
FALSE = Const(False)


@lru_cache(maxsize=65536)
def _atoms(f: Formula) -> frozenset[str]:
    if isinstance(f, (Atom, NotAtom)):
        return frozenset({f.name})
    if isinstance(f, (And, Or)):
        return frozenset().union(*(_atoms(op) for op in f.operands))
    if isinstance(f, (Next, Eventually)):
        return _atoms(f.operand)
    if isinstance(f, Until):
        return _atoms(f.left) | _atoms(f.right)
    return frozenset()


# Binding strength for printing: | loosest, then &, then U, then unary and atoms.
def _prec(f: Formula) -> int:
    if isinstance(f, Or):
        return 1
    if isinstance(f, And):
        return 2
    if isinstance(f, Until):
        return 3
    return 4


def _format(f: Formula) -> str:
    if isinstance(f, Const):
        return "true" if f.value else "false"
    if isinstance(f, Atom):
        return f.name
    if isinstance(f, NotAtom):
        return "!" + f.name
    if isinstance(f, (Or, And)):
        sep = " | " if isinstance(f, Or) else " & "
        # U binds tighter than & and |, but "a & (b U c)" reads better than "a & b U c"
        mine = _prec(f)
        return sep.join(_paren(op, _prec(op) <= mine or _prec(op) == 3) for op in f.operands)
    if isinstance(f, Until):
        # right-associative: a U (b U c) prints as a U b U c
        return f"{_paren(f.left, _prec(f.left) <= 3)} U {_paren(f.right, _prec(f.right) < 3)}"
    if isinstance(f, (Next, Eventually)):
        op = "X" if isinstance(f, Next) else "F"
        if _prec(f.operand) < 4:
            return f"{op}({_format(f.operand)})"
        return f"{op} {_format(f.operand)}"
    raise TypeError(f"not an scLTL formula: {f!r}")


def _paren(f: Formula, wrap: bool) -> str:
    return f"({_format(f)})" if wrap else _format(f)


# --------------------------------------------------------------------------------------
# Tokenizer and parser
# --------------------------------------------------------------------------------------

_SYMBOLS = ("<->", "<=>", "->", "=>", "!", "&", "|", "(", ")", "[", "]", ",")
_NUMBER = re.compile(r"[0-9]+")

_NOT_CO_SAFE = {
    "G": f"'G' (globally) is not co-safe unless bounded, as in G[0,5] safe: {_ALLOWED}",
    "R": f"'R' (release) is not co-safe: {_ALLOWED}",
    "W": f"'W' (weak until) is not co-safe: {_ALLOWED}",
    "->": (
        "'->' (implication) is not allowed: it negates its left-hand side, and "
        f"negation is allowed on atoms only; write '!a | b'. {_ALLOWED}"
    ),
    "=>": (
        "'=>' (implication) is not allowed: it negates its left-hand side, and "
        f"negation is allowed on atoms only; write '!a | b'. {_ALLOWED}"
    ),
    "<->": f"'<->' (equivalence) is not co-safe: it negates subformulas. {_ALLOWED}",
    "<=>": f"'<=>' (equivalence) is not co-safe: it negates subformulas. {_ALLOWED}",
}


@dataclass(frozen=True, slots=True)
class _Token:
    kind: str  # "ident", a keyword, a symbol, or "end"
    text: str
    pos: int

    def describe(self) -> str:
        return "end of formula" if self.kind == "end" else repr(self.text)


def _tokenize(text: str) -> list[_Token]:
    tokens = []
    i, n = 0, len(text)
    while i < n:
        ch = text[i]
        if ch.isspace():
            i += 1
            continue
        m = _NUMBER.match(text, i)
        if m:
            tokens.append(_Token("number", m.group(), i))
            i = m.end()
            continue
        m = _IDENT.match(text, i)
        if m:
            word = m.group()
            tokens.append(_Token(word if word in KEYWORDS else "ident", word, i))
            i = m.end()
            continue
        for sym in _SYMBOLS:
            if text.startswith(sym, i):
                tokens.append(_Token(sym, sym, i))
                i += len(sym)
                break
        else:
            hint = " (use '!' for negation)" if ch in "~¬" else ""
            raise SpecificationError(
                f"unexpected character {ch!r}{hint}", formula=text, position=i
            )
    tokens.append(_Token("end", "", n))
    return tokens


class _Parser:
    """Recursive descent over the grammar in the module docstring."""

    def __init__(self, text: str, atoms: Sequence[str] | None):
        self.text = text
        self.atoms = None if atoms is None else tuple(atoms)
        self.tokens = _tokenize(text)
        self.i = 0

    def peek(self) -> _Token:
        return self.tokens[self.i]

    def advance(self) -> _Token:
        tok = self.tokens[self.i]
        if tok.kind != "end":
            self.i += 1
        return tok

    def fail(self, message: str, pos: int):
        raise SpecificationError(message, formula=self.text, position=pos)

    def parse(self) -> Formula:
        if self.peek().kind == "end":
            self.fail("empty formula", 0)
        f = self.disjunction()
        tok = self.peek()
        if tok.kind != "end":
            self.check_supported(tok)
            if tok.kind == ")":
                self.fail("unmatched ')'", tok.pos)
            self.fail(
                f"unexpected {tok.describe()} after a complete formula; "
                "expected '&', '|', 'U' or the end of the formula",
                tok.pos,
            )
        return f

    def check_supported(self, tok: _Token):
        if tok.kind in _NOT_CO_SAFE:
            self.fail(_NOT_CO_SAFE[tok.kind], tok.pos)

    def disjunction(self) -> Formula:
        ops = [self.conjunction()]
        while self.peek().kind == "|":
            self.advance()
            ops.append(self.conjunction())
        return ops[0] if len(ops) == 1 else Or(tuple(ops))

    def conjunction(self) -> Formula:
        ops = [self.until()]
        while self.peek().kind == "&":
            self.advance()
            ops.append(self.until())
        return ops[0] if len(ops) == 1 else And(tuple(ops))

    def until(self) -> Formula:
        left = self.unary()
        if self.peek().kind == "U":
            self.advance()
            if self.peek().kind == "[":
                a, b = self.interval()
                return _bounded_until(left, self.until(), a, b)
            return Until(left, self.until())
        return left

    def interval(self) -> tuple[int, int]:
        """``[a,b]`` after a bounded operator: non-negative integers with a <= b <= MAX_BOUND."""
        start = self.advance()
        parts = []
        for expected in ("number", ",", "number", "]"):
            tok = self.advance()
            if tok.kind != expected:
                self.fail(f"bounded operator: expected {'a number' if expected == 'number' else repr(expected)} "
                          f"in the interval [a,b], found {tok.describe()}", tok.pos)
            if expected == "number":
                parts.append(int(tok.text))
        a, b = parts
        if a > b:
            self.fail(f"bounded operator: the interval [{a},{b}] is empty (need a <= b)", start.pos)
        if b > MAX_BOUND:
            self.fail(f"bounded operator: bound {b} exceeds {MAX_BOUND} steps", start.pos)
        return a, b

    def unary(self) -> Formula:
        tok = self.peek()
        if tok.kind == "!":
            self.advance()
            operand = self.unary()
            if isinstance(operand, Atom):
                return NotAtom(operand.name)
            if isinstance(operand, Const):
                return Const(not operand.value)
            self.fail(
                f"negation is allowed on atoms only, not on '{operand}': "
                "push it inward by hand (scLTL has no dual of X/U/F without G/R)",
                tok.pos,
            )
        if tok.kind == "X":
            self.advance()
            return Next(self.unary())
        if tok.kind == "F":
            self.advance()
            if self.peek().kind == "[":
                a, b = self.interval()
                return _bounded_eventually(self.unary(), a, b)
            return Eventually(self.unary())
        if tok.kind == "G":
            self.advance()
            if self.peek().kind != "[":
                self.fail(_NOT_CO_SAFE["G"], tok.pos)
            a, b = self.interval()
            return _bounded_always(self.unary(), a, b)
        return self.primary()

    def primary(self) -> Formula:
        prev = self.tokens[self.i - 1] if self.i > 0 else None
        tok = self.advance()
        if tok.kind == "ident":
            return Atom(self.check_known(tok))
        if tok.kind in ("true", "false"):
            return Const(tok.kind == "true")
        if tok.kind == "(":
            if self.peek().kind == ")":
                self.fail("empty parentheses", tok.pos)
            f = self.disjunction()
            close = self.peek()
            if close.kind == ")":
                self.advance()
                return f
            self.check_supported(close)
            if close.kind == "end":
                self.fail("unclosed '(': missing ')'", tok.pos)
            self.fail(
                f"unexpected {close.describe()}; expected ')' to close the '(' "
                f"at position {tok.pos}",
                close.pos,
            )
        self.check_supported(tok)
        after = f" after {prev.describe()}" if prev is not None else ""
        if tok.kind == "U":
            self.fail(f"expected an operand{after}, found 'U' (until is binary: 'a U b')", tok.pos)
        self.fail(f"expected an operand{after}, found {tok.describe()}", tok.pos)

    def check_known(self, tok: _Token) -> str:
        name = tok.text
        if self.atoms is None or name in self.atoms:
            return name
        known = ", ".join(self.atoms) if self.atoms else "(none)"
        hint = ""
        if name[0] in "XF" and name[1:] in self.atoms:
            hint = f"; did you mean '{name[0]} {name[1:]}'? put a space after the operator"
        self.fail(f"unknown atom {name!r}; known atoms: {known}{hint}", tok.pos)


def _next(f: Formula, k: int) -> Formula:
    for _ in range(k):
        f = Next(f)
    return f


def _chain(cls, f: Formula, length: int) -> Formula:
    """``f ∘ X(f ∘ X(... f))`` with ``length`` copies of f, ∘ being & or |."""
    out = f
    for _ in range(length - 1):
        out = cls((f, Next(out)))
    return out


def _bounded_eventually(f: Formula, a: int, b: int) -> Formula:
    """``F[a,b] f = X^a (f | X(f | ... ))``, b − a + 1 copies of f."""
    return _next(_chain(Or, f, b - a + 1), a)


def _bounded_always(f: Formula, a: int, b: int) -> Formula:
    """``G[a,b] f = X^a (f & X(f & ... ))``: a finite conjunction, so co-safe."""
    return _next(_chain(And, f, b - a + 1), a)


def _bounded_until(left: Formula, right: Formula, a: int, b: int) -> Formula:
    """``left U[a,b] right``: right at some step k in [a, b], left at every step before k."""
    out = right  # k = b: right now (after the steps before)
    for k in range(b - 1, -1, -1):
        later = Next(out)
        out = Or((right, And((left, later)))) if k >= a else And((left, later))
    return out


def parse(formula: str, atoms: Sequence[str] | None = None) -> Formula:
    """Parse an scLTL formula.

    Parameters
    ----------
    formula : str
        The formula, in the grammar of the module docstring.
    atoms : sequence of str, optional
        The atomic propositions the formula may use. When given, any other
        identifier is an error.

    Returns
    -------
    Formula
        The syntax tree. Chains ``a & b & c`` give one n-ary node; ``U`` is
        right-associative; ``!true`` and ``!false`` give constants.

    Raises
    ------
    SpecificationError
        On a syntax error, an operator outside scLTL (unbounded ``G``, ``R``, ``W``,
        ``->``, ``<->``), a negation of a non-atom, an empty or too long interval, or an
        unknown atom. ``position`` is the 0-based offset of the offending token.

    Notes
    -----
    docs/method.md §3: only co-safe formulas are accepted, and errors say why and where.

    Examples
    --------
    >>> str(parse("F(p1 & (!p2 U p3))"))
    'F(p1 & (!p2 U p3))'
    >>> parse("a | b & c") == Or((Atom("a"), And((Atom("b"), Atom("c")))))
    True
    >>> str(parse("F[1,2] p"))
    'X(p | X p)'
    """
    if not isinstance(formula, str):
        raise SpecificationError(f"formula must be a string, got {type(formula).__name__}")
    if atoms is not None:
        if isinstance(atoms, str):
            raise SpecificationError("atoms must be a sequence of names, not a single string")
        for a in atoms:
            check_atom_name(a)
    try:
        return _Parser(formula, atoms).parse()
    except RecursionError:
        raise SpecificationError(
            "formula is nested too deeply to parse", formula=formula
        ) from None
