"""What a relation was certified for: the abstraction, the nominal model and the model class.

A relation ``(ε, D, δ)`` is only a sub-simulation relation for the abstraction its
coupling was solved for: the residual box depends on the cell widths and the sub-cells,
δ1 on the abstract inputs and the nominal model, and the invariance on the interface
feedback K. It also only holds for the class of models it was solved against: the
parameter set Θ, the parametric noise and the dynamics with their parameters free.
:class:`Certification` records these facts when a coupling is certified;
:meth:`Certification.check` refuses an abstraction that differs and
:meth:`Certification.check_model` a model class that differs (docs/method.md §5.3,
docs/soundness.md "What ties a bound to its inputs").

The nominal model is recorded exactly, not sampled: symbolic dynamics by their
expressions (floats written with 17 significant digits) and the parameter values bound
into them, a linear system by its matrices, the noise, output map and spaces by every
float's exact bits. Two models that agree at any finite set of probe points but differ
as functions therefore never pass for each other. A model given only as a Python
callable has no such record; no relation can be certified for it.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from ..errors import ModelError

__all__ = ["Certification", "model_identity", "model_class", "check_covers", "relation_digest"]

#: Tolerances of the comparisons of the grid and the inputs (the same numbers computed
#: twice agree far better).
_RTOL, _ATOL = 1e-9, 1e-12

#: The parts of a nominal model's identity, and how an error names each.
_IDENTITY_PARTS = {"dynamics": "dynamics", "noise": "noise", "output": "output map",
                   "state_space": "state space", "input_space": "input space"}


def _exact(values) -> dict:
    """An array as its shape and the exact bits of every entry (``float.hex``)."""
    arr = np.asarray(values, dtype=float)
    return {"shape": list(arr.shape), "hex": [float(v).hex() for v in arr.ravel()]}


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()


def _symbolic_record(dynamics) -> dict:
    return {"kind": "symbolic", **dynamics.to_dict()}


def _dynamics_record(system) -> dict | None:
    """The nominal dynamics exactly, or None when they are only a Python callable."""
    from ..models.system import LinearSystem

    if getattr(system, "symbolic", None) is not None:
        dynamics, theta = system.symbolic
        return {**_symbolic_record(dynamics),
                "values": {k: float(v).hex() for k, v in sorted(dict(theta).items())}}
    if isinstance(system, LinearSystem):
        # c is recorded only where it is non-zero, so that the records of c = 0 models stay as they were
        return {"kind": "linear", "A": _exact(system.A), "B": _exact(system.B),
                **({"c": _exact(system.c)} if np.any(system.c) else {})}
    return None


def model_identity(system) -> dict[str, str] | None:
    """The nominal model as one digest per part (dynamics, noise, output map, spaces).

    Parameters
    ----------
    system : System
        A concrete model (the nominal model of an abstraction).

    Returns
    -------
    dict of str to str, or None
        SHA-256 digests of the exact records of :data:`_IDENTITY_PARTS`; None if the
        dynamics are a plain Python callable (neither symbolic nor a LinearSystem),
        which cannot be recorded exactly.
    """
    dynamics = _dynamics_record(system)
    if dynamics is None:
        return None
    noise = system.noise
    records = {
        "dynamics": dynamics,
        "noise": {"weights": _exact(noise.weights), "means": _exact(noise.means),
                  "covariances": _exact(noise.covariances)},
        "output": _exact(system.output_matrix),
        "state_space": [_exact(system.state_space.lower), _exact(system.state_space.upper)],
        "input_space": [_exact(system.input_space.lower), _exact(system.input_space.upper)],
    }
    return {part: _digest(rec) for part, rec in records.items()}


def relation_digest(relation) -> str:
    """SHA-256 of a relation's own numbers: ε, D, δ, K, the output precisions, the growing boxes (their
    parallelotopes, domain, the cancelling interface and the reduction included).

    The certification a construction issues is sealed with it (:meth:`Certification.seal`),
    so that a relation that reuses a certification with other numbers (a smaller δ, say) is
    refused.

    Parameters
    ----------
    relation : Relation
        The relation whose numbers are hashed.
    """
    h = hashlib.sha256()
    for name in ("epsilon", "D", "delta", "K", "output_precision", "halfwidths"):
        value = getattr(relation, name, None)
        h.update(name.encode())
        if value is None:
            h.update(b"none")
            continue
        arr = np.ascontiguousarray(np.asarray(value, dtype=np.float64))
        h.update(repr(arr.shape).encode())
        h.update(arr.tobytes())
    # the parallelotopes and the cancelling interface of a growing relation, where it has them
    for name in ("transform", "zwidths"):
        value = getattr(relation, name, None)
        if value is not None:
            arr = np.ascontiguousarray(np.asarray(value, dtype=np.float64))
            h.update(name.encode() + repr(arr.shape).encode() + arr.tobytes())
    domain = getattr(relation, "domain", None)
    if domain is not None:
        h.update(b"domain" + np.concatenate([domain.lower, domain.upper]).astype(np.float64).tobytes())
    interface = getattr(relation, "interface", None)
    if interface is not None:
        h.update(b"interface" + interface.digest().encode())
    reduction = getattr(relation, "reduction", None)
    if reduction is not None:
        h.update(b"reduction" + _digest(reduction.to_dict()).encode())
    return h.hexdigest()


def _adversarial(points: np.ndarray, external: tuple) -> int:
    """Adversarial levels per controller choice of inputs ordered controller-major."""
    if len(external) == points.shape[1]:
        return 1
    ctrl = points[:, list(external)]
    same = np.all(ctrl == ctrl[0], axis=1)
    return int(np.argmin(same)) if not np.all(same) else len(points)


def model_class(model) -> dict:
    """The class of models a relation holds for, JSON-ready: Θ, the noise and the dynamics.

    Parameters
    ----------
    model : System or UncertainSystem

    Returns
    -------
    dict
        ``parameters``: Θ's bounds and nominal values (None for a known system);
        ``noise``: the (parametric) mixture, parameter names where its weights or means
        are uncertain; ``dynamics``: the expressions (symbolic dynamics) or None, and
        ``dynamics_digest``, the digest of the exact record of the dynamics with their
        parameters free; ``output_matrix``, ``state_space`` and ``input_space``.
    """
    from ..models.uncertain import UncertainSystem

    if isinstance(model, UncertainSystem):
        dyn = model.dynamics
        record = _symbolic_record(dyn) if hasattr(dyn, "jacobian_enclosure") else None
        out = {"parameters": model.parameters.to_dict(), "noise": model.noise.to_dict(),
               "dynamics": None if record is None else record["expressions"],
               "dynamics_digest": None if record is None else _digest(record)}
    else:
        record = _dynamics_record(model)
        out = {"parameters": None, "noise": model.noise.to_dict(),
               "dynamics": record["expressions"] if record and record["kind"] == "symbolic" else None,
               "dynamics_digest": None if record is None else _digest(record)}
    nominal = model.nominal
    out["output_matrix"] = np.asarray(nominal.output_matrix, dtype=float).tolist()
    out["state_space"] = [nominal.state_space.lower.tolist(), nominal.state_space.upper.tolist()]
    out["input_space"] = [nominal.input_space.lower.tolist(), nominal.input_space.upper.tolist()]
    # through JSON once, so that a class recorded in memory equals one loaded from a file
    return json.loads(json.dumps(out))


@dataclass(frozen=True, eq=False)
class Certification:
    """The abstraction and the model class a relation was certified for.

    Attributes
    ----------
    lower, upper : ndarray of shape (n,)
        The grid box.
    counts : tuple of int
        Cells per axis.
    subcells : int
        Sub-cell snapping factor s.
    inputs : ndarray of shape (U, m)
        The abstract input vectors (internal levels included for network subsystems).
    model : dict of str to str
        The nominal model's exact identity (:func:`model_identity`).
    covers : dict
        The model class the relation holds for (:func:`model_class`): Θ, the noise, the
        dynamics.
    feedback : ndarray of shape (m_ext,) or None
        The bounds on ``|K e|`` per external input the coupling was solved with.
    external : tuple of int
        Components of the input vector the controller sets.
    adversarial : int
        Adversarial levels (internal inputs) per controller choice.
    gain : ndarray of shape (m_ext, n) or None
        The certified interface gain K (zeros for none); None if it was not recorded.
    sealed : str or None
        :func:`relation_digest` of the relation the construction issued this certification
        with (:meth:`seal`); None until then.
    mean_offsets : tuple of ndarray of shape (L_k, n), or None
        The noise means' levels the abstraction must be robust over (docs/method.md §5.9);
        None: the nominal means alone.
    level_points : tuple of dict of str to float, or None
        The centres θ_ℓ of the sub-boxes of Θ whose successor means the abstraction must be
        robust over (docs/method.md §5.9); None: the nominal model's means alone.
    level_models : tuple of dict or None
        :func:`model_identity` of the model at each of them, compared exactly.
    """

    lower: np.ndarray
    upper: np.ndarray
    counts: tuple
    subcells: int
    inputs: np.ndarray
    model: dict
    covers: dict
    feedback: np.ndarray | None = None
    external: tuple = ()
    adversarial: int = 1
    gain: np.ndarray | None = None
    sealed: str | None = None
    mean_offsets: tuple | None = None
    level_points: tuple | None = None
    level_models: tuple | None = None

    def with_gain(self, K, n: int) -> Certification:
        """The same certification with the interface gain the coupling certified (None: K = 0).

        Parameters
        ----------
        K : array_like of shape (m_ext, n), or None
            The interface gain of ``u = û + K e`` (None: K = 0).
        n : int
            State dimension (the shape of a zero gain).
        """
        gain = np.zeros((len(self.external), n)) if K is None else np.array(K, dtype=float)
        return replace(self, gain=gain)

    def seal(self, relation):
        """``relation`` carrying this certification, sealed with the relation's own numbers.

        Only a relation construction calls this, once it has certified exactly these numbers
        (ε, D, δ, K, precisions, growing boxes); :meth:`check` then refuses a relation whose
        numbers differ from the sealed ones. Returns a copy; the argument is not changed.

        Parameters
        ----------
        relation : Relation
            The relation the construction certified.
        """
        sealed = replace(self, sealed=self._digest(relation))
        if dataclasses.is_dataclass(relation):
            return replace(relation, certified_for=sealed)
        out = copy.copy(relation)
        out.certified_for = sealed
        return out

    def _digest(self, relation) -> str:
        """The seal: the relation's numbers and the levels it was certified over (their swap is refused too)."""
        levels = hashlib.sha256(repr((None if self.mean_offsets is None else [o.tolist() for o in self.mean_offsets],
                                      self.level_points, self.level_models)).encode()).hexdigest()
        return relation_digest(relation) if self.mean_offsets is None and self.level_points is None \
            else f"{relation_digest(relation)}:{levels}"

    @classmethod
    def of(cls, model, grid, inputs, subcells: int, feedback=None, external=None,
           adversarial: int | None = None) -> Certification:
        """Record the abstraction of ``model``'s nominal model on ``grid`` and the class of ``model``.

        Parameters
        ----------
        model : System or UncertainSystem
            The model class the relation is solved for; its abstraction is that of the
            nominal model (``model.nominal``, or ``model`` itself if known).
        grid : Grid
        inputs : array_like of shape (U, m)
        subcells : int
        feedback : array_like of shape (m_ext,), optional
        external : sequence of int, optional
        adversarial : int, optional
            Adversarial levels per controller choice (``InputSet.adversarial``); derived
            from the order of ``inputs`` (controller-major) if omitted, which is exact
            unless controller levels repeat.

        Raises
        ------
        ModelError
            If the nominal dynamics are a plain Python callable (they cannot be recorded
            exactly), or if the abstract inputs, moved by the feedback bounds, leave the
            input space: the applied input ``û + K e`` must stay in U (docs/method.md §5.2).
        """
        system = model.nominal
        identity = model_identity(system)
        if identity is None:
            raise ModelError(
                "a relation can only be certified for dynamics subsim can record exactly: give them as "
                "SymbolicDynamics (or a LinearSystem), not as a Python callable", argument="model")
        pts = np.atleast_2d(np.asarray(inputs, dtype=float))
        ext = tuple(range(pts.shape[1])) if external is None else tuple(int(i) for i in external)
        kmax = None
        if feedback is not None:
            kmax = np.asarray(feedback, dtype=float).reshape(-1)
            box = system.input_space
            lo, hi = box.lower[list(ext)], box.upper[list(ext)]
            ctrl = pts[:, list(ext)]
            if np.any(ctrl - kmax < lo - 1e-12) or np.any(ctrl + kmax > hi + 1e-12):
                raise ModelError(
                    f"abstract inputs moved by the feedback bounds {kmax.tolist()} leave the input "
                    f"space [{lo.tolist()}, {hi.tolist()}]: shrink the input levels by the feedback "
                    "share (subsim.synthesis.design.abstract_inputs does this)", argument="inputs")
        return cls(lower=np.array(grid.box.lower), upper=np.array(grid.box.upper),
                   counts=tuple(int(c) for c in grid.counts), subcells=int(subcells), inputs=pts.copy(),
                   model=identity, covers=model_class(model), feedback=kmax, external=ext,
                   adversarial=_adversarial(pts, ext) if adversarial is None else int(adversarial))

    def with_mean_offsets(self, offsets) -> Certification:
        """The same certification for an abstraction robust over these mean levels.

        Parameters
        ----------
        offsets : sequence of ndarray of shape (L_k, n), or None
            :attr:`~subsim.coupling.levels.MeanLevels.offsets`.
        """
        return replace(self, mean_offsets=None if offsets is None else tuple(np.array(o, float) for o in offsets))

    def with_dynamics_levels(self, points, models) -> Certification:
        """The same certification for an abstraction robust over the successor means of these models.

        Parameters
        ----------
        points : sequence of dict of str to float
            θ_ℓ (:attr:`~subsim.coupling.levels.ParameterLevels.points`).
        models : sequence of System
            The model at each θ_ℓ.
        """
        identities = tuple(model_identity(m) for m in models)
        return replace(self, level_points=tuple(dict(p) for p in points), level_models=identities)

    def check(self, abstraction, relation) -> None:
        """Refuse an abstraction, or a relation's numbers, this certification was not issued for.

        Parameters
        ----------
        abstraction : GridAbstraction
        relation : Relation or GrowingRelation
            The relation that carries this certification.

        Raises
        ------
        ModelError
            Naming the first thing that differs: the relation's sealed numbers, grid box,
            cell counts, sub-cells, the abstract inputs (their values, which components the
            controller sets, the adversarial levels), a part of the nominal model (dynamics,
            noise, output map, spaces), the noise-mean levels, or the interface feedback.
        """
        self.check_seal(relation)
        self._check_grid(abstraction)
        self._check_inputs(abstraction.inputs)
        self._check_nominal_model(abstraction.system)
        self._check_mean_levels(abstraction.operator.mean_offsets)
        self._check_dynamics_levels(abstraction.level_systems)
        self._check_gain(relation.K)

    def _check_dynamics_levels(self, systems) -> None:
        """Refuse an abstraction whose successor means come from other models than the certified levels'."""
        given = None if systems is None else tuple(model_identity(s) for s in systems)
        if given != self.level_models:
            def say(levels):
                return "the nominal model's means alone" if levels is None else f"{len(levels)} dynamics levels"
            raise ModelError(f"the relation was certified for an abstraction over {say(self.level_models)}, the "
                             f"abstraction has {say(given)} (or other models at them): build it with abstract(..., "
                             "level_systems=relation.level_systems(model))", argument="relation")

    def _check_mean_levels(self, offsets) -> None:
        """Refuse an abstraction robust over other noise-mean levels than the certified ones (or over none)."""
        mine = self.mean_offsets
        same = (offsets is None) == (mine is None) and (mine is None or (
            len(mine) == len(offsets) and all(a.shape == b.shape and np.array_equal(a, b)
                                              for a, b in zip(mine, offsets))))
        if not same:
            def say(levels):
                return "the nominal means alone" if levels is None else f"{[len(o) for o in levels]} mean levels"
            raise ModelError(f"the relation was certified for an abstraction over {say(mine)}, the abstraction has "
                             f"{say(offsets)}: build it with abstract(..., mean_offsets=relation.mean_offsets)",
                             argument="relation")

    def _check_grid(self, abstraction) -> None:
        """Refuse another cell count, grid box or sub-cell count."""
        grid = abstraction.grid
        if tuple(grid.counts) != self.counts:
            raise ModelError(f"the relation was certified for a grid of {list(self.counts)} cells, the "
                             f"abstraction has {list(grid.counts)}", argument="relation")
        if not (np.allclose(grid.box.lower, self.lower, rtol=_RTOL, atol=_ATOL)
                and np.allclose(grid.box.upper, self.upper, rtol=_RTOL, atol=_ATOL)):
            raise ModelError(f"the relation was certified for the grid box [{self.lower.tolist()}, "
                             f"{self.upper.tolist()}], the abstraction grids [{grid.box.lower.tolist()}, "
                             f"{grid.box.upper.tolist()}]", argument="relation")
        if abstraction.subcells != self.subcells:
            raise ModelError(f"the relation was certified for {self.subcells} sub-cells, the abstraction "
                             f"uses {abstraction.subcells}", argument="relation")

    def _check_inputs(self, inputs) -> None:
        """Refuse other abstract input values, controller components or adversarial levels."""
        pts = inputs.points
        if pts.shape != self.inputs.shape or not np.allclose(pts, self.inputs, rtol=_RTOL, atol=_ATOL):
            raise ModelError(f"the relation was certified for other abstract inputs ({self.inputs.shape[0]} "
                             f"of dimension {self.inputs.shape[1]}); the abstraction has {pts.shape[0]} of "
                             f"dimension {pts.shape[1]}", argument="relation")
        if tuple(inputs.external) != tuple(self.external) or int(inputs.adversarial) != self.adversarial:
            raise ModelError(
                f"the relation was certified with the controller setting input components {list(self.external)} "
                f"against {self.adversarial} adversarial level(s) per choice; the abstraction's input set has "
                f"{list(inputs.external)} and {inputs.adversarial}", argument="relation")

    def _check_nominal_model(self, system) -> None:
        """Refuse a nominal model that is not exactly the certified one (or cannot be compared exactly)."""
        identity = model_identity(system)
        if identity is None:
            raise ModelError("the abstraction's system has dynamics given as a Python callable, which cannot "
                             "be matched exactly to the nominal model the relation was certified for; give "
                             "them as SymbolicDynamics or a LinearSystem", argument="relation")
        differ = [label for part, label in _IDENTITY_PARTS.items() if identity[part] != self.model.get(part)]
        if differ:
            raise ModelError(f"the relation was certified for another nominal model: its {' and '.join(differ)} "
                             "differ from the abstraction's system (compared exactly: expressions, parameter "
                             "values and every float)", argument="relation")

    def _check_gain(self, K) -> None:
        """Refuse a gain K other than the certified one; without a recorded gain, K against the feedback."""
        if self.gain is not None:
            given = np.zeros(self.gain.shape) if K is None else np.asarray(K, dtype=float)
            if given.shape != self.gain.shape or not np.allclose(given, self.gain, rtol=_RTOL, atol=_ATOL):
                raise ModelError("the relation's feedback gain K differs from the one its coupling certified "
                                 "(a relation built by hand that drops or changes K?); build it with "
                                 "coupling.to_relation(...) or subsim.relation_for", argument="relation")
            return
        has_K = K is not None and np.any(np.asarray(K) != 0)
        if has_K and self.feedback is None:
            raise ModelError("the relation carries a feedback gain K but was certified without feedback",
                             argument="relation")
        if self.feedback is not None and np.any(self.feedback > 0) and not has_K:
            raise ModelError("the relation was certified with interface feedback but carries no gain K: "
                             "the refined controller would not apply u = û + K e; build the relation "
                             "with coupling.to_relation(...) or subsim.relation_for", argument="relation")

    def check_seal(self, relation) -> None:
        """Refuse a relation whose numbers are not the ones this certification was sealed with.

        The seal catches mistakes (a relation rebuilt around another one's certification, a
        number changed after the check); it is not a defence against deliberate forgery,
        since :meth:`seal` is public.

        Parameters
        ----------
        relation : Relation
            The relation that carries this certification.

        Raises
        ------
        ModelError
        """
        if self.sealed is None or self._digest(relation) != self.sealed:
            raise ModelError(
                "the relation's numbers (epsilon, D, delta, K, precisions or boxes) are not the ones its "
                "certification was issued for" + (" (the certification was never sealed)" if self.sealed is None
                                                  else " (a relation rebuilt around another one's certificate, or "
                                                       "changed after it was checked?)")
                + "; build it with subsim.relation_for(...) or coupling.to_relation(...)", argument="relation")

    def check_model(self, model) -> None:
        """Refuse a model class (Θ, noise, dynamics) other than the one this relation holds for.

        Parameters
        ----------
        model : System or UncertainSystem

        Raises
        ------
        ModelError
            Naming what differs: the parameter set Θ (with both sets), the noise, or the
            dynamics.
        """
        check_covers(self.covers, model, "relation")

    def to_dict(self) -> dict:
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist(), "counts": list(self.counts),
                "subcells": self.subcells, "inputs": self.inputs.tolist(), "model": dict(self.model),
                "covers": self.covers,
                "feedback": None if self.feedback is None else self.feedback.tolist(),
                "external": list(self.external), "adversarial": self.adversarial,
                "gain": None if self.gain is None else self.gain.tolist(), "sealed": self.sealed,
                "mean_offsets": None if self.mean_offsets is None else [o.tolist() for o in self.mean_offsets],
                "level_points": None if self.level_points is None else [dict(p) for p in self.level_points],
                "level_models": None if self.level_models is None else [dict(m) for m in self.level_models]}

    @classmethod
    def from_dict(cls, data: Mapping) -> Certification:
        """Rebuild from the output of :meth:`to_dict`.

        Parameters
        ----------
        data : mapping
            The output of :meth:`to_dict`.
        """
        if "sealed" not in data:
            raise ModelError("this relation was certified by an older subsim (before relations were sealed with "
                             "their numbers); certify it again", argument="data")
        if "model" not in data and "fingerprint" in data:
            raise ModelError("this relation was certified by an older subsim, which recorded the nominal model "
                             "only at probe points; certify it again", argument="data")
        try:
            return cls(lower=np.asarray(data["lower"], float), upper=np.asarray(data["upper"], float),
                       counts=tuple(data["counts"]), subcells=int(data["subcells"]),
                       inputs=np.atleast_2d(np.asarray(data["inputs"], float)),
                       model=dict(data["model"]), covers=dict(data["covers"]),
                       feedback=None if data.get("feedback") is None else np.asarray(data["feedback"], float),
                       external=tuple(data.get("external", ())), adversarial=int(data.get("adversarial", 1)),
                       gain=None if data.get("gain") is None else np.atleast_2d(np.asarray(data["gain"], float)),
                       sealed=data.get("sealed"),
                       mean_offsets=None if data.get("mean_offsets") is None else tuple(
                           np.atleast_2d(np.asarray(o, float)) for o in data["mean_offsets"]),
                       level_points=None if data.get("level_points") is None else tuple(
                           dict(p) for p in data["level_points"]),
                       level_models=None if data.get("level_models") is None else tuple(
                           dict(m) for m in data["level_models"]))
        except KeyError as exc:
            raise ModelError(f"certification dictionary lacks the key {exc}", argument="data") from exc

    def __repr__(self) -> str:
        fb = "" if self.feedback is None else f", feedback {self.feedback.tolist()}"
        return (f"Certification(grid {'x'.join(map(str, self.counts))}, s={self.subcells}, "
                f"{self.inputs.shape[0]} inputs{fb})")


