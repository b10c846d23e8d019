r"""Dynamics given symbolically: ``f(x, u; θ)`` as sympy expressions (docs/method.md §2).

The symbolic form is what lets subsim derive the bounds the couplings need by itself:
exact Jacobians (by differentiation), rigorous interval enclosures of them over boxes
(by outward-rounded interval arithmetic, :mod:`mpmath.iv`, over the expression tree),
and the structure conditions of docs/method.md §5.1 (how the parameters and the parameter
offset enter), decided symbolically rather than by sampling.
"""

from __future__ import annotations

import keyword
from collections.abc import Callable, Mapping, Sequence
from tokenize import TokenError

import numpy as np
import sympy
from mpmath import iv
from sympy.core.function import AppliedUndef
from sympy.printing.str import StrPrinter

from .._validation import as_float_array
from ..errors import DynamicsError, ModelError
from .intervals import float_bounds, interval_value, keeps_sign

__all__ = ["SymbolicDynamics"]

_STRUCTURES = ("state-independent", "affine-in-state", "general")
#: Names sympy reads as constants; declaring them would make printed expressions ambiguous.
_RESERVED = frozenset({"I", "E", "pi", "oo", "zoo", "nan"})


class SymbolicDynamics:
    r"""Dynamics ``f(x, u; θ)`` given as sympy expressions or strings.

    Vectorised numpy evaluation, exact Jacobians, and rigorous interval enclosures.

    .. math:: x^+ = f(x, u; \theta) + w

    Parameters
    ----------
    expressions : sequence of str or sympy expressions, length n
        One expression per state component. Strings are parsed with
        :func:`sympy.sympify` knowing only the declared names (and sympy's functions and
        constants such as ``sin``, ``exp``, ``pi``); ``^`` means power.
    states : sequence of str, length n
        State names, e.g. ``("x1", "x2")``.
    inputs : sequence of str, length m
        Input names (may be empty).
    parameters : sequence of str, optional
        Names of the uncertain parameters θ.

    Attributes
    ----------
    n, m : int
        Numbers of states and inputs.
    state_names, input_names, parameter_names : tuple of str
    expressions : sympy.ImmutableMatrix of shape (n, 1)
        The expressions, over real symbols with the declared names.

    Raises
    ------
    ModelError
        If a name is not a valid identifier or is declared twice, an expression cannot
        be parsed or uses an undeclared symbol or function (the error names it), the
        number of expressions is not the number of states, or an expression is complex.

    Notes
    -----
    Interval enclosures (:meth:`jacobian_enclosure`) are computed by evaluating each
    expression tree in :mod:`mpmath.iv` interval arithmetic, which rounds outward, and
    converting the endpoints to floats with directed rounding; numeric constants enter
    as their exact values. Supported there: ``+``, ``*``, powers, ``sin``, ``cos``,
    ``tan``, ``exp``, ``log``, ``sqrt``, ``sinh``, ``cosh``, ``tanh``, ``Abs``, and
    ``sign`` where its argument keeps its sign on the box; anything else raises
    :class:`~subsim.errors.ModelError` rather than guess. See docs/method.md §2: a bound that
    only sampling produced is never used.

    Examples
    --------
    >>> f = SymbolicDynamics(["0.9*x1 + 0.6*sin(0.1*x2) + 1.7*theta*u1", "0.9*x2 + 1.7*u2"],
    ...                      states=["x1", "x2"], inputs=["u1", "u2"], parameters=["theta"])
    >>> f([[1.0, 0.0]], [[1.0, 0.0]], {"theta": 1.0}).round(6).tolist()
    [[2.6, 0.0]]
    >>> f.offset_structure()
    'state-independent'
    """

    def __init__(
        self,
        expressions,
        states: Sequence[str],
        inputs: Sequence[str],
        parameters: Sequence[str] = (),
    ):
        groups = {"states": states, "inputs": inputs, "parameters": parameters}
        names = {key: _names(value, key) for key, value in groups.items()}
        seen: dict[str, str] = {}
        for key, group in names.items():
            for name in group:
                if name in seen:
                    raise ModelError(
                        f"the name {name!r} is declared twice (in {seen[name]} and {key})",
                        argument=key,
                    )
                seen[name] = key
        self.state_names = names["states"]
        self.input_names = names["inputs"]
        self.parameter_names = names["parameters"]
        if not self.state_names:
            raise ModelError("at least one state is needed", argument="states")
        self._x = tuple(sympy.Symbol(s, real=True) for s in self.state_names)
        self._u = tuple(sympy.Symbol(s, real=True) for s in self.input_names)
        self._p = tuple(sympy.Symbol(s, real=True) for s in self.parameter_names)
        self._symbols = {s.name: s for s in self._x + self._u + self._p}

        single = isinstance(expressions, (str, sympy.Basic))
        if single and not isinstance(expressions, sympy.MatrixBase):
            raise ModelError("expressions must be a sequence with one expression per state",
                             argument="expressions")
        try:
            items = list(expressions)
        except TypeError as exc:
            raise ModelError("expressions must be a sequence with one expression per state",
                             argument="expressions") from exc
        if len(items) != self.n:
            raise ModelError(
                f"expected {self.n} expressions (one per state {self.state_names}), "
                f"got {len(items)}",
                argument="expressions",
            )
        exprs = [self._parse(item, i) for i, item in enumerate(items)]
        self.expressions = sympy.ImmutableMatrix(exprs)

        X = sympy.Matrix(self._x)
        self._jac = sympy.ImmutableMatrix(self.expressions.jacobian(X))
        self._ijac = sympy.ImmutableMatrix(
            self.expressions.jacobian(sympy.Matrix(self._u)) if self._u else sympy.zeros(self.n, 0)
        )
        self._compile()

    def _compile(self) -> None:
        args = self._x + self._u + self._p
        self._f_num = sympy.lambdify(args, list(self.expressions), modules="numpy")
        self._jac_num = sympy.lambdify(args, list(self._jac), modules="numpy")
        self._ijac_num = (sympy.lambdify(args, list(self._ijac), modules="numpy")
                          if self._u else None)

    # The generated functions are rebuilt from the expressions where the object is loaded: plain
    # pickle cannot send them, and cloudpickle searched every loaded module for each (0.4 s for
    # the 8-car platoon before its first Dask task, docs/benchmarks.md "Dask").
    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("_f_num", "_jac_num", "_ijac_num")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._compile()

    # ------------------------------------------------------------------ construction

    def _parse(self, item, i: int) -> sympy.Expr:
        where = f"expression {i} (for {self.state_names[i]!r})"
        if isinstance(item, str):
            try:
                expr = sympy.sympify(item, locals=dict(self._symbols))
            except (sympy.SympifyError, SyntaxError, TypeError, ValueError, TokenError) as exc:
                raise ModelError(f"cannot parse {where}: {item!r} ({exc})",
                                 argument="expressions") from exc
        else:
            try:
                expr = sympy.sympify(item)
            except sympy.SympifyError as exc:
                raise ModelError(f"{where} is neither a string nor a sympy expression: {item!r}",
                                 argument="expressions") from exc
        if not isinstance(expr, sympy.Expr) or expr.is_Relational:
            raise ModelError(f"{where} must be a scalar expression, got {item!r}",
                             argument="expressions")
        unknown = sorted(s.name for s in expr.free_symbols if s.name not in self._symbols)
        if unknown:
            raise ModelError(
                f"{where} uses the unknown symbol {unknown[0]!r} (declared: "
                f"{', '.join(self._symbols) or 'none'})",
                argument="expressions",
            )
        expr = expr.xreplace({s: self._symbols[s.name] for s in expr.free_symbols})
        undefined = sorted(str(type(f)) for f in expr.atoms(AppliedUndef))
        if undefined:
            raise ModelError(f"{where} uses the unknown function {undefined[0]!r}",
                             argument="expressions")
        if expr.has(sympy.I, sympy.nan, sympy.zoo, sympy.oo, -sympy.oo):
            raise ModelError(f"{where} is not a finite real expression: {expr}",
                             argument="expressions")
        return expr

    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def m(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    # ------------------------------------------------------------------ numpy evaluation

    def _theta(self, theta, name: str = "theta") -> tuple[float, ...]:
        """Parameter values in declaration order, checked."""
        if theta is None:
            theta = {}
        if not isinstance(theta, Mapping):
            raise ModelError(f"{name} must be a mapping from parameter names to values",
                             argument=name)
        extra = sorted(set(theta) - set(self.parameter_names))
        if extra:
            raise ModelError(f"{name} names the unknown parameter {extra[0]!r} "
                             f"(declared: {self.parameter_names})", argument=name)
        missing = [p for p in self.parameter_names if p not in theta]
        if missing:
            raise ModelError(f"{name} lacks a value for the parameter {missing[0]!r}",
                             argument=name)
        values = []
        for p in self.parameter_names:
            try:
                v = float(theta[p])
            except (TypeError, ValueError) as exc:
                raise ModelError(f"{name}[{p!r}] must be a number, got {theta[p]!r}",
                                 argument=name) from exc
            if not np.isfinite(v):
                raise ModelError(f"{name}[{p!r}] must be finite, got {v}", argument=name)
            values.append(v)
        return tuple(values)

    def _points(self, x, u):
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.ndim != 2 or x.shape[1] != self.n:
            raise ModelError(f"Incompatible dimensions of x; expected (N, {self.n}) but found "
                             f"{np.shape(x)}", argument="x")
        N = x.shape[0]
        if u is None and self.m == 0:
            u = np.zeros((N, 0))
        u = np.asarray(u, dtype=float)
        if single and u.ndim == 1:
            u = u[None]
        if u.ndim != 2 or u.shape != (N, self.m):
            raise ModelError(f"Incompatible dimensions of u; expected ({N}, {self.m}) but found "
                             f"{u.shape}", argument="u")
        return x, u, single

    def _evaluate(self, fun, x, u, theta_values, shape, what: str) -> np.ndarray:
        N = x.shape[0]
        with np.errstate(all="ignore"):
            parts = fun(*x.T, *u.T, *theta_values)
            columns = [np.broadcast_to(np.asarray(c, dtype=float), (N,)) for c in parts]
            out = np.stack(columns, axis=1)
        out = out.reshape((N,) + shape)
        bad = ~np.all(np.isfinite(out.reshape(N, -1)), axis=1)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise DynamicsError(f"{what} is NaN or inf at x = {x[i].tolist()}, u = {u[i].tolist()}",
                                argument="x")
        return out

    def __call__(self, x, u, theta: Mapping[str, float] | None = None) -> np.ndarray:
        """Evaluate ``f(x, u; θ)`` row by row.

        Parameters
        ----------
        x : array_like of shape (N, n) or (n,)
        u : array_like of shape (N, m) or (m,); may be None when m = 0
        theta : mapping of str to float, optional
            A value for every declared parameter.

        Returns
        -------
        ndarray of shape (N, n) (or (n,) for a single point)

        Raises
        ------
        DynamicsError
            If some value is NaN or inf (e.g. ``log`` of a negative number).
        """
        x, u, single = self._points(x, u)
        out = self._evaluate(self._f_num, x, u, self._theta(theta), (self.n,), "f(x, u)")
        return out[0] if single else out

    def parameter_values(self, theta: Mapping[str, float] | None = None) -> dict[str, float]:
        """``theta`` checked against the declared parameters (every one given, finite).

        Parameters
        ----------
        theta : mapping of str to float, optional
            Parameter values.
        """
        return dict(zip(self.parameter_names, self._theta(theta)))

    def bind(self, theta: Mapping[str, float] | None = None) -> Callable[..., np.ndarray]:
        """The plain vectorised callable ``f(x, u)`` at fixed θ (for :class:`~subsim.System`).

        Parameters
        ----------
        theta : mapping of str to float, optional
            Parameter values (every declared parameter).
        """
        values = self._theta(theta)
        bound = dict(zip(self.parameter_names, values))

        def f(x, u):
            return self(x, u, bound)

        f.__doc__ = f"f(x, u) of {self!r} at theta = {bound}"
        return f

    def jacobian(self, x, u, theta: Mapping[str, float] | None = None) -> np.ndarray:
        """State Jacobian ``∂f/∂x``, shape (N, n, n) (exact derivative, evaluated in numpy).

        Parameters
        ----------
        x : array_like of shape (N, n)
            States.
        u : array_like of shape (N, m)
            Inputs.
        theta : mapping of str to float, optional
            Parameter values (every declared parameter).
        """
        x, u, single = self._points(x, u)
        out = self._evaluate(self._jac_num, x, u, self._theta(theta), (self.n, self.n), "df/dx")
        return out[0] if single else out

    def input_jacobian(self, x, u, theta: Mapping[str, float] | None = None) -> np.ndarray:
        """Input Jacobian ``∂f/∂u``, shape (N, n, m).

        Parameters
        ----------
        x : array_like of shape (N, n)
            States.
        u : array_like of shape (N, m)
            Inputs.
        theta : mapping of str to float, optional
            Parameter values (every declared parameter).
        """
        x, u, single = self._points(x, u)
        if self.m == 0:
            out = np.zeros((x.shape[0], self.n, 0))
        else:
            out = self._evaluate(self._ijac_num, x, u, self._theta(theta), (self.n, self.m),
                                 "df/du")
        return out[0] if single else out

    # ------------------------------------------------------------------ interval enclosures

    def _box_env(self, x_lower, x_upper, u_lower, u_upper, theta) -> dict:
        xl = as_float_array(x_lower, "x_lower", shape=(self.n,))
        xu = as_float_array(x_upper, "x_upper", shape=(self.n,))
        ul = as_float_array(np.zeros(0) if u_lower is None else u_lower, "u_lower", shape=(self.m,))
        uu = as_float_array(np.zeros(0) if u_upper is None else u_upper, "u_upper", shape=(self.m,))
        for lo, hi, name in ((xl, xu, "x_lower"), (ul, uu, "u_lower")):
            if np.any(lo > hi):
                d = int(np.argmax(lo > hi))
                raise ModelError(f"{name} exceeds the upper bound on axis {d}: {lo[d]} > {hi[d]}",
                                 argument=name)
        env = {s: iv.mpf([float(a), float(b)]) for s, a, b in zip(self._x, xl, xu)}
        env.update({s: iv.mpf([float(a), float(b)]) for s, a, b in zip(self._u, ul, uu)})
        env.update({s: iv.mpf(v) for s, v in zip(self._p, self._theta(theta))})
        return env

    def _enclose_matrix(self, M: sympy.MatrixBase, env: dict, what: str):
        lo = np.empty(M.shape)
        hi = np.empty(M.shape)
        memo: dict = {}
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                value = interval_value(M[i, j], env, memo, f"{what}[{i}, {j}]")
                lo[i, j], hi[i, j] = float_bounds(value)
        return lo, hi

    def jacobian_enclosure(self, x_lower, x_upper, u_lower, u_upper, theta=None):
        r"""Rigorous elementwise bounds of ``∂f/∂x`` over a box of states and inputs.

        Parameters
        ----------
        x_lower, x_upper : array_like of shape (n,)
            State box.
        u_lower, u_upper : array_like of shape (m,)
            Input box (None when m = 0).
        theta : mapping of str to float, optional
            Parameter values.

        Returns
        -------
        (lower, upper) : tuple of ndarray of shape (n, n)
            ``lower ≤ ∂f_i/∂x_j(x, u; θ) ≤ upper`` for every (x, u) in the box, with
            ``lower`` rounded down and ``upper`` up. An entry that cannot be bounded
            (e.g. a pole inside the box) is ``[-inf, inf]``.

        Raises
        ------
        ModelError
            If an entry uses a function the interval evaluator does not support, or is
            undefined on part of the box (``log``/``sqrt`` of a negative interval).

        Notes
        -----
        Natural interval extension of each Jacobian entry in :mod:`mpmath.iv` (outward
        rounding at 53 bits), endpoints converted to floats with directed rounding. The
        enclosure is exact for entries in which each variable occurs once, and first-order
        tight in the box width otherwise.
        """
        env = self._box_env(x_lower, x_upper, u_lower, u_upper, theta)
        return self._enclose_matrix(self._jac, env, "df/dx")

    def input_jacobian_enclosure(self, x_lower, x_upper, u_lower, u_upper, theta=None):
        """Rigorous elementwise bounds of ``∂f/∂u`` over a box (as :meth:`jacobian_enclosure`).

        Parameters
        ----------
        x_lower, x_upper : array_like of shape (n,)
            The state box.
        u_lower, u_upper : array_like of shape (m,)
            The input box.
        theta : mapping of str to float, optional
            Parameter values (every declared parameter).
        """
        env = self._box_env(x_lower, x_upper, u_lower, u_upper, theta)
        return self._enclose_matrix(self._ijac, env, "df/du")

    def enclosure(self, x_lower, x_upper, u_lower, u_upper, theta=None):
        """Rigorous bounds of ``f`` itself over a box; returns ``(lower, upper)`` of shape (n,).

        Parameters
        ----------
        x_lower, x_upper : array_like of shape (n,)
            The state box.
        u_lower, u_upper : array_like of shape (m,)
            The input box.
        theta : mapping of str to float, optional
            Parameter values (every declared parameter).
        """
        env = self._box_env(x_lower, x_upper, u_lower, u_upper, theta)
        lo, hi = self._enclose_matrix(self.expressions, env, "f")
        return lo[:, 0], hi[:, 0]

    # ------------------------------------------------------------------ structure (docs/method.md §5.1)

    def input_gain(self, theta=None) -> np.ndarray | None:
        """The constant input matrix B if ``f = g(x; θ) + B u`` exactly, else None.

        Decided symbolically: ``∂f/∂u`` (with θ substituted) must be free of x and u.

        Parameters
        ----------
        theta : mapping of str to float, optional
            Parameter values (every declared parameter).
        """
        return self._constant(self._ijac, theta)

    def free_of_state_in_jacobian(self, theta=None) -> bool:
        """Whether ``∂f/∂x`` (with θ substituted) is free of x: ``f = A(u) x + g(u)``.

        Then ``f(x, u) − f(x̂, u) = A(u) (x − x̂)`` exactly for every input, however the
        input enters (bilinear ``u·x`` terms, ``cos u``, ...).

        Parameters
        ----------
        theta : mapping of str to float, optional
            Parameter values (every declared parameter).
        """
        M = self._jac.xreplace(dict(zip(self._p, (sympy.Float(v) for v in self._theta(theta)))))
        states = set(self._x)
        # simplify only the entries that look state-dependent (x - x cancels, sin² + cos² ...)
        return all(not (sympy.simplify(e).free_symbols & states) for e in M if e.free_symbols & states)

    def _constant(self, M: sympy.MatrixBase, theta) -> np.ndarray | None:
        """``M`` at θ as a float array if no entry depends on x or u, else None."""
        M = M.xreplace(dict(zip(self._p, (sympy.Float(v) for v in self._theta(theta)))))
        variables = set(self._x + self._u)
        out = np.zeros(M.shape)
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                entry = M[i, j]
                if entry.free_symbols & variables:
                    entry = sympy.simplify(entry)
                    if entry.free_symbols & variables:
                        return None
                out[i, j] = float(entry)
        return out

    def affine_form(self, theta=None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(A, B, c)`` with ``f(x, u; θ) = A x + B u + c`` exactly, or None if f is not affine.

        Decided symbolically at the given θ: every entry of ``∂f/∂(x, u)`` must be
        free of x and u.

        Parameters
        ----------
        theta : mapping of str to float, optional
            Parameter values (every declared parameter).
        """
        A, B = self._constant(self._jac, theta), self._constant(self._ijac, theta)
        if A is None or B is None:
            return None
        sub = dict(zip(self._p, (sympy.Float(v) for v in self._theta(theta))))
        zero = {v: 0 for v in self._x + self._u}
        c = np.array([float(e.xreplace(sub).xreplace(zero)) for e in self.expressions])
        return A, B, c

    def offset_structure(self) -> str:
        r"""How the parameter offset ``γ(x, u) = f(x, u; θ) − f(x, u; θ̂)`` depends on x.

        Decided symbolically for symbolic θ and θ̂ (so for every pair of values):

        - ``"state-independent"`` if ``∂γ/∂x ≡ 0``, i.e. ``∂f/∂x`` is free of θ;
        - ``"affine-in-state"`` if every ``∂²γ/∂x_j∂x_k ≡ 0``, i.e. ``∂²f/∂x²`` is free
          of θ;
        - ``"general"`` otherwise (also when sympy cannot prove a derivative zero, which
          errs on the safe side).

        Returns
        -------
        str
            One of ``"state-independent"``, ``"affine-in-state"``, ``"general"``.

        Notes
        -----
        δ1 of docs/method.md §5.1 is evaluated at the nominal model's state, which is only
        ε2-close to the grid point; a state-independent γ makes that sup trivial.
        """
        if self._free_of_parameters(list(self._jac)):
            return _STRUCTURES[0]
        second = [sympy.diff(entry, xk) for entry in self._jac for xk in self._x]
        if self._free_of_parameters(second):
            return _STRUCTURES[1]
        return _STRUCTURES[2]

    def nonlinear_parameters(self) -> list[tuple[str, str]]:
        r"""Pairs of parameters whose second derivative ``∂²f/∂θ_i∂θ_j`` sympy cannot prove zero.

        Empty exactly when ``f(x, u; θ) = f(x, u; 0) + Σ_j θ_j g_j(x, u)`` for every x and
        u, which least squares needs (docs/method.md §9). The mixed pairs (i ≠ j) catch products
        θ_iθ_j, which a check along one parameter axis at a time cannot see.

        Returns
        -------
        list of (str, str)
            ``(θ_i, θ_j)`` with i ≤ j, in declaration order; (θ, θ) for a parameter that
            enters non-linearly on its own.
        """
        out = []
        for i, pi in enumerate(self._p):
            for pj in self._p[i:]:
                if not all(_is_zero(sympy.diff(e, pi, pj)) for e in self.expressions if e.has(pi) and e.has(pj)):
                    out.append((pi.name, pj.name))
        return out

    def state_nonlinear_parameters(self) -> list[tuple[int, str]]:
        r"""``(row, θ)`` where a parameter multiplies a term that is not affine in the state.

        The rows and parameters for which sympy cannot prove every ``∂³f_i/∂θ∂x_j∂x_k``
        zero: there the parameter offset ``γ = f(θ) − f(θ̂)`` is not affine in x
        (:meth:`offset_structure` is ``"general"``), which no coupling of subsim bounds.

        Returns
        -------
        list of (int, str)
            The expression's index and the parameter's name, in declaration order.
        """
        out = []
        for i, e in enumerate(self.expressions):
            second = [sympy.diff(e, xj, xk) for j, xj in enumerate(self._x) for xk in self._x[j:]]
            out += [(i, p.name) for p in self._p
                    if not all(_is_zero(sympy.diff(d, p)) for d in second if d.has(p))]
        return out

    def _free_of_parameters(self, exprs) -> bool:
        return all(_is_zero(sympy.diff(e, p)) for e in exprs for p in self._p if e.has(p))

    def monotone_affine_parameters(self, lower: Mapping[str, float],
                                   upper: Mapping[str, float]) -> tuple[bool, str]:
        r"""Is f affine in coordinate-wise monotone functions of the parameters on a box?

        True iff, on ``Θ = [lower, upper]``,

        .. math:: f(x, u; \theta) = a(x, u) + \sum_j c_j(x, u)\, g_j(\theta_j)

        with each ``g_j`` monotone on ``[lower_j, upper_j]``. Checked as: all mixed partials
        ``∂²f/∂θ_i∂θ_j ≡ 0`` (i ≠ j); ``∂f/∂θ_j = c_j(x, u) h_j(θ_j)`` with one
        ``h_j`` for all components (the ratio ``∂f_d/∂θ_j(θ_j) / ∂f_d/∂θ_j(t)`` is free
        of x and u and the same for every component d with a non-zero derivative); and
        ``h_j = g_j'``
        keeps its sign on the interval (constant, or an interval enclosure on each of at
        most 2**:data:`~subsim.models.intervals.SIGN_BISECTION_DEPTH` sub-intervals excludes 0, with one sign).

        Parameters
        ----------
        lower, upper : mapping of str to float
            The parameter box (every declared parameter, lower ≤ upper).

        Returns
        -------
        (ok, reason) : tuple of bool and str
            ``reason`` names the parameter that breaks the condition, e.g.
            ``"parameter 'a' enters non-monotonically: ..."``.

        Notes
        -----
        This is the condition of docs/method.md §5.1 under which the Mahalanobis distance
        ``r_k`` is convex in the transformed parameters ``g_j(θ_j)`` (γ is affine in them
        and the image of the box is a box), so its maximum over Θ is at a vertex. The
        checks are symbolic and interval-based, never sampled; a derivative that sympy
        cannot prove zero counts as non-zero, so a False can be conservative.
        """
        lo = self._theta(lower, "lower")
        hi = self._theta(upper, "upper")
        for name, a, b in zip(self.parameter_names, lo, hi):
            if a > b:
                raise ModelError(f"lower[{name!r}] = {a} exceeds upper[{name!r}] = {b}",
                                 argument="lower")
        f = list(self.expressions)
        for i, pi in enumerate(self._p):
            for pj in self._p[i + 1:]:
                for d, fd in enumerate(f):
                    if fd.has(pi) and fd.has(pj) and not _is_zero(sympy.diff(fd, pi, pj)):
                        return False, (f"parameters {pi.name!r} and {pj.name!r} interact in "
                                       f"f[{d}]: d2f/d{pi.name}d{pj.name} is not identically zero")
        variables = set(self._x + self._u)
        for j, pj in enumerate(self._p):
            t = sympy.Dummy("t", real=True)
            ratio = None
            for d, fd in enumerate(f):
                deriv = sympy.diff(fd, pj)
                if _is_zero(deriv):
                    continue
                r = _simplified(deriv / deriv.xreplace({pj: t}))
                if r.free_symbols & variables:
                    return False, (f"parameter {pj.name!r} does not enter affinely through one "
                                   f"function of itself: d f[{d}]/d{pj.name} = {deriv} does not "
                                   f"factor as c(x, u) h({pj.name})")
                if ratio is None:
                    ratio = r
                elif not _is_zero(r - ratio):
                    return False, (f"parameter {pj.name!r} enters the components through "
                                   f"different functions of itself")
            if ratio is None or not ratio.has(pj):
                continue  # absent, or h_j constant: g_j affine
            mid = 0.5 * (lo[j] + hi[j])
            h = ratio.xreplace({t: sympy.Float(mid)})
            box = {p: iv.mpf([a, b]) for p, a, b in zip(self._p, lo, hi)}
            ok, detail = keeps_sign(h, pj, lo[j], hi[j], box)
            if not ok:
                return False, (f"parameter {pj.name!r} enters non-monotonically: the factor "
                               f"{_simplified(h)} of df/d{pj.name} {detail} on "
                               f"[{lo[j]:g}, {hi[j]:g}]")
        return True, ("f is affine in coordinate-wise monotone functions of the parameters "
                      "on the box")

    # ------------------------------------------------------------------ persistence

    def to_dict(self) -> dict:
        """JSON-ready dictionary with the expressions as strings; inverse of :meth:`from_dict`.

        Floats are written with 17 significant digits, so that numpy evaluation of the
        reloaded dynamics is bit-identical.
        """
        printer = _ExactFloatPrinter()
        return {
            "expressions": [printer.doprint(e) for e in self.expressions],
            "states": list(self.state_names),
            "inputs": list(self.input_names),
            "parameters": list(self.parameter_names),
        }

    @classmethod
    def from_dict(cls, data) -> SymbolicDynamics:
        """Rebuild from :meth:`to_dict` output (parsed and validated again).

        The strings are parsed by :func:`sympy.sympify`, which evaluates Python code:
        load only trusted files.

        Parameters
        ----------
        data : dict
            The output of :meth:`to_dict`.
        """
        try:
            return cls(data["expressions"], data["states"], data["inputs"],
                       data.get("parameters", ()))
        except KeyError as exc:
            raise ModelError(f"dynamics dictionary lacks the key {exc}", argument="data") from exc

    def __repr__(self) -> str:
        exprs = ", ".join(str(e) for e in self.expressions)
        return (f"SymbolicDynamics([{exprs}], states={self.state_names}, "
                f"inputs={self.input_names}, parameters={self.parameter_names})")


# ---------------------------------------------------------------------- helpers

def _names(value, key: str) -> tuple[str, ...]:
    if isinstance(value, str):
        raise ModelError(f"{key} must be a sequence of names, not the string {value!r}",
                         argument=key)
    try:
        names = tuple(value)
    except TypeError as exc:
        raise ModelError(f"{key} must be a sequence of names", argument=key) from exc
    for name in names:
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
            raise ModelError(f"{key} must be identifiers, got {name!r}", argument=key)
        if name in _RESERVED:
            raise ModelError(f"{key}: {name!r} is a sympy constant and cannot be a name",
                             argument=key)
    return names


def _simplified(expr):
    expr = sympy.cancel(sympy.together(expr))
    return expr if expr.is_Number else sympy.simplify(expr)


def _is_zero(expr) -> bool:
    """True only if sympy proves ``expr ≡ 0`` (False when it cannot decide)."""
    if expr == 0:
        return True
    try:
        return bool(sympy.simplify(sympy.expand(expr)) == 0)
    except (TypeError, ValueError, RecursionError):  # pragma: no cover - sympy internals
        return False


class _ExactFloatPrinter(StrPrinter):
    def _print_Float(self, expr):
        if expr._prec <= 53:
            return repr(float(expr))
        return super()._print_Float(expr)
