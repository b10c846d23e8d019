"""Command line: ``subsim list``, ``subsim show NAME``, ``subsim check FILE``, ``subsim run NAME|FILE`` and
``subsim simulate NAME|FILE --controller PATH``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .errors import SubsimError
from .threads import set_threads

__all__ = ["main"]


def _point(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--x0 expects comma-separated numbers, got {text!r}") from None


def _assignment(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name:
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--theta expects NAME=VALUE, got {text!r}") from None


def _auto_or(flag: str, convert=float, what: str = "a number"):
    """A flag's parser: "auto", or the value ``convert`` reads (its error names the flag and ``what``)."""
    def parse(text: str):
        if text.strip().lower() == "auto":
            return "auto"
        try:
            return convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} expects {what} or 'auto', got {text!r}") from None
    return parse


def _grid(values):
    """The --grid flag as make_plan takes it: None, "auto" or the cell counts."""
    if values is None or "auto" not in values:
        return values
    if len(values) > 1:
        raise SubsimError(f"--grid takes either cell counts or 'auto', got {' '.join(map(str, values))}")
    return "auto"


def _budget(args):
    """The --budget-* flags as a Budget (None when neither is given)."""
    from .abstraction.sizing import DEFAULT_SECONDS, Budget

    if args.budget_seconds is None and args.budget_mib is None:
        return None
    return Budget(DEFAULT_SECONDS if args.budget_seconds is None else args.budget_seconds,
                  None if args.budget_mib is None else int(args.budget_mib * 2**20))


def _theta(case, assignments) -> dict:
    """The --theta flags: by name, or for a network by subsystem (SUBSYSTEM.NAME=VALUE)."""
    from .problem import NetworkProblem

    if not isinstance(case, NetworkProblem):
        return dict(assignments)
    theta: dict[str, dict[str, float]] = {}
    for key, value in assignments:
        sub, dot, par = key.partition(".")
        if not dot:
            raise SubsimError(f"--theta for a network needs SUBSYSTEM.NAME=VALUE, got {key!r}")
        theta.setdefault(sub, {})[par] = value
    return theta


