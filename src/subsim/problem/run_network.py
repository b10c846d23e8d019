"""End-to-end runs of a network case: local syntheses, global bound, Monte Carlo, figures (DESIGN §7)."""

from __future__ import annotations

import dataclasses

import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .case import NetworkCase
from ..errors import ModelError
from ..io import write_json
from ..parallel import as_client
from ..models.uncertain import UncertainSystem
from ..network.closed_loop import monte_carlo_network
from ..network.local import synthesize_network
from ..network.network import Network
from .run import holds_for, peak_rss_mb

__all__ = ["run_network_case", "split_state", "validation_thetas"]


def split_state(network: Network, flat: Sequence[float]) -> dict[str, np.ndarray]:
    """Split a flat network state (subsystems in network order) into per-subsystem states."""
    sizes = {n: s.nominal.n_states for n, s in network.subsystems.items()}
    flat = np.asarray(flat, dtype=float)
    if flat.size != sum(sizes.values()):
        raise ModelError(f"a network state has {sum(sizes.values())} coordinates "
                         f"({', '.join(f'{n}: {k}' for n, k in sizes.items())}), got {flat.size}", argument="x0")
    out, i = {}, 0
    for n, k in sizes.items():
        out[n] = flat[i:i + k]
        i += k
    return out


def validation_thetas(network: Network, rng: np.random.Generator, *, n_vertices: int = 6,
                      n_interior: int = 2) -> list[dict[str, dict[str, float]]]:
    """Parameter points of the whole network for the Monte Carlo check: corners of Θ and interior points.

    The corners include the two extreme corners (all lower, all upper); the rest
    are drawn at random, since Θ of a network has too many vertices to try all.
    """
    boxes = {n: s.model.parameters for n, s in network.subsystems.items() if isinstance(s.model, UncertainSystem)}
    if not boxes:
        return []
    points = []
    for k in range(n_vertices + n_interior):
        theta = {}
        for n, box in boxes.items():
            if k == 0:
                theta[n] = dict(box.lower)
            elif k == 1:
                theta[n] = dict(box.upper)
            elif k < n_vertices:
                theta[n] = {p: (box.lower[p] if rng.random() < 0.5 else box.upper[p]) for p in box.names}
            else:
                theta[n] = {p: float(rng.uniform(box.lower[p], box.upper[p])) for p in box.names}
        points.append(theta)
    return points


def _check_theta(network: Network, theta: Mapping[str, Mapping[str, float]]) -> dict:
    out = {}
    for n, values in theta.items():
        if n not in network.subsystems:
            raise ModelError(f"--theta names unknown subsystem {n!r}; subsystems: {list(network.subsystems)}",
                             argument="theta")
        model = network.subsystems[n].model
        if not isinstance(model, UncertainSystem):
            raise ModelError(f"subsystem {n!r} has no uncertain parameters", argument="theta")
        out[n] = model.parameters.complete(values)
    return out


