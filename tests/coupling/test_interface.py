"""Cancelling interfaces (docs/method.md §5.7): the cancellation, the boxes of the cancelled error, the controller."""

import tempfile
from pathlib import Path

import numpy as np
import pytest

from subsim import Box, GaussianMixture, SymbolicDynamics, System, abstract, to_dfa
from subsim.abstraction import Grid
from subsim.abstraction.grid import InputSet
from subsim.abstraction.related import RelatedCells
from subsim.cases import CASES
from subsim.controller import RefinedController
from subsim.controller.simulate import monte_carlo
from subsim.coupling.growing import GrowingRelation, growing_relation
from subsim.coupling.interface import CancellingInterface
from subsim.errors import ModelError
from subsim.synthesis import synthesize
from subsim.synthesis.design import abstract_inputs

VDP = ["x1 + 0.1*x2", "x2 + 0.1*(-x1 + (1 - x1**2)*x2) + u"]


def van_der_pol():
    dyn = SymbolicDynamics(VDP, ["x1", "x2"], ["u"])
    return System(dyn, GaussianMixture([1.0], [[0.0, 0.0]], [0.2 * np.eye(2)]), Box([-3, -3], [3, 3]),
                  Box([-1], [1]), regions={"target": Box([-1.4, -2.9], [-0.7, -2.0])})


def test_the_interface_cancels_the_rows_the_input_reaches():
    model = van_der_pol()
    ci = CancellingInterface(*model.nominal.symbolic, [0])
    np.testing.assert_array_equal(ci.gain, [[0.0], [1.0]])
    np.testing.assert_allclose(ci.projection, [[1.0, 0.0], [0.0, 0.0]])
    rng = np.random.default_rng(0)
    x, xh = rng.uniform(-3, 3, (50, 2)), rng.uniform(-3, 3, (50, 2))
    f0 = ci.drift
    left = f0(x) + ci.correction(x, xh) @ ci.gain.T - f0(xh)
    # what is left is the unmatched part: the x1 row, untouched
    np.testing.assert_allclose(left, (f0(x) - f0(xh)) @ ci.projection.T, atol=1e-12)
    again = CancellingInterface.from_dict(ci.to_dict())
    assert again == ci and np.array_equal(again.correction(x, xh), ci.correction(x, xh))


def _coupled_step(f, grid, centers, x, xh, u, uh, w, theta, theta_nominal, shift=0.0):
    """One step of the model at θ and of the abstraction of θ̂ with the same noise sample (s = 1).

    The model's component mean is moved by ``shift`` (its θ against θ̂); the abstraction snaps
    its mean to a cell centre, adds the noise and snaps again. None where it leaves the grid.
    """
    x_next = f(x[None], u[None], theta)[0] + shift + w
    mean = f(xh[None], uh[None], theta_nominal)[0]
    if not grid.box.contains(mean):
        return None, None
    raw = centers[grid.locate(mean[None])[0]] + w
    if not grid.box.contains(raw):
        return None, None
    return x_next, centers[grid.locate(raw[None])[0]]


def _vdp(cells: int, share: tuple, horizon: int):
    """Van der Pol on cells² with its cancelling growing relation over ``horizon`` steps."""
    model = van_der_pol()
    grid = Grid(model.state_space, (cells, cells))
    inputs = abstract_inputs(model, (3,), share)
    rel = growing_relation(model, grid, inputs, 1, horizon, feedback=share,
                           region_widths=model.narrowest_region_widths())
    return model, grid, inputs, share, rel


@pytest.fixture(scope="module")
def vdp_relation():
    return _vdp(600, (0.4,), 30)


