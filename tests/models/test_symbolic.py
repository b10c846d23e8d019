"""Tests of symbolic dynamics: evaluation, Jacobians, enclosures, structure (docs/method.md §2, §5.1)."""

import numpy as np
import pytest
import sympy

from subsim import Box, GaussianMixture, System
from subsim.errors import DynamicsError, ModelError
from subsim.models import SymbolicDynamics

PD_EXPR = ["0.9*x1 + 0.6*sin(0.1*x2) + 1.7*theta*u1", "0.9*x2 + 1.7*u2"]


def package_delivery():
    return SymbolicDynamics(PD_EXPR, ["x1", "x2"], ["u1", "u2"], ["theta"])


def pd_numpy(x, u, theta):
    return np.stack([0.9 * x[:, 0] + 0.6 * np.sin(0.1 * x[:, 1]) + 1.7 * theta * u[:, 0],
                     0.9 * x[:, 1] + 1.7 * u[:, 1]], axis=1)


#: A model exercising every function of the interval evaluator (smooth on x1 > 0).
RICH_EXPR = [
    "x1*x2 + sin(x1)*u1 + a*x2**2",
    "exp(-x2**2/2) + a*x1/(1 + x2**2) + cos(x1)*u1**2",
    "sqrt(x1) + log(x1 + 2) + tanh(x2)*x3 + cosh(0.5*x3) - sinh(0.2*x1)",
    "tan(0.3*x2) + atan(2*x1 - x4) + Abs(x1 - 3)**3 + x1**(3/2) + pi*x3 - E*x2**3",
]


def rich():
    return SymbolicDynamics(RICH_EXPR, ["x1", "x2", "x3", "x4"], ["u1"], ["a"])


def random_points(rng, lower, upper, count):
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    return lower + (upper - lower) * rng.random((count, lower.size))


# ---------------------------------------------------------------------- evaluation


def test_package_delivery_evaluation_matches_numpy():
    f = package_delivery()
    rng = np.random.default_rng(0)
    x = random_points(rng, [-6, -6], [6, 6], 1000)
    u = random_points(rng, [-1, -1], [1, 1], 1000)
    for theta in (0.95, 0.99, 1.05):
        np.testing.assert_allclose(f(x, u, {"theta": theta}), pd_numpy(x, u, theta),
                                   rtol=0, atol=1e-13)
    assert f(x[0], u[0], {"theta": 1.0}).shape == (2,)
    g = f.bind({"theta": 0.99})
    np.testing.assert_array_equal(g(x, u), f(x, u, {"theta": 0.99}))
    assert (f.n, f.m, f.state_names, f.input_names, f.parameter_names) == (
        2, 2, ("x1", "x2"), ("u1", "u2"), ("theta",))
    assert isinstance(f.expressions, sympy.MatrixBase) and f.expressions.shape == (2, 1)


def test_constants_broadcast_and_no_inputs():
    f = SymbolicDynamics(["1", "2*k", "x1"], ["x1", "x2", "x3"], [], ["k"])
    x = np.arange(12.0).reshape(4, 3)
    out = f(x, None, {"k": 3.0})
    np.testing.assert_array_equal(out, np.column_stack([np.ones(4), 6 * np.ones(4), x[:, 0]]))
    J = f.jacobian(x, np.zeros((4, 0)), {"k": 3.0})
    assert J.shape == (4, 3, 3)
    np.testing.assert_array_equal(J[:, 2], np.tile([1.0, 0.0, 0.0], (4, 1)))
    assert f.input_jacobian(x, None, {"k": 1.0}).shape == (4, 3, 0)


def test_bind_gives_a_system():
    f = package_delivery()
    sys = System(f.bind({"theta": 0.99}), GaussianMixture([1.0], [[0.0, 0.0]], 0.2 * np.eye(2)),
                 Box([-6, -6], [6, 6]), Box([-1, -1], [1, 1]))
    x, u = np.array([[1.0, 2.0]]), np.array([[0.5, -0.5]])
    np.testing.assert_allclose(sys.mean(x, u), pd_numpy(x, u, 0.99))


