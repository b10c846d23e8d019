"""Problem files: a user's problem as TOML, read into the objects the Python API builds (docs/method.md §11).

One file per problem. The monolithic form has the tables ``[dynamics]``, ``[[noise]]``,
``[spaces]``, ``[regions]``, ``[specification]`` and optionally ``[parameters]`` (Θ with
its nominal θ̂), ``[sets]`` (further, e.g. tighter, sets), ``[initial]``, ``[abstraction]``
and ``[validation]``; see ``docs/problem-files.md`` for every key. Every key is checked
and an error names the key and its line; unknown keys are errors.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .checked_toml import (KeyLines, Source, Table, boolean, box_of, choice, expect, int_vector, matrix, name_list,
                           non_negative_int, number, number_or, positive_int, positive_number, region_of, string,
                           table_of, vector)
from .problem import RELATIONS, NetworkProblem, Problem
from ..abstraction.sizing import DEFAULT_SECONDS, Budget
from ..errors import ModelError, ProblemFileError, SpecificationError
from ..models.noise import GaussianMixture
from ..coupling.levels import mean_levels, parameter_levels
from ..coupling.reduction import DEFAULT_DELTA, reduction_relation
from ..models.parameters import ParameterBox
from ..models.reduction import MARGIN, ReducedSystem, reduce_linear, reduced_spaces
from ..models.symbolic import SymbolicDynamics
from ..models.system import LinearSystem, System
from ..models.uncertain import ParametricMixture, UncertainSystem
from ..network.local import LocalDesign
from ..network.network import Network, Subsystem, Wire
from ..spec.dfa import to_dfa

__all__ = ["load_problem", "parse_problem", "problem_from_dict", "Problem"]

def load_problem(path: str | Path) -> Problem:
    """Read a problem file (TOML, docs/method.md §11) into a :class:`Problem`.

    Parameters
    ----------
    path : str or Path
        The file; the files it names (``[data] csv``, ``[validation] system``) are
        resolved relative to its folder.

    Returns
    -------
    Problem or NetworkProblem
        A :class:`NetworkProblem` if the file has ``[[subsystem]]`` tables. Runs with
        :func:`~subsim.solve` or ``subsim run FILE.toml``.

    Raises
    ------
    ProblemFileError
        On a file that cannot be read or parsed, a missing, unknown or invalid key; the
        message names the key and its line.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ProblemFileError(f"cannot read the problem file: {exc.strerror or exc}", path=str(path)) from None
    return parse_problem(text, path=str(path))


