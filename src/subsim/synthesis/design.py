"""Design choices made for the user: ε and the feedback share, by a costed search (issue: ε chosen for the user).

The relation's precision ε trades δ (a small ε leaves the coupling no slack) against the
robust labels (a large ε shrinks every region), and the feedback share k reserved for
``u = û + K e`` trades the slack of the relation against the abstract inputs' range.
:func:`choose_design` tries candidates with a cheap surrogate, a synthesis over a
fraction of the horizon, and runs the full synthesis only for the best few.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..abstraction.abstraction import GridAbstraction, abstract
from ..abstraction.grid import Grid, InputSet, residual_halfwidths
from ..abstraction.labels import live_box
from ..coupling.growing import growing_candidates, growing_relation
from ..coupling.relate import CouplingSetup, floor, relation_for
from ..coupling.report import CouplingReport
from ..coupling.relation import Relation
from ..errors import InfeasibleCouplingError, ModelError
from ..geometry import Box
from ..models.system import System
from ..models.uncertain import UncertainSystem
from ..parallel import run_tasks
from ..spec.dfa import DFA
from .value_iteration import SynthesisResult, synthesize

__all__ = ["Design", "DesignSearch", "GrowingSearch", "choose_design", "choose_growing", "search_growing",
           "abstract_inputs", "distinct_gains", "growing_finalists", "growing_shares"]

#: Multiples of the smallest feasible ε tried for each feedback share.
EPSILON_FACTORS = (1.1, 1.4)
#: Feedback shares tried (fraction of each input's range reserved for K e).
FEEDBACK_SHARES = (0.05, 0.1)
#: Shares of each input's half-range the growing search tries when the problem says "auto"
#: (a cancelling interface needs more room than a plain gain).
GROWING_SHARES = (0.1, 0.2, 0.35)
#: Candidates of each share the growing search synthesises (one per distinct gain).
GROWING_FINALISTS = 5


def epsilon_text(epsilon) -> str:
    """ε for a message: one number, or one per axis.

    Parameters
    ----------
    epsilon : float or sequence of float
    """
    if np.ndim(epsilon) == 0:
        return f"{float(epsilon):.4g}"
    return "(" + ", ".join(f"{float(e):.4g}" for e in epsilon) + ")"


def abstract_inputs(system: System, levels, feedback: Sequence[float] | None = None) -> np.ndarray:
    """The abstract input set: levels per axis of U, shrunk by the feedback share if any.

    With the interface ``u = û + K e`` and ``|(K e)_j| ≤ k_j`` on the relation, the
    abstract inputs lie in ``[lo_j + k_j, hi_j − k_j]`` so that every applied input
    stays in U.

    Parameters
    ----------
    system : System
        The (nominal) model, for its input space U.
    levels : int or sequence of int
        Levels per input axis.
    feedback : sequence of float, optional
        The share ``k_j`` of each input reserved for ``K e``.
    """
    box = system.input_space
    if feedback is not None:
        k = np.asarray(feedback, dtype=float)
        if np.any(k < 0) or np.any(2 * k >= box.widths):
            raise ModelError(f"feedback share {k.tolist()} must be >= 0 and leave part of {box!r}",
                             argument="feedback")
        box = Box(box.lower + k, box.upper - k)
    return InputSet.from_levels(box, levels).points


@dataclass
class Design:
    """One candidate: precision, feedback share, and what it gave.

    Parameters
    ----------
    epsilon : float or tuple of float
        The precision ε (or one per output axis).
    feedback : tuple of float or None
        The feedback share.
    surrogate : float, optional
        Mean bound of the short-horizon surrogate.
    bound : float, optional
        Mean bound of the full synthesis (finalists only).
    delta_max : float, optional
        Largest δ of its relation.
    coupling : str
        The construction that gave the relation.
    error : str, optional
        Why the candidate failed, if it did.
    """

    epsilon: float
    feedback: tuple | None
    surrogate: float | None = None
    bound: float | None = None
    delta_max: float | None = None
    coupling: str = ""
    error: str | None = None

    def to_dict(self) -> dict:
        return {"epsilon": self.epsilon, "feedback": None if self.feedback is None else list(self.feedback),
                "surrogate_mean_bound": self.surrogate, "mean_bound": self.bound, "delta_max": self.delta_max,
                "coupling": self.coupling, "error": self.error}


@dataclass
class DesignSearch:
    """Outcome of :func:`choose_design`: the best design, its artefacts, and the cost.

    Attributes
    ----------
    best : Design
        The chosen candidate.
    relation : Relation
        Its relation.
    report : CouplingReport
        The account of the construction that built its relation (which one ran, why, its δ).
    abstraction : GridAbstraction
        Its abstraction.
    result : SynthesisResult
        Its synthesis.
    candidates : list of Design
        Every candidate tried.
    seconds : dict of str to float
        Time spent: ``surrogates``, ``finalists``, ``total``.
    """

    best: Design
    relation: Relation
    report: CouplingReport
    abstraction: GridAbstraction
    result: SynthesisResult
    candidates: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"best": self.best.to_dict(), "candidates": [c.to_dict() for c in self.candidates],
                "seconds": self.seconds}


def epsilon_floor(model, grid: Grid, inputs, subcells: int, regions, share,
                  coupling: str = "joint") -> tuple[float, str]:
    """The smallest feasible ε of the relation :func:`~subsim.coupling.relation_for` builds, and how.

    The floor of the construction ``coupling`` for an uncertain model (the joint one by
    default; the transitive one is bounded by the nominal model's gridding coupling), the
    gridding construction's for a known one (the residual's output norm for a linear system,
    the piecewise-linear coupling's limit for other symbolic dynamics):
    :func:`~subsim.coupling.relate.floor`; ``inf`` if none.

    Parameters
    ----------
    model : System or UncertainSystem
    grid : Grid
    inputs : InputSet or array_like of shape (U, m)
        The abstract inputs.
    subcells : int
    regions : sequence of int or None
        Coupling regions per axis.
    share : sequence of float or None
        The feedback share per input.
    coupling : str, default "joint"
        The construction of an uncertain model.

    Returns
    -------
    epsilon : float
    how : str
    """
    setup = _setup(model, grid, inputs, subcells, regions, share)
    return floor(setup, coupling if setup.uncertain else "gridding")


def _setup(model, grid: Grid, inputs, subcells: int, regions, share) -> CouplingSetup:
    return CouplingSetup(model, grid, inputs if isinstance(inputs, InputSet) else InputSet(np.atleast_2d(inputs)),
                         subcells, regions=None if regions is None else tuple(regions),
                         feedback=None if share is None else tuple(share))


def _epsilon_floor(model, grid: Grid, inputs, subcells, regions, share, coupling) -> float:
    """Where the search's ε candidates start: the floor of the construction, or the residual's norm."""
    base = float(np.linalg.norm(residual_halfwidths(grid.widths, subcells)))
    setup = _setup(model, grid, inputs, subcells, regions, share)
    if coupling == "joint" and setup.uncertain:
        try:
            found = floor(setup, "joint")[0]
        except ModelError:
            return base
        # a deviation too large to carry at any ε: the candidates then pay it (carry="auto")
        return found if np.isfinite(found) else base
    if coupling not in ("joint", "transitive"):
        # a registered construction of its own: its floor, where it knows one
        found = floor(setup, coupling)[0]
        return found if np.isfinite(found) else base
    # the nominal model's gridding floor: the largest output norm of the residual box (C included) for
    # a linear model, above it by the linearisation remainder for other symbolic dynamics
    return floor(_setup(setup.nominal, grid, inputs, subcells, regions, share), "gridding")[0]


def _surrogate(model, dfa: DFA, grid: Grid, subcells: int, regions, coupling: str, short: int, points,
               ab: GridAbstraction, eps: float, share):
    """One candidate's surrogate: (mean bound over ``short`` steps, δ max, coupling), or why it is infeasible."""
    try:
        rel, report = relation_for(model, grid, ab.inputs.points, subcells, eps, regions=regions, feedback=share,
                                   coupling=coupling, tighten=False)
    except InfeasibleCouplingError as exc:
        return str(exc).split(";")[0]
    res = synthesize(ab, dfa, rel, horizon=short, progress=False, model=model)
    return float(np.mean(res.lower_bound(points))), rel.delta_max, report.construction


def choose_design(model: System | UncertainSystem, dfa: DFA, grid: Sequence[int], input_levels, points, *,
                  horizon: int, subcells: int = 1, regions=None, coupling: str = "joint",
                  epsilons: Sequence[float] | None = None, feedbacks: Sequence | None = None,
                  surrogate_fraction: float = 0.2, finalists: int = 1, log=None, client=None) -> DesignSearch:
    r"""Pick ε and the feedback share that maximise the mean bound at ``points``.

    Parameters
    ----------
    model : System or UncertainSystem
    dfa : DFA
    grid : sequence of int
        Cells per axis.
    input_levels : sequence of int
        Input levels per axis.
    points : array_like of shape (k, n)
        Initial states whose mean bound is maximised.
    horizon : int
        Horizon H of the guarantee.
    subcells, regions, coupling
        As for :func:`~subsim.coupling.relation_for`.
    epsilons : sequence of float, optional
        Candidate ε; default :data:`EPSILON_FACTORS` times the smallest feasible ε of
        each feedback share.
    feedbacks : sequence, optional
        Candidate feedback shares (a float per input axis, a tuple, or None for K = 0);
        default :data:`FEEDBACK_SHARES`.
    surrogate_fraction : float, default 0.2
        The surrogate is the synthesis over this fraction of the horizon (at least one
        step), on the full abstraction, with the relation's per-piece shifts not tightened
        (``tighten=False``, a sound but larger δ).
    finalists : int, default 1
        Candidates that get the full synthesis (the winner's is the run's synthesis, so
        with 1 the search costs only the surrogates and one more coupling).
    log : callable, optional
        Progress messages.
    client : dask.distributed.Client or str, optional
        Run the candidates' surrogates as tasks on this cluster (or scheduler address);
        the outcome is that of the serial search.

    Returns
    -------
    DesignSearch
        The winner's relation, abstraction and full synthesis (the run reuses them), the
        candidates with their surrogate and full bounds, and the seconds spent on each
        part (``surrogates``, ``finalists``, ``total``).

    Raises
    ------
    ModelError
        If no candidate is feasible (the message lists why each failed).

    Notes
    -----
    Every candidate's bound is a sound lower bound for its own (ε, K); choosing the
    best of them after looking at the bounds keeps each sound, because the statement is
    made for the controller of the chosen design only.
    """
    start = time.perf_counter()
    nominal = model.nominal
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    grid_obj = Grid(nominal.state_space, grid)
    m = nominal.n_inputs
    shares = FEEDBACK_SHARES if feedbacks is None else feedbacks
    shares = [None if s is None else tuple(np.broadcast_to(np.asarray(s, dtype=float), (m,)).tolist())
              for s in shares]
    short = max(1, int(round(horizon * surrogate_fraction)))
    candidates, tasks, abstractions = [], [], {}
    for share in shares:
        inputs = abstract_inputs(nominal, input_levels, share)
        if epsilons is None:
            floor = _epsilon_floor(model, grid_obj, inputs, subcells, regions, share, coupling)
            eps_list = [float(f * floor) for f in EPSILON_FACTORS] if np.isfinite(floor) else []
        else:
            eps_list = [float(e) if np.ndim(e) == 0 else tuple(float(v) for v in e) for e in epsilons]
        if eps_list:
            abstractions[share] = (inputs, abstract(nominal, grid, inputs, subcells=subcells,
                                                    n_dfa_states=dfa.n_states, horizon=horizon,
                                                    varying_dfa_states=dfa.varying_per_step(horizon)))
        for eps in eps_list:
            candidates.append(Design(eps, share))
            tasks.append((abstractions[share][1], eps, share))
    # the candidates are independent: on a cluster each is one task
    outcomes = run_tasks(client, _surrogate, tasks, shared=(model, dfa, grid_obj, subcells, regions, coupling,
                                                            short, pts))
    kept = []
    for cand, outcome in zip(candidates, outcomes):
        if isinstance(outcome, str):
            cand.error = outcome
            continue
        cand.surrogate, cand.delta_max, cand.coupling = outcome
        inputs, ab = abstractions[cand.feedback]
        kept.append((cand, inputs, ab))
        if log:
            log(f"  design eps={epsilon_text(cand.epsilon)} feedback={cand.feedback}: delta_max {cand.delta_max:.3g}, "
                f"{short}-step surrogate {cand.surrogate:.4f}")
    t_surrogate = time.perf_counter() - start
    if not kept:
        raise ModelError("no design candidate is feasible: " + "; ".join(
            f"eps={epsilon_text(c.epsilon)}, feedback={c.feedback}: {c.error}" for c in candidates), argument="epsilon")
    kept.sort(key=lambda item: -item[0].surrogate)
    best = None
    for cand, inputs, ab in kept[:max(1, finalists)]:
        rel, report = relation_for(model, grid_obj, inputs, subcells, cand.epsilon, regions=regions,
                                   feedback=cand.feedback, coupling=coupling)
        cand.delta_max = rel.delta_max
        res = synthesize(ab, dfa, rel, horizon=horizon, progress=False, model=model)
        cand.bound = float(np.mean(res.lower_bound(pts)))
        if log:
            log(f"  finalist eps={epsilon_text(cand.epsilon)} feedback={cand.feedback}: mean bound {cand.bound:.4f}")
        if best is None or cand.bound > best[0].bound:
            best = (cand, rel, report, ab, res)
    seconds = {"surrogates": t_surrogate, "finalists": time.perf_counter() - start - t_surrogate,
               "total": time.perf_counter() - start}
    cand, rel, report, ab, res = best
    return DesignSearch(cand, rel, report, ab, res, candidates, seconds)


def choose_growing(model: System | UncertainSystem, grid: Sequence[int], input_levels, *, horizon: int,
                   subcells: int = 1, feedbacks: Sequence | None = None, region_widths=None):
    """The feedback share whose growing relation (docs/method.md §5.5) grows least over the horizon.

    The growth ``Σ_t Σ_i h_{t,i} / w_i`` (w the narrowest labelled box per axis) is the
    surrogate: a growing relation pays nothing in δ, so its bound is set by how much the
    labels shrink. No synthesis is needed to rank the candidates.

    Parameters
    ----------
    model : System or UncertainSystem
        The model.
    grid : sequence of int
        Cells per axis.
    input_levels : int or sequence of int
        Levels per input axis.
    horizon : int
        Finite horizon H.
    subcells : int, default 1
        Sub-cell snapping factor s.
    feedbacks : sequence, optional
        Candidate feedback shares (default :data:`FEEDBACK_SHARES`).
    region_widths : array_like of shape (p,), optional
        Narrowest labelled box per output axis (default from the model's regions).

    Returns
    -------
    share : tuple of float or None
    relation : GrowingRelation
    rows : list of dict
        Per candidate: ``feedback``, ``growth`` and the final half-widths ``hH``.
    """
    nominal = model.nominal
    grid_obj = Grid(nominal.state_space, grid)
    widths = nominal.narrowest_region_widths() if region_widths is None else np.asarray(region_widths, dtype=float)
    m = nominal.n_inputs
    rows, best = [], None
    for share in FEEDBACK_SHARES if feedbacks is None else feedbacks:
        share = None if share is None else tuple(np.broadcast_to(np.asarray(share, dtype=float), (m,)).tolist())
        inputs = abstract_inputs(nominal, input_levels, share)
        rel = growing_relation(model, grid_obj, inputs, subcells, horizon, feedback=share, region_widths=widths)
        growth = float(np.sum(rel.halfwidths[1:] / widths))
        rows.append({"feedback": None if share is None else list(share), "growth": growth,
                     "hH": rel.halfwidths[-1].tolist()})
        if best is None or growth < best[0]:
            best = (growth, share, rel)
    return best[1], best[2], rows


@dataclass
class GrowingSearch:
    """Outcome of :func:`search_growing`: the growing relation with the best bound, and what it cost.

    Attributes
    ----------
    share : tuple of float or None
        The feedback share chosen.
    relation : GrowingRelation
    rows : list of dict
        Per candidate: ``feedback``, ``growth``, ``hH``, and ``bound`` where it was synthesised.
    abstraction : GridAbstraction
        The abstraction the chosen relation was synthesised on.
    result : SynthesisResult
        Its synthesis over the whole horizon.
    seconds : float
    """

    share: tuple | None
    relation: object
    rows: list
    abstraction: GridAbstraction
    result: SynthesisResult
    seconds: float


def distinct_gains(relations: list) -> list:
    """The least-growing relation of each distinct gain (the coordinates of one gain barely differ).

    Parameters
    ----------
    relations : list of GrowingRelation
        Candidates, least-growing first (:func:`~subsim.coupling.growing.growing_candidates`);
        gains equal to 6 decimals count as one.
    """
    seen, out = set(), []
    for rel in relations:
        key = None if rel.K is None else tuple(np.round(np.asarray(rel.K).ravel(), 6))
        if key not in seen:
            seen.add(key)
            out.append(rel)
    return out


def growing_shares(nominal: System, feedbacks: Sequence | None = None) -> list:
    """The feedback shares a growing search tries: ``feedbacks``, or :data:`GROWING_SHARES` of each input's half-range.

    Parameters
    ----------
    nominal : System
    feedbacks : sequence, optional
        The shares to try (each a number, a per-input sequence or None).
    """
    half = 0.5 * nominal.input_space.widths
    return [tuple((f * half).tolist()) for f in GROWING_SHARES] if feedbacks is None else list(feedbacks)


def growing_finalists(model: System | UncertainSystem, grid: Grid, input_levels, subcells: int, horizon: int, share,
                      *, region_widths=None, finalists: int = GROWING_FINALISTS, domain=None,
                      mean_levels=None, parameter_levels=None) -> tuple:
    """What a growing search synthesises at one share: the least-growing relation of each distinct gain.

    Parameters
    ----------
    model : System or UncertainSystem
    grid : Grid
    input_levels : int or sequence of int
    subcells, horizon : int
    share : float, sequence of float or None
        The feedback share (broadcast to every input).
    region_widths : array_like of shape (n,), optional
        What the boxes' growth is weighed against (default the narrowest regions).
    finalists : int, default :data:`GROWING_FINALISTS`
        At most this many candidates (at least one).
    domain : Box, optional
        The specification's :func:`~subsim.abstraction.labels.live_box`
        (:func:`~subsim.coupling.growing.growing_candidates`).
    mean_levels : MeanLevels, optional
    parameter_levels : ParameterLevels, optional
        Levels of Θ the relations carry (docs/method.md §5.9).

    Returns
    -------
    share : tuple of float or None
        The share, one entry per input.
    inputs : ndarray
        The abstract input points the share leaves (:func:`abstract_inputs`).
    candidates : list of GrowingRelation

    Raises
    ------
    ModelError
        Where the interface does not fit in the share, or no form covers the model.
    """
    nominal = model.nominal
    share = None if share is None else tuple(np.broadcast_to(np.asarray(share, dtype=float),
                                                             (nominal.n_inputs,)).tolist())
    inputs = abstract_inputs(nominal, input_levels, share)
    widths = nominal.narrowest_region_widths() if region_widths is None else region_widths
    found = growing_candidates(model, grid, inputs, subcells, horizon, feedback=share, region_widths=widths,
                               domain=domain, mean_levels=mean_levels, parameter_levels=parameter_levels)
    return share, inputs, distinct_gains(found)[:max(1, finalists)]


def search_growing(model: System | UncertainSystem, dfa: DFA, grid: Sequence[int], input_levels, points, *,
                   horizon: int, subcells: int = 1, feedbacks: Sequence | None = None, region_widths=None,
                   finalists: int = GROWING_FINALISTS, log=None, mean_levels=None,
                   parameter_levels=None) -> GrowingSearch:
    """The growing relation whose synthesis gives the best mean bound at ``points``.

    The growth of the boxes ranks a share's interfaces (gain and coordinates,
    :func:`~subsim.coupling.growing.growing_candidates`), but it weighs a box's axes against
    the regions, not against what the specification needs: a deadbeat gain with a wide
    velocity box and no feedback with a long position box can trade places. So the
    ``finalists`` least-growing candidates of each share are synthesised over the whole
    horizon on that share's abstraction (built once per share) and the best mean bound wins.

    Parameters
    ----------
    model : System or UncertainSystem
    dfa : DFA
    grid : sequence of int
    input_levels : int or sequence of int
    points : array_like of shape (P, n)
        The initial states whose mean bound is maximised.
    horizon : int
    subcells : int, default 1
    feedbacks : sequence, optional
        Candidate feedback shares (default :data:`GROWING_SHARES` of each input's
        half-range, and no feedback); a share the interface does not fit in is skipped,
        and said in the rows.
    region_widths : array_like of shape (n,), optional
    finalists : int, default :data:`GROWING_FINALISTS`
        Candidates synthesised per share, one per distinct gain.
    log : callable, optional
        Receives one line per candidate.
    mean_levels : MeanLevels, optional
    parameter_levels : ParameterLevels, optional
        Levels of Θ every candidate carries; the abstractions are robust over them
        (docs/method.md §5.9).

    Returns
    -------
    GrowingSearch
    """
    start = time.perf_counter()
    nominal = model.nominal
    grid_obj = Grid(nominal.state_space, grid)
    widths = nominal.narrowest_region_widths() if region_widths is None else np.asarray(region_widths, dtype=float)
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    # the deviation and the enclosures only where the specification's runs go on (docs/method.md §5.5)
    domain = live_box(dfa, nominal.regions)
    rows, best = [], None
    refused = None

    def attempt(share):
        nonlocal best, refused
        try:
            share, inputs, candidates = growing_finalists(model, grid_obj, input_levels, subcells, horizon, share,
                                                          region_widths=widths, finalists=finalists, domain=domain,
                                                          mean_levels=mean_levels,
                                                          parameter_levels=parameter_levels)
        except ModelError as exc:
            if feedbacks is not None and len(feedbacks) == 1:
                raise
            # a share the interface does not fit in: the others may; said in the rows
            refused = exc
            rows.append({"feedback": None if share is None else list(share), "error": str(exc)})
            return
        # a growing relation's δ is one number per step: no δ per (cell, input) to hold
        ab = abstract(nominal, grid, inputs, subcells=subcells, n_dfa_states=dfa.n_states, horizon=horizon,
                      pair_delta=False, varying_dfa_states=dfa.varying_per_step(horizon),
                      mean_offsets=candidates[0].mean_offsets,
                      level_systems=candidates[0].level_systems(model))
        for rel in candidates:
            res = synthesize(ab, dfa, rel, horizon=horizon, progress=False, model=model)
            bound = float(np.mean(res.lower_bound(pts)))
            growth = float(np.sum(rel.halfwidths[1:] / widths))
            rows.append({"feedback": None if share is None else list(share), "growth": growth,
                         "hH": rel.halfwidths[-1].tolist(), "bound": bound})
            if log:
                log(f"  growing feedback={share} h_H={np.round(rel.halfwidths[-1], 4).tolist()}: mean bound "
                    f"{bound:.4f}")
            if best is None or bound > best[0] + 1e-12:
                best = (bound, share, rel, ab, res)

    for share in growing_shares(nominal, feedbacks):
        attempt(share)
    if feedbacks is None:
        # without feedback too: a gain need not pay for the input range it takes (the autonomous vehicle's
        # ∂f/∂u spans 0 over U, so its best gain is 0 on a narrower input set), and no share may fit at all
        attempt(None)
    if best is None:
        raise refused
    _, share, rel, ab, res = best
    return GrowingSearch(share, rel, rows, ab, res, time.perf_counter() - start)