def test_sympy_expressions_accepted():
    x, u, a = sympy.symbols("x u a")  # no assumptions: matched by name
    f = SymbolicDynamics([a * x + sympy.sin(u)], ["x"], ["u"], ["a"])
    assert np.allclose(f([[2.0]], [[0.0]], {"a": 0.5}), [[1.0]])
    f2 = SymbolicDynamics(sympy.Matrix([x + u]), ["x"], ["u"])
    assert np.allclose(f2([[1.0]], [[2.0]]), [[3.0]])


# ---------------------------------------------------------------------- Jacobians


def test_jacobians_match_finite_differences():
    f = rich()
    theta = {"a": 0.7}
    rng = np.random.default_rng(1)
    x = random_points(rng, [0.5, -1, -1, -1], [2, 1, 1, 1], 50)
    u = random_points(rng, [-1], [1], 50)
    J, Ju = f.jacobian(x, u, theta), f.input_jacobian(x, u, theta)
    assert J.shape == (50, 4, 4) and Ju.shape == (50, 4, 1)
    h = 1e-6
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = h
        fd = (f(x + dx, u, theta) - f(x - dx, u, theta)) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], fd, rtol=1e-6, atol=1e-7)
    fd = (f(x, u + h, theta) - f(x, u - h, theta)) / (2 * h)
    np.testing.assert_allclose(Ju[:, :, 0], fd, rtol=1e-6, atol=1e-7)


# ---------------------------------------------------------------------- enclosures


def sampled_jacobians(f, rng, xl, xu, ul, uu, theta, count=10_000):
    x = random_points(rng, xl, xu, count)
    u = random_points(rng, ul, uu, count)
    # the box's corners too, where extremes of monotone entries sit
    corners = np.array(np.meshgrid(*zip(xl, xu), indexing="ij")).reshape(len(xl), -1).T
    x = np.vstack([x, corners])
    u = np.vstack([u, np.broadcast_to(ul, (corners.shape[0], len(ul)))])
    return f.jacobian(x, u, theta)


@pytest.mark.parametrize("seed", range(4))
def test_enclosure_contains_samples_and_is_tight(seed):
    f = rich()
    rng = np.random.default_rng(seed)
    theta = {"a": rng.uniform(-1, 1)}
    for size in (1.0, 0.05):
        c = rng.uniform([0.6, -1, -1, -1], [1.5, 1, 1, 1])
        xl, xu = c - size / 2, c + size / 2
        xl[0] = max(xl[0], 0.1)
        ul, uu = np.array([-0.5]), np.array([0.5])
        lo, hi = f.jacobian_enclosure(xl, xu, ul, uu, theta)
        assert lo.shape == hi.shape == (4, 4) and lo.dtype == float
        J = sampled_jacobians(f, rng, xl, xu, ul, uu, theta)
        assert np.all(J >= lo) and np.all(J <= hi)
        if size < 0.1:
            spread = J.max(axis=0) - J.min(axis=0)
            assert np.all(hi - lo <= 10 * spread + 1e-12)


def test_package_delivery_enclosure_is_exact_and_outward():
    f = package_delivery()
    lo, hi = f.jacobian_enclosure([-6, -6], [6, 6], [-1, -1], [1, 1], {"theta": 0.99})
    # 0.9 is a point interval (the float 0.9 exactly); 0.06 cos(0.1 x2) over |x2| <= 6
    assert lo[0, 0] == hi[0, 0] == 0.9 and lo[1, 0] == hi[1, 0] == 0.0
    assert lo[0, 1] <= 0.06 * np.cos(0.6) <= lo[0, 1] + 1e-15
    assert 0.06 <= hi[0, 1] <= 0.06 + 1e-15
    Blo, Bhi = f.input_jacobian_enclosure([-6, -6], [6, 6], [-1, -1], [1, 1], {"theta": 0.99})
    assert Blo[0, 0] <= 1.7 * 0.99 <= Bhi[0, 0] and Blo[1, 1] == Bhi[1, 1] == 1.7
    flo, fhi = f.enclosure([1, 1], [1, 1], [0, 0], [0, 0], {"theta": 1.0})
    value = f([1.0, 1.0], [0.0, 0.0], {"theta": 1.0})
    assert np.all(flo <= value) and np.all(value <= fhi) and np.all(fhi - flo < 1e-15)


