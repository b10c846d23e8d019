"""Outward-rounded interval arithmetic over sympy expression trees (:mod:`mpmath.iv`).

The natural interval extension of an expression over a box of its symbols: every
operation of the tree is evaluated on intervals whose endpoints are rounded outward, so
the result encloses every value the expression takes on the box. This is what makes
Jacobian enclosures and sign checks rigorous rather than sampled (docs/method.md §2); the
expressions are the ones of :class:`~subsim.models.symbolic.SymbolicDynamics`.
"""

from __future__ import annotations

import mpmath
import numpy as np
import sympy
from mpmath import iv
from mpmath.libmp import (ComplexResult, fzero, mpf_atan, mpf_cmp, mpf_neg, mpf_sign, round_ceiling, round_floor,
                          to_float)

from ..errors import ModelError

__all__ = ["SIGN_BISECTION_DEPTH", "interval_value", "float_bounds", "keeps_sign"]

#: Depth of the bisection used to show that a parameter's derivative factor keeps its
#: sign (2**depth pieces at most).
SIGN_BISECTION_DEPTH = 6


def keeps_sign(h, p, lo: float, hi: float, env: dict) -> tuple[bool, str]:
    """Show by interval bisection that ``h`` is non-zero with one sign for ``p`` in [lo, hi].

    Parameters
    ----------
    h : sympy.Expr
        The expression whose sign is checked.
    p : sympy.Symbol
        The parameter that varies over [lo, hi].
    lo, hi : float
        The range of ``p``.
    env : dict
        Intervals (or numbers) for the other free symbols of ``h``.
    """
    signs = set()
    stack = [(lo, hi, 0)]
    while stack:
        a, b, depth = stack.pop()
        try:
            val = interval_value(h, {**env, p: iv.mpf([a, b])}, {}, "h")
        except ModelError:
            return False, "is not defined everywhere"
        va, vb = val._mpi_
        if mpf_sign(va) > 0:
            signs.add(1)
        elif mpf_sign(vb) < 0:
            signs.add(-1)
        elif depth < SIGN_BISECTION_DEPTH and a < b:
            mid = 0.5 * (a + b)
            stack += [(a, mid, depth + 1), (mid, b, depth + 1)]
        else:
            return False, "may vanish or change sign"
        if len(signs) > 1:
            return False, "changes sign"
    return True, ""


def float_bounds(x) -> tuple[float, float]:
    """Interval endpoints as floats, rounded outward.

    Parameters
    ----------
    x : mpmath.iv.mpf
        An interval.
    """
    a, b = x._mpi_
    lo = to_float(a, rnd=round_floor)
    hi = to_float(b, rnd=round_ceiling)
    if np.isnan(lo):
        lo = -np.inf
    if np.isnan(hi):
        hi = np.inf
    return lo, hi


def _exact(number) -> mpmath.ctx_iv.ivmpf:
    q = sympy.Rational(number)  # exact value of an Integer, Rational or (binary) Float
    return iv.mpf(int(q.p)) / iv.mpf(int(q.q))


def _atan(x):
    """atan of an interval: increasing, so its endpoints' values rounded outward (mpmath.iv has none).

    mpmath's ``mpf_atan`` returns its argument where atan(x) lies within an ulp of x (|x| below
    about 2⁻⁴¹), whatever rounding is asked for; each end is therefore widened by a relative
    2⁻⁽ᵖʳᵉᶜ⁻⁴⁾, which covers that error (at most |x|³/3) and costs nothing elsewhere.
    """
    a, b = x._mpi_
    lo = iv.make_mpf((mpf_atan(a, iv.prec, round_floor),) * 2)
    hi = iv.make_mpf((mpf_atan(b, iv.prec, round_ceiling),) * 2)
    slack = iv.mpf(2) ** (4 - iv.prec)
    return iv.make_mpf(((lo - abs(lo) * slack)._mpi_[0], (hi + abs(hi) * slack)._mpi_[1]))


_UNARY = {
    sympy.sin: iv.sin,
    sympy.cos: iv.cos,
    sympy.tan: iv.tan,
    sympy.atan: _atan,
    sympy.exp: iv.exp,
    sympy.log: iv.log,
}


def interval_value(expr, env: dict, memo: dict, what: str):
    """Outward-rounded interval value of a sympy expression (natural interval extension).

    Parameters
    ----------
    expr : sympy.Expr
        The expression.
    env : dict
        An ``mpmath.iv`` interval (or number) for each free symbol.
    memo : dict
        Cache of the subexpressions' values, filled in place (pass ``{}``).
    what : str
        Name of the quantity, for the error message.
    """
    if expr in memo:
        return memo[expr]
    try:
        value = _interval_node(expr, env, memo, what)
    except ComplexResult as exc:
        raise ModelError(f"{what} = {expr} is not real on the whole box ({exc})",
                         argument="expressions") from exc
    memo[expr] = value
    return value


def _interval_node(expr, env, memo, what):
    if expr.is_Symbol:
        if expr not in env:
            raise ModelError(f"no value for the symbol {expr.name!r} in {what}", argument="theta")
        return env[expr]
    if expr.is_Rational or expr.is_Float:
        return _exact(expr)
    if expr is sympy.pi:
        return iv.pi
    if expr is sympy.E:
        return iv.e
    args = [interval_value(a, env, memo, what) for a in expr.args]
    if expr.is_Add:
        total = args[0]
        for a in args[1:]:
            total = total + a
        return total
    if expr.is_Mul:
        prod = args[0]
        for a in args[1:]:
            prod = prod * a
        return prod
    if expr.is_Pow:
        base, exponent = args
        e = expr.exp
        if e.is_Integer or (e.is_Float and e == int(e)):
            return base ** int(e)
        if e == sympy.Rational(1, 2):
            return iv.sqrt(base)
        if e.is_Rational and e.q == 2:
            return iv.sqrt(base) ** int(e.p)
        return iv.exp(exponent * iv.log(base))
    func = expr.func
    if func in _UNARY:
        return _UNARY[func](args[0])
    if func is sympy.sinh:
        return (iv.exp(args[0]) - iv.exp(-args[0])) / 2
    if func is sympy.cosh:
        return (iv.exp(args[0]) + iv.exp(-args[0])) / 2
    if func is sympy.tanh:
        return 1 - 2 / (iv.exp(2 * args[0]) + 1)
    if func is sympy.Abs:
        a, b = args[0]._mpi_
        if mpf_sign(a) >= 0:
            return args[0]
        if mpf_sign(b) <= 0:
            return -args[0]
        top = b if mpf_cmp(b, mpf_neg(a)) >= 0 else mpf_neg(a)
        return iv.make_mpf((fzero, top))
    if func is sympy.sign:
        a, b = args[0]._mpi_
        if mpf_sign(a) > 0:
            return iv.mpf(1)
        if mpf_sign(b) < 0:
            return iv.mpf(-1)
        raise ModelError(f"{what} = {expr} is not smooth on the box: the argument of sign "
                         f"may vanish there", argument="expressions")
    raise ModelError(f"{what} = {expr} uses {func.__name__}, which the interval evaluator "
                     f"does not support", argument="expressions")