def parse_problem(text: str, *, path: str = "<string>") -> Problem | NetworkProblem:
    """:func:`load_problem` on the text of a file.

    Parameters
    ----------
    text : str
        The file's text, TOML.
    path : str, default "<string>"
        Where the text came from: named in the errors, and the folder of the files the
        problem names (``[data] csv``, ``[validation] system``).

    Returns
    -------
    Problem or NetworkProblem
        As :func:`load_problem` returns.

    Raises
    ------
    ProblemFileError
        On text that is not valid TOML, a missing, unknown or invalid key; the message
        names the key and its line.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        line = getattr(exc, "lineno", None)
        raise ProblemFileError(f"not valid TOML: {exc}", path=path, line=line) from None
    return problem_from_dict(data, path=path, text=text)


def problem_from_dict(data: dict, *, path: str = "<dict>", text: str = "") -> Problem | NetworkProblem:
    """A problem from the tables of a file already read (e.g. edited by a script).

    Parameters
    ----------
    data : dict
        The file's tables, as :func:`tomllib.loads` returns them.
    path : str, default "<dict>"
        Where the tables came from: named in the errors, and the folder of the files the
        problem names (``[data] csv``, ``[validation] system``).
    text : str, default ""
        The file's text, if any: it gives the errors their lines (none without it).

    Returns
    -------
    Problem or NetworkProblem
        A :class:`NetworkProblem` if ``data`` has ``subsystem`` tables.

    Raises
    ------
    ProblemFileError
        On a missing, unknown or invalid key; the message names the key (and its line
        when ``text`` is given).
    """
    top = Table(data, (), (), Source(path, KeyLines(text)))
    if "subsystem" in data:
        return _network(top, path)
    top.known = ["name", "description", *_MODEL_KEYS, "initial", "abstraction", "validation", "reduction"]
    top.refuse_unknown()
    name = top.get("name", string, required=True)
    description = top.get("description", string, default=f"problem file {path}")
    model = _model(top, name, path)
    n, m = len(model.states), len(model.inputs)
    X = model.system.state_space
    spec_table = model.spec_table
    horizon = spec_table.get("horizon", positive_int)
    spec_table.finish()

    initial = top.table("initial")
    x0 = initial.get("states", lambda v: [tuple(vector(n, "state")(x)) for x in v], default=[])
    initial.finish()
    for i, x in enumerate(x0):
        if not X.contains(np.array(x)):
            initial.fail("states", f"initial state {i + 1} = {list(x)} lies outside the state space {X!r}")

    q = model.system.nominal.output_matrix.shape[0]
    reduction = top.table("reduction")
    full = None
    if reduction.data:
        full = model.system
        model.system = _reduced(reduction, full, model.params, x0, horizon)
    settings = _abstraction_settings(top.table("abstraction"), model, m, q)

    val = top.table("validation")
    runs = val.get("runs", non_negative_int, default=2000)
    steps = val.get("steps", positive_int)
    true = _true_parameters(val, model.params)
    reference = val.get("system", string)
    val.finish()
    true_system = None
    if reference is not None:
        if true:
            val.fail("true", "give either the true parameters or a system file, not both")
        ref_path = Path(reference) if Path(reference).is_absolute() else Path(path).parent / reference
        ref = load_problem(ref_path)
        if isinstance(ref, NetworkProblem):
            val.fail("system", f"{reference} is a network; the true system of a monolithic problem is monolithic")
        ref_model = ref.system
        ref_names = _model_names(ref_path)
        if ref_names != (list(model.states), list(model.inputs)):
            val.fail("system", f"{reference} has states {ref_names[0]} and inputs {ref_names[1]}; this file has "
                               f"{list(model.states)} and {list(model.inputs)}: the true system must have the same, "
                               "in the same order")
        truth = ref_model.at(ref.true_theta) if isinstance(ref_model, UncertainSystem) else ref_model
        truth.name = f"{ref.name} at its [validation] true parameters"
        true_system = truth
    if horizon is None and steps is None:
        spec_table.fail("horizon", "give the guarantee's horizon here, or [validation] steps")
    if horizon is not None and steps is not None and horizon != steps:
        val.fail("steps", f"must equal specification.horizon = {horizon}: the Monte Carlo check estimates the "
                          "probability the bound is for")
    top.finish()
    if full is not None and true_system is None:
        true_system = full  # the reduced model's bounds are for the full model: the Monte Carlo simulates it
    system = model.system
    return Problem(
        name=name, description=description, system=system, spec=model.formula, x0=list(x0),
        horizon=int(horizon or steps), mc_runs=runs, parameter_sets=model.sets, true_theta=true,
        theta_source=model.learned, true_system=true_system, **settings,
    )


def _reduced(table: Table, full, params: dict, x0, horizon) -> ReducedSystem:
    """The [reduction] table: the full model's reduced model, related to it over the horizon (docs/method.md §5.8)."""
    table.known = ["order", "delta", "state", "operating_input", "margin"]
    table.refuse_unknown()
    order = table.get("order", positive_int, required=True)
    delta = table.get("delta", positive_number, default=DEFAULT_DELTA)
    m = full.nominal.n_inputs if isinstance(full, UncertainSystem) else full.n_inputs
    q0 = table.get("operating_input", vector(m, "input"))
    if isinstance(full, UncertainSystem) or params:
        table.fail("order", "a [reduction] needs a known model (no [parameters] or [data]): the reduction is of one "
                            "linear model")
    if horizon is None:
        table.fail("order", "a [reduction] bounds the output error over the guarantee's horizon: give "
                            "specification.horizon")
    if not 0 < delta < 1:
        table.fail("delta", f"must lie in (0, 1), got {delta}")
    try:
        red = reduce_linear(full, order, operating_input=q0)
    except ModelError as exc:
        table.fail("operating_input" if exc.argument == "operating_input" else "order", str(exc))
    margin = np.asarray(table.get("margin", lambda v: vector(order, "reduced state")(v) if isinstance(v, list)
                                  else number(v), default=MARGIN), dtype=float)
    if np.any(margin < 0):
        table.fail("margin", f"must be >= 0 (a fraction of each reduced state's half-range), got {margin.tolist()}")
    state = table.get("state", box_of(order, "reduced state"))
    try:
        points = np.array(x0) if x0 else None
        X_r, U_r = reduced_spaces(red, full, state, x0=points, horizon=horizon, margin=margin)
        tube = reduction_relation(red, int(horizon), U_r, X_r, delta=delta, x0=points,
                                  margin=margin * X_r.widths / 2)
        reduced = ReducedSystem(red, tube, X_r, U_r, regions=full.regions,
                                name=f"{full.name} reduced to order {order}")
    except ModelError as exc:
        table.fail("state", str(exc))
    table.finish()
    return reduced