def test_enclosure_of_a_pole_is_unbounded_and_domain_errors_raise():
    f = SymbolicDynamics(["1/x1", "log(x2)"], ["x1", "x2"], [])
    lo, hi = f.jacobian_enclosure([-1, 1], [1, 2], None, None)
    assert lo[0, 0] == -np.inf and hi[0, 0] <= 0  # -1/x1**2
    with pytest.raises(ModelError, match="not real on the whole box"):
        f.enclosure([1, -1], [2, 1], None, None)
    g = SymbolicDynamics(["x1*acosh(x1 + 2)"], ["x1"], [])
    with pytest.raises(ModelError, match="does not support"):
        g.jacobian_enclosure([0], [1], None, None)
    h = SymbolicDynamics(["Abs(x1)"], ["x1"], [])
    assert h.jacobian_enclosure([0.5], [1], None, None) == (np.ones((1, 1)), np.ones((1, 1)))
    with pytest.raises(ModelError, match="not smooth"):
        h.jacobian_enclosure([-1], [1], None, None)


# ---------------------------------------------------------------------- structure


@pytest.mark.parametrize(
    "expressions, parameters, expected",
    [
        (PD_EXPR, ["theta"], "state-independent"),
        (["0.9*x1 + mu", "x2 + u1"], ["mu"], "state-independent"),
        (["theta*x1 + u1", "x2"], ["theta"], "affine-in-state"),
        (["x1 + 0.5/m*x2", "x2 + sin(x1)"], ["m"], "affine-in-state"),
        (["sin(theta*x1)", "x2"], ["theta"], "general"),
        (["x1 + theta*x2**2", "x2"], ["theta"], "general"),
        (["x1 + (sin(x2)**2 + cos(x2)**2)*theta", "x2"], ["theta"], "state-independent"),
        (["x1", "x2"], [], "state-independent"),
    ],
)
def test_offset_structure(expressions, parameters, expected):
    f = SymbolicDynamics(expressions, ["x1", "x2"], ["u1", "u2"], parameters)
    assert f.offset_structure() == expected


NONMONOTONE = "parameter 'theta' enters non-monotonically"


@pytest.mark.parametrize(
    "expressions, box, ok, match",
    [
        (PD_EXPR, {"theta": (0.95, 1.05)}, True, "affine"),
        (["x1 + 0.5/m*u1", "x2"], {"m": (3.9, 4.1)}, True, "affine"),
        (["0.9*x1 + mu1", "x2 + mu2 + u1"], {"mu1": (-0.01, 0.01), "mu2": (0.79, 0.81)}, True,
         "affine"),
        (["theta**2*x1 + u1", "theta**2*x2"], {"theta": (1, 2)}, True, "affine"),
        (["x1 + a*u1 + 0.5/m*u1", "x2"], {"a": (0, 1), "m": (3.8, 4.0)}, True, "affine"),
        (["x1 + sin(theta)*u1", "x2"], {"theta": (-2, 2)}, False, NONMONOTONE),
        (["x1 + sin(theta)*u1", "x2"], {"theta": (-1, 1)}, True, "affine"),
        (["x1 + t1*t2*u1", "x2"], {"t1": (1, 2), "t2": (1, 2)}, False, "'t1' and 't2' interact"),
        (["theta**2*x1", "x2"], {"theta": (-1, 1)}, False, NONMONOTONE),
        (["x1 + u1/m", "x2"], {"m": (-1, 1)}, False, "parameter 'm' enters non-monotonically"),
        (["(theta + x1)**2", "x2"], {"theta": (0, 1)}, False,
         "parameter 'theta' does not enter affinely"),
        (["theta*u1", "theta**2*x2"], {"theta": (1, 2)}, False, "different functions"),
    ],
)
def test_monotone_affine_parameters(expressions, box, ok, match):
    names = list(box)
    f = SymbolicDynamics(expressions, ["x1", "x2"], ["u1", "u2"], names)
    result, reason = f.monotone_affine_parameters({k: v[0] for k, v in box.items()},
                                                   {k: v[1] for k, v in box.items()})
    assert result is ok
    assert match in reason


