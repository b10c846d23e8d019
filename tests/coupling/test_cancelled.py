"""Stationary gridding relations with a cancelling interface (docs/method.md §5.7)."""

import tempfile
from pathlib import Path

import numpy as np
import pytest

from subsim import Box, GaussianMixture, SymbolicDynamics, System
from subsim.abstraction import Grid
from subsim.abstraction.grid import residual_halfwidths
from subsim.cases import CASES
from subsim.controller.simulate import monte_carlo
from subsim.coupling import Relation, relation_for
from subsim.coupling.cancelled import cancelled_gridding_coupling, cancelled_piece, exactly_cancelled
from subsim.coupling.interface import CancellingInterface
from subsim.errors import ModelError
from subsim.synthesis.design import abstract_inputs, epsilon_floor

from test_interface import controller_with_interface, van_der_pol


def _sampled_invariance(model, grid, inputs, D, epsilon, K, F, interface, rng, samples=3000):
    """Worst ``(level, share use)`` over sampled related pairs of one coupled step.

    For x̂ a cell centre, x = x̂ + e with e on the boundary of R, and the abstraction's residual
    β (``(g/2)(1 + 1/s)``) at a vertex of its box, the error after one step is
    ``f(x, u) − f(x̂, û) − F e − β`` (the noise shift F moves ŵ = w + F e; the same w cancels):
    its level ``e⁺ᵀ D e⁺ / ε²`` must stay at most 1, and ``|u − û|`` within the share.
    """
    f, theta = model.nominal.symbolic
    centers = grid.centers()
    L = np.linalg.cholesky(np.linalg.inv(D))
    b = residual_halfwidths(grid.widths, 1)
    worst, used = 0.0, 0.0
    for _ in range(samples):
        xh = centers[rng.integers(len(centers))]
        d = rng.normal(size=2)
        e = epsilon * L @ (d / np.linalg.norm(d)) * (1 - 1e-12)
        x = xh + e
        uh = inputs[rng.integers(len(inputs))]
        du = K @ e + interface.correction(x[None], xh[None])[0]
        used = max(used, float(np.max(np.abs(du))))
        beta = b * rng.choice([-1.0, 1.0], size=2)
        e_next = f(x[None], (uh + du)[None], theta)[0] - f(xh[None], uh[None], theta)[0] - F @ e - beta
        worst = max(worst, float(e_next @ D @ e_next) / epsilon**2)
    return worst, used


@pytest.fixture(scope="module")
def vdp():
    model = van_der_pol()
    grid = Grid(model.state_space, (600, 600))
    share = (0.3,)
    inputs = abstract_inputs(model, (3,), share)
    rel, report = relation_for(model, grid, inputs, 1, (0.05, 0.25), feedback=share)
    return model, grid, inputs, share, rel, report


def test_van_der_pol_gets_one_exact_piece_and_a_small_delta(vdp):
    model, grid, inputs, share, rel, report = vdp
    assert rel.interface is not None and "cancelling interface" in report.why
    c = report.gridding
    assert c.n_pieces == 1 and c.info["exact"] and c.info["interface"] == "cancelling"
    # the unmatched row x1⁺ = x1 + 0.1 x2 is the linear piece; the residual is the grid's alone (up to rounding)
    np.testing.assert_allclose(c.info["A"], [[1.0, 0.1], [0.0, 0.0]])
    np.testing.assert_allclose(c.info["residual"][0], residual_halfwidths(grid.widths, 1), rtol=1e-9)
    # the share is checked at the 4 vertices of G⁺ ∂f0/∂x over X grown by the extent
    assert np.asarray(c.info["share_offsets"]).shape == (4, 1, 2)
    # x2's error, up to 0.25, steers x1's (x1⁺ = x1 + 0.1 x2) against its grid residual without a noise shift
    assert rel.delta_max < 1e-4
    np.testing.assert_allclose(rel.output_precision, [0.05, 0.25])


def test_the_certified_relation_holds_on_sampled_states_of_the_nonlinear_model(vdp):
    model, grid, inputs, share, rel, report = vdp
    worst, used = _sampled_invariance(model, grid, inputs, rel.D, rel.epsilon, rel.K, report.gridding.F[0],
                                      rel.interface, np.random.default_rng(0))
    assert worst <= 1.0 + 1e-9
    assert used <= share[0] * (1 + 1e-12)
    # the check is not vacuous: the boundary of R is reached (up to the LMI's margin)
    assert worst > 0.5


def test_paying_the_offset_box_from_the_share_is_sound_too():
    model = van_der_pol()
    grid = Grid(model.state_space, (300, 300))
    iface = CancellingInterface(*model.nominal.symbolic, [0])
    margin = np.array([0.06, 0.25])
    by_vertex = cancelled_piece(iface, model.state_space, model.input_space, grid, 1, [0.3], margin)
    paid = cancelled_piece(iface, model.state_space, model.input_space, grid, 1, [0.3], margin,
                           max_vertex_entries=0)
    assert by_vertex.offsets.shape[0] == 4 and paid.offsets.shape[0] == 1
    # what the box's radius costs, |G⁺| J_rad times the extent, comes off the share
    lo, hi = model.nominal.symbolic[0].jacobian_enclosure(-3 - margin, 3 + margin, [-1], [1], {})
    assert paid.kmax[0] == pytest.approx(by_vertex.kmax[0] - 0.5 * (hi - lo)[1] @ margin, rel=1e-9)
    with pytest.raises(ModelError, match="share"):
        cancelled_piece(iface, model.state_space, model.input_space, grid, 1, [0.3], 10 * margin,
                        max_vertex_entries=0)


