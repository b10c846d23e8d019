"""scLTL formulas (docs/method.md §3): parser and printer (``subsim.spec.scltl``), normal form
and progression (``subsim.spec.progression``).

The semantic checks of normalize/progress (against an exact evaluation on lasso
words) are in test_dfa.py, next to the other semantic oracles.
"""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from subsim.errors import SpecificationError
from subsim.spec import (
    FALSE,
    TRUE,
    And,
    Atom,
    Const,
    Eventually,
    Next,
    NotAtom,
    Or,
    Until,
    normalize,
    parse,
    progress,
)

a, b, c = Atom("a"), Atom("b"), Atom("c")


# --------------------------------------------------------------------------------------
# Parser: good inputs
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, expected",
    [
        ("a", a),
        ("true", TRUE),
        ("false", FALSE),
        ("!true", FALSE),
        ("!false", TRUE),
        ("!a", NotAtom("a")),
        ("!(a)", NotAtom("a")),
        ("a | b & c", Or((a, And((b, c))))),
        ("a & b | c", Or((And((a, b)), c))),
        ("a | b | c", Or((a, b, c))),
        ("(a | b) | c", Or((Or((a, b)), c))),
        ("a & b U c", And((a, Until(b, c)))),
        ("a U b U c", Until(a, Until(b, c))),
        ("(a U b) U c", Until(Until(a, b), c)),
        ("X a U b", Until(Next(a), b)),
        ("!a U b", Until(NotAtom("a"), b)),
        ("F a & b", And((Eventually(a), b))),
        ("F(a & b)", Eventually(And((a, b)))),
        ("X X !a", Next(Next(NotAtom("a")))),
        ("  F(\ta\n& X b )  ", Eventually(And((a, Next(b))))),
        ("Fa", Atom("Fa")),  # operators are whole words: Fa is an atom
        ("_x1 | x_2", Or((Atom("_x1"), Atom("x_2")))),
    ],
)
def test_parse_structure(text, expected):
    assert parse(text) == expected


def test_parse_with_atoms_accepts_subset():
    assert parse("F(p1 & (!p2 U p3))", ["p1", "p2", "p3", "p4"]) == Eventually(
        And((Atom("p1"), Until(NotAtom("p2"), Atom("p3"))))
    )


# --------------------------------------------------------------------------------------
# Parser: bad inputs (formula, atoms, message match, position)
# --------------------------------------------------------------------------------------

BAD = [
    ("G a", None, r"'G' \(globally\) is not co-safe unless bounded, as in G\[0,5\] safe: scLTL allows only !, &, "
     r"\|, X, U, F", 0),
    ("G[0,a] b", None, r"expected a number in the interval \[a,b\], found 'a'", 4),
    ("F[0,2000] a", None, r"bound 2000 exceeds 1000", 1),
    ("F G a", None, r"'G' \(globally\) is not co-safe", 2),
    ("a & (b | G c)", None, r"'G' \(globally\)", 9),
    ("a R b", None, r"'R' \(release\) is not co-safe", 2),
    ("a W b", None, r"'W' \(weak until\) is not co-safe", 2),
    ("(a R b)", None, r"'R' \(release\)", 3),
    ("R a", None, r"'R' \(release\)", 0),
    ("a -> b", None, r"'->' \(implication\) is not allowed.*negation is allowed on atoms only", 2),
    ("a => b", None, r"implication", 2),
    ("a <-> b", None, r"'<->' \(equivalence\) is not co-safe", 2),
    ("!(a & b)", None, r"negation is allowed on atoms only, not on 'a & b'", 0),
    ("!X a", None, r"negation is allowed on atoms only, not on 'X a'", 0),
    ("!F a", None, r"negation is allowed on atoms only", 0),
    ("a & !!b", None, r"negation is allowed on atoms only", 4),
    ("b | !(a U b)", None, r"negation is allowed on atoms only", 4),
    ("p9 & p1", ("p1", "p2"), r"unknown atom 'p9'; known atoms: p1, p2 \(at", 0),
    ("p1 U X p3", ("p1", "p2"), r"unknown atom 'p3'; known atoms: p1, p2", 7),
    ("a", (), r"unknown atom 'a'; known atoms: \(none\)", 0),
    ("Fp1", ("p1",), r"unknown atom 'Fp1'.*did you mean 'F p1'", 0),
    ("(a & b", None, r"unclosed '\(': missing '\)'", 0),
    ("a | ((b) & c", None, r"unclosed '\('", 4),
    ("a & b)", None, r"unmatched '\)'", 5),
    ("(a b)", None, r"unexpected 'b'; expected '\)' to close the '\(' at position 0", 3),
    ("a b", None, r"unexpected 'b' after a complete formula", 2),
    ("F a X b", None, r"unexpected 'X' after a complete formula", 4),
    ("a & ", None, r"expected an operand after '&', found end of formula", 4),
    ("a & | b", None, r"expected an operand after '&', found '\|'", 4),
    ("X", None, r"expected an operand after 'X', found end of formula", 1),
    ("U a", None, r"found 'U' \(until is binary", 0),
    ("()", None, r"empty parentheses", 0),
    ("", None, r"empty formula", 0),
    ("   ", None, r"empty formula", 0),
    ("a $ b", None, r"unexpected character '\$'", 2),
    ("~a", None, r"unexpected character '~' \(use '!' for negation\)", 0),
    ("a && b", None, r"expected an operand after '&', found '&'", 3),
]