#: The tables that describe one system and its specification (a problem file, or a [[subsystem]]).
_MODEL_KEYS = ("states", "inputs", "output_matrix", "dynamics", "noise", "spaces", "regions", "specification",
               "parameters", "sets", "data")


@dataclass
class _Model:
    states: list[str]
    inputs: list[str]
    system: System | UncertainSystem
    params: dict
    sets: dict
    formula: str
    spec_table: Table  # left open: a problem file also reads its horizon there
    learned: dict



def _abstraction_settings(ab: Table, model: _Model, m: int, q: int) -> dict:
    """A monolithic problem's [abstraction] table: the Problem's settings (what it leaves out is "auto").

    A list ``epsilon`` gives one precision per output (q of them; the state when there is no output map).
    """
    n = model.system.nominal.n_states
    cells = int_vector(n, "state")
    settings = dict(
        grid=ab.get("grid", lambda v: v if v == "auto" else tuple(cells(v)), default="auto"),
        input_levels=tuple(ab.get("inputs", int_vector(m, "input"), default=[3] * m)),
        epsilon=ab.get("epsilon", lambda v: tuple(vector(q, "output")(v)) if isinstance(v, list) else number_or("auto")(v),
                       default="auto"),
        subcells=ab.get("subcells", positive_int, default=1),
        feedback=ab.get("feedback", lambda v: v if v == "auto" else (None if v == "none" else
                                                                     tuple(vector(m, "input")(v))), default="auto"),
        coupling_regions=ab.get("coupling_regions", lambda v: tuple(int_vector(n, "state")(v))),
        relation=ab.get("relation", choice(*RELATIONS), default="auto"),
        compare_couplings=ab.get("compare", boolean, default=False),
    )
    # levels of Θ are for growing relations: "auto" may design one
    kind = "growing" if settings["relation"] != "stationary" else "stationary"
    levels = ab.get("parameter_levels", lambda v: v if v == "auto" else (
        None if v == "none" else _parameter_levels(model, kind)(v)), default="auto")
    settings.update(parameter_levels=None if levels == "auto" and kind == "stationary" else levels,
                    mean_levels=ab.get("mean_levels", lambda v: None if v == "none" else _mean_levels(model, kind)(v)))
    budget_seconds = ab.get("budget_seconds", positive_number)
    budget_mib = ab.get("budget_mib", positive_number)
    ab.finish()
    if budget_seconds is not None or budget_mib is not None:
        settings["budget"] = Budget(DEFAULT_SECONDS if budget_seconds is None else budget_seconds,
                                    None if budget_mib is None else int(budget_mib * 2**20))
    if settings["epsilon"] != "auto" and np.any(np.asarray(settings["epsilon"]) <= 0):
        ab.fail("epsilon", f"must be positive (one number, or one per output) or \"auto\", got {settings['epsilon']}")
    return settings

