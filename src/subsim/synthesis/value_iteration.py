"""Robust value iteration on the product of the grid abstraction and the DFA (docs/method.md §6)."""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..abstraction.abstraction import GridAbstraction
from ..abstraction.grid import Grid
from ..abstraction.labels import live_box
from ..abstraction.memory import AUTO_FLOAT32_BYTES
from ..abstraction.related import RelatedCells
from ..coupling.growing import GrowingRelation
from ..coupling.interface import CancellingInterface
from ..coupling.reduction import ReductionRelation
from ..coupling.relation import Relation
from ..errors import ModelError
from ..geometry import Region, letters
from ..io import check_header, file_digest, header, read_npz, write_json, write_npz
from ..spec.dfa import DFA
from .bellman import robust_step, successor_worst
from .staged import StagedArray, npz_fields


__all__ = [
    "AUTO_FLOAT32_BYTES",
    "SynthesisProblem",
    "RobustValueIteration",
    "SCCReport",
    "SynthesisResult",
    "solve",
    "synthesize",
]


@dataclass(frozen=True)
class SynthesisProblem:
    """Everything the synthesis needs: the abstraction, the DFA of the spec and the relation.

    Parameters
    ----------
    abstraction : GridAbstraction
    dfa : DFA
        Its atoms must be region names of the abstraction's system.
    relation : Relation
        ε (for the robust labels) and δ over (cell, input), scalar or array. It must
        carry the :class:`~subsim.coupling.Certification` of the abstraction it was
        certified for (relations from :func:`~subsim.coupling.relation_for` or
        ``coupling.to_relation`` do).
    allow_uncertified : bool, default False
        Accept a relation without a certification (one built by hand). The bound is
        then only as sound as the user's own proof of that relation.
    model : System or UncertainSystem, optional
        The model class the bound is claimed for. If given, the relation must have been
        certified for exactly this class (Θ, noise, dynamics); either way the result
        records the class its relation covers (``SynthesisResult.covers``).

    Raises
    ------
    ModelError
        If the atoms are not regions, δ does not broadcast, the relation carries no
        certification (and ``allow_uncertified`` is False), it was certified for
        another grid, sub-cell count, input set, nominal model or feedback, or for
        another model class than ``model``.
    """

    abstraction: GridAbstraction
    dfa: DFA
    relation: Relation | GrowingRelation
    allow_uncertified: bool = False
    model: object = None

    def __post_init__(self):
        missing = [a for a in self.dfa.atoms if a not in self.abstraction.system.regions]
        if missing:
            raise ModelError(
                f"the specification uses atoms {missing} that are not regions of the system "
                f"(regions: {list(self.abstraction.system.regions)})",
                argument="dfa",
            )
        shape = (self.abstraction.n_cells, self.abstraction.n_inputs)
        try:
            if not isinstance(self.relation, GrowingRelation):
                np.broadcast_to(self.relation.delta, shape)
        except ValueError:
            raise ModelError(
                f"relation.delta has shape {np.shape(self.relation.delta)}, "
                f"which does not broadcast to (cells, inputs) = {shape}",
                argument="relation",
            ) from None
        cert = self.relation.certified_for
        if cert is None:
            if not self.allow_uncertified:
                raise ModelError(
                    "the relation carries no certification of the abstraction it holds for (was it "
                    "built by hand?); build it with subsim.relation_for(...) or coupling.to_relation(...), "
                    "or pass allow_uncertified=True if you have proven it yourself",
                    argument="relation")
        else:
            cert.check(self.abstraction, self.relation)
        if self.model is not None:
            if cert is None:
                raise ModelError("the relation carries no certification, so nothing shows which model class it "
                                 "holds for; do not pass model with a hand-built relation", argument="model")
            cert.check_model(self.model)