def test_the_cancelled_error_stays_in_the_parallelotopes(vdp_relation):
    model, grid, inputs, share, rel = vdp_relation
    assert rel.interface is not None and rel.transform is not None and rel.delta_max == 0.0
    T, K = rel.transform, np.zeros((1, 2)) if rel.K is None else rel.K
    Ti = np.linalg.inv(T)
    centers = grid.centers()
    rng = np.random.default_rng(3)
    checked = 0
    for t in range(rel.horizon):
        z, z_next, h_next = rel.zwidths[t], rel.zwidths[t + 1], rel.halfwidths[t + 1]
        for _ in range(120):
            xh = centers[rng.integers(len(centers))]
            # corners of the parallelotope are the errors that stress the recursion most
            e = Ti @ (z * rng.choice([-1.0, 1.0, rng.uniform(-1, 1)], size=2)) * (1 - 1e-9)
            x = xh + e
            uh = inputs[rng.integers(len(inputs))]
            u = uh + K @ e + rel.interface.correction(x[None], xh[None])[0]
            assert np.all(np.abs(u - uh) <= np.array(share) * (1 + 1e-12))
            f, theta = model.nominal.symbolic
            x_next, xh_next = _coupled_step(f, grid, centers, x, xh, u, uh, rng.normal(size=2) * np.sqrt(0.2), theta,
                                            theta)
            if x_next is None:
                continue
            checked += 1
            assert np.all(np.abs(T @ (x_next - xh_next)) <= z_next * (1 + 1e-9)), t
            assert np.all(np.abs(x_next - xh_next) <= h_next * (1 + 1e-9)), t
    assert checked > 1500
    # the boxes stop growing: the cancelled error dynamics are stable (fed back: K ≠ 0)
    assert rel.K is not None and np.allclose(rel.halfwidths[-1], rel.halfwidths[-2], rtol=1e-6)


def test_an_uncertain_input_gain_and_noise_means_enter_as_a_deviation():
    model = CASES["package-delivery"].system.with_parameters(CASES["package-delivery"].parameter_sets["Theta"])
    grid = Grid(model.state_space, (400, 400))
    share = (0.2, 0.2)
    inputs = abstract_inputs(model.nominal, (3, 3), share)
    rel = growing_relation(model, grid, inputs, 1, 6, feedback=share)
    assert rel.interface is not None
    dyn, box = model.dynamics, model.parameters
    centers = grid.centers()
    T = np.eye(2) if rel.transform is None else rel.transform
    z_all = rel.halfwidths if rel.transform is None else rel.zwidths
    Ti = np.linalg.inv(T)
    K = np.zeros((2, 2)) if rel.K is None else rel.K
    rng = np.random.default_rng(7)
    nominal = box.nominal
    for t in range(rel.horizon):
        worst = 0.0
        for _ in range(300):
            xh = centers[rng.integers(len(centers))]
            e = Ti @ (z_all[t] * rng.choice([-1.0, 1.0, rng.uniform(-1, 1)], size=2)) * (1 - 1e-9)
            x = xh + e
            uh = inputs[rng.integers(len(inputs))]
            u = uh + K @ e + rel.interface.correction(x[None], xh[None])[0]
            assert np.all(np.abs(u - uh) <= np.array(share) * (1 + 1e-12))
            theta = {n: rng.choice([box.lower[n], box.upper[n]]) for n in box.names}
            k = rng.integers(2)
            shift = model.noise.means_at(theta)[k] - model.noise.means_at(nominal)[k]
            x_next, xh_next = _coupled_step(dyn, grid, centers, x, xh, u, uh, rng.normal(size=2) * np.sqrt(0.2),
                                            model.dynamics_theta(theta), model.dynamics_theta(nominal), shift)
            if x_next is None:
                continue
            worst = max(worst, float(np.max(np.abs(T @ (x_next - xh_next)) / z_all[t + 1])))
        assert worst <= 1.0 + 1e-9, (t, worst)


def controller_with_interface(model, grid, inputs, rel, horizon: int, times) -> tuple:
    """The synthesis over ``rel`` and its controller, checked to carry the interface and to act, after a
    save and a load, exactly as before at the steps ``times``."""
    ab = abstract(model, grid.counts, InputSet(inputs), horizon=horizon)
    res = synthesize(ab, to_dfa("F target", model.atoms), rel, horizon=horizon, progress=False)
    ctl = RefinedController.from_result(res)
    assert ctl.interface == rel.interface
    with tempfile.TemporaryDirectory() as tmp:
        ctl.save(Path(tmp) / "c")
        loaded = RefinedController.load(Path(tmp) / "c")
    rng = np.random.default_rng(2)
    x, q = rng.uniform(-3, 3, (200, 2)), np.full(200, ctl.initial)
    for t in times:
        a, b = ctl.act(x, q, t), loaded.act(x, q, t)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    return res, ctl