def _guarded(step, given: set, target) -> int:
    """Run ``step`` (it prints its result and returns the exit status); an error becomes status 2.

    A ``SubsimError`` or ``ValueError`` prints its message, with the flag of the option it names
    where that option is in ``given`` (a set the step may still fill); an ``OSError`` says
    that ``target`` could not be written.
    """
    try:
        return step()
    except (SubsimError, ValueError) as exc:
        print(f"subsim: error: {_with_flag(exc, given)}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"subsim: error: cannot write {target}: {exc}", file=sys.stderr)
        return 2


def _simulate(case, args) -> int:
    """``subsim simulate``: the saved controller's Monte Carlo estimates, printed (and written with --out)."""
    from .io import write_json
    from .problem.simulate import simulate_saved

    found = simulate_saved(case, args.controller, x0=args.x0, runs=args.runs, horizon=args.horizon,
                           theta=_theta(case, args.theta), seed=args.seed)
    if args.out:
        write_json(args.out, found)
    print(f"{found['controller']} (set {found['set']}) on the true system, {found['horizon']} steps"
          + (f", theta {found['theta']}" if found["theta"] else ""))
    for row in found["points"]:
        mc = row["mc"]
        print(f"  x0={row['x0']}: {mc['estimate']:.4f} [{mc['ci95'][0]:.4f}, {mc['ci95'][1]:.4f}] over {mc['runs']} "
              "runs")
    return 0


def _export(args) -> int:
    """``subsim export``: a saved controller's policy table."""
    from .controller.export import MAX_ROWS, export_policy
    from .problem.simulate import load_controller

    meta = export_policy(load_controller(args.controller), args.out, stages=args.stages,
                         max_rows=MAX_ROWS if args.max_rows is None else args.max_rows)
    print(f"wrote {args.out}.csv ({len(meta['dfa_states'])} DFA states x {meta['grid']['counts']} cells per stage) "
          f"and {args.out}.json")
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="subsim", description="Controller synthesis with formal guarantees "
                                "for stochastic systems with partly known models.")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="name the built-in cases")
    show = sub.add_parser("show", help="print a built-in case's problem file (to copy and edit)")
    show.add_argument("name", help="case name (see `subsim list`)")
    check = sub.add_parser("check", help="validate a problem file without solving it: feasible epsilon, memory "
                                         "and time estimates")
    check.add_argument("name", metavar="FILE", help="problem file (.toml) or built-in case name")
    check.add_argument("--coupling", choices=("joint", "transitive"), default="joint",
                       help="the construction whose feasible epsilon is reported (uncertain monolithic problems)")
    run = sub.add_parser("run", help="run a built-in case or a problem file end to end")
    run.add_argument("name", metavar="NAME|FILE", help="case name (see `subsim list`) or problem file (.toml)")
    run.add_argument("--out", default=None, help="output folder (default: runs/NAME)")
    run.add_argument("--grid", type=_auto_or("--grid", int, "cell counts"), nargs="+", metavar="N",
                     help="cells per state axis, or 'auto': the finest grid the budget allows")
    run.add_argument("--budget-seconds", type=float, metavar="S",
                     help="estimated seconds the abstractions and syntheses may take, for --grid auto (default 120)")
    run.add_argument("--budget-mib", type=float, metavar="MIB",
                     help="memory one abstraction and synthesis may use, for --grid auto (default: half the "
                          "available memory)")
    run.add_argument("--mc-runs", type=int, help="Monte Carlo runs per initial state (0: none)")
    run.add_argument("--x0", type=_point, action="append", default=[], metavar="X1,X2,...",
                     help="extra initial state (repeatable)")
    run.add_argument("--epsilon", type=_auto_or("--epsilon"),
                     help="precision of the relation, or 'auto' (default: the case's)")
    run.add_argument("--subcells", type=int, help="sub-cell snapping factor s")
    run.add_argument("--feedback", type=_auto_or("--feedback"), metavar="SHARE",
                     help="input share reserved for the interface feedback u = û + K(x − x̂) "
                          "(per input; 0 turns it off; 'auto' searches; default: the case's)")
    run.add_argument("--coupling", choices=("joint", "transitive"), default=None,
                     help="joint: one coupling for grid and parameters (default); transitive: the paper's")
    run.add_argument("--relation", choices=("stationary", "growing", "auto"), default=None,
                     help="one relation for every step, boxes that grow over the horizon, or 'auto': each that "
                          "applies, the better bound kept (default: the case's)")
    run.add_argument("--compare", action=argparse.BooleanOptionalAction, default=None,
                     help="also run the other coupling at the same (epsilon, K) (default: the case's)")
    run.add_argument("--horizon", type=int, help="horizon of the guarantee and of the Monte Carlo runs, in steps")
    run.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler (e.g. tcp://host:8786): the local syntheses of a network case, or the "
                          "design search and the Monte Carlo checks of a monolithic one, run on its workers; "
                          "needs pip install 'subsim[distributed]'")
    run.add_argument("--theta", type=_assignment, action="append", default=[], metavar="NAME=VALUE",
                     help="true parameter value for the Monte Carlo check (repeatable; names in the case's docs)")
    run.add_argument("--vertex-runs", type=int, help="Monte Carlo runs per vertex of Θ (default mc-runs/10, min 100)")
    run.add_argument("--seed", type=int, default=None, help="random seed of the Monte Carlo runs (default 0)")
    run.add_argument("--arrays", choices=("chosen", "all"), default="chosen",
                     help="write the controller and value function of each set's guarantee only (default), or "
                          "also of the constructions run for comparison")
    run.add_argument("--quiet", action="store_true", help="no progress output")
    _threads_flag(run)
    sim = sub.add_parser("simulate", help="run a saved controller on a problem's true system (Monte Carlo)")
    sim.add_argument("name", metavar="NAME|FILE", help="case name or problem file the controller was synthesised for")
    sim.add_argument("--controller", required=True, metavar="PATH",
                     help="a saved controller (runs/NAME/controller_SET) or a network's folder "
                          "(runs/NAME/controllers)")
    sim.add_argument("--x0", type=_point, action="append", default=[], metavar="X1,X2,...",
                     help="extra initial state (repeatable; a network's: the subsystems' states in order)")
    sim.add_argument("--runs", type=int, default=1000, help="runs per initial state (default 1000)")
    sim.add_argument("--horizon", type=int, help="steps per run (default the problem's)")
    sim.add_argument("--theta", type=_assignment, action="append", default=[], metavar="NAME=VALUE",
                     help="true parameter value (repeatable; SUBSYSTEM.NAME=VALUE for a network)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--out", metavar="FILE", help="also write the estimates to this JSON file")
    _threads_flag(sim)
    export = sub.add_parser("export", help="write a saved controller's policy as a CSV table with its metadata")
    export.add_argument("--controller", required=True, metavar="PATH", help="a saved controller (runs/NAME/controller_SET)")
    export.add_argument("--out", required=True, metavar="PATH", help="destination without suffix (PATH.csv, PATH.json)")
    export.add_argument("--stages", type=int, nargs="+", metavar="K",
                        help="steps to go to export (default all; the first decision is the horizon)")
    export.add_argument("--max-rows", type=int, default=None, help="refuse a longer table (default 5 million)")
    return p


def _threads_flag(parser) -> None:
    parser.add_argument("--threads", type=_auto_or("--threads", int, "a number of threads"), default=None,
                        help="threads of the parallel kernels and processes of the Monte Carlo checks: a number, or "
                             "'auto' (the default, or SUBSIM_THREADS): chosen from the work and the free cores")


#: The flag of each option of make_plan: errors name the argument, the command line shows its flag.
_FLAGS = {"grid": "--grid", "epsilon": "--epsilon", "subcells": "--subcells", "horizon": "--horizon",
          "feedback": "--feedback", "coupling": "--coupling", "relation": "--relation", "compare": "--compare",
          "mc_runs": "--mc-runs", "vertex_runs": "--vertex-runs", "x0": "--x0", "theta": "--theta",
          "seed": "--seed", "client": "--scheduler", "budget_seconds": "--budget-seconds",
          "budget_mib": "--budget-mib", "runs": "--runs", "controller": "--controller", "threads": "--threads",
          "stages": "--stages"}