@dataclass(frozen=True)
class RobustValueIteration:
    """Options of the robust value iteration.

    Parameters
    ----------
    tolerance : float, default 1e-6
        Stop a DFA component when the sup-norm change of a sweep is below it.
    max_iterations : int, default 10000
        Sweep cap per DFA component.
    improvement_tolerance : float, default 1e-12
        A cell's value and action change only when the new value exceeds the
        old one by more than this (see Notes of :func:`solve`).
    progress : bool, default True
        Show a progress bar.
    horizon : int, optional
        Finite horizon H: compute the probability of acceptance within H steps,
        with a time-indexed policy. None (default) is the unbounded problem.
    hold : bool, default False
        With a horizon: after acceptance the state must still stay in X until the
        horizon ends (a network predecessor keeping the bound its successors rely
        on, docs/method.md §7). The accepting state's value is then the probability of
        staying in X for the remaining steps instead of 1.
    value_storage : {"auto", "float64", "float32"}, default "auto"
        Storage of the per-stage values of a finite horizon (the refined controller
        needs them all). float32 values are rounded down and each stage is computed
        from the stored previous one, so they stay a sound lower bound, at most
        ``H · 2⁻²⁴`` (6e-8 per step) below the float64 values (docs/soundness.md,
        "Stored values in float32"). "auto" stores float32 once float64 storage would
        exceed ``AUTO_FLOAT32_BYTES`` (128 MiB). Only the DFA states whose rows vary
        are stored either way.
    """

    tolerance: float = 1e-6
    max_iterations: int = 10000
    improvement_tolerance: float = 1e-12
    progress: bool = True
    horizon: int | None = None
    hold: bool = False
    value_storage: str = "auto"

    def __post_init__(self):
        if self.value_storage not in ("auto", "float64", "float32"):
            raise ModelError(f"value_storage must be 'auto', 'float64' or 'float32', got {self.value_storage!r}",
                             argument="value_storage")
        if self.horizon is not None and (not isinstance(self.horizon, (int, np.integer)) or self.horizon < 1):
            raise ModelError(f"horizon must be a positive integer, got {self.horizon!r}", argument="horizon")
        if self.hold and self.horizon is None:
            raise ModelError("hold needs a finite horizon (staying in X forever has probability 0 "
                             "under unbounded noise)", argument="hold")


@dataclass
class SCCReport:
    """Convergence of one strongly connected component of the DFA.

    Parameters
    ----------
    states : list of int
        The DFA states of the component.
    iterations : int
        Sweeps made.
    last_change : float
        Sup-norm change of the last sweep.
    converged : bool
        Whether the change fell below the tolerance (False: stopped at the cap).
    seconds : float
        Time spent.
    """

    states: list[int]
    iterations: int
    last_change: float
    converged: bool
    seconds: float