def _model(top: Table, name: str, path: str) -> _Model:
    """The system and the formula of a problem file or of one [[subsystem]] table."""
    states = top.get("states", name_list, required=True)
    inputs = top.get("inputs", name_list, required=True)
    n, m = len(states), len(inputs)
    if n == 0 or m == 0:
        top.fail("states" if n == 0 else "inputs", "needs at least one name")
    C = top.get("output_matrix", lambda v: np.array(v, dtype=float) if isinstance(v, list) else
                expect("a matrix (list of rows)")(v))
    if C is not None and (C.ndim != 2 or C.shape[1] != n):
        top.fail("output_matrix", f"must be a p x {n} matrix, got shape {np.shape(C)}")
    p = n if C is None else C.shape[0]

    data = top.table("data")
    learned = {}
    if data.data:
        for key in ("parameters", "noise"):
            if key in top.data:
                top.fail(key, "the parameters and the noise are learned from [data]; remove this table")
        names = data.get("parameters", name_list, default=[])
        dynamics = _dynamics(top.table("dynamics", required=True), states, inputs, names, all_listed=True)
        theta_box, noise, learned = _learn(data, dynamics, states, inputs, path)
        params = {k: None for k in theta_box.names}
    else:
        params, theta_box = _parameters(top.table("parameters"))
        dynamics = _dynamics(top.table("dynamics", required=True), states, inputs, list(params))
        noise = _noise(top.tables("noise", required=True), n, params)
        _refuse_unused(top.table("parameters"), params, dynamics, top.data.get("noise", []))
        _refuse_state_nonlinear(top.table("dynamics"), dynamics, states)
    spaces = top.table("spaces", required=True)
    X = spaces.get("state", box_of(n, "state"), required=True)
    U = spaces.get("input", box_of(m, "input"), required=True)
    spaces.finish()
    regions_table = top.table("regions", required=True)
    regions = {key: regions_table.get(key, region_of(p)) for key in list(regions_table.data)}
    regions_table.finish()

    try:
        system = _system(name, dynamics, noise, X, U, regions, C, theta_box)
    except ModelError as exc:
        key = _region_key(str(exc), regions)
        if key is not None:
            regions_table.fail(key, str(exc))
        top.fail(None, str(exc))

    spec_table = top.table("specification", required=True)
    formula = spec_table.get("formula", string, required=True)
    try:
        to_dfa(formula, tuple(regions))
    except SpecificationError as exc:
        spec_table.fail("formula", str(exc))
    sets = _sets(top.table("sets"), theta_box)
    return _Model(states, inputs, system, params, sets, formula, spec_table, learned)


def _true_parameters(val: Table, params: dict) -> dict:
    true = val.get("true", table_of("a table {parameter = value}", lambda v: {k: number(x) for k, x in v.items()}),
                   default={})
    unknown = sorted(set(true) - set(params))
    if unknown:
        val.fail("true", f"unknown parameters {unknown} (declared: {list(params)})")
    return true


def _network(top: Table, path: str) -> NetworkProblem:
    """A network problem: [[subsystem]] tables of the monolithic shape, [[wire]] tables (docs/method.md §7, §11)."""
    top.known = ["name", "description", "subsystem", "wire", "specification", "initial", "validation", "figures"]
    name = top.get("name", string, required=True)
    description = top.get("description", string, default=f"problem file {path}")
    spec = top.table("specification", required=True)
    spec.known = ["horizon"]
    horizon = spec.get("horizon", positive_int, required=True)
    spec.finish()

    tables, models = _subsystems(top, path)
    wires, bounds, wire_tables = _wires(top, models)
    internal = {sub: sorted({w.input for w in wires if w.target == sub}) for sub in models}
    designs = {sub: _local_design(t.table("abstraction"), model, internal[sub])
               for t, (sub, model) in zip(tables, models.items())}
    set_names = list(dict.fromkeys(k for m in models.values() for k in m.sets)) or ["known"]

    def build(set_name: str) -> Network:
        subs = [Subsystem(sub, m.system.with_parameters(m.sets[set_name]) if set_name in m.sets else m.system,
                          m.formula, internal=internal[sub]) for sub, m in models.items()]
        return Network(subs, wires, bounds)

    try:
        networks = {k: build(k) for k in set_names}
    except ModelError as exc:
        bad = next((w for w in wires if str(w) in str(exc)), wires[0])
        wire_tables[bad].fail(None, str(exc))

    true = _subsystem_truths(tables, models)
    points = _network_initial(top.table("initial"), models)
    val = top.table("validation")
    val.known = ["runs", "compare"]
    runs = val.get("runs", non_negative_int, default=2000)
    compare = val.get("compare", boolean, default=False)
    val.finish()
    if compare:
        missing = [sub for sub, d in designs.items() if d.epsilon is None]
        if missing:
            val.fail("compare", f"the comparison runs stationary relations: give abstraction.epsilon for {missing}")
    figure_reference, figure_slice = _network_figures(top.table("figures"), models)
    top.finish()
    return NetworkProblem(name=name, description=description, networks=networks, designs=designs,
                          horizon=horizon, x0=points, mc_runs=runs, true_theta=true,
                          figure_reference=figure_reference, figure_slice=figure_slice, compare_couplings=compare,
                          state_names={sub: m.states for sub, m in models.items()})


