"""Particle swarm optimisation over sequences of lookup-table indices (thesis 5.35)."""

from __future__ import annotations

import numpy as np


def pso_indices(cost, m: int, hc: int, rng: np.random.Generator, particles: int = 5, iterations: int = 7,
                warm: np.ndarray | None = None, w_start: float = 0.9, w_end: float = 0.4,
                batch_cost=None):
    """Particle swarm over sequences of ``hc`` table indices in 0..m-1 (5.35), modulo m.

    ``cost(indices) -> float``; ``warm`` (hc,) seeds the first particle (the previous period's
    best shifted by one). ``batch_cost(indices (p, hc)) -> costs (p,)``, when given, scores a
    whole swarm at once instead. Returns (best indices, best cost, evaluations).
    """
    z = rng.uniform(0, m, (particles, hc))
    if warm is not None:
        z[0] = np.asarray(warm, float)
    v = rng.uniform(-m / 4, m / 4, (particles, hc))
    def score(idx: np.ndarray) -> np.ndarray:
        return np.asarray(batch_cost(idx), float) if batch_cost is not None else np.array([cost(i) for i in idx])

    idx = np.mod(np.rint(z), m).astype(int)
    costs = score(idx)
    best_z, best_c = z.copy(), costs.copy()
    g = int(np.argmin(costs))
    gz, gc = z[g].copy(), costs[g]
    evals = particles
    for it in range(1, iterations):
        wk = w_start + (w_end - w_start) * (it - 1) / max(iterations - 2, 1)
        r1, r2 = rng.uniform(0, 2, (2, particles, hc))
        # modulo arithmetic: move along the shorter way round the table
        db = (best_z - z + m / 2) % m - m / 2
        dg = (gz - z + m / 2) % m - m / 2
        v = wk * v + r1 * db + r2 * dg
        z = np.mod(z + v, m)
        idx = np.mod(np.rint(z), m).astype(int)
        costs = score(idx)
        evals += particles
        better = costs < best_c
        best_z[better], best_c[better] = z[better], costs[better]
        g = int(np.argmin(best_c))
        if best_c[g] < gc:
            gz, gc = best_z[g].copy(), best_c[g]
    return np.mod(np.rint(gz), m).astype(int), float(gc), evals