@dataclass
class SynthesisResult:
    """Value function, policy and convergence report of a robust synthesis.

    Attributes
    ----------
    grid : Grid
        The abstraction's grid.
    inputs : ndarray of shape (n_choices, m_ext)
        The controller's input choices (external components only).
    dfa : DFA
        The specification's automaton.
    epsilon : float
        Precision ε of the relation.
    D : ndarray of shape (n, n)
        Metric of the relation ``eᵀ D e ≤ ε²``.
    value : ndarray of shape (n_dfa_states, n_cells), or StagedArray of shape (H + 1, n_dfa_states, n_cells)
        ``V(q, x̂)``: lower bound on the probability of satisfying the spec from a
        concrete state related to ``x̂`` whose DFA state (after reading its own
        label) is ``q``. With a finite horizon H, ``value[k]`` (a full
        ``(n_dfa_states, n_cells)`` array) has k steps to go; ``np.asarray(value)``
        gives all stages.
    policy : ndarray of int, or StagedArray, same shape as ``value``
        Index of the controller's abstract input (a row of ``inputs``).
    reports : list of SCCReport
        Convergence of each strongly connected component of the DFA.
    regions : dict of str to Region
        The labelled regions (the DFA's atoms).
    output_matrix : ndarray of shape (p, n), optional
        Output map C (None: identity).
    K : ndarray of shape (m_ext, n), optional
        Interface gain of ``u = û + K e`` (None: K = 0).
    horizon : int or None
        The finite horizon, or None.
    output_precision : ndarray of shape (p,), optional
        Per-axis precisions of the relation (None: the scalar ε).
    halfwidths : ndarray of shape (H + 1, n), optional
        Per-step half-widths of a growing relation (None otherwise).
    transform : ndarray of shape (n, n), optional
        T of a growing relation's parallelotopes ``|T e| ≤ z_t`` (None: the boxes are the relation).
    zwidths : ndarray of shape (H + 1, n), optional
        ``z_t``, with ``transform``.
    interface : CancellingInterface, optional
        The nonlinearity the controller cancels (docs/method.md §5.7).
    reduction : ReductionRelation, optional
        The bound between a full model and the reduced model the grid is of
        (docs/method.md §5.8): :meth:`lower_bound` then takes full states.
    covers : dict or None
        The model class the bound holds for, from the relation's certification
        (:func:`~subsim.coupling.certificate.model_class`: Θ, the noise, the dynamics);
        None for a hand-built relation.
    """

    grid: Grid
    inputs: np.ndarray
    dfa: DFA
    epsilon: float
    D: np.ndarray
    value: np.ndarray
    policy: np.ndarray
    reports: list[SCCReport]
    regions: dict = field(default_factory=dict)
    output_matrix: np.ndarray | None = None
    K: np.ndarray | None = None
    horizon: int | None = None
    output_precision: np.ndarray | None = None
    halfwidths: np.ndarray | None = None
    covers: dict | None = None
    transform: np.ndarray | None = None
    zwidths: np.ndarray | None = None
    interface: object | None = None
    reduction: object | None = None

    @property
    def label_precision(self):
        """What the robust labels used: ε, or the per-axis precisions (docs/method.md §5.6)."""
        return self.epsilon if self.output_precision is None else self.output_precision

    @property
    def final_value(self) -> np.ndarray:
        """``V`` with the full horizon to go, shape (n_dfa_states, n_cells)."""
        return self.value if self.horizon is None else self.value[self.horizon]

    @property
    def converged(self) -> bool:
        return all(r.converged for r in self.reports)

    @property
    def iterations(self) -> int:
        return sum(r.iterations for r in self.reports)

    def initial_states(self, x0) -> np.ndarray:
        """DFA state after reading the exact label of each initial state.

        Parameters
        ----------
        x0 : array_like of shape (k, n)
            Initial states (of the full model, for a reduced one).
        """
        x0 = np.atleast_2d(np.asarray(x0, dtype=float))
        C = self._C() if self.reduction is None else self.reduction.reduction.C
        return self.dfa.transitions[self.dfa.initial, letters({a: self.regions[a] for a in self.dfa.atoms}, x0 @ C.T)]

    def _C(self) -> np.ndarray:
        return np.eye(self.grid.dim) if self.output_matrix is None else self.output_matrix

    def lower_bound(self, x0) -> np.ndarray | float:
        """Guaranteed lower bound on the satisfaction probability from ``x0``.

        Parameters
        ----------
        x0 : array_like of shape (n,) or (k, n)
            Initial states of the concrete system (the full model's, for a reduced one).

        Returns
        -------
        float or ndarray of shape (k,)
            ``max {V(q, x̂) : (x0 − x̂)ᵀD(x0 − x̂) ≤ ε²}`` with ``q = τ(q0, L(h(x0)))``
            (docs/method.md §6); 0 where no grid state is related. For a reduced model the
            grid states are those related to ``x_r0`` (:meth:`ReductionRelation.initial_reduced`),
            the reduction's δ is subtracted, and it is 0 where the initial-error budget does
            not cover ``x0``.
        """
        arr = np.asarray(x0, dtype=float)
        pts = np.atleast_2d(arr)
        dim = self.grid.dim if self.reduction is None else self.reduction.reduction.P.shape[0]
        if pts.shape[1] != dim:
            raise ModelError(f"x0 must have {dim} coordinates, got {pts.shape[1]}", argument="x0")
        q = self.initial_states(pts)
        if self.reduction is not None:
            pts, covered = self.reduction.initial_reduced(pts)
        finder = RelatedCells(self.grid, self.D, self.epsilon,
                              halfwidths=None if self.halfwidths is None else self.halfwidths[0],
                              transform=self.transform, zwidths=None if self.zwidths is None else self.zwidths[0])
        _, best = finder.best(pts, self.final_value, q)
        if self.reduction is not None:
            best = np.where(covered, self.reduction.bound(best), 0.0)
        return float(best[0]) if arr.ndim == 1 else best

    def value_map(self, labelling) -> np.ndarray:
        """Per-cell bound for the initial DFA state with the worst letter of L_ε (for figures).

        Parameters
        ----------
        labelling : RobustLabelling
            Robust labels of the cells.

        Notes
        -----
        For a reduced model the map is over the reduced states, with the reduction's δ
        subtracted (a full state's bound is that of the cell its ``x_r0`` is related to).
        """
        values = labelling.worst_case(self.final_value, self.dfa.transitions, self.dfa.initial)
        return values if self.reduction is None else self.reduction.bound(values)

    def save(self, path: str | Path, arrays_in: str | Path | None = None) -> None:
        """Write ``path`` (npz arrays) and ``path`` with suffix .json (metadata).

        Parameters
        ----------
        path : str or Path
            Destination of the npz file.
        arrays_in : str or Path, optional
            An npz file that already holds this result's arrays: the controller built from it
            and saved by :meth:`RefinedController.save`. Then only the .json is written, naming
            that file (relative to it) and its SHA-256, and :meth:`load` reads the arrays from
            there: a run stores its value function and policy once. (On another drive than
            ``path``, the arrays are written to ``path`` instead.)

        Raises
        ------
        ModelError
            If ``arrays_in`` does not hold this result's value and policy (shapes), inputs
            and metric.
        """
        path = Path(path)
        meta = {
            **header("SynthesisResult"),
            "grid": self.grid.to_dict(),
            "dfa": self.dfa.to_dict(),
            "epsilon": self.epsilon,
            "horizon": self.horizon,
            "regions": {k: r.to_dict() for k, r in self.regions.items()},
            "reports": [asdict(r) for r in self.reports],
            "covers": self.covers,
            "output_precision": None if self.output_precision is None else np.asarray(self.output_precision).tolist(),
            "has_K": self.K is not None,
            **({} if self.interface is None else {"interface": self.interface.to_dict()}),
            **({} if self.reduction is None else {"reduction": self.reduction.to_dict()}),
        }
        if arrays_in is not None:
            arrays_in = Path(arrays_in).with_suffix(".npz").resolve()
            self._check_arrays(arrays_in)
            try:
                relative = os.path.relpath(arrays_in, path.parent.resolve())
            except ValueError:  # another drive: the arrays are written here instead
                relative = None
            if relative is not None:
                meta["arrays"] = {"file": relative, "sha256": file_digest(arrays_in)}
                write_json(path.with_suffix(".json"), meta)
                return
        arrays = {"inputs": self.inputs, "D": self.D, **npz_fields("value", self.value),
                  **npz_fields("policy", self.policy)}
        optional = {"output_matrix": self.output_matrix, "K": self.K, "halfwidths": self.halfwidths,
                    "transform": self.transform, "zwidths": self.zwidths}
        arrays.update({k: v for k, v in optional.items() if v is not None})
        write_npz(path.with_suffix(".npz"), **arrays)
        write_json(path.with_suffix(".json"), meta)

    def _check_arrays(self, npz: Path) -> None:
        """Refuse an arrays file that does not hold this result's value function and policy."""
        with np.load(npz, allow_pickle=False) as f:
            for name, own in (("value", self.value), ("policy", self.policy)):
                shape = tuple(f[f"{name}_shape"].tolist()) if f"{name}_shape" in f.files else \
                    (f[name].shape if name in f.files else None)
                if shape != tuple(np.shape(own)):
                    raise ModelError(f"{npz} does not hold this result's {name} (shape {shape}, the result's "
                                     f"{tuple(np.shape(own))})", argument="arrays_in")
            if not np.array_equal(f["inputs"], self.inputs) or not np.array_equal(f["D"], self.D):
                raise ModelError(f"{npz} holds other inputs or another relation metric than this result",
                                 argument="arrays_in")

    @classmethod
    def load(cls, path: str | Path) -> "SynthesisResult":
        """Read a result written by :meth:`save`.

        Parameters
        ----------
        path : str or Path
            File written by :meth:`save`.

        Raises
        ------
        ModelError
            If the header is not a SynthesisResult's, or the arrays file it names is
            missing or has other bytes than when it was saved.
        """
        path = Path(path)
        meta = json.loads(path.with_suffix(".json").read_text())
        check_header(meta, "SynthesisResult", path.with_suffix(".json"))
        arrays = read_npz(_arrays_file(path, meta))
        has_K = meta.get("has_K", "K" in arrays)
        precision = meta["output_precision"] if "output_precision" in meta else arrays.get("output_precision")
        return cls(
            grid=Grid.from_dict(meta["grid"]),
            inputs=arrays["inputs"],
            dfa=DFA.from_dict(meta["dfa"]),
            epsilon=meta["epsilon"],
            D=arrays["D"],
            value=StagedArray.from_arrays(arrays, "value"),
            policy=StagedArray.from_arrays(arrays, "policy"),
            reports=[SCCReport(**r) for r in meta["reports"]],
            regions={k: Region.from_dict(r) for k, r in meta["regions"].items()},
            output_matrix=arrays.get("output_matrix"),
            K=arrays.get("K") if has_K else None,
            horizon=meta.get("horizon"),
            output_precision=None if precision is None else np.asarray(precision, dtype=float),
            halfwidths=arrays.get("halfwidths"),
            covers=meta.get("covers"),
            transform=arrays.get("transform"),
            zwidths=arrays.get("zwidths"),
            interface=None if "interface" not in meta else CancellingInterface.from_dict(meta["interface"]),
            reduction=None if "reduction" not in meta else ReductionRelation.from_dict(meta["reduction"]),
        )

    def __repr__(self) -> str:
        return (
            f"SynthesisResult({self.dfa.n_states} DFA states x {self.grid.n_cells} cells, "
            f"{len(self.inputs)} inputs, epsilon={self.epsilon:g}, converged={self.converged}, "
            f"iterations={self.iterations}" + ("" if self.horizon is None else f", horizon={self.horizon}") + ")"
        )