def _subsystems(top: Table, path: str) -> tuple[list[Table], dict[str, _Model]]:
    """The [[subsystem]] tables and each one's system and formula, by name."""
    tables = top.tables("subsystem", required=True)
    models: dict[str, _Model] = {}
    for t in tables:
        t.known = ["name", *_MODEL_KEYS, "abstraction", "validation"]
        sub = t.get("name", string, required=True)
        if not sub.isidentifier():
            t.fail("name", f"must be an identifier (letters, digits, _), got {sub!r}")
        if sub in models:
            t.fail("name", f"a second subsystem named {sub!r}")
        models[sub] = _model(t, sub, path)
        models[sub].spec_table.finish()
    return tables, models


def _wires(top: Table, models: dict[str, _Model]) -> tuple[list[Wire], dict, dict]:
    """The [[wire]] tables: the wires, the bound on each wired output, and the table of each wire."""
    wires, bounds, wire_tables = [], {}, {}
    for w in top.tables("wire", required=True):
        w.known = ["source", "output", "target", "input", "bound"]
        (source, output), (target, inp) = (_wire_end(w, models, *end) for end in
                                           (("source", "output", "outputs"), ("target", "input", "inputs")))
        bound = w.get("bound", vector(2, "end"), required=True)
        if not bound[0] < bound[1]:
            w.fail("bound", f"needs lo < hi, got {bound}")
        space = models[target].system.nominal.input_space
        lo, hi = float(space.lower[inp]), float(space.upper[inp])
        if bound[0] < lo or bound[1] > hi:
            # the run would refuse it (and widen it by the source's precision first): say so where it is written
            w.fail("bound", f"{list(bound)} leaves the range [{lo:g}, {hi:g}] of {target}'s input "
                            f"{models[target].inputs[inp]!r}: the wired values must lie in its input space")
        key = (source, output)
        if key in bounds and bounds[key] != tuple(bound):
            w.fail("bound", f"{source} output {output} already has the bound {list(bounds[key])} on another wire")
        bounds[key] = tuple(bound)
        wire = Wire(source, output, target, inp)
        wires.append(wire)
        wire_tables[wire] = w
        w.finish()
    return wires, bounds, wire_tables


def _wire_end(w: Table, models: dict[str, _Model], end: str, index_key: str, what: str) -> tuple[str, int]:
    """One end of a wire: the subsystem and the index of its output (source) or input (target)."""
    sub = w.get(end, string, required=True)
    if sub not in models:
        w.fail(end, f"unknown subsystem {sub!r}; subsystems: {list(models)}")
    model = models[sub]
    C = _output_matrix(model.system)
    # outputs have names only where y = x
    names = model.inputs if end == "target" else (
        model.states if C.shape[0] == C.shape[1] and np.array_equal(C, np.eye(len(C))) else [])
    count = len(model.inputs) if end == "target" else C.shape[0]
    return sub, w.get(index_key, _index_or_name(names, count, f"{sub!r} {what}"), required=True)


def _subsystem_truths(tables: list[Table], models: dict[str, _Model]) -> dict:
    """Each subsystem's [validation] true parameters (and the end of its table)."""
    true = {}
    for t, (sub, model) in zip(tables, models.items()):
        val = t.table("validation")
        val.known = ["true"]
        values = _true_parameters(val, model.params)
        val.finish()
        if values:
            true[sub] = values
        t.finish()
    return true


def _network_initial(initial: Table, models: dict[str, _Model]) -> list[dict]:
    """The [initial] network states: one state per subsystem, each inside its state space."""
    x0 = initial.get("states", lambda v: v if isinstance(v, list) else expect("a list of tables")(v), default=[])
    points = []
    for i, point in enumerate(x0):
        if not isinstance(point, dict) or set(point) != set(models):
            initial.fail("states", f"initial state {i + 1} must be a table with one state per subsystem "
                                   f"{{{', '.join(f'{k} = [...]' for k in models)}}}, got {point!r}")
        state = {}
        for sub, model in models.items():
            try:
                xi = vector(len(model.states), f"state of {sub}")(point[sub])
            except ValueError as exc:
                initial.fail("states", f"initial state {i + 1}, {sub}: {exc}")
            X = model.system.state_space
            if not X.contains(np.array(xi)):
                initial.fail("states", f"initial state {i + 1}: {sub} = {xi} lies outside its state space {X!r}")
            state[sub] = tuple(xi)
        points.append(state)
    initial.finish()
    return points