def check_covers(covers: Mapping, model, argument: str) -> None:
    """Refuse ``model`` unless its class (:func:`model_class`) is exactly ``covers``.

    Used where a relation, a synthesis result or a controller meets the model its bound
    is claimed for; ``argument`` names the object that carries ``covers``.

    Parameters
    ----------
    covers : mapping
        The model class a bound holds for (:func:`model_class`).
    model : System or UncertainSystem
        The model it is claimed for.
    argument : str
        Name of the object that carries ``covers``, for the message.

    Raises
    ------
    ModelError
        Naming what differs: Θ (both sets shown), the noise (both shown), the dynamics,
        the output map or a space.
    """
    given = model_class(model)
    if given["parameters"] != covers.get("parameters"):
        raise ModelError(f"the {argument} holds for the parameter set Θ = {_describe(covers.get('parameters'))}, "
                         f"not for the model's Θ = {_describe(given['parameters'])}", argument=argument)
    if given["noise"] != covers.get("noise"):
        raise ModelError(f"the {argument} holds for the noise {covers.get('noise')}, not for the model's noise "
                         f"{given['noise']}", argument=argument)
    if given["dynamics_digest"] != covers.get("dynamics_digest"):
        raise ModelError(f"the {argument} holds for the dynamics {covers.get('dynamics')}, not for the model's "
                         f"{given['dynamics']}", argument=argument)
    for key, label in (("output_matrix", "output map"), ("state_space", "state space"),
                       ("input_space", "input space")):
        if given[key] != covers.get(key):
            raise ModelError(f"the {argument} holds for the {label} {covers.get(key)}, not for the model's "
                             f"{given[key]}", argument=argument)


def _describe(parameters) -> str:
    if parameters is None:
        return "{} (a known system)"
    bounds, nominal = parameters["bounds"], parameters["nominal"]
    return "{" + ", ".join(f"{k} ∈ [{lo:.6g}, {hi:.6g}] (nominal {nominal[k]:.6g})"
                           for k, (lo, hi) in bounds.items()) + "}"