def solve(problem: SynthesisProblem, algorithm: RobustValueIteration | None = None) -> SynthesisResult:
    r"""Robust value iteration over the product of the abstraction and the DFA.

    .. math::

        W_q(x̂') = \min_{σ ∈ L_ε(x̂')} V(τ(q, σ), x̂'), \qquad
        V^+(q, x̂) = \mathrm{clip}\Big(\max_{û}\, E[W_q(x̂') \mid x̂, û] − δ(x̂, û),\ 0,\ 1\Big)

    with ``V(q_F, ·) = 1``, starting from 0.

    Parameters
    ----------
    problem : SynthesisProblem
    algorithm : RobustValueIteration, optional
        Options; defaults to ``RobustValueIteration()``.

    Returns
    -------
    SynthesisResult

    Notes
    -----
    docs/method.md §6. The operator is monotone, so the iterates rise to the least fixed
    point and each iterate is a lower bound. DFA components are processed in
    reverse topological order; inside a component the states are updated in
    place (Gauss–Seidel), which is monotone too.

    A cell's value and action change only on a strict improvement (by more than
    ``improvement_tolerance``). With plain greedy tie-breaking the policy can pick
    an action that only loops among cells of equal value and never reaches the
    target; with "change only on improvement" every kept value was produced by its
    action from values that were produced earlier, which rules such loops out, so
    the policy attains at least the reported values. Cells whose value is still 0
    take the input with the largest unclipped ``E[W] − δ``: any input is sound there,
    and this one makes progress where the guarantee is void.
    """
    algo = algorithm or RobustValueIteration()
    ab = problem.abstraction
    dfa = problem.dfa
    N, U = ab.n_cells, ab.n_inputs
    relation = problem.relation
    if relation.certified_for is not None:
        relation.certified_for.check_seal(relation)  # again: a number may have changed since the problem was built
    growing = isinstance(relation, GrowingRelation)
    if growing and algo.horizon != relation.horizon:
        raise ModelError(f"the growing relation is for a horizon of {relation.horizon} steps, the synthesis for "
                         f"{algo.horizon}", argument="relation")
    reduction = getattr(relation, "reduction", None)
    tube = getattr(ab.system, "reduction_relation", None)
    if tube is not None and (reduction is None or not tube.same_as(reduction)):
        # the abstraction is of a reduced model: a relation that does not carry its reduction would claim
        # the bound for the reduced model's outputs, not the full one's
        raise ModelError("the abstraction is of a reduced model, and the relation is not composed with its reduction "
                         "(relate composes it; a growing relation is not composed yet)", argument="relation")
    if reduction is not None and (algo.horizon is None or algo.horizon > reduction.horizon):
        # the output-error bound of a reduction holds for its horizon only (docs/method.md §5.8)
        raise ModelError(f"the relation's reduction bounds the output error for {reduction.horizon} steps; the "
                         f"synthesis needs a horizon of at most that, got {algo.horizon}", argument="relation")
    if growing:
        _check_domain(relation, dfa, ab.system.regions, algo.hold)
    inner = [q for q in range(dfa.n_states) if q not in (dfa.accepting, dfa.rejecting)]

    def groups_for(precision):
        return _SuccessorGroups(ab.labelling(precision, dfa.atoms), dfa.transitions, inner)

    if growing:
        # step t's successors carry the labels of R_{t+1}
        steps = _StepGroups(relation.halfwidths, groups_for)
        bellman = _Bellman(ab, np.asarray(relation.delta[0], dtype=float))
        value, policy, reports = _bounded(bellman, dfa, steps, algo, step_delta=relation.delta)
    else:
        delta = np.asarray(relation.delta, dtype=float)
        if not (delta.ndim == 0 or delta.size == 1):
            delta = np.ascontiguousarray(np.broadcast_to(delta, (N, U)))
        bellman = _Bellman(ab, delta)
        groups = groups_for(relation.label_precision)
        if algo.horizon is None:
            value, policy, reports = _unbounded(bellman, dfa, groups, algo)
        else:
            value, policy, reports = _bounded(bellman, dfa, [groups] * (algo.horizon + 1), algo)
    system = ab.system
    return SynthesisResult(
        grid=ab.grid,
        inputs=np.array(ab.inputs.controller_points),
        dfa=dfa,
        epsilon=relation.epsilon,
        D=np.eye(ab.grid.dim) if growing else np.array(relation.D),
        value=value,
        policy=policy,
        reports=reports,
        regions=dict(system.regions),
        output_matrix=np.array(system.output_matrix),
        K=None if relation.K is None else np.array(relation.K),
        horizon=algo.horizon,
        output_precision=None if relation.output_precision is None else np.array(relation.output_precision),
        halfwidths=np.array(relation.halfwidths) if growing else None,
        covers=None if relation.certified_for is None else relation.certified_for.covers,
        transform=relation.transform if growing else None,
        zwidths=relation.zwidths if growing else None,
        interface=relation.interface,
        reduction=getattr(relation, "reduction", None),
    )


