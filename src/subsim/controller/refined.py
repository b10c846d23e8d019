"""Refined controller for the concrete system (docs/method.md §8)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..abstraction.grid import Grid
from ..abstraction.related import RelatedCells
from ..coupling.certificate import check_covers
from ..coupling.interface import CancellingInterface
from ..errors import ModelError
from ..geometry import Region, letters
from ..io import check_header, header, read_npz, write_json, write_npz
from ..synthesis.staged import StagedArray, npz_fields

__all__ = ["RefinedController"]


class RefinedController:
    """Finite-memory controller ``C(x, q)`` refined from an abstract policy.

    At each step it takes, among the grid cells related to the current state x
    (``(x − x̂)ᵀD(x − x̂) ≤ ε²``), the one with the largest ``V(q, ·)``, applies
    ``u = û + K (x − x̂)`` with that cell's abstract input, and after the step
    updates the DFA state with the exact label of the new output.

    It holds only arrays (no synthesis objects) and can be saved and reloaded.

    Parameters
    ----------
    grid : Grid
    inputs : ndarray of shape (n_inputs, m)
    D : ndarray of shape (n, n)
    epsilon : float
    value, policy : ndarray of shape (n_dfa_states, n_cells), or (H + 1, n_dfa_states, n_cells)
        Stationary, or time-indexed by the steps to go for a finite horizon H.
    transitions : ndarray of int, shape (n_dfa_states, 2**n_atoms)
    initial, accepting : int
        DFA initial and accepting states.
    regions : dict of str to Region
        Labelled regions in DFA atom order.
    output_matrix : ndarray of shape (p, n), optional
    K : ndarray of shape (m, n), optional
        Interface feedback (zero if omitted).
    halfwidths : ndarray of shape (H + 1, n), optional
        Growing box relations ``R_t = {|x − x̂| ≤ h_t}`` of a time-indexed controller
        (docs/method.md §5.5); at step t the related cells are those of ``R_t``.
    covers : dict, optional
        The model class its bounds hold for (``SynthesisResult.covers``: Θ, the noise,
        the dynamics); None if unknown (a hand-built relation).
    transform : ndarray of shape (n, n), optional
        With ``zwidths``: ``R_t`` is the parallelotope ``|T (x − x̂)| ≤ z_t`` inside the box
        ``h_t`` (docs/method.md §5.7).
    zwidths : ndarray of shape (H + 1, n), optional
    interface : CancellingInterface, optional
        Adds ``G⁺(f₀(x̂) − f₀(x))`` to the input (docs/method.md §5.7).

    Notes
    -----
    If no cell is related to x (the state left the region the guarantee covers),
    the controller falls back to the cell containing the nearest grid point; no
    guarantee is claimed from there.
    """

    def __init__(self, grid, inputs, D, epsilon, value, policy, transitions, initial, accepting,
                 regions, *, output_matrix=None, K=None, halfwidths=None, covers=None, transform=None, zwidths=None,
                 interface=None):
        self.grid = grid
        self.inputs = np.asarray(inputs, dtype=float)
        self.D = np.asarray(D, dtype=float)
        self.epsilon = float(epsilon)
        self.value = value if isinstance(value, StagedArray) else np.asarray(value, dtype=float)
        self.policy = policy if isinstance(policy, StagedArray) else np.asarray(policy)
        if not np.issubdtype(self.policy.dtype, np.integer):
            raise ModelError("policy must hold integer input indices", argument="policy")
        self.transitions = np.asarray(transitions, dtype=np.int64)
        self.initial = int(initial)
        self.accepting = int(accepting)
        self.regions = dict(regions)
        n = grid.dim
        self.output_matrix = np.eye(n) if output_matrix is None else np.asarray(output_matrix, float)
        self.K = np.zeros((self.inputs.shape[1], n)) if K is None else np.asarray(K, float)
        if (self.value.shape != self.policy.shape or self.value.ndim not in (2, 3)
                or self.value.shape[-1] != grid.n_cells):
            raise ModelError("value and policy must have shape (n_dfa_states, n_cells) or "
                             "(H + 1, n_dfa_states, n_cells)", argument="value")
        if isinstance(self.value, StagedArray) and isinstance(self.policy, StagedArray) and not np.array_equal(
                self.value.row_of >= 0, self.policy.row_of >= 0):
            raise ModelError("value and policy store rows for different (stage, DFA state) pairs", argument="policy")
        if self.transitions.shape != (self.value.shape[-2], 2 ** len(self.regions)):
            raise ModelError(
                "transitions must have shape (n_dfa_states, 2**n_atoms)", argument="transitions"
            )
        self.halfwidths = None if halfwidths is None else np.asarray(halfwidths, dtype=float)
        if self.halfwidths is not None and (self.value.ndim != 3 or self.halfwidths.shape != (
                self.value.shape[0], n)):
            raise ModelError("halfwidths must have shape (H + 1, n) and come with a time-indexed value",
                             argument="halfwidths")
        self.transform = None if transform is None else np.asarray(transform, dtype=float)
        self.zwidths = None if zwidths is None else np.asarray(zwidths, dtype=float)
        if (self.transform is None) != (self.zwidths is None) or (
                self.transform is not None and (self.halfwidths is None or self.zwidths.shape != self.halfwidths.shape
                                                or self.transform.shape != (n, n))):
            raise ModelError("transform (n, n) and zwidths (H + 1, n) come together, with halfwidths",
                             argument="transform")
        if interface is not None and not isinstance(interface, CancellingInterface):
            raise ModelError(f"interface must be a CancellingInterface, got {type(interface).__name__}",
                             argument="interface")
        self.interface = interface
        if covers is not None and not isinstance(covers, dict):
            raise ModelError(f"covers must be a dict (SynthesisResult.covers) or None, got {type(covers).__name__}",
                             argument="covers")
        self.covers = covers
        self._related = RelatedCells(grid, self.D, self.epsilon)
        self._related_at: dict[int, RelatedCells] = {}

    def _related_cells(self, t: int) -> RelatedCells:
        """The related-cell finder of step t (the growing box R_t, or the one relation)."""
        if self.halfwidths is None:
            return self._related
        t = int(np.clip(t, 0, self.halfwidths.shape[0] - 1))
        if t not in self._related_at:
            self._related_at[t] = RelatedCells(self.grid, self.D, self.epsilon, halfwidths=self.halfwidths[t],
                                               transform=self.transform,
                                               zwidths=None if self.zwidths is None else self.zwidths[t])
        return self._related_at[t]

    @classmethod
    def from_result(cls, result) -> "RefinedController":
        """Build from a :class:`~subsim.synthesis.SynthesisResult`.

        Parameters
        ----------
        result : SynthesisResult
            The synthesis whose value function and policy the controller uses.

        Returns
        -------
        RefinedController or ReducedController
            A result on a reduced model (``result.reduction``) gets the controller that runs
            the full model through it (:class:`~subsim.controller.reduced.ReducedController`).
        """
        if getattr(result, "reduction", None) is not None:
            from .reduced import ReducedController  # it wraps this class

            return ReducedController(cls.from_result(replace(result, reduction=None)), result.reduction)
        regions = {a: result.regions[a] for a in result.dfa.atoms}
        return cls(result.grid, result.inputs, result.D, result.epsilon, result.value, result.policy,
                   result.dfa.transitions, result.dfa.initial, result.dfa.accepting, regions,
                   output_matrix=result.output_matrix, K=result.K,
                   halfwidths=getattr(result, "halfwidths", None), covers=result.covers,
                   transform=getattr(result, "transform", None), zwidths=getattr(result, "zwidths", None),
                   interface=getattr(result, "interface", None))

    def check_model(self, model) -> None:
        """Refuse a model class (Θ, noise, dynamics) other than the one the bounds hold for.

        Parameters
        ----------
        model : System or UncertainSystem
            The model the controller is about to be run on.

        Raises
        ------
        ModelError
            If the class is unknown (``covers`` is None) or differs, naming what differs.
        """
        if self.covers is None:
            raise ModelError("the controller does not record which model class its bounds hold for (it was "
                             "synthesised with a hand-built relation)", argument="controller")
        check_covers(self.covers, model, "controller")

    def covers_parameters(self, theta) -> bool:
        """Whether the parameter values ``theta`` lie in the Θ the bounds hold for.

        False if the class is unknown, or if ``theta`` misses a parameter of Θ; True for
        a known system (no parameters) only when ``theta`` is empty.

        Parameters
        ----------
        theta : mapping of str to float
            Parameter values.
        """
        if self.covers is None:
            return False
        params = self.covers.get("parameters")
        if params is None:
            return not theta
        bounds = params["bounds"]
        return set(theta) >= set(bounds) and all(
            lo - 1e-12 <= float(theta[k]) <= hi + 1e-12 for k, (lo, hi) in bounds.items())

    @property
    def n_states(self) -> int:
        return self.grid.dim

    @property
    def horizon(self) -> int | None:
        """Finite horizon of a time-indexed controller, None if stationary."""
        return None if self.value.ndim == 2 else self.value.shape[0] - 1

    def _steps_to_go(self, t: int) -> int | None:
        """Steps to go at time t (None for a stationary controller); past the horizon, the last stage
        (whose rows are those of the states live at time H − 1: past H nothing is guaranteed)."""
        return None if self.value.ndim == 2 else int(np.clip(self.horizon - t, 1, self.horizon))

    def _values(self, k: int | None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Stage k's value as :meth:`RelatedCells.best` reads it: rows, each state's row, constants."""
        if k is None:
            return self.value, None, None
        if isinstance(self.value, StagedArray):
            # the stored rows in place: a simulation step reads a few cells of a stage
            return self.value.data, self.value.row_of[k], self.value.fill
        return self.value[k], None, None

    def _choices(self, k: int | None, q: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """The policy's input index at (q, cell) of stage k."""
        if k is None:
            return self.policy[q, cells]
        if isinstance(self.policy, StagedArray):
            return self.policy.take(k, q, cells)
        return self.policy[k, q, cells]

    def letters(self, x: np.ndarray) -> np.ndarray:
        """Exact letter (bitmask over the DFA atoms) of the output of each state.

        Parameters
        ----------
        x : ndarray of shape (..., n)
            States.
        """
        return letters(self.regions, np.atleast_2d(x) @ self.output_matrix.T)

    def initial_state(self, x0) -> np.ndarray:
        """DFA state after reading the label of each initial state, shape (k,).

        Parameters
        ----------
        x0 : array_like of shape (k, n)
            Initial states.
        """
        return self.transitions[self.initial, self.letters(np.atleast_2d(x0))]

    def update(self, q: np.ndarray, x_next) -> np.ndarray:
        """DFA states after reading the labels of the new states.

        Parameters
        ----------
        q : ndarray of int, shape (k,)
            Current DFA states.
        x_next : array_like of shape (k, n)
            The new states.
        """
        return self.transitions[np.asarray(q), self.letters(x_next)]

    def act(self, x, q, t: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Inputs for states ``x`` (k, n) in DFA states ``q`` (k,) at time ``t``.

        ``t`` matters only for a time-indexed (finite-horizon) controller; past the
        horizon it keeps using the last stage.

        Parameters
        ----------
        x : array_like of shape (k, n)
            Current states.
        q : array_like of int, shape (k,)
            Current DFA states.
        t : int, default 0
            Time step (steps taken so far).

        Returns
        -------
        u : ndarray of shape (k, m)
        cells : ndarray of int, shape (k,)
            The abstract cell used (the fallback cell where none is related).
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        q = np.broadcast_to(np.asarray(q, dtype=np.int64), (x.shape[0],))
        k = self._steps_to_go(t)
        value, row_of, fill = self._values(k)
        cells, _ = self._related_cells(t).best(x, value, q, row_of=row_of, fill=fill)
        missing = cells < 0
        if np.any(missing):
            near = np.clip(x[missing], self.grid.box.lower, self.grid.box.upper)
            cells[missing] = self.grid.locate(near)
        centers = self.grid.box.lower + (np.array(np.unravel_index(cells, self.grid.counts)).T + 0.5) * self.grid.widths
        u = self.inputs[self._choices(k, q, cells)] + (x - centers) @ self.K.T
        if self.interface is not None:
            u = u + self.interface.correction(x, centers)
        return u, cells

    def save(self, path: str | Path) -> None:
        """Write the controller to ``path`` (.npz arrays and .json metadata).

        Parameters
        ----------
        path : str or Path
            Destination (the .npz and .json files share its stem).
        """
        path = Path(path)
        meta = {
            **header("RefinedController"),
            "grid": self.grid.to_dict(),
            "epsilon": self.epsilon,
            "initial": self.initial,
            "accepting": self.accepting,
            "regions": {k: r.to_dict() for k, r in self.regions.items()},
            "covers": self.covers,
            **({} if self.interface is None else {"interface": self.interface.to_dict()}),
        }
        write_npz(
            path.with_suffix(".npz"), inputs=self.inputs, D=self.D, **npz_fields("value", self.value),
            **npz_fields("policy", self.policy), transitions=self.transitions, output_matrix=self.output_matrix, K=self.K,
            **({} if self.halfwidths is None else {"halfwidths": self.halfwidths}),
            **({} if self.transform is None else {"transform": self.transform, "zwidths": self.zwidths}),
        )
        write_json(path.with_suffix(".json"), meta)

    @classmethod
    def load(cls, path: str | Path) -> "RefinedController":
        """Read a controller written by :meth:`save`.

        Parameters
        ----------
        path : str or Path
            File written by :meth:`save`.
        """
        path = Path(path)
        meta = json.loads(path.with_suffix(".json").read_text())
        check_header(meta, "RefinedController", path.with_suffix(".json"))
        a = read_npz(path.with_suffix(".npz"))
        regions = {k: Region.from_dict(r) for k, r in meta["regions"].items()}
        return cls(Grid.from_dict(meta["grid"]), a["inputs"], a["D"], meta["epsilon"],
                   StagedArray.from_arrays(a, "value"), StagedArray.from_arrays(a, "policy"), a["transitions"], meta["initial"], meta["accepting"], regions,
                   output_matrix=a["output_matrix"], K=a["K"], halfwidths=a.get("halfwidths"),
                   covers=meta.get("covers"), transform=a.get("transform"), zwidths=a.get("zwidths"),
                   interface=None if "interface" not in meta else CancellingInterface.from_dict(meta["interface"]))

    def __repr__(self) -> str:
        return (
            f"RefinedController({self.grid.n_cells} cells, {len(self.inputs)} inputs, "
            f"{self.value.shape[-2]} DFA states, epsilon={self.epsilon:g}"
            + ("" if self.horizon is None else f", horizon={self.horizon}") + ")"
        )