def test_input_gain():
    assert np.allclose(package_delivery().input_gain({"theta": 1.0}), [[1.7, 0], [0, 1.7]])
    f = SymbolicDynamics(["x1 + x1*u1", "x2"], ["x1", "x2"], ["u1"])
    assert f.input_gain() is None


# ---------------------------------------------------------------------- persistence, repr


def test_round_trip_is_exact():
    f = SymbolicDynamics(["0.123456789012345678*x1 + 0.1*sin(x2/3)", "x2 + 1.7*theta*u1"],
                         ["x1", "x2"], ["u1"], ["theta"])
    data = f.to_dict()
    assert all(isinstance(e, str) for e in data["expressions"])
    g = SymbolicDynamics.from_dict(data)
    rng = np.random.default_rng(3)
    x, u = rng.normal(size=(20, 2)), rng.normal(size=(20, 1))
    np.testing.assert_array_equal(f(x, u, {"theta": 0.3}), g(x, u, {"theta": 0.3}))
    assert g.to_dict() == data
    text = repr(f)
    assert "SymbolicDynamics(" in text and "states=('x1', 'x2')" in text and "theta" in text


# ---------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "args, match",
    [
        ((["x1 + y"], ["x1"], []), "unknown symbol 'y'"),
        ((["x1", "x2"], ["x1"], []), "expected 1 expressions"),
        ((["x1"], ["x1", "x2"], []), "expected 2 expressions"),
        (("x1",), "sequence"),
        ((["x1 +"], ["x1"], []), "cannot parse"),
        ((["foo(x1)"], ["x1"], []), "unknown function 'foo'"),
        ((["x1 + I"], ["x1"], []), "not a finite real"),
        ((["x1 > 0"], ["x1"], []), "scalar expression"),
        ((["x1"], ["x1"], ["x1"]), "declared twice"),
        ((["x1"], ["x 1"], []), "identifiers"),
        ((["x1"], ["lambda"], []), "identifiers"),
        ((["x1"], ["x1"], ["E"]), "sympy constant"),
        ((["x1 + oo"], ["x1"], []), "not a finite real"),
        ((["x1"], "x1", []), "not the string"),
        (([], [], []), "at least one state"),
    ],
)
def test_constructor_invalid(args, match):
    if len(args) == 1:
        args = (args[0], ["x1"], [])
    with pytest.raises(ModelError, match=match):
        SymbolicDynamics(*args)


def test_call_invalid():
    f = package_delivery()
    x, u = np.zeros((3, 2)), np.zeros((3, 2))
    with pytest.raises(ModelError, match="lacks a value for the parameter 'theta'"):
        f(x, u)
    with pytest.raises(ModelError, match="unknown parameter 'eta'"):
        f(x, u, {"theta": 1.0, "eta": 2.0})
    with pytest.raises(ModelError, match="must be finite"):
        f(x, u, {"theta": np.nan})
    with pytest.raises(ModelError, match="dimensions of x"):
        f(np.zeros((3, 3)), u, {"theta": 1.0})
    with pytest.raises(ModelError, match="dimensions of u"):
        f(x, np.zeros((2, 2)), {"theta": 1.0})
    g = SymbolicDynamics(["log(x1)", "1/x2"], ["x1", "x2"], [])
    with pytest.raises(DynamicsError, match="NaN or inf"):
        g([[-1.0, 1.0]], None)
    with pytest.raises(DynamicsError, match="NaN or inf"):
        g.jacobian([[1.0, 0.0]], None)
    with pytest.raises(ModelError, match="exceeds the upper bound"):
        f.jacobian_enclosure([1, 0], [0, 0], [0, 0], [0, 0], {"theta": 1.0})
    with pytest.raises(ModelError, match="exceeds upper"):
        f.monotone_affine_parameters({"theta": 2.0}, {"theta": 1.0})


