"""Refined controller, closed-loop simulation and Monte Carlo against the guarantee."""

import numpy as np
import pytest
from scipy import stats

from subsim import Box, GaussianMixture, LinearSystem
from subsim.abstraction import abstract
from subsim.controller import RefinedController, clopper_pearson, monte_carlo, simulate
from subsim.coupling import gridding_coupling
from subsim.errors import ModelError
from subsim.spec import to_dfa
from subsim.synthesis import synthesize


@pytest.fixture(scope="module")
def small_case():
    system = LinearSystem(
        0.8 * np.eye(2), np.eye(2),
        GaussianMixture([0.7, 0.3], [[0.1, 0], [-0.2, 0.1]], 0.09 * np.eye(2)),
        Box([-3, -3], [3, 3]), Box([-1, -1], [1, 1]),
        regions={"p1": Box([1.5, -1], [3, 1]), "p2": Box([0, -3], [0.7, 1])},
    )
    ab = abstract(system, (60, 60), 5)
    c = gridding_coupling(system.A, system.B, ab.residual_halfwidths(), system.noise.cholesky[:1], 0.15)
    dfa = to_dfa("!p2 U p1", system.atoms)
    res = synthesize(ab, dfa, c.to_relation(abstraction=ab), progress=False)
    return system, res, RefinedController.from_result(res)


def test_monte_carlo_never_below_the_bound(small_case):
    system, res, ctl = small_case
    rng = np.random.default_rng(7)
    checked = 0
    for x0 in [(-2, 2), (-2, -2.5), (0.5, 2), (1.2, 0), (-1, 0), (2.0, 0.5)]:
        bound = res.lower_bound(np.array(x0, float))
        mc = monte_carlo(system, ctl, x0, runs=1500, horizon=60, rng=rng)
        assert bound <= mc.ci95[1], (x0, bound, mc)
        checked += bound > 0.1
    assert checked >= 4  # the bound is informative at most of the states


def test_controller_round_trip(small_case, tmp_path):
    system, res, ctl = small_case
    ctl.save(tmp_path / "ctl")
    back = RefinedController.load(tmp_path / "ctl")
    x = np.random.default_rng(0).uniform(-3, 3, size=(100, 2))
    q = ctl.initial_state(x)
    u1, c1 = ctl.act(x, q)
    u2, c2 = back.act(x, q)
    assert np.array_equal(u1, u2) and np.array_equal(c1, c2)
    assert np.array_equal(back.initial_state(x), q)


def test_controller_picks_best_related_cell(small_case):
    system, res, ctl = small_case
    x = np.array([[-1.03, 0.41]])
    q = ctl.initial_state(x)
    _, cell = ctl.act(x, q)
    c = res.grid.centers()
    e = x - c
    rel = np.einsum("ij,jk,ik->i", e, res.D, e) <= res.epsilon**2
    assert res.value[q[0], cell[0]] == res.value[q[0], rel].max()
    assert res.lower_bound(x[0]) == res.value[q[0], cell[0]]


def test_simulation_is_reproducible_and_stops_runs(small_case):
    system, _, ctl = small_case
    a = simulate(system, ctl, [-2.0, 2.0], 40, runs=50, rng=3)
    b = simulate(system, ctl, [-2.0, 2.0], 40, runs=50, rng=3)
    assert np.array_equal(a.states, b.states)
    done = a.accepted_at >= 0
    for i in np.flatnonzero(done):
        t = a.accepted_at[i]
        assert np.all(a.states[i, t:] == a.states[i, t])
        assert system.regions["p1"].contains(a.states[i, t])
    with pytest.raises(ModelError, match="x0"):
        simulate(system, ctl, [1.0, 2.0, 3.0], 5)


@pytest.mark.parametrize("k, n", [(0, 10), (10, 10), (37, 100), (999, 1000)])
def test_clopper_pearson_matches_scipy(k, n):
    ref = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    lo, hi = clopper_pearson(k, n)
    assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12)


def test_diverging_runs_stop_and_count_as_failures(small_case):
    from subsim import System
    from subsim.controller.simulate import FAR_MARGIN

    system, _, ctl = small_case
    # cubic blow-up away from the origin: overflows to inf within a few steps of leaving X
    wild = System(lambda x, u: 0.5 * x + 0.2 * x**3 + u, system.noise, system.state_space, system.input_space,
                  regions=system.regions)
    traj = simulate(wild, ctl, [2.9, 2.9], 30, runs=40, rng=1)
    stopped = traj.stopped_at >= 0
    assert stopped.any() and not traj.satisfied[stopped].any()
    assert np.all(np.isfinite(traj.states))
    far = FAR_MARGIN * system.state_space.widths
    assert np.all(np.abs(traj.states) <= system.state_space.upper + far)
    est = monte_carlo(wild, ctl, [2.9, 2.9], runs=40, horizon=30, rng=1)
    assert est.stopped == int(stopped.sum()) and est.successes == int(traj.satisfied.sum())
