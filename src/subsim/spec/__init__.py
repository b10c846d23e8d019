"""Specifications: scLTL formulas and their automata (docs/method.md §3).

Syntax
    :func:`parse` and the syntax-tree nodes (:mod:`subsim.spec.scltl`).
Normal form and progression
    :func:`normalize` and :func:`progress`, the states and transitions of the
    automata (:mod:`subsim.spec.progression`).
Automata
    :class:`DFA` and :func:`to_dfa`, the minimal DFA of a formula's good prefixes
    (:mod:`subsim.spec.dfa`).
"""

from .scltl import (
    FALSE,
    KEYWORDS,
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
    parse,
)
from .progression import normalize, progress
from .dfa import DFA, MAX_ATOMS, MAX_STATES, to_dfa

__all__ = [
    # syntax
    "parse",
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
    # normal form and progression
    "normalize",
    "progress",
    # automata
    "DFA",
    "to_dfa",
    "MAX_ATOMS",
    "MAX_STATES",
]