def test_a_saved_controller_acts_identically_and_its_bound_holds():
    model, grid, inputs, share, rel = _vdp(300, (0.6,), 8)
    res, ctl = controller_with_interface(model, grid, inputs, rel, rel.horizon, (0, 3, 8))
    rng = np.random.default_rng(2)
    x0 = np.array([-1.2, -1.5])
    bound = float(res.lower_bound(x0))
    assert bound > 0.3
    est = monte_carlo(model, ctl, x0, runs=400, horizon=rel.horizon, rng=rng)
    assert bound <= est.ci95[1]


def test_what_the_interface_does_not_cover_is_refused_before_any_long_step():
    model = van_der_pol()
    grid = Grid(model.state_space, (100, 100))
    # an input matrix that depends on the state
    bilinear = System(SymbolicDynamics(["x1 + 0.1*x2", "x2 + x1*u"], ["x1", "x2"], ["u"]), model.noise,
                      model.state_space, model.input_space)
    inputs = abstract_inputs(bilinear, (3,), (0.2,))
    with pytest.raises(ModelError, match="constant input") as err:
        growing_relation(bilinear, grid, inputs, 1, 5, feedback=(0.2,), interface="cancel")
    assert err.value.argument == "interface"
    # without a share the interface has no room to act
    with pytest.raises(ModelError, match="share"):
        growing_relation(model, grid, abstract_inputs(model, (3,), None), 1, 5, interface="cancel")
    # a share too small for the cancellation on a coarse grid
    with pytest.raises(ModelError, match="more of the input") as err:
        growing_relation(model, grid, abstract_inputs(model, (3,), (0.05,)), 1, 30, feedback=(0.05,))
    assert err.value.argument == "feedback"
    with pytest.raises(ModelError) as err:
        growing_relation(model, grid, inputs, 1, 5, feedback=(0.2,), interface="always")
    assert err.value.argument == "interface"


def test_related_cells_of_a_parallelotope_are_those_a_brute_force_finds():
    grid = Grid(Box([0, 0], [1, 1]), (20, 20))
    theta = 0.5
    T = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]]) * np.array([[1.0], [3.0]])
    z = np.array([0.08, 0.12])
    outer = np.abs(np.linalg.inv(T)) @ z * (1 + 1e-9)
    finder = RelatedCells(grid, np.eye(2), 1.0, halfwidths=outer, transform=T, zwidths=z)
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 1, (30, 2))
    values = rng.uniform(0, 1, grid.n_cells)
    cells, best = finder.best(pts, values)
    centres = grid.centers()
    for p, c, v in zip(pts, cells, best):
        inside = np.all(np.abs((p - centres) @ T.T) <= z, axis=1)
        assert c == (np.flatnonzero(inside)[np.argmax(values[inside])] if inside.any() else -1)
        if c >= 0:
            assert v == values[c]
    related = finder(pts)
    for p, row in zip(pts, related):
        inside = set(np.flatnonzero(np.all(np.abs((p - centres) @ T.T) <= z, axis=1)))
        assert set(row[row >= 0]) == inside


def test_a_parallelotope_relation_validates_its_parts(vdp_relation):
    *_, rel = vdp_relation
    parts = dict(halfwidths=rel.halfwidths, delta=rel.delta, K=rel.K, certified_for=None)
    with pytest.raises(ModelError, match="together") as err:
        GrowingRelation(**parts, transform=rel.transform)
    assert err.value.argument == "transform"
    with pytest.raises(ModelError, match="contain") as err:
        GrowingRelation(**{**parts, "halfwidths": rel.halfwidths * 0.5}, transform=rel.transform,
                        zwidths=rel.zwidths)
    assert err.value.argument == "halfwidths"
    # the seal binds the parallelotopes and the interface: another transform is another relation
    import dataclasses

    forged = dataclasses.replace(rel, zwidths=rel.zwidths * 0.9)
    with pytest.raises(ModelError, match="seal|sealed|numbers"):
        rel.certified_for.check_seal(forged)
