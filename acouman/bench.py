"""Benchmarks (``acouman bench ...``): measured, not asserted; figures go to docs/benchmarks.md."""

from __future__ import annotations

import platform
import time
from datetime import datetime, timezone
from typing import Any, Callable, Sequence

import numpy as np

from .array import AMPLITUDE_CAP, DEFAULT_OBJECT_PLANE_Z, TransducerArray
from .problems import FieldProblem, criteria, get_criterion
from .solvers import solve_bfgs, solve_lm

__all__ = ["FIELD_SOLVERS", "random_targets", "bench_field", "machine_info"]

#: Benchmark row name -> solver function.
FIELD_SOLVERS: dict[str, Callable[..., Any]] = {"lm-numpy": solve_lm, "bfgs-scipy": solve_bfgs}


def machine_info() -> dict[str, Any]:
    """Where and when a benchmark ran."""
    import os

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def random_targets(
    criterion: str, n_points: int, rng: np.random.Generator, *, half_width: float = 0.04,
    z: float = DEFAULT_OBJECT_PLANE_Z, min_spacing: float = 0.015,
) -> tuple[np.ndarray, np.ndarray]:
    """Seeded random reachable targets: points in a square at height ``z``, at least
    ``min_spacing`` apart; amplitudes in [1000, 2500] Pa; gradients of 2e8 to 8e8 Pa^2/m in a
    random direction; ``free`` targets uniform in their declared ``bench_range``."""
    c = get_criterion(criterion)
    pts: list[np.ndarray] = []
    while len(pts) < n_points:
        p = np.array([*rng.uniform(-half_width, half_width, 2), z])
        if all(np.linalg.norm(p - q) >= min_spacing for q in pts):
            pts.append(p)
    T = np.zeros((n_points, c.n_targets))
    kinds = [t.kind for t in c.targets]
    for j, spec in enumerate(c.targets):
        if spec.kind == "amplitude":
            T[:, j] = rng.uniform(1000.0, AMPLITUDE_CAP, n_points)
        elif spec.kind == "free":
            lo, hi = spec.bench_range
            T[:, j] = rng.uniform(lo, hi, n_points)
    if "gradient_x" in kinds:
        mag = rng.uniform(2e8, 8e8, n_points)
        ang = rng.uniform(0, 2 * np.pi, n_points)
        T[:, kinds.index("gradient_x")] = mag * np.cos(ang)
        T[:, kinds.index("gradient_y")] = mag * np.sin(ang)
    return np.array(pts), T


def bench_field(
    *,
    max_points: int = 4,
    repeats: int = 20,
    seed: int = 0,
    criteria_names: Sequence[str] | None = None,
    solvers: Sequence[str] = ("lm-numpy", "bfgs-scipy"),
    array: TransducerArray | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Reproduce figure 3.4: solve times for 1..max_points points, every criterion and solver.

    Each case solves the same ``repeats`` seeded random instances with every solver from the
    same cold start and to the same tolerance.

    Returns
    -------
    dict
        ``machine``, ``cases`` (list of {criterion, n_points, solver, backend, median_s,
        min_s, max_s, iterations_median, success_rate, max_residual_median}) and ``speedups``
        (BFGS median over LM median per criterion and point count).
    """
    array = array or TransducerArray.acouman16()
    names = list(criteria_names) if criteria_names else list(criteria())
    unknown = [s for s in solvers if s not in FIELD_SOLVERS]
    if unknown:
        from .errors import InputError

        raise InputError(f"unknown benchmark solvers {unknown}; choose from {list(FIELD_SOLVERS)}")
    skipped: list[str] = []
    cases: list[dict[str, Any]] = []
    combos = [(c, n) for c in names for n in range(1, max_points + 1)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(combos) * repeats, desc="bench field", unit="instance")
    for crit, n in combos:
        c = get_criterion(crit)
        if any(t.kind == "free" and t.bench_range is None for t in c.targets):
            skipped.append(f"{crit}: a free target has no bench_range")
            continue
        rng = np.random.default_rng([seed, n, sum(map(ord, crit))])
        problems = []
        for _ in range(repeats):
            pts, T = random_targets(crit, n, rng)
            problems.append(FieldProblem(crit, array, pts, T))
        # warm both paths once so that first-call costs are not timed
        for s in solvers:
            FIELD_SOLVERS[s](problems[0])
        stats: dict[str, list] = {s: [] for s in solvers}
        for pb in problems:
            for s in solvers:
                stats[s].append(FIELD_SOLVERS[s](pb))
            if bar is not None:
                bar.update(1)
        for s in solvers:
            res = stats[s]
            t = np.array([r.solve_time_s for r in res])
            cases.append({
                "criterion": crit,
                "n_points": n,
                "solver": s,
                "backend": res[0].backend,
                "median_s": float(np.median(t)),
                "min_s": float(t.min()),
                "max_s": float(t.max()),
                "iterations_median": float(np.median([r.iterations for r in res])),
                "success_rate": float(np.mean([r.success for r in res])),
                "max_residual_median": float(np.median([r.max_residual for r in res])),
            })
    if bar is not None:
        bar.close()
    speedups = []
    for crit, n in combos:
        lm = [c for c in cases if c["criterion"] == crit and c["n_points"] == n and "lm" in c["solver"]]
        bf = [c for c in cases if c["criterion"] == crit and c["n_points"] == n and "bfgs" in c["solver"]]
        if lm and bf:
            speedups.append({"criterion": crit, "n_points": n,
                             "bfgs_over_lm": bf[0]["median_s"] / lm[0]["median_s"]})
    return {
        "benchmark": "field",
        "machine": machine_info(),
        "settings": {"max_points": max_points, "repeats": repeats, "seed": seed,
                     "array": array.name, "tolerance": 1e-4},
        "cases": cases,
        "speedups": speedups,
        "skipped": skipped,
    }