def run_network_case(
    case: NetworkCase,
    out: str | Path,
    *,
    mc_runs: int | None = None,
    x0: Sequence[Sequence[float]] = (),
    theta: Mapping[str, Mapping[str, float]] | None = None,
    vertex_runs: int | None = None,
    coupling: str = "joint",
    compare: bool | None = None,
    client=None,
    seed: int = 0,
    progress: bool = True,
    artefacts: dict | None = None,
) -> dict:
    """Run a network case: synthesise per set, bound, validate by Monte Carlo, write results.

    ``artefacts``, if given, receives the :class:`~subsim.network.local.NetworkResult` of
    each set (the run's coupling), for :func:`~subsim.solve`.

    ``client`` (a ``dask.distributed.Client`` or a scheduler address) runs the local
    syntheses as parallel tasks (:func:`~subsim.network.local.synthesize_network`).
    ``coupling`` ("joint", DESIGN §5.4, or "transitive", the paper's) is used by every
    subsystem; ``compare`` (default: the case's ``compare_couplings``) also runs the
    other one, reported under ``"SET/transitive"`` (or ``"SET/joint"``).

    Points of ``summary.json`` carry the full network state as ``x0`` (subsystems in
    network order), the global bound as ``lower_bound``, the local bounds as
    ``local_bounds``, and the Monte Carlo estimate of the global spec within the
    horizon at the true parameters (``mc``) and at corners and interior points of Θ
    (``mc_vertices``).
    """
    t_start = time.perf_counter()
    client = as_client(client)  # an unreachable scheduler is reported before any work
    if coupling not in ("joint", "transitive"):
        raise ModelError(f"--coupling must be 'joint' or 'transitive', got {coupling!r}", argument="coupling")
    compare = case.compare_couplings if compare is None else bool(compare)
    couplings = [coupling] + ([c for c in ("joint", "transitive") if c != coupling] if compare else [])
    runs = case.mc_runs if mc_runs is None else int(mc_runs)
    if runs < 0:
        raise ModelError("--mc-runs must be >= 0", argument="mc_runs")
    n_vertex_runs = max(100, runs // 10) if vertex_runs is None else int(vertex_runs)
    networks = {s: case.build_network(s) for s in case.sets}
    first = next(iter(networks.values()))
    points = [split_state(first, [c for n in first.subsystems for c in p[n]]) for p in case.x0]
    points += [split_state(first, p) for p in x0]
    for p in points:
        for n, xi in p.items():
            space = first.subsystems[n].nominal.state_space
            if not space.contains(xi):
                raise ModelError(f"x0 of {n!r} = {xi.tolist()} lies outside its state space {space!r}",
                                 argument="x0")
    true_theta = {n: dict(v) for n, v in case.true_theta.items()}
    for n, v in (theta or {}).items():
        true_theta.setdefault(n, {}).update(v)
    true_theta = _check_theta(first, true_theta)
    out = Path(out)

    def log(msg: str) -> None:
        if progress:
            print(f"[subsim {case.name}] {msg}", flush=True)

    rng = np.random.default_rng(seed)
    rows, set_rows, results, pending = [], {}, {}, []
    runs_by_key = [(set_name, net, c) for set_name, net in networks.items() for c in couplings]
    for set_name, net, cname in runs_by_key:
        key = set_name if cname == coupling else f"{set_name}/{cname}"
        t = time.perf_counter()
        # the comparison with the paper's construction uses its stationary relations
        designs = {n: dataclasses.replace(d, coupling=cname, **({"relation": "stationary"} if cname == "transitive"
                                                                 else {}))
                   for n, d in case.designs.items()}
        nr = synthesize_network(net, designs, horizon=case.horizon, progress=progress, client=client)
        if cname == coupling:
            results[set_name] = nr
            if artefacts is not None:
                artefacts[set_name] = nr
        for n, loc in nr.locals.items():
            info = loc.info
            log(f"{key}/{n}: {info['n_cells']} cells x {info['n_inputs']} inputs, {info['coupling']} coupling, "
                f"epsilon {info.get('output_precision') or loc.relation.epsilon}, delta max "
                f"{loc.relation.delta_max:.4g} (delta2 {info['delta2']:.4g}, delta1 {info.get('delta1_range')}), "
                f"{info['coupling_s'] + info['abstraction_s'] + info['synthesis_s']:.1f} s")
        set_rows[key] = {
            "coupling": cname,
            "cyclic": net.is_cyclic,
            "epsilon": nr.epsilon,
            "delta": nr.delta,
            "subsystems": {n: {"covers": loc.result.covers,
                               "coupling": loc.info["coupling"], "epsilon": loc.relation.epsilon,
                               "output_precision": loc.info.get("output_precision"),
                               "delta_max": loc.relation.delta_max,
                               "delta2": loc.info["delta2"], "delta1_range": loc.info.get("delta1_range"),
                               "delta_joint_range": loc.info.get("delta_joint_range"),
                               "choices": loc.info.get("choices"),
                               "grid": list(case.designs[n].grid), "n_cells": loc.info["n_cells"],
                               "n_inputs": loc.info["n_inputs"], "hold": loc.info["hold"],
                               "timings_s": {"coupling": loc.info["coupling_s"],
                                             "abstraction": loc.info["abstraction_s"],
                                             "synthesis": loc.info["synthesis_s"]}}
                           for n, loc in nr.locals.items()},
            "seconds": time.perf_counter() - t,
        }
        thetas = validation_thetas(net, rng) if runs > 0 else []
        set_points = []
        for p in points:
            local = nr.local_bounds(p)
            set_points.append({"set": set_name, "coupling": cname,
                               "relations": {n: loc.info["coupling"] for n, loc in nr.locals.items()},
                               "x0": [float(v) for n in net.subsystems for v in p[n]],
                               "x0_by_subsystem": {n: v.tolist() for n, v in p.items()},
                               "lower_bound": nr.lower_bound(p), "local_bounds": local,
                               "holds_for": {n: holds_for(loc.result.covers) for n, loc in nr.locals.items()}})
        rows.extend(set_points)
        pending.append((key, net, nr, thetas, set_points))
    summary = {
        "case": case.name,
        "guarantee": f"P(every local spec satisfied within {case.horizon} steps) >= lower_bound, for every "
                     "parameter in the set",
        "coupling": coupling,
        "horizon": case.horizon,
        "subsystems": list(first.subsystems),
        "cyclic": first.is_cyclic,
        "epsilon": max(r["epsilon"] for k, r in set_rows.items() if "/" not in k),
        "delta_max": max(r["delta"] for k, r in set_rows.items() if "/" not in k),
        "timings_s": {"total": time.perf_counter() - t_start,
                      **{s: r["seconds"] for s, r in set_rows.items()}},
        "peak_rss_mb": peak_rss_mb(),
        "sets": set_rows,
        "true_theta": true_theta,
        "points": rows,
        "validation": {"status": "running" if runs > 0 else "skipped"},
    }
    # the synthesis results are on disk before validation starts: a failure there keeps them
    write_json(out / "summary.json", summary)
    t = time.perf_counter()
    try:
        for key, net, nr, thetas, set_points in pending:
            if runs == 0:
                break
            for n, controller in nr.controllers.items():  # each holds for its subsystem's class, θ tried from it
                controller.check_model(net.subsystems[n].model)
            for p, row in zip(points, set_points):
                est = monte_carlo_network(net, nr.controllers, p, runs=runs, horizon=case.horizon,
                                          theta=true_theta, rng=rng)
                row["mc"] = {"theta": true_theta, **est.to_dict()}
                vs = [{"theta": th, **monte_carlo_network(net, nr.controllers, p, runs=n_vertex_runs,
                                                          horizon=case.horizon, theta=th, rng=rng).to_dict()}
                      for th in thetas]
                row["mc_vertices"] = vs
                local = row["local_bounds"]
                log(f"{key}: x0={row['x0']}: global bound {row['lower_bound']:.4f} (local "
                    f"{', '.join(f'{k} {v:.3f}' for k, v in local.items())}), MC {est.estimate:.4f} "
                    f"[{est.ci95[0]:.4f}, {est.ci95[1]:.4f}]"
                    + (f"; lowest upper CI over {len(vs)} θ: {min(v['ci95'][1] for v in vs):.4f}" if vs else ""))
        pending.clear()
        from .plotting_network import network_figures

        network_figures(out, case, results)
    except Exception as exc:
        summary["validation"] = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
        write_json(out / "summary.json", summary)
        raise
    summary["timings_s"]["validation"] = time.perf_counter() - t
    summary["timings_s"]["total"] = time.perf_counter() - t_start
    summary["peak_rss_mb"] = peak_rss_mb()
    summary["validation"] = {"status": "done" if runs > 0 else "skipped"}
    write_json(out / "summary.json", summary)
    return summary