@pytest.mark.parametrize("text, atoms, match, position", BAD)
def test_parse_rejects(text, atoms, match, position):
    with pytest.raises(SpecificationError, match=match) as info:
        parse(text, atoms)
    err = info.value
    assert err.position == position
    assert err.formula == text
    assert isinstance(err, ValueError)
    if text.strip():  # the message points at the offending character
        assert "\n  " + text + "\n  " + " " * position + "^" in str(err)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: parse(3), "formula must be a string"),
        (lambda: parse("a", "ab"), "atoms must be a sequence of names"),
        (lambda: parse("a", ["a", "1x"]), "invalid atom name '1x'"),
        (lambda: parse("a", ["a", "G"]), "invalid atom name 'G': it is a keyword"),
        (lambda: Atom("U"), "keyword"),
        (lambda: NotAtom("a b"), "invalid atom name"),
        (lambda: And((a,)), "And needs at least 2 operands, got 1"),
        (lambda: Or((a, "b")), "Or operand must be a Formula"),
        (lambda: Next("a"), "Next operand must be a Formula"),
        (lambda: Until(a, None), "Until right operand must be a Formula"),
        (lambda: Const(1), "Const value must be a bool"),
        (lambda: progress(a, "a"), "not a string"),
    ],
)
def test_constructor_invalid(call, match):
    with pytest.raises(SpecificationError, match=match):
        call()


def test_nodes_are_immutable_and_hashable():
    f = parse("a U (b & X c)")
    with pytest.raises(AttributeError):
        f.left = b
    assert {f: 1}[parse("a U (b & X c)")] == 1
    assert f.atoms() == frozenset({"a", "b", "c"})


# --------------------------------------------------------------------------------------
# Printer: str(f) parses back to f
# --------------------------------------------------------------------------------------


def formula_trees(atoms=("a", "b", "c")):
    leaves = st.one_of(
        st.sampled_from([Atom(x) for x in atoms] + [NotAtom(x) for x in atoms]),
        st.sampled_from([TRUE, FALSE]),
    )

    def extend(children):
        ops = st.lists(children, min_size=2, max_size=3).map(tuple)
        return st.one_of(
            ops.map(And),
            ops.map(Or),
            st.tuples(children, children).map(lambda lr: Until(*lr)),
            children.map(Next),
            children.map(Eventually),
        )

    return st.recursive(leaves, extend, max_leaves=10)


@settings(max_examples=300, deadline=None)
@given(formula_trees())
def test_print_parse_round_trip(f):
    assert parse(str(f)) == f


@pytest.mark.parametrize(
    "f, text",
    [
        (Eventually(And((Atom("p1"), Until(NotAtom("p2"), Atom("p3"))))), "F(p1 & (!p2 U p3))"),
        (Until(a, Until(b, c)), "a U b U c"),
        (Until(Until(a, b), c), "(a U b) U c"),
        (Or((And((a, b)), c)), "a & b | c"),
        (And((Or((a, b)), c)), "(a | b) & c"),
        (Or((a, Until(b, c))), "a | (b U c)"),
        (Next(Next(a)), "X X a"),
        (Next(Until(a, b)), "X(a U b)"),
        (Until(Next(a), Eventually(b)), "X a U F b"),
    ],
)
def test_print(f, text):
    assert str(f) == text


# --------------------------------------------------------------------------------------
# Normal form
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, expected",
    [
        ("b & a & b", "a & b"),
        ("(c & (a & b)) & true", "a & b & c"),
        ("a & false", "false"),
        ("a | true", "true"),
        ("a & !a", "false"),
        ("a | !a", "true"),
        ("X(b & a) & !c", "!c & X(a & b)"),
        ("b & (a | c)", "a & b | b & c"),
        ("a | a & b", "a"),  # absorption
        ("true U a", "F a"),
        ("false U a", "a"),
        ("a U true", "true"),
        ("a U false", "false"),
        ("a U a", "a"),
        ("F F a", "F a"),
        ("F true", "true"),
        ("X false", "false"),
        ("X(a | !a)", "true"),
        ("F(b | a) & F(a | b)", "F(a | b)"),
        ("X(a & (b | c))", "X(a & (b | c))"),  # no distribution inside X
        ("(a | !a) U b", "F b"),
    ],
)
def test_normalize(text, expected):
    assert str(normalize(parse(text))) == expected


@settings(max_examples=300, deadline=None)
@given(formula_trees())
def test_normalize_idempotent_and_printable(f):
    n = normalize(f)
    assert normalize(n) == n
    assert parse(str(n)) == n
    assert n.atoms() <= f.atoms()


@settings(max_examples=200, deadline=None)
@given(formula_trees(), st.sets(st.sampled_from(["a", "b", "c"])))
def test_progress_returns_normal_form(f, letter):
    p = progress(f, letter)
    assert normalize(p) == p
    assert progress(f, letter) == progress(normalize(f), letter)


@pytest.mark.parametrize(
    "text, letter, expected",
    [
        ("a", {"a"}, "true"),
        ("a", set(), "false"),
        ("!a", {"a"}, "false"),
        ("X(a U b)", set(), "a U b"),
        ("a U b", {"a"}, "a U b"),
        ("a U b", {"b"}, "true"),
        ("a U b", set(), "false"),
        ("F(p1 & (!p2 U p3))", {"p1"}, "F(p1 & (!p2 U p3)) | (!p2 U p3)"),
        ("F(p1 & (!p2 U p3))", {"p1", "p2"}, "F(p1 & (!p2 U p3))"),
        ("F(p1 & (!p2 U p3))", {"p1", "p3"}, "true"),
        ("a & X b | c & X d", {"a", "c"}, "b | d"),
        ("X a & X !a", set(), "false"),
    ],
)
def test_progress(text, letter, expected):
    assert str(progress(parse(text), letter)) == expected
