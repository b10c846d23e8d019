"""Closed-loop simulation of a controlled network and Monte Carlo validation (docs/method.md §7, §8).

Controllers are duck-typed: any object with

- ``initial_state(x0)``: DFA state after reading the label of each initial state,
  ``x0`` of shape (k, n), returns shape (k,);
- ``act(x, q, t)``: external inputs ``u_ext`` of shape (k, m_ext) (and, second,
  anything, e.g. the abstract cells used) for states (k, n) in DFA states (k,) at
  time t; an ``act(x, q)`` without the time (as
  :class:`~subsim.controller.RefinedController`) is accepted too;
- ``update(q, x_next)``: DFA states after reading the labels of the new states;
- ``accepting``: the accepting DFA state.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .._validation import as_rng, check_positive_int
from ..controller.simulate import MonteCarloEstimate, clopper_pearson
from ..errors import ModelError
from ..models.system import System
from ..models.uncertain import UncertainSystem
from .network import Network

__all__ = ["NetworkTrajectories", "simulate_network", "monte_carlo_network"]


@dataclass
class NetworkTrajectories:
    """Runs of a controlled network.

    Attributes
    ----------
    states : dict of str to ndarray of shape (runs, horizon + 1, n_i)
        States of each subsystem; every subsystem is simulated up to the horizon.
    accepted_at : dict of str to ndarray of int, shape (runs,)
        First time the subsystem's DFA accepted, -1 if never. Leaving the state
        space does not stop a run: the guarantee bounds the probability of the
        specification itself (the bound already counts straying beyond the grid
        as failure), so the estimate is of P(ψ within the horizon).
    left_at : dict of str to ndarray of int, shape (runs,)
        First time the subsystem's state was outside its state space before its
        DFA accepted, -1 if never (for diagnosis).
    bound_left_at : dict of (str, int) to ndarray of int, shape (runs,)
        For each wired output ``(source, output)``, the first time it was outside
        its bound C, -1 if never. A guarantee computed from local bounds assumes
        these stay -1 for as long as the successors need the input (see
        :func:`~subsim.network.global_lower_bound`).
    """

    states: dict[str, np.ndarray]
    accepted_at: dict[str, np.ndarray]
    left_at: dict[str, np.ndarray]
    bound_left_at: dict[tuple[str, int], np.ndarray] = field(default_factory=dict)

    @property
    def satisfied(self) -> np.ndarray:
        """Runs in which every subsystem accepted within the horizon, shape (runs,)."""
        acc = list(self.accepted_at.values())
        return np.logical_and.reduce([a >= 0 for a in acc])


def _act_function(controller, name: str):
    """``act(x, q, t)`` of a controller, accepting controllers whose ``act`` takes no time."""
    for attr in ("initial_state", "act", "update", "accepting"):
        if not hasattr(controller, attr):
            raise ModelError(f"controller of {name!r} has no {attr!r}; a controller needs "
                             "initial_state, act, update and accepting", argument="controllers")
    act = controller.act
    try:
        params = inspect.signature(act).parameters.values()
    except (TypeError, ValueError):
        return act
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    if any(p.kind == p.VAR_POSITIONAL for p in params) or len(positional) >= 3:
        return act
    return lambda x, q, t: act(x, q)


def _true_models(network: Network, theta) -> dict[str, System]:
    theta = dict(theta or {})
    subs = network.subsystems
    unknown = set(theta) - set(subs)
    if unknown:
        raise ModelError(f"theta names unknown subsystems {sorted(unknown)}", argument="theta")
    models = {}
    for name, sub in subs.items():
        if isinstance(sub.model, UncertainSystem):
            models[name] = sub.model.at(theta.get(name))
        elif name in theta:
            raise ModelError(f"theta given for {name!r}, whose model has no parameters",
                             argument="theta")
        else:
            models[name] = sub.model
    return models


def _check_x0(network: Network, x0) -> dict[str, np.ndarray]:
    if not isinstance(x0, Mapping):
        raise ModelError("x0 must map each subsystem name to its initial state", argument="x0")
    subs = network.subsystems
    if set(x0) != set(subs):
        raise ModelError(f"x0 must give exactly the subsystems {list(subs)}, got {list(x0)}",
                         argument="x0")
    out = {}
    for name, sub in subs.items():
        v = np.asarray(x0[name], dtype=float)
        n = sub.model.n_states
        if v.shape != (n,) or not np.all(np.isfinite(v)):
            raise ModelError(f"x0[{name!r}] must be a finite array of shape ({n},), got {v.shape}",
                             argument="x0")
        out[name] = v
    return out


def _check_controllers(network: Network, controllers) -> dict[str, object]:
    if not isinstance(controllers, Mapping):
        raise ModelError("controllers must map each subsystem name to its controller",
                         argument="controllers")
    names = list(network.subsystems)
    if set(controllers) != set(names):
        raise ModelError(f"controllers must be given for exactly the subsystems {names}, "
                         f"got {list(controllers)}", argument="controllers")
    return {name: controllers[name] for name in names}


def _dfa_states(q, runs: int, name: str) -> np.ndarray:
    q = np.asarray(q)
    if q.shape != (runs,) or not np.issubdtype(q.dtype, np.integer):
        raise ModelError(f"controller of {name!r} returned DFA states of shape {q.shape} "
                         f"(dtype {q.dtype}); expected integers of shape ({runs},)",
                         argument="controllers")
    return q.astype(np.int64)


def _run(network, controllers, x0, horizon, theta, runs, rng, *, record: bool) -> NetworkTrajectories:
    models = _true_models(network, theta)
    subs = network.subsystems
    names = list(subs)
    acts = {name: _act_function(controllers[name], name) for name in names}
    incoming = {name: network.incoming(name) for name in names}
    bounds = network.bounds

    x = {name: np.tile(x0[name], (runs, 1)) for name in names}
    q, accepted_at, left_at = {}, {}, {}
    for name in names:
        ctl, space = controllers[name], models[name].state_space
        q[name] = _dfa_states(ctl.initial_state(x[name].copy()), runs, name)
        inside = space.contains(x[name])
        accepted_at[name] = np.where(q[name] == ctl.accepting, 0, -1)
        left_at[name] = np.where(~inside, 0, -1)
    states = {}
    if record:
        for name in names:
            states[name] = np.empty((runs, horizon + 1, models[name].n_states))
            states[name][:, 0] = x[name]
    bound_left_at = {key: np.full(runs, -1, dtype=np.int64) for key in bounds}

    def mark_bounds(y, t):
        for (source, k), (lo, hi) in bounds.items():
            out = (y[source][:, k] < lo) | (y[source][:, k] > hi)
            hit = bound_left_at[(source, k)]
            hit[out & (hit < 0)] = t

    for t in range(horizon):
        y = {name: models[name].output(x[name]) for name in names}
        mark_bounds(y, t)
        new = {}
        for name in names:
            sub, model = subs[name], models[name]
            u = np.empty((runs, model.n_inputs))
            ext = list(sub.external)
            if ext:
                u_ext, _ = acts[name](x[name].copy(), q[name].copy(), t)
                u_ext = np.asarray(u_ext, dtype=float)
                if u_ext.shape != (runs, len(ext)):
                    raise ModelError(f"controller of {name!r} returned inputs of shape {u_ext.shape}; "
                                     f"expected ({runs}, {len(ext)}) external inputs",
                                     argument="controllers")
                space = model.input_space
                u[:, ext] = np.clip(u_ext, space.lower[ext], space.upper[ext])
            for i, w in incoming[name].items():
                u[:, i] = y[w.source][:, w.output]
            new[name] = model.step(x[name], u, rng)
        for name in names:
            ctl, space = controllers[name], models[name].state_space
            x[name] = new[name]
            pending = accepted_at[name] < 0
            inside = space.contains(x[name])
            left_at[name][pending & ~inside & (left_at[name] < 0)] = t + 1
            q[name] = _dfa_states(ctl.update(q[name], x[name].copy()), runs, name)
            accepted_at[name][pending & (q[name] == ctl.accepting)] = t + 1
            if record:
                states[name][:, t + 1] = x[name]
    mark_bounds({name: models[name].output(x[name]) for name in names}, horizon)
    return NetworkTrajectories(states, accepted_at, left_at, bound_left_at)


def simulate_network(
    network: Network,
    controllers: Mapping[str, object],
    x0: Mapping[str, object],
    horizon: int,
    *,
    theta: Mapping[str, Mapping[str, float]] | None = None,
    runs: int = 1,
    rng=None,
) -> NetworkTrajectories:
    r"""Simulate the controlled network from ``x0`` for ``horizon`` steps.

    .. math:: u^{ij}_t = y^{ji}_t = C^j_{k} x^j_t,\qquad
              x^i_{t+1} = f^i(x^i_t, u^i_t; \theta^i) + w^i_t

    Parameters
    ----------
    network : Network
    controllers : mapping of str to controller
        One controller per subsystem (see the module docstring).
    x0 : mapping of str to array_like of shape (n_i,)
        Initial state of each subsystem.
    horizon : int
        Number of steps.
    theta : mapping of str to mapping of str to float, optional
        True parameters of the uncertain subsystems (missing ones, and missing
        subsystems, take their nominal values).
    runs : int, default 1
        Independent runs, simulated together (arrays of shape (runs, n)).
    rng : numpy.random.Generator or int, optional
        Source of the noise; the runs are reproducible from a seed.

    Returns
    -------
    NetworkTrajectories

    Raises
    ------
    ModelError
        If ``x0``, ``theta`` or ``controllers`` do not match the network, or a
        controller returns arrays of the wrong shape.

    Notes
    -----
    At each step every subsystem's full input vector is assembled from its
    controller's external inputs (clipped into its input space, as
    :func:`~subsim.controller.simulate` does) and the current outputs of its
    predecessors on its internal inputs (not clipped: this is the real network).
    The noise is drawn subsystem by subsystem in network order. The DFA state is
    updated with the exact label of the new state; the initial DFA state reads
    the label of the initial state.

    A subsystem succeeds when its DFA accepts within the horizon. Leaving its
    state space is recorded (``left_at``) but does not end the run: the
    guarantee bounds P(ψ) itself. Every subsystem keeps running to the horizon
    after it accepted, because its outputs still drive its successors; nothing
    is clipped. The network run satisfies ψ = ⋀ᵢ ψᵢ when every subsystem
    accepted.
    """
    if not isinstance(network, Network):
        raise ModelError("network must be a Network", argument="network")
    horizon = check_positive_int(horizon, "horizon")
    runs = check_positive_int(runs, "runs")
    return _run(network, _check_controllers(network, controllers), _check_x0(network, x0), horizon,
                theta, runs, as_rng(rng), record=True)


def monte_carlo_network(
    network: Network,
    controllers: Mapping[str, object],
    x0: Mapping[str, object],
    *,
    runs: int,
    horizon: int,
    theta: Mapping[str, Mapping[str, float]] | None = None,
    rng=None,
    chunk: int = 20000,
) -> MonteCarloEstimate:
    """Estimate ``P(⋀ᵢ ψᵢ)`` of the controlled network from ``x0``, with a Clopper–Pearson 95 % interval.

    A run succeeds when every subsystem's DFA accepted within the horizon
    (:attr:`NetworkTrajectories.satisfied`).

    Parameters
    ----------
    network, controllers, x0
        As for :func:`simulate_network`.
    runs : int
        Number of runs.
    horizon : int
        Steps per run; long enough that truncation does not matter for
        unbounded specifications (docs/method.md §8).
    theta, rng
        As for :func:`simulate_network`.
    chunk : int, default 20000
        Runs simulated together (memory is linear in it).

    Returns
    -------
    MonteCarloEstimate

    Notes
    -----
    docs/method.md §8. A global lower bound (:func:`~subsim.network.global_lower_bound`)
    is consistent with the simulation iff it is at most the upper end of ``ci95``.
    """
    if not isinstance(network, Network):
        raise ModelError("network must be a Network", argument="network")
    runs = check_positive_int(runs, "runs")
    horizon = check_positive_int(horizon, "horizon")
    chunk = check_positive_int(chunk, "chunk")
    controllers = _check_controllers(network, controllers)
    x0 = _check_x0(network, x0)
    rng = as_rng(rng)
    done, successes = 0, 0
    while done < runs:
        k = min(chunk, runs - done)
        traj = _run(network, controllers, x0, horizon, theta, k, rng, record=False)
        successes += int(traj.satisfied.sum())
        done += k
    return MonteCarloEstimate(successes, runs, horizon, successes / runs, clopper_pearson(successes, runs))
