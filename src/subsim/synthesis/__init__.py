"""Robust synthesis: value iteration over the abstraction × DFA product."""

from .staged import StagedArray
from .value_iteration import (
    RobustValueIteration,
    SCCReport,
    SynthesisProblem,
    SynthesisResult,
    solve,
    synthesize,
)

__all__ = ["SynthesisProblem", "RobustValueIteration", "SCCReport", "SynthesisResult", "StagedArray", "solve",
           "synthesize"]
