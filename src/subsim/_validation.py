"""Argument checks shared by the constructors (one helper per kind of check)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import ModelError


def as_float_array(
    value, name: str, *, shape: Sequence[int | None] | None = None, ndim: int | None = None
) -> np.ndarray:
    """Convert ``value`` to a finite float array and check its shape.

    ``shape`` may contain ``None`` for free dimensions. The error names ``name``.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{name} must be numeric, got {value!r}", argument=name) from exc
    if ndim is not None and arr.ndim != ndim:
        raise ModelError(
            f"{name} must have {ndim} dimension(s), but found shape {arr.shape}", argument=name
        )
    if shape is not None:
        ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
        if not ok:
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            raise ModelError(
                f"Incompatible dimensions of {name}; expected {want} but found {arr.shape}",
                argument=name,
            )
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name} must be finite, but contains NaN or inf", argument=name)
    arr.setflags(write=False)
    return arr


def check_positive_int(value, name: str, *, minimum: int = 1) -> int:
    """Return ``value`` as an int, or raise if it is not an integer ``>= minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ModelError(f"{name} must be an integer, got {value!r}", argument=name)
    if value < minimum:
        raise ModelError(f"{name} must be >= {minimum}, got {value}", argument=name)
    return int(value)


def check_probability(value, name: str, *, open_low: bool = False, open_high: bool = False) -> float:
    """Return ``value`` as a float in [0, 1] (or the open variants)."""
    v = float(value)
    low_ok = v > 0 if open_low else v >= 0
    high_ok = v < 1 if open_high else v <= 1
    if not (np.isfinite(v) and low_ok and high_ok):
        lo = "(" if open_low else "["
        hi = ")" if open_high else "]"
        raise ModelError(f"{name} must lie in {lo}0, 1{hi}, got {value!r}", argument=name)
    return v


def check_positive(value, name: str) -> float:
    """Return ``value`` as a float > 0."""
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ModelError(f"{name} must be a positive finite number, got {value!r}", argument=name)
    return v


def as_rng(rng) -> np.random.Generator:
    """``rng`` as a numpy Generator: one itself, or one seeded by it (an int, a SeedSequence or None).

    Raises
    ------
    ModelError
        If ``rng`` is neither.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    try:
        return np.random.default_rng(rng)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"rng must be a numpy Generator, a seed or None, got {rng!r}", argument="rng") from exc
