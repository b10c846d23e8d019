"""Hand-designed feedback laws for the three cold-start problems, checked by Monte Carlo
on the TRUE systems (the files' [validation] true parameters, with their noise).

The files of this folder were written by a session that read only README.md and
docs/problem-files.md (issue 17's "written without knowledge of subsim's internals"), with
these laws, which decide at which initial states issue 17 asks for a bound of 0.75 (a simple
law succeeding with probability >= 0.999). plant-data.csv: 500 transitions of
plant-truth.toml at its true parameters, states and inputs uniform, numpy seed 1.
Run: python benchmarks/user/cold/simple_laws.py (under a second).

A run succeeds if it satisfies the formula within the horizon; a run that leaves the state
space X before it has satisfied the formula fails. Inputs are saturated to the input space.
"""
import numpy as np

RUNS = 2000


def box(x, b):
    b = np.asarray(b, float)
    return np.all((x >= b[:, 0]) & (x <= b[:, 1]), axis=-1)


def mixture(rng, n, comps):
    """comps: list of (weight, mean, std); diagonal Gaussian mixture samples, shape (n, d)."""
    w = np.array([c[0] for c in comps])
    k = rng.choice(len(comps), size=n, p=w / w.sum())
    mean = np.array([c[1] for c in comps])[k]
    std = np.array([c[2] for c in comps])[k]
    return mean + std * rng.standard_normal(mean.shape)


def reach_avoid(step, law, x0, X, goal, avoid, horizon, noise, rng):
    """P(!avoid U[0,H] goal), leaving X = failure."""
    x = np.tile(np.asarray(x0, float), (RUNS, 1))
    done = np.zeros(RUNS, bool)   # satisfied
    dead = np.zeros(RUNS, bool)   # violated
    for t in range(horizon + 1):
        alive = ~done & ~dead
        dead |= alive & (~box(x, X) | (avoid is not None and box(x, avoid)))
        alive = ~done & ~dead
        done |= alive & box(x, goal)
        if t == horizon:
            break
        x = step(x, law(x)) + mixture(rng, RUNS, noise)
    return done.mean()


def always(step, law, x0, X, safe, horizon, noise, rng):
    """P(G[0,H] safe), leaving X = failure."""
    x = np.tile(np.asarray(x0, float), (RUNS, 1))
    ok = np.ones(RUNS, bool)
    for t in range(horizon + 1):
        ok &= box(x, X) & box(x, safe)
        if t == horizon:
            break
        x = step(x, law(x)) + mixture(rng, RUNS, noise)
    return ok.mean()


# ---------------------------------------------------------------- 1. pendulum (true c = 0.5)
def pendulum():
    c, dt = 0.5, 0.05
    X = [[-1.5, 1.5], [-3.0, 3.0]]
    goal = [[0.4, 0.7], [-0.5, 0.5]]
    obstacle = [[-0.2, 0.2], [1.8, 3.0]]
    noise = [(0.7, [0.0, 0.0], [0.01, 0.04]), (0.3, [0.0, 0.03], [0.01, 0.08])]

    def step(x, u):
        th, om = x[:, 0], x[:, 1]
        return np.column_stack([th + dt * om, om + dt * (-9.81 * np.sin(th) - c * om + u[:, 0])])

    def law(x):
        # cascade: saturated angle loop (gain 5 from below, 3 from above) -> speed reference,
        # capped so the pendulum can brake to 1.5 rad/s before the obstacle's angle band
        # (cap sqrt(1.5^2 + 2*5*d), d = distance left of theta = -0.35), then a speed loop
        # with gravity and friction compensation; torque saturated to [-8, 8]
        th, om = x[:, 0], x[:, 1]
        wmax = np.sqrt(1.5 ** 2 + 2 * 5.0 * np.maximum(0.0, -0.35 - th))
        e = 0.55 - th
        wref = np.clip(np.where(e > 0, 5.0, 3.0) * e, -3.0, wmax)
        tau = 9.81 * np.sin(th) + 0.4 * om + 12.0 * (wref - om)
        return np.clip(tau, -8.0, 8.0)[:, None]

    return [reach_avoid(step, law, x0, X, goal, obstacle, 20, noise, np.random.default_rng(100 + i))
            for i, x0 in enumerate([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0], [-0.5, 1.0]])]