def test_affine_form_is_exact_or_none():
    from subsim.models.symbolic import SymbolicDynamics as SD

    lin = SD(["s + 0.5*v + 0.1", "0.9*v + 0.5/m*u"], ["s", "v"], ["u"], ["m"])
    A, B, c = lin.affine_form({"m": 4.0})
    np.testing.assert_allclose(A, [[1, 0.5], [0, 0.9]])
    np.testing.assert_allclose(B, [[0], [0.125]])
    np.testing.assert_allclose(c, [0.1, 0])
    x = np.array([[0.3, 1.1], [-2.0, 0.4]])
    u = np.array([[0.7], [0.1]])
    np.testing.assert_allclose(lin(x, u, {"m": 4.0}), x @ A.T + u @ B.T + c)
    nonlin = SD(["x1 + 0.6*sin(0.1*x2)", "x2*u1"], ["x1", "x2"], ["u1"])
    assert nonlin.affine_form() is None


def test_the_interval_arctangent_encloses_at_every_magnitude():
    import mpmath
    from mpmath import iv

    from subsim.models.intervals import interval_value

    x = sympy.Symbol("x")
    rng = np.random.default_rng(11)
    mpmath.mp.prec = 200
    try:
        for exponent in range(-80, 5, 4):
            for _ in range(20):
                ends = np.sort(rng.choice([-1.0, 1.0], size=2) * rng.uniform(1, 2, size=2) * 2.0**exponent)
                value = interval_value(sympy.atan(x), {x: iv.mpf([float(ends[0]), float(ends[1])])}, {}, "atan")
                lo, hi = (mpmath.mpf(v) for v in (value.a, value.b))
                assert lo <= mpmath.atan(mpmath.mpf(float(ends[0]))) and mpmath.atan(mpmath.mpf(float(ends[1]))) <= hi
    finally:
        mpmath.mp.prec = 53


def test_parameters_multiplying_terms_nonlinear_in_the_state_are_found():
    f = SymbolicDynamics(["x1 + a*x2 + b*u1", "x2 - c*sin(x1) + a*x1*u1", "x3 + d*x1**2 + c"],
                         ["x1", "x2", "x3"], ["u1"], ["a", "b", "c", "d"])
    # a·x2, b·u1, a·x1·u1 and c alone are affine in x; c·sin(x1) and d·x1² are not
    assert f.state_nonlinear_parameters() == [(1, "c"), (2, "d")]
    assert f.offset_structure() == "general"
    assert SymbolicDynamics(["x1 + a*x1"], ["x1"], [], ["a"]).state_nonlinear_parameters() == []


def test_a_model_pickles_and_evaluates_the_same_where_it_is_loaded():
    import pickle

    f = SymbolicDynamics(["x1 + 0.1*sin(x2)*theta + u1", "0.9*x2 - x1*u1"], states=["x1", "x2"], inputs=["u1"],
                         parameters=["theta"])
    g = pickle.loads(pickle.dumps(f))
    x, u, theta = np.array([[0.3, -1.2], [2.0, 0.5]]), np.array([[0.4], [-1.0]]), {"theta": 0.7}
    np.testing.assert_array_equal(g(x, u, theta), f(x, u, theta))
    np.testing.assert_array_equal(g.jacobian(x, u, theta), f.jacobian(x, u, theta))