def _network_figures(figures: Table, models: dict[str, _Model]) -> tuple[dict, dict]:
    """The [figures] table: the other subsystems' states in the global panel, and fixed coordinates."""
    figures.known = ["reference", "slice"]
    reference = figures.get("reference", table_of("a table {subsystem = [state]}"), default={})
    slices = figures.get("slice", table_of("a table {subsystem = {state = value}}"), default={})
    figures.finish()
    figure_reference = {}
    for sub, xi in reference.items():
        if sub not in models:
            figures.fail("reference", f"unknown subsystem {sub!r}; subsystems: {list(models)}")
        figure_reference[sub] = tuple(vector(len(models[sub].states), f"state of {sub}")(xi))
    figure_slice = {}
    for sub, fixed in slices.items():
        if sub not in models or not isinstance(fixed, dict) or not set(fixed) <= set(models[sub].states):
            figures.fail("slice", f"{sub} = {fixed!r}: needs a subsystem and {{state = value}} of its states")
        figure_slice[sub] = {models[sub].states.index(k): number(v) for k, v in fixed.items()}
    return figure_reference, figure_slice


def _output_matrix(system) -> np.ndarray:
    return system.nominal.output_matrix


def _index_or_name(names: list[str], count: int, what: str):
    """An index into ``count`` entries (from 0), or one of ``names``."""
    def convert(v) -> int:
        if isinstance(v, str):
            if v not in names:
                raise ValueError(f"{v!r} is not one of the {what} {names}" if names else
                                 f"the {what} have no names (an output matrix is given): use an index from 0")
            return names.index(v)
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < count:
            raise ValueError(f"must be a name or an index 0..{count - 1} into the {what}, got {v!r}")
        return int(v)
    return convert


def _local_design(ab: Table, model: _Model, internal: list[int]) -> LocalDesign:
    """A subsystem's [abstraction] table: its LocalDesign (no "auto": a network's designs are explicit)."""
    n = len(model.states)
    n_ext = len(model.inputs) - len(internal)
    n_out = _output_matrix(model.system).shape[0]
    ab.known = ["grid", "inputs", "epsilon", "internal_levels", "subcells", "feedback", "relation", "mean_levels",
                "parameter_levels"]
    relation = ab.get("relation", choice("stationary", "growing"), default="stationary")

    def epsilon(v):
        if isinstance(v, list):
            out = tuple(vector(n_out, "output")(v))
        else:
            out = number(v)
        if min(np.atleast_1d(out)) <= 0:
            raise ValueError(f"must be positive, got {v!r}")
        return out

    def per_internal(v):
        if isinstance(v, int) and not isinstance(v, bool) and v > 0:
            return v
        return tuple(int_vector(len(internal), "internal input")(v))

    design = LocalDesign(
        grid=tuple(ab.get("grid", int_vector(n, "state"), required=True)),
        input_levels=tuple(ab.get("inputs", int_vector(n_ext, "external input"), default=[3] * n_ext)),
        epsilon=ab.get("epsilon", epsilon, required=relation == "stationary"),
        internal_levels=ab.get("internal_levels", per_internal, default=3),
        subcells=ab.get("subcells", positive_int, default=1),
        feedback=ab.get("feedback", lambda v: None if v == "none" else (
            v if v == "auto" else tuple(vector(n_ext, "external input")(v)))),
        relation=relation,
        mean_levels=ab.get("mean_levels", _mean_levels(model, relation)),
        parameter_levels=ab.get("parameter_levels", _parameter_levels(model, relation)),
    )
    ab.finish()
    return design


def _growing_only(relation: str, levels_of, read):
    """A reader of a levels key: growing relations only, the value read, then refused here (naming why) where
    ``levels_of`` refuses it for this model."""
    def convert(v):
        if relation != "growing":
            raise ValueError('is for growing relations (relation = "growing") only')
        out = read(v)
        try:
            levels_of(out)
        except ModelError as exc:
            raise ValueError(str(exc)) from exc
        return out
    return convert