def _check_domain(relation: GrowingRelation, dfa: DFA, regions, hold: bool) -> None:
    """Refuse a relation that holds only in a domain for a specification whose runs may go on outside it."""
    domain = relation.domain
    if domain is None:
        return
    if hold:
        raise ModelError("the growing relation holds only while the state stays in its domain, and with hold the "
                         "state must stay in X after acceptance as well: build it without a domain",
                         argument="relation")
    live = live_box(dfa, regions)
    if live is None or not live.is_subset_of(domain):
        raise ModelError(f"the growing relation holds only while the state stays in {domain!r}, but runs of this "
                         f"specification go on outside it (their box: {live!r}); build the relation with this "
                         "specification's domain (subsim.abstraction.labels.live_box)", argument="relation")


def _arrays_file(path: Path, meta: dict) -> Path:
    """The npz file that holds a saved result's arrays: its own, or the one its metadata names (checked)."""
    if "arrays" not in meta:
        return path.with_suffix(".npz")
    target = path.parent / meta["arrays"]["file"]
    if not target.exists():
        raise ModelError(f"{path.with_suffix('.json')} keeps its arrays in {target}, which is missing", argument="path")
    if file_digest(target) != meta["arrays"]["sha256"]:
        raise ModelError(f"{target} is not the file {path.with_suffix('.json')} was saved with (its bytes differ)",
                         argument="path")
    return target