# ---------------------------------------------------------------- 2. thermal (true a12 = 0.07)
def thermal():
    a12 = 0.07
    X = [[16, 26]] * 3
    comfort = [[19, 23]] * 3
    noise = [(1.0, [0.0, 0.0, 0.0], [0.1, 0.1, 0.1])]

    def step(x, u):
        T1, T2, T3 = x.T
        return np.column_stack([
            T1 + a12 * (T2 - T1) + 0.02 * (10 - T1) + 1.0 * u[:, 0],
            T2 + a12 * (T1 - T2) + 0.06 * (T3 - T2) + 0.02 * (10 - T2),
            T3 + 0.06 * (T2 - T3) + 0.02 * (10 - T3) + 1.0 * u[:, 1]])

    def law(x):
        # rooms 1 and 3: proportional heater law around a set-point that rises when the
        # unheated middle room is cold (it is warmed only through the walls)
        T1, T2, T3 = x.T
        sp = np.clip(21.5 + 1.5 * (21.0 - T2), 20.5, 22.5)
        h1 = np.clip(0.33 + 0.8 * (sp - T1), 0, 1)
        h3 = np.clip(0.33 + 0.8 * (sp - T3), 0, 1)
        return np.column_stack([h1, h3])

    return [always(step, law, x0, X, comfort, 10, noise, np.random.default_rng(10 + i))
            for i, x0 in enumerate([[21.0, 20.0, 21.0], [19.5, 19.5, 19.5],
                                    [22.5, 22.0, 22.5], [20.0, 21.0, 22.0]])]


# ---------------------------------------------------------------- 3. plant (truth: a = 0.1, b = 0.5)
def plant():
    a, b = 0.1, 0.5
    X = [[-2, 2], [-2, 2]]
    goal = [[0.8, 1.4], [-0.4, 0.4]]
    danger = [[-0.5, 0.5], [0.8, 2.0]]
    noise = [(1.0, [0.0, 0.02], [0.02, 0.05])]

    def step(x, u):
        return np.column_stack([x[:, 0] + 0.2 * x[:, 1], 0.85 * x[:, 1] - a * x[:, 0] + b * u[:, 0]])

    def law(x):
        # saturated position loop -> speed reference |x2| <= 0.55 (below the danger's 0.8),
        # speed loop inverting the nominal model (no drift compensation), u saturated to [-1, 1]
        x1, x2 = x.T
        vref = np.clip(0.8 * (1.1 - x1), -0.55, 0.55)
        u = (vref - 0.85 * x2 + 0.1 * x1) / 0.5
        return np.clip(u, -1, 1)[:, None]

    return [reach_avoid(step, law, x0, X, goal, danger, 25, noise, np.random.default_rng(20 + i))
            for i, x0 in enumerate([[-1.5, 0.0], [0.0, 0.0], [-1.0, 1.0], [1.5, -1.0]])]


if __name__ == "__main__":
    import time
    for name, fn, x0s in [
            ("pendulum  (!obstacle U[0,20] goal, c = 0.5)", pendulum,
             [[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0], [-0.5, 1.0]]),
            ("thermal   (G[0,10] comfort, a12 = 0.07)", thermal,
             [[21.0, 20.0, 21.0], [19.5, 19.5, 19.5], [22.5, 22.0, 22.5], [20.0, 21.0, 22.0]]),
            ("plant     (!danger U goal, H = 25, a = 0.1, b = 0.5)", plant,
             [[-1.5, 0.0], [0.0, 0.0], [-1.0, 1.0], [1.5, -1.0]])]:
        t = time.time()
        ps = fn()
        print(f"{name}: {time.time() - t:.2f} s, {RUNS} runs per initial state")
        for x0, p in zip(x0s, ps):
            print(f"    x0 = {x0}:  P = {p:.4f}")