def _with_flag(exc: Exception, given=()) -> str:
    """The error's message, with the flag of the option it names where that option was given."""
    argument = getattr(exc, "argument", None)
    flag = _FLAGS.get(argument) if argument in given else None
    return str(exc) if flag is None else f"{exc} (option {flag})"


def _writable(out: str) -> None:
    """Refuse, before any long step, an output folder that cannot be created or written."""
    import os
    from pathlib import Path

    path = Path(out).absolute()
    existing = next(p for p in (path, *path.parents) if p.exists())
    if not existing.is_dir() or (existing == path and not os.access(path, os.W_OK)) or (
            existing != path and not os.access(existing, os.W_OK)):
        raise SubsimError(f"cannot write the results to {out}: {existing} is not a writable folder")


def _problem(name: str, cases: dict):
    """A built-in case by name, or the problem file at ``name``."""
    from pathlib import Path

    from .problem import load_problem

    if name in cases:
        return cases[name]
    if name.endswith(".toml") or Path(name).exists():
        return load_problem(name)
    raise SubsimError(f"unknown case {name!r} and no such problem file; known cases: {', '.join(cases)}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``subsim`` command (see :func:`_main`); a ``--threads`` setting lasts for this call only.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after the program name; None reads them from ``sys.argv``.

    Returns
    -------
    int
        The exit status (see :func:`_main`).
    """
    from .threads import get_threads

    before = get_threads()
    try:
        return _main(argv)
    finally:
        set_threads(before)


def _main(argv: Sequence[str] | None = None) -> int:
    """The ``subsim`` command itself.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after the program name, e.g. ``["run", "problem.toml", "--mc-runs", "200"]``;
        None reads them from ``sys.argv``.

    Returns
    -------
    int
        The exit status: 0 on success, 2 when the case, the file or an option is invalid
        (the error is printed on stderr, naming the flag where an option is at fault).
        Arguments argparse itself rejects exit through :class:`SystemExit` with status 2.
    """
    args = _parser().parse_args(argv)
    if args.command == "export":
        return _guarded(lambda: _export(args), {"stages", "controller"}, args.out)
    from .cases import CASES

    if args.command == "list":
        width = max(map(len, CASES))
        for name, case in CASES.items():
            print(f"{name:<{width}}  {case.description}")
        return 0
    if args.command == "show":
        from .cases import PROBLEM_FILES, problem_text

        if args.name not in PROBLEM_FILES:
            print(f"subsim: unknown case {args.name!r}; built-in cases: {', '.join(PROBLEM_FILES)}", file=sys.stderr)
            return 2
        print(problem_text(args.name), end="")
        return 0
    given: set = set()
    try:
        if getattr(args, "threads", None) is not None:
            given.add("threads")
            set_threads(args.threads)
        case = _problem(args.name, CASES)
        if args.command == "check":
            from .problem.check import check_problem

            print(check_problem(case, coupling=args.coupling))
            return 0
    except (SubsimError, ValueError) as exc:
        print(f"subsim: error: {_with_flag(exc, given)}", file=sys.stderr)
        return 2
    if args.command == "simulate":
        return _guarded(lambda: _simulate(case, args), {"x0", "runs", "horizon", "theta", "seed", "controller"},
                        args.out)
    out = args.out or f"runs/{case.name}"
    return _guarded(lambda: _run(case, args, out, given), given, f"the results to {out}")


def _run(case, args, out: str, given: set) -> int:
    """``subsim run``: every option checked before the long steps, the results written once they are done."""
    from .problem import make_plan, report, solve

    options = dict(mc_runs=args.mc_runs, x0=args.x0, vertex_runs=args.vertex_runs,
                   coupling=args.coupling or "joint", compare=args.compare, client=args.scheduler,
                   seed=0 if args.seed is None else args.seed, progress=not args.quiet,
                   grid=_grid(args.grid), epsilon=args.epsilon, subcells=args.subcells, horizon=args.horizon,
                   feedback=args.feedback, relation=args.relation)
    options["theta"] = _theta(case, args.theta)
    given |= {k for k, v in options.items() if v not in (None, (), [], {})} - {"progress", "coupling", "seed"}
    given |= {k for k in ("budget_seconds", "budget_mib") if getattr(args, k) is not None}
    options["budget"] = _budget(args)
    given |= {k for k, v in (("coupling", args.coupling), ("seed", args.seed)) if v is not None}
    _writable(out)
    summary = report(solve(make_plan(case, **options)), out, arrays=args.arrays)
    estimate = summary.get("memory_estimate_mb")
    print(f"wrote {out}/summary.json (total {summary['timings_s']['total']:.1f} s, "
          f"peak {summary['peak_rss_mb']:.0f} MiB"
          + ("" if estimate is None else f", estimated {estimate:.0f} MiB for one abstraction and synthesis") + ")")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