class _Bellman:
    """One robust Bellman step: ``max_û min_v̂ (E[W | x̂, û, v̂] − δ)``, clipped to [0, 1]."""

    def __init__(self, abstraction: GridAbstraction, delta: np.ndarray):
        self.op = abstraction.operator
        self.delta = delta
        self.n_cells = abstraction.n_cells
        self.n_choices = abstraction.n_inputs // abstraction.inputs.adversarial
        # the dynamics levels are innermost in the operator's columns: one more adversary (docs/method.md §5.9)
        self.adversarial = abstraction.inputs.adversarial * abstraction.n_levels
        self._corr = None

    def __call__(self, W: np.ndarray, choice: np.ndarray | None = None,
                 out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        if self._corr is None:  # one correlation buffer for the whole synthesis
            self._corr = np.empty(self.op.correlation_size)
        corr = self.op.correlate(W, out=self._corr)
        return robust_step(corr, self.op.gather_index, self.delta, self.adversarial, choice=choice, out=out)


def _policy_dtype(n_choices: int):
    """The smallest integer type that holds every input index (docs/method.md §4.1)."""
    for dtype in (np.int8, np.int16, np.int32):
        if n_choices - 1 <= np.iinfo(dtype).max:
            return dtype
    return np.int64


class _SuccessorGroups:
    """Each varying DFA state's successor groups under one labelling, built the first time a step asks.

    A finite-horizon synthesis asks only for the states live at each time (docs/method.md §6.1).
    """

    def __init__(self, labelling, transitions: np.ndarray, states):
        self.labelling, self.transitions = labelling, transitions
        self.states = frozenset(int(q) for q in states)
        self._tables = {}

    def __contains__(self, q) -> bool:
        return q in self.states

    def __getitem__(self, q: int):
        if q not in self._tables:
            self._tables[q] = self.labelling.successor_table(self.transitions, q)
        return self._tables[q]


class _StepGroups:
    """The successor groups of each step's labels, built when the step needs them.

    Only the last box's groups are kept (O(cells), docs/method.md §4.1): the backward pass visits
    the steps once, and consecutive equal boxes (a relation that stopped growing) share them.
    """

    def __init__(self, halfwidths: np.ndarray, groups_for):
        self.halfwidths = halfwidths
        self.groups_for = groups_for
        self._key, self._groups = None, None

    def __getitem__(self, t: int):
        key = self.halfwidths[t].tobytes()
        if key != self._key:
            self._key, self._groups = None, None  # free the old groups before building the new ones
            self._key, self._groups = key, self.groups_for(self.halfwidths[t])
        return self._groups


def _value_storage(option: str, n_values: int):
    """The storage type of the per-stage values: float32 under "auto" once float64 would pass the threshold."""
    if option == "auto":
        return np.float32 if n_values * 8 > AUTO_FLOAT32_BYTES else np.float64
    return np.dtype(option).type


def _progress_bar(total: int, desc: str, algo: RobustValueIteration):
    return tqdm(total=total, desc=desc, disable=None if algo.progress else True, leave=False, mininterval=0.5)


def _unbounded(bellman: _Bellman, dfa: DFA, groups, algo: RobustValueIteration):
    N = bellman.n_cells
    value = np.zeros((dfa.n_states, N))
    value[dfa.accepting] = 1.0
    policy = np.zeros((dfa.n_states, N), dtype=_policy_dtype(bellman.n_choices))
    reports: list[SCCReport] = []
    for scc in dfa.sccs():
        states = [q for q in scc if q in groups]
        if not states:
            continue
        start = time.perf_counter()
        cyclic = len(states) > 1 or any(dfa.transitions[states[0]] == states[0])
        cap = algo.max_iterations if cyclic else 1
        bar = _progress_bar(cap, f"synthesis q={states}", algo)
        change = np.inf
        it = 0
        while it < cap:
            it += 1
            change = 0.0
            for q in states:
                new, best = bellman(successor_worst(value, *groups[q]))
                gain = new - value[q]
                improve = gain > algo.improvement_tolerance
                if np.any(improve):
                    change = max(change, float(gain[improve].max()))
                    value[q, improve] = new[improve]
                    policy[q, improve] = best[improve]
                # Where the bound is still 0 any input keeps it sound; take the one with the
                # best unclipped score so the controller heads somewhere useful.
                zero = value[q] == 0
                policy[q, zero] = best[zero]
            bar.update(1)
            bar.set_postfix(change=f"{change:.2e}")
            if change < algo.tolerance:
                break
        bar.close()
        converged = (not cyclic) or change < algo.tolerance
        reports.append(SCCReport(states, it, float(change), bool(converged), time.perf_counter() - start))
    return value, policy, reports


def _bounded(bellman: _Bellman, dfa: DFA, steps, algo: RobustValueIteration, step_delta=None):
    """Finite-horizon robust dynamic programming with a time-indexed policy.

    ``value[k]`` is the bound with k steps to go, i.e. at time ``t = H − k``; each step
    uses only ``value[k−1]``, so the time-indexed argmax policy attains the values
    exactly (no tie-breaking issue as in the unbounded case). ``steps[t]`` holds the
    successor groups of the labels at time t, and ``step_delta[t]`` (if given) the δ of
    the step from t to t + 1 (growing relations, docs/method.md §5.5).
    """
    H, N = algo.horizon, bellman.n_cells
    inner = [q for q in range(dfa.n_states) if q not in (dfa.accepting, dfa.rejecting)]
    stored = inner + ([dfa.accepting] if algo.hold else [])
    # stage k is time H − k: only the states a run can be in then need a row (docs/method.md §6.1)
    live = dfa.live_states(H)
    rows = [[q for q in stored if q in live[H - k]] for k in range(H + 1)]
    terminal = np.zeros(dfa.n_states)
    terminal[dfa.accepting] = 1.0
    # a row that is not stored reads as its constant: 1 for the accepting state, unless hold stores it
    # (its value is below 1 then, and a stage where it is not live reads 0, a lower bound too)
    fill = terminal * (not algo.hold)
    value = StagedArray(H + 1, dfa.n_states, N, rows, fill,
                        _value_storage(algo.value_storage, sum(map(len, rows)) * N))
    policy = StagedArray(H + 1, dfa.n_states, N, rows, np.zeros(dfa.n_states, dtype=np.int8),
                         _policy_dtype(bellman.n_choices))
    for q in rows[0]:
        value.set_row(0, q, terminal[q] * np.ones(N))
    start = time.perf_counter()
    bar = _progress_bar(H, f"synthesis horizon {H}", algo)
    for k in range(1, H + 1):
        t = H - k
        if step_delta is not None:
            bellman.delta = float(step_delta[t])
        # the labels of t + 1 only where a varying state is live at t (a decided run needs none)
        groups = steps[t + 1] if any(q != dfa.accepting for q in rows[k]) else None
        # the previous stage as stored (rounded down if float32), read in place: the new stage
        # is computed from exactly the values the controller will compare, so it stays a
        # sub-solution; a live state's successors are live at t + 1, so each has its row
        for q in rows[k]:
            if q == dfa.accepting:
                bellman(value.row(k - 1, q).astype(np.float64), choice=policy.row(k, q), out=value.row(k, q))
            else:
                bellman(successor_worst(value.data, *groups[q], value.row_of[k - 1], value.fill),
                        choice=policy.row(k, q), out=value.row(k, q))
        bar.update(1)
    bar.close()
    return value, policy, [SCCReport(stored, H, 0.0, True, time.perf_counter() - start)]


def synthesize(abstraction: GridAbstraction, dfa: DFA, relation: Relation, *,
               allow_uncertified: bool = False, model=None, **options) -> SynthesisResult:
    """Shortcut for ``solve(SynthesisProblem(abstraction, dfa, relation, allow_uncertified, model),
    RobustValueIteration(**options))``.

    The abstraction's input set may carry adversarial levels (internal inputs of a
    network subsystem): the Bellman step then takes the min over them for each
    controller choice (docs/method.md §7).

    Parameters
    ----------
    abstraction : GridAbstraction
        The finite abstraction.
    dfa : DFA
        The specification's automaton.
    relation : Relation
        The relation between abstraction and model.
    allow_uncertified : bool, default False
        Accept a relation without a certification of this abstraction (hand-built).
    model : System or UncertainSystem, optional
        The model the bound is claimed for, checked against the relation's certification.
    **options
        Keywords of :class:`RobustValueIteration`.
    """
    return solve(SynthesisProblem(abstraction, dfa, relation, allow_uncertified, model),
                 RobustValueIteration(**options))