def _parameter_levels(model: _Model, relation: str):
    """The reader of ``parameter_levels``: parts per uncertain dynamics parameter (growing relations)."""
    def read(v):
        if not isinstance(v, dict):
            raise ValueError(f"must be a table of parameter = parts, e.g. {{ c = 4 }}, got {v!r}")
        return dict(v)
    return _growing_only(relation, lambda v: parameter_levels(model.system, v), read)


def _mean_levels(model: _Model, relation: str):
    """The reader of ``mean_levels``: levels per state axis of the uncertain noise means (growing relations)."""
    return _growing_only(relation, lambda v: mean_levels(model.system, v),
                         lambda v: tuple(int_vector(len(model.states), "state")(v)))


def _refuse_unused(table: Table, params: dict, dynamics: SymbolicDynamics, noise: list) -> None:
    """Refuse a declared parameter that neither the dynamics nor the noise uses: Θ would hold a
    direction nothing depends on, and the true value given for it would be checked against nothing."""
    used = {str(sym) for sym in dynamics.expressions.free_symbols}
    for component in noise:
        for value in (component.get("weight"), *(component.get("mean") or [])):
            if isinstance(value, str):
                used.add(value)
    unused = [k for k in params if k not in used]
    if unused:
        table.fail(unused[0], f"parameter {unused[0]!r} is declared but neither the dynamics nor the noise uses it")


def _model_names(path: Path) -> tuple[list, list]:
    """The ``states`` and ``inputs`` a (monolithic) problem file names."""
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    return list(data.get("states", [])), list(data.get("inputs", []))


def _refuse_state_nonlinear(table: Table, dynamics: SymbolicDynamics, states) -> None:
    """Refuse a parameter that multiplies a term not affine in the state (c·sin x, c·x²): no coupling bounds it."""
    bad = dynamics.state_nonlinear_parameters()
    if bad:
        row, name = bad[0]
        table.fail(states[row], f"parameter {name!r} multiplies a term that is not affine in the state; subsim bounds "
                                "an uncertain parameter only where it enters affinely in x (c·x, c·u, c·u·x "
                                f"or c alone, docs/problem-files.md): give {name} a known value, or move it to such a term")


def _parameters(table: Table) -> tuple[dict, ParameterBox | None]:
    params = {}
    for key in list(table.data):
        entry = table.get(key, table_of("a table { range = [lo, hi], nominal = x }"))
        extra = sorted(set(entry) - {"range", "nominal"})
        if extra:
            table.fail(key, f"unknown key {extra[0]!r} (a parameter has 'range' and 'nominal')")
        if "nominal" not in entry:
            table.fail(key, "a parameter needs a nominal value: { range = [lo, hi], nominal = x }")
        if "range" not in entry:
            table.fail(key, "a parameter needs a range: { range = [lo, hi], nominal = x }")
        try:
            lo, hi = vector(2, "end")(entry["range"])
            params[key] = (lo, hi, number(entry["nominal"]))
        except ValueError as exc:
            table.fail(key, str(exc))
    table.finish()
    if not params:
        return {}, None
    try:
        box = ParameterBox({k: (lo, hi) for k, (lo, hi, _) in params.items()},
                           {k: nom for k, (_, _, nom) in params.items()})
    except ModelError as exc:
        bad = next((k for k in params if k in str(exc)), None)
        table.fail(bad, str(exc))
    return params, box


def _learn(table: Table, dynamics: SymbolicDynamics, states, inputs, path: str):
    from .data import learn_theta, read_transitions

    csv_name = table.get("csv", string, required=True)
    confidence = table.get("confidence", number, default=0.95)
    if not 0 < confidence < 1:
        table.fail("confidence", f"must lie in (0, 1), got {confidence}")
    components = table.get("components", positive_int, default=4)
    seed = table.get("seed", non_negative_int, default=0)
    table.finish()
    csv_path = Path(csv_name) if Path(csv_name).is_absolute() else Path(path).parent / csv_name
    try:
        x, u, x_next = read_transitions(csv_path, states, inputs)
        box, noise, info = learn_theta(dynamics, x, u, x_next, confidence=confidence, max_components=components,
                                       rng=seed)
    except (ValueError, ModelError) as exc:
        table.fail("csv", str(exc))
    return box, noise, {"csv": str(csv_name), **info}