def test_a_saved_relation_and_controller_keep_the_interface(vdp):
    model, grid, inputs, share, rel, _ = vdp
    with tempfile.TemporaryDirectory() as tmp:
        rel.save(Path(tmp) / "r")
        again = Relation.load(Path(tmp) / "r")
    assert again.interface == rel.interface
    rel.certified_for.check_seal(again)
    res, ctl = controller_with_interface(model, grid, inputs, rel, 15, (0, 7))
    rng = np.random.default_rng(2)
    x0 = np.array([-1.2, -1.5])
    bound = float(res.lower_bound(x0))
    assert bound > 0.3
    est = monte_carlo(model, ctl, x0, runs=400, horizon=15, rng=rng)
    assert bound <= est.ci95[1]


def test_where_the_interface_does_not_make_the_error_linear_the_regions_are_used():
    # the input reaches x1 only; x2's row (sin x1) is unmatched and state-dependent
    dyn = SymbolicDynamics(["x1 + 0.1*x2 + u", "x2 + 0.1*sin(x1)"], ["x1", "x2"], ["u"])
    model = System(dyn, GaussianMixture([1.0], [[0.0, 0.0]], [0.2 * np.eye(2)]), Box([-2, -2], [2, 2]),
                   Box([-1], [1]), regions={"target": Box([0, 0], [1, 1])})
    grid = Grid(model.state_space, (40, 40))
    inputs = abstract_inputs(model, (3,), (0.3,))
    iface = CancellingInterface(*model.nominal.symbolic, [0])
    piece = cancelled_piece(iface, model.state_space, model.input_space, grid, 1, [0.3], np.full(2, 0.1))
    assert not exactly_cancelled(piece)
    rel, report = relation_for(model, grid, inputs, 1, 0.3, regions=(4, 4), feedback=(0.3,))
    assert rel.interface is None and report.gridding.n_pieces == 16
    # forced, the construction still certifies it, paying the unmatched spread in the residual, and the
    # relation holds on sampled states of the nonlinear model
    c = cancelled_gridding_coupling(iface, model.state_space, model.input_space, grid, 1,
                                    np.linalg.cholesky(0.2 * np.eye(2))[None], 0.3, feedback=[0.3])
    assert not c.info["exact"] and c.info["residual"][0][1] > residual_halfwidths(grid.widths, 1)[1]
    worst, used = _sampled_invariance(model, grid, inputs, c.D, c.epsilon, c.K, c.F[0], iface,
                                      np.random.default_rng(1))
    assert worst <= 1.0 + 1e-9 and used <= 0.3 * (1 + 1e-12)
    # a coupling with the interface does not become a relation without it
    with pytest.raises(ModelError, match="cancelling interface"):
        c.to_relation()


def test_where_the_interface_cannot_serve_this_epsilon_the_regions_do_and_the_report_says_why(monkeypatch):
    import subsim.coupling.relate as relate

    model = CASES["package-delivery"].system.nominal  # known here; its G is invertible, so the interface applies
    grid = Grid(model.state_space, (30, 30))
    inputs = abstract_inputs(model, (3, 3), (0.1, 0.1))
    assert relation_for(model, grid, inputs, 1, 1.0, regions=(1, 4), feedback=(0.1, 0.1))[0].interface is not None

    def refuse(*args, **kwargs):
        raise ModelError("the share does not cover it", argument="feedback")

    monkeypatch.setattr(relate, "cancelled_gridding_coupling", refuse)
    rel, report = relation_for(model, grid, inputs, 1, 1.0, regions=(1, 4), feedback=(0.1, 0.1))
    assert rel.interface is None and report.gridding.n_pieces == 4
    assert "does not fit this epsilon (the share does not cover it): coupling regions used" in report.why


def test_an_identity_relation_with_an_interface_is_not_composed():
    model = van_der_pol()
    iface = CancellingInterface(*model.nominal.symbolic, [0])
    with pytest.raises(NotImplementedError, match="no interface"):
        Relation(0.1, np.eye(2), 0.0).compose(Relation(0.0, np.eye(2), 0.0, interface=iface))


def test_what_the_construction_does_not_cover_is_refused_or_left_to_the_others():
    model = van_der_pol()
    grid = Grid(model.state_space, (60, 60))
    iface = CancellingInterface(*model.nominal.symbolic, [0])
    with pytest.raises(ModelError, match="positive share"):
        cancelled_piece(iface, model.state_space, model.input_space, grid, 1, [0.0], np.zeros(2))
    # an uncertain model is related by the constructions that pay for Θ, never with this interface
    pd = CASES["package-delivery"].system
    inputs = abstract_inputs(pd.nominal, (3, 3), (0.1, 0.1))
    rel, _ = relation_for(pd, Grid(pd.nominal.state_space, (30, 30)), inputs, 1, 1.0, regions=(1, 4),
                          feedback=(0.1, 0.1))
    assert rel.interface is None
    # without feedback there is nothing to act with: the piecewise coupling serves
    _, how = epsilon_floor(model, grid, abstract_inputs(model, (3,), None), 1, (2, 2), None)
    assert "piecewise-linear" in how
