"""Figures of a network case (paper Fig. 4): local bounds over each subsystem's initial states
and the global bound over the last subsystem's initial states."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .plotting import save_figure, plt

__all__ = ["network_figures"]


def _local_map(local, network, name, fixed=None, resolution=(80, 60)):
    """Local bound of ``name`` over a 2-D slice of its state space.

    ``fixed`` maps state indices to values; the first two other axes are plotted (the
    first and last when nothing is fixed), any further ones sit at the centre.
    """
    sub = network.subsystems[name]
    box = sub.nominal.state_space
    n = box.dim
    fixed = fixed or {}
    free = [i for i in range(n) if i not in fixed]
    free = [free[0], free[-1]] if not fixed and n > 2 else free[:2]
    xs = np.linspace(box.lower[free[0]], box.upper[free[0]], resolution[0])
    ys = np.linspace(box.lower[free[1]], box.upper[free[1]], resolution[1])
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.tile(box.center, (X.size, 1))
    for k, v in fixed.items():
        pts[:, k] = v
    pts[:, free[0]], pts[:, free[1]] = X.ravel(), Y.ravel()
    return free, xs, ys, np.asarray(local.lower_bound(pts)).reshape(X.shape)


def _panel(ax, fig, xs, ys, Z, title, xlabel, ylabel):
    im = ax.imshow(Z.T, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), aspect="auto",
                   vmin=0, vmax=max(1e-3, float(Z.max())), cmap="viridis")
    fig.colorbar(im, ax=ax)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)


def network_figures(out: Path, case, results: dict) -> None:
    """One PNG per uncertainty set with three panels: first subsystem local, last local, global.

    Subsystems with more than two states are shown as the slice of the case's
    ``figure_slice``; the global panel is the last subsystem's local bound times the
    others' local bounds at their ``figure_reference`` states (the centre of X if none).
    When a subsystem has a single state, the figure is instead one line per subsystem: its
    local bound over its state space.

    Parameters
    ----------
    out : str or Path
        The folder the figures are written to, one ``bounds_<set>.png`` per set.
    case : NetworkProblem
        The problem: its ``name``, ``figure_slice``, ``figure_reference`` and
        ``state_names`` (axis labels; ``x1, x2, ...`` where it has none).
    results : dict of str to NetworkResult
        The synthesis of each uncertainty set, by the set's name.
    """
    for set_name, nr in results.items():
        names = list(nr.network.subsystems)
        if any(nr.network.subsystems[n].nominal.n_states < 2 for n in names):
            _line_figure(out, case, set_name, nr)
            continue
        first, last = names[0], names[-1]
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
        panels = []
        for ax, name in zip(axes[:2], (first, last)):
            fixed = case.figure_slice.get(name, {})
            free, xs, ys, Z = _local_map(nr.locals[name], nr.network, name, fixed)
            n = nr.network.subsystems[name].nominal.n_states
            states = case.state_names.get(name) or [f"x{i + 1}" for i in range(n)]
            at = ", ".join(f"{states[k]} = {v:g}" for k, v in fixed.items())
            _panel(ax, fig, xs, ys, Z, f"{name}: local bound" + (f" ({at})" if at else ""),
                   f"{name} {states[free[0]]}", f"{name} {states[free[1]]}")
            panels.append((free, xs, ys, Z, states))
        free, xs, ys, Z, states = panels[1]
        others = [n for n in names if n != last]
        reference = {n: np.asarray(case.figure_reference.get(n, nr.network.subsystems[n].nominal.state_space.center),
                                   float) for n in others}
        p_others = np.prod([float(nr.locals[n].lower_bound(reference[n])) for n in others]) if others else 1.0
        _panel(axes[2], fig, xs, ys, Z * p_others,
               "global bound, " + ", ".join(f"{n} at {reference[n].tolist()}" for n in others),
               f"{last} {states[free[0]]}", f"{last} {states[free[1]]}")
        fig.suptitle(f"{case.name} ({set_name}), horizon {nr.horizon}")
        fig.tight_layout()
        save_figure(fig, Path(out) / f"bounds_{set_name}.png")


def _line_figure(out: Path, case, set_name: str, nr) -> None:
    """Local bounds of scalar subsystems over their initial states."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, loc in nr.locals.items():
        box = nr.network.subsystems[name].nominal.state_space
        xs = np.linspace(box.lower[0], box.upper[0], 400)
        ax.plot(xs, loc.lower_bound(xs[:, None]), label=f"{name}: local bound")
    ax.set_xlabel("initial state")
    ax.set_ylabel("lower bound")
    ax.set_ylim(0, 1.02)
    ax.legend()
    ax.set_title(f"{case.name} ({set_name}), horizon {nr.horizon}")
    fig.tight_layout()
    save_figure(fig, Path(out) / f"bounds_{set_name}.png")