def _dynamics(table: Table, states, inputs, params, all_listed: bool = False) -> SymbolicDynamics:
    missing = [s for s in states if s not in table.data]
    if missing:
        table.fail(None, f"missing an expression for state {missing[0]!r}")
    exprs = [table.get(s, string) for s in states]
    table.known = states
    table.finish()
    # only the parameters the expressions use belong to f (the others are the noise's)
    used = set().union(*(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", e) for e in exprs))
    if all_listed:
        unused = [q for q in params if q not in used]
        if unused:
            table.fail(None, f"[data] parameters {unused} do not occur in the dynamics")
    try:
        return SymbolicDynamics(exprs, states, inputs, [q for q in params if q in used])
    except ModelError as exc:
        bad = next((s for s, e in zip(states, exprs) if e in str(exc)), None)
        table.fail(bad, str(exc))


def _noise(tables: list[Table], n: int, params: dict):
    weights, means, covs = [], [], []
    entry = number_or(*params)  # a number, or the name of a declared parameter
    for t in tables:
        weights.append(t.get("weight", entry, required=True))
        mean = t.get("mean", lambda v: [entry(x) for x in v] if isinstance(v, list) else
                     expect("a list of numbers or parameter names")(v), required=True)
        if len(mean) != n:
            t.fail("mean", f"must have {n} entries (one per state), got {len(mean)}")
        means.append(mean)
        has_cov, has_std = "covariance" in t.data, "std" in t.data
        if has_cov == has_std:
            t.fail("std" if has_std else None, "give exactly one of 'covariance' and 'std' (published benchmarks "
                   "disagree on which one they mean; say it here)")
        if has_cov:
            cov = t.get("covariance", matrix(n, n, "covariance"))
            if not np.allclose(cov, cov.T):
                t.fail("covariance", "must be symmetric")
            if np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() <= 0:
                t.fail("covariance", "must be positive definite")
        else:
            std = t.get("std", vector(n, "state"))
            if min(std) <= 0:
                t.fail("std", f"every std must be positive, got {std}")
            cov = np.diag(np.square(std))
        covs.append(cov)
        t.finish()
    fixed = all(not isinstance(v, str) for v in weights + [x for mu in means for x in mu])
    try:
        if fixed:
            return GaussianMixture(weights, means, np.array(covs))
        return ParametricMixture(weights, means, np.array(covs))
    except ModelError as exc:
        tables[0].fail(None, str(exc))


def _system(name, dynamics, noise, X, U, regions, C, theta_box):
    if theta_box is not None:
        noise = noise if isinstance(noise, ParametricMixture) else ParametricMixture(
            noise.weights, noise.means, noise.covariances)
        return UncertainSystem(dynamics, noise, X, U, theta_box, regions=regions, output_matrix=C, name=name)
    form = dynamics.affine_form({})
    if form is not None and not np.any(form[2]):
        return LinearSystem(form[0], form[1], noise, X, U, regions=regions, output_matrix=C, name=name)
    return System(dynamics, noise, X, U, regions=regions, output_matrix=C, name=name)


def _region_key(message: str, regions: dict) -> str | None:
    return next((k for k in regions if repr(k) in message or f"region {k}" in message), None)


def _sets(table: Table, theta: ParameterBox | None) -> dict:
    if theta is None:
        table.finish()
        return {}
    sets = {"Theta": theta}
    for key in list(table.data):
        entry = dict(table.get(key, table_of("a table {parameter = [lo, hi], nominal = {...}}")))
        try:
            nominal = {k: number(v) for k, v in table_of("a table {parameter = value}")(
                entry.pop("nominal", {})).items()}
            ranges = {k: tuple(vector(2, "end")(r)) for k, r in entry.items()}
        except ValueError as exc:
            table.fail(key, str(exc))
        unknown = sorted((set(ranges) | set(nominal)) - set(theta.names))
        if unknown:
            table.fail(key, f"unknown parameters {unknown} (declared: {list(theta.names)})")
        bounds = {k: ranges.get(k, (theta.lower[k], theta.upper[k])) for k in theta.names}
        try:
            sets[key] = ParameterBox(bounds, {**theta.nominal, **nominal})
        except ModelError as exc:
            table.fail(key, str(exc))
    table.finish()
    return sets
