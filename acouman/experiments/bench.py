"""Benchmarks (``acouman bench ...``): measured, not asserted; figures go to docs/benchmarks.md."""

from __future__ import annotations

import platform
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..array import AMPLITUDE_CAP, DEFAULT_OBJECT_PLANE_Z, TransducerArray
from ..problems import FieldProblem, criteria, get_criterion
from ..solvers import solve_bfgs, solve_gspat, solve_lm

__all__ = ["FIELD_SOLVERS", "random_targets", "bench_field", "machine_info", "lm_flops_per_iteration"]

#: Benchmark row name -> solver function. ``lm-c`` runs the build of ``acouman codegen``.
FIELD_SOLVERS: dict[str, Callable[..., Any]] = {
    "lm-numpy": lambda pb: solve_lm(pb, backend="numpy"),
    "lm-c": lambda pb: solve_lm(pb, backend="c"),
    "bfgs-scipy": solve_bfgs,
    "gspat-numpy": solve_gspat,
}
DEFAULT_FIELD_SOLVERS = ("lm-numpy", "lm-c", "bfgs-scipy", "gspat-numpy")


def lm_flops_per_iteration(n_points: int, n_features: int, n_residuals: int, n_phases: int) -> int:
    """Floating-point operations of one accepted LM iteration of the compiled solver.

    Evaluation ``8 K nf N`` (W = rows * exp(j phi) and its sums), Jacobian ``4 n nf N``,
    Gram matrix ``n (n + 1) N``, the gradient and the step ``4 n N``, Cholesky ``n^3 / 3``,
    with ``n = K nr``; sines and cosines are counted once per phase.
    """
    K, nf, N = n_points, n_features, n_phases
    n = K * n_residuals
    return int(N * (8 * K * nf + 4 * n * nf + n * (n + 1) + 4 * n) + n**3 / 3 + 2 * N)


def dgemm_gflops(size: int = 512, repeats: int = 5) -> float:
    """Double-precision matrix-product rate of this CPU on one core, GFLOP/s (OpenBLAS via numpy)."""
    import subprocess
    import sys

    code = (
        "import numpy as np, time\n"
        f"a = np.random.rand({size}, {size}); b = np.random.rand({size}, {size}); a @ b\n"
        "best = 1e9\n"
        f"for _ in range({repeats}):\n"
        "    t = time.perf_counter(); a @ b; best = min(best, time.perf_counter() - t)\n"
        f"print(2 * {size}**3 / best / 1e9)\n"
    )
    import os

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    try:
        return float(out.stdout.strip())
    except ValueError:
        return float("nan")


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
    solvers: Sequence[str] | None = None,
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
        min_s, max_s, iterations_median, success_rate, max_residual_median,
        amplitude_error_median}) for the LM and BFGS rows, ``peers`` (the same for peer
        solvers such as GS-PAT), ``speedups`` (ratios of medians per criterion and point
        count) and ``compiled_efficiency`` (FLOP rate of the compiled LM).
    """
    from ..codegen import CodegenError, load

    array = array or TransducerArray.acouman16()
    names = list(criteria_names) if criteria_names else list(criteria())
    explicit = solvers is not None
    solvers = list(solvers) if solvers is not None else list(DEFAULT_FIELD_SOLVERS)
    unknown = [s for s in solvers if s not in FIELD_SOLVERS]
    if unknown:
        from ..errors import InputError

        raise InputError(f"unknown benchmark solvers {unknown}; choose from {list(FIELD_SOLVERS)}")
    skipped: list[str] = []
    if "lm-c" in solvers:
        try:
            lib = load()
            missing = [n for n in names if n not in lib.functions]
            if missing:
                lib.get(missing[0])  # raises with the reason (stale or not built)
        except CodegenError as exc:
            if explicit:
                raise
            solvers.remove("lm-c")
            skipped.append(f"lm-c: {exc}")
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
        has_amplitude = any(t.kind == "amplitude" for t in c.targets)
        case_solvers = [s for s in solvers if has_amplitude or not s.startswith("gspat")]
        rng = np.random.default_rng([seed, n, sum(map(ord, crit))])
        problems = []
        for _ in range(repeats):
            pts, T = random_targets(crit, n, rng)
            problems.append(FieldProblem(crit, array, pts, T))
        # Each solver solves the case's instances back to back after one untimed warm-up, so
        # that it is timed with its own data in cache (interleaving solvers lets BFGS's
        # 512 kB inverse Hessian evict the others' working sets).
        stats: dict[str, list] = {s: [] for s in case_solvers}
        for s in case_solvers:
            FIELD_SOLVERS[s](problems[0])
            for pb in problems:
                stats[s].append(FIELD_SOLVERS[s](pb))
        if bar is not None:
            bar.update(repeats)
        for s in case_solvers:
            res = stats[s]
            t = np.array([r.solve_time_s for r in res])
            ratios = [r.amplitudes / r.targets["amplitude"] for r in res] if "amplitude" in res[0].targets else []
            amp_err = [float(np.max(np.abs(q - 1))) for q in ratios]
            shape_err = [float(np.max(np.abs(q / q.mean() - 1))) for q in ratios]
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
                "amplitude_error_median": float(np.median(amp_err)) if amp_err else None,
                "amplitude_shape_error_median": float(np.median(shape_err)) if shape_err else None,
            })
    if bar is not None:
        bar.close()
    speedups = []
    for crit, n in combos:
        row = {c["solver"]: c["median_s"] for c in cases if c["criterion"] == crit and c["n_points"] == n}
        entry: dict[str, Any] = {"criterion": crit, "n_points": n}
        if "bfgs-scipy" in row and "lm-numpy" in row:
            entry["bfgs_over_lm"] = row["bfgs-scipy"] / row["lm-numpy"]
        if "bfgs-scipy" in row and "lm-c" in row:
            entry["bfgs_over_lm_c"] = row["bfgs-scipy"] / row["lm-c"]
        if "lm-numpy" in row and "lm-c" in row:
            entry["lm_numpy_over_lm_c"] = row["lm-numpy"] / row["lm-c"]
        if len(entry) > 2:
            speedups.append(entry)
    efficiency = _compiled_efficiency(array) if "lm-c" in solvers else None
    # peers (GS-PAT) are listed apart: ``cases`` holds this project's LM and the BFGS baseline
    peers = [c for c in cases if not ("lm" in c["solver"] or "bfgs" in c["solver"])]
    cases = [c for c in cases if c not in peers]
    return {
        "benchmark": "field",
        "machine": machine_info(),
        "settings": {"max_points": max_points, "repeats": repeats, "seed": seed,
                     "array": array.name, "tolerance": 1e-4},
        "cases": cases,
        "peers": peers,
        "speedups": speedups,
        "compiled_efficiency": efficiency,
        "skipped": skipped,
    }


def _compiled_efficiency(array: TransducerArray, criterion: str = "local_max", n_points: int = 4) -> dict[str, Any]:
    """Time per iteration of the compiled LM (slope over 0..6 iterations), its FLOP rate, and
    the single-core dgemm rate of this CPU for comparison."""
    from ..codegen import load

    c = get_criterion(criterion)
    cc = load().get(criterion)
    rng = np.random.default_rng(7)
    pts, T = random_targets(criterion, n_points, rng)
    pb = FieldProblem(criterion, array, pts, T)
    rre, rim, tg, op = pb.packed(cc.dtype)
    phi0 = pb.initial_phases()
    phi = np.empty(pb.n_phases)
    r = np.empty(pb.n_residuals)
    times = []
    its = list(range(0, 7))
    for mi in its:
        ts = []
        for _ in range(300):
            t0 = time.perf_counter()
            _, done, _ = cc.lm(rre, rim, tg, op, array.constants.wavenumber, phi0, max_iterations=mi,
                               tolerance=0.0, mu0=0.0, gtol=0.0, xtol=0.0, out_phi=phi, out_r=r)
            ts.append(time.perf_counter() - t0)
        times.append(float(np.median(ts)))
    slope = float(np.polyfit(its, times, 1)[0])
    flops = lm_flops_per_iteration(n_points, c.n_features, c.n_residuals, pb.n_phases)
    peak = dgemm_gflops()
    return {"criterion": criterion, "n_points": n_points, "flops_per_iteration": flops,
            "time_per_iteration_s": slope, "gflops": flops / slope / 1e9,
            "fixed_cost_s": times[0], "dgemm_gflops_one_core": peak,
            "fraction_of_dgemm": flops / slope / 1e9 / peak if peak == peak else None}


def _spheres_run(mode: str, seed: int, objects: int, trajectory: str, period: float, duration: float,
                 criterion: str | None, controller: dict | None, root: str, generators: str) -> dict[str, Any]:
    """One seeded sphere run of :func:`bench_spheres` (a module-level function: sweeps pickle it)."""
    from pathlib import Path

    from ..config import from_table
    from .runs import load_run_config, simulate
    from .tasks import SphereControllerSettings

    cfg = load_run_config(None, objects=objects, trajectory=trajectory, period=period, mode=mode,
                          duration=duration, seed=seed, generators=generators,
                          criterion=criterion if mode == "amplitude" else None)
    if controller:
        cfg.controller = from_table(SphereControllerSettings, controller, "--controller")
    s = simulate(cfg, Path(root) / f"{mode}-{seed}")
    return {"mode": mode, "seed": seed, "rms_error_mm": s["rms_error_mm"],
            "max_error_mm": s["max_error_mm"], "min_distance_mm": s["min_distance_mm"],
            "realtime_factor": s["realtime_factor"], "compute_ms_p50": s["compute_ms_p50"],
            "compute_ms_p99": s["compute_ms_p99"], "overruns": s["overruns"], "failed_periods": s["failed_periods"],
            "max_commanded_amplitude_pa": s.get("max_commanded_amplitude_pa"),
            "field_match_fraction": s.get("field_match_fraction"),
            "shaping": s.get("shaping"), "log": s["log"]}


def bench_spheres(*, seeds: Sequence[int] = (0, 1, 2), duration: float = 60.0, objects: int = 3,
                  trajectory: str = "infinity", period: float = 20.0, modes: Sequence[str] = ("amplitude", "gradient"),
                  out_root: str | None = None, controller: dict | None = None,
                  criterion: str | None = None, jobs: int | None = None, backend: dict | None = None,
                  generators: str = "emulated") -> dict[str, Any]:
    """Issue targets for spheres: tracking, spacing, speed and amplitude safety per mode and seed,
    the runs spread over ``jobs`` workers (:func:`acouman.experiments.sweeps.sweep`)."""
    import tempfile
    from pathlib import Path

    from .sweeps import sweep

    root = Path(out_root) if out_root else Path(tempfile.mkdtemp(prefix="acouman-bench-spheres-"))
    runs = sweep(_spheres_run, [(m, int(s), objects, trajectory, period, duration, criterion, controller, str(root),
                                 generators) for m in modes for s in seeds], jobs, backend)
    return {"benchmark": "spheres", "machine": machine_info(),
            "settings": {"objects": objects, "trajectory": trajectory, "period": period, "duration": duration,
                         "seeds": list(seeds), "controller": controller or "thesis defaults",
                         "amplitude_criterion": criterion or "true_max"},
            "runs": runs}


def bench_mpc(*, instances: int = 200, steps: int = 50, seed: int = 0,
              parameters: str = "simulated-rig", qr_scale: float = 10.0) -> dict[str, Any]:
    """One full MPC step (PSO: 35 condensed QPs solved by AGP, with the table look-ups) on the
    numpy path and compiled (one C call, the models, weights and table as run-time inputs),
    with ``parameters``' models and Q_r times ``qr_scale``, on the same seeded states: the
    times, their ratio and how often the two chose the same sequence; then the same kind of
    35 QPs solved by OSQP from Python, and AGP's suboptimality against an exact active-set
    solver (DAQP) on ``instances`` seeded QPs."""
    import osqp
    from qpsolvers import solve_qp
    from scipy import sparse

    from ..codegen import CodegenError
    from ..control.planar import TRIANGLE_PARAMETERS, MPCPlanner, orbit, qp_instances
    from ..problems.mpc import DP_MAX, MPC_WEIGHTS, MPCWeights
    from ..solvers.agp import agp

    traj = orbit(1)
    tr, ro = TRIANGLE_PARAMETERS[parameters]
    w = MPCWeights(MPC_WEIGHTS.Qt, MPC_WEIGHTS.Qr * qr_scale, MPC_WEIGHTS.R, MPC_WEIGHTS.hp, MPC_WEIGHTS.hc)
    backends = {"numpy": MPCPlanner(weights=w, seed=seed, translation=tr, rotation=ro)}
    try:
        backends["c"] = MPCPlanner(weights=w, seed=seed, backend="c", translation=tr, rotation=ro)
    except CodegenError as exc:
        skipped = str(exc)
    else:
        skipped = None
    step, step_max, chosen = {}, {}, {}
    for name, planner in backends.items():
        t_med, t_max, q, seqs = _mpc_steps(planner, traj, steps, seed)
        step[name], step_max[name], qps_per_step, chosen[name] = t_med, t_max, q, seqs
    same = (float(np.mean([np.array_equal(a, b) for a, b in zip(chosen["numpy"], chosen["c"])]))
            if "c" in chosen else None)

    # the same kind of 35 QPs through OSQP from Python
    qps = qp_instances(35 * 10, seed=seed + 1)
    osqp_times = []
    for b in range(10):
        t0 = time.perf_counter()
        for H, F in qps[35 * b:35 * (b + 1)]:
            o = osqp.OSQP()
            o.setup(sparse.csc_matrix(H), F, sparse.eye(H.shape[0], format="csc"), np.zeros(H.shape[0]),
                    np.full(H.shape[0], DP_MAX), verbose=False, polishing=True)
            o.solve(raise_error=False)  # OSQP reports max-iteration stops in the result, not by raising
        osqp_times.append(time.perf_counter() - t0)
    agp_times = []
    for b in range(10):
        t0 = time.perf_counter()
        for H, F in qps[35 * b:35 * (b + 1)]:
            agp(H, F, iterations=35)
        agp_times.append(time.perf_counter() - t0)
    subopt, conds = [], []
    for H, F in qp_instances(instances, seed=seed + 2):
        x_ref = np.clip(solve_qp(H, F, lb=np.zeros(H.shape[0]), ub=np.full(H.shape[0], DP_MAX), solver="daqp"),
                        0, DP_MAX)
        J = 0.5 * x_ref @ H @ x_ref + F @ x_ref
        x = agp(H, F, iterations=35).x
        scale = np.abs(F).sum() * DP_MAX + 0.5 * np.linalg.eigvalsh(H)[-1] * H.shape[0] * DP_MAX**2
        subopt.append(float((0.5 * x @ H @ x + F @ x - J) / max(abs(J), 1e-6 * scale)))
        conds.append(float(np.linalg.cond(H)))
    return {
        "benchmark": "mpc", "machine": machine_info(), "instances": instances, "steps": steps,
        "models": {"parameters": parameters, "qr_scale": qr_scale, "translation": tr.as_dict(),
                   "rotation": ro.as_dict()},
        "step_time_s": {"numpy": step["numpy"], "c": step.get("c")},
        "step_time_max_s": step_max,
        "speedup": step["numpy"] / step["c"] if step.get("c") else None,
        "same_choices": same,
        "qps_per_step": qps_per_step,
        "reference_35_qps_s": {"osqp_python": float(np.median(osqp_times)), "agp_numpy": float(np.median(agp_times))},
        "agp_rel_suboptimality_max": float(max(subopt)), "agp_rel_suboptimality_median": float(np.median(subopt)),
        "hessian_condition": {"min": min(conds), "median": float(np.median(conds)), "max": max(conds)},
        "notes": [f"compiled MPC not measured: {skipped}"] if skipped else [],
    }


def _mpc_steps(planner, traj, steps: int, seed: int) -> tuple[float, float, int, list[np.ndarray]]:
    from ..problems.mpc import MPC_WEIGHTS

    rng = np.random.default_rng(seed)
    times, qps, chosen = [], [], []
    for _ in range(steps + 1):
        t = rng.uniform(0, 30)
        ref, vel = traj(t)[0], traj.velocity(t)[0]
        x0 = np.array([vel[0], ref[0] + rng.normal(0, 0.001), vel[1], ref[1] + rng.normal(0, 0.001), vel[2],
                       ref[2] + rng.normal(0, 0.03)])
        Xr = np.array([[*traj.velocity(t + 0.04 * k)[0][:1], traj(t + 0.04 * k)[0][0],
                        traj.velocity(t + 0.04 * k)[0][1], traj(t + 0.04 * k)[0][1],
                        traj.velocity(t + 0.04 * k)[0][2], traj(t + 0.04 * k)[0][2]]
                       for k in range(1, MPC_WEIGHTS.hp + 1)])
        before = planner.qps
        t0 = time.perf_counter()
        planner.plan(x0, Xr)
        times.append(time.perf_counter() - t0)
        qps.append(planner.qps - before)
        chosen.append(planner.previous.copy())
    times = times[1:]  # the first step warms the caches
    return float(np.median(times)), float(np.max(times)), int(np.median(qps)), chosen


def _assembly_run(job: tuple) -> dict[str, Any]:
    formation_path, seed, duration, root, overrides = job
    from pathlib import Path

    from ..control.assembly import load_formation
    from .runs import simulate
    from .tasks import AssemblyRunConfig

    f = load_formation(formation_path)
    s = simulate(AssemblyRunConfig(seed=seed, duration=duration, **overrides), Path(root) / f"seed-{seed}", formation=f)
    return {k: s[k] for k in ("seed", "assembled", "time_s", "pose_errors_mm", "orientation_errors_deg", "order",
                              "assignment", "switched_at_s", "max_overlap_mm", "bonds_broken", "compute_ms_p50",
                              "compute_ms_p99", "overruns", "realtime_factor", "yields", "rigid_corrections", "log")}


def bench_assembly(formation: str, *, seeds: Sequence[int] = tuple(range(10)), duration: float = 35.0,
                   deadline: float = 30.0, jobs: int | None = None, out_root: str | None = None,
                   overrides: dict | None = None, backend: dict | None = None) -> dict[str, Any]:
    """Assemble ``formation`` once per seed on the simulated rig, the seeds spread over ``jobs``
    workers (default every core; :func:`acouman.experiments.sweeps.sweep`).

    A seed succeeds when the formation is assembled (every triangle within the tolerances
    from ``time_s`` to the end of the run) with ``time_s <= deadline``.
    """
    import tempfile
    from pathlib import Path

    from .stats import wilson_interval
    from .sweeps import sweep

    root = Path(out_root) if out_root else Path(tempfile.mkdtemp(prefix="acouman-bench-assembly-"))
    t0 = time.perf_counter()
    runs = sweep(_assembly_run, [((str(formation), int(s), float(duration), str(root), dict(overrides or {})),)
                                 for s in seeds], jobs, backend)
    wall = time.perf_counter() - t0
    for r in runs:
        r["success"] = bool(r["assembled"] and r["time_s"] is not None and r["time_s"] <= deadline)
    ok = [r for r in runs if r["success"]]
    times = [r["time_s"] for r in ok]
    return {"benchmark": "assembly", "machine": machine_info(),
            "settings": {"formation": str(formation), "seeds": list(seeds), "duration": duration,
                         "deadline": deadline, "overrides": overrides or {}, "jobs": jobs},
            "wall_s": wall,
            "success_rate": len(ok) / len(runs) if runs else 0.0,
            "success_interval": list(wilson_interval(len(ok), len(runs))),
            "time_s": {"min": min(times), "median": float(np.median(times)), "max": max(times)} if times else None,
            "runs": runs}


def period_stages(log_path: str | Path) -> dict[str, Any]:
    """p50, p99 and max (ms) of each stage of the loop, of the whole period (measure to log,
    what a real rig's period costs) and of its compute (measure to quantise: the period
    without the generators' exchange and the log) from a run's log."""
    from ..runtime.log import load_log
    from ..runtime.loop import STAGES

    a, _ = load_log(log_path)
    s = a["stage_s"] * 1e3  # (T, stages) ms

    def stats(x: np.ndarray) -> dict[str, float]:
        return {"p50_ms": float(np.percentile(x, 50)), "p99_ms": float(np.percentile(x, 99)), "max_ms": float(x.max())}

    own = [i for i, n in enumerate(STAGES) if n != "advance"]
    compute = [STAGES.index(n) for n in ("measure", "estimate", "control", "shape", "quantise")]
    return {"stages": {n: stats(s[:, i]) for i, n in enumerate(STAGES)}, "period": stats(s[:, own].sum(axis=1)),
            "compute": stats(s[:, compute].sum(axis=1))}


def bench_period(task: str = "spheres", *, duration: float = 20.0, seed: int = 0, generators: str = "emulated",
                 formation: str | None = None, out_root: str | None = None) -> dict[str, Any]:
    """One seeded simulated run of ``task`` through the loop; the time of each stage of the
    period (:data:`acouman.runtime.loop.STAGES`), of the whole period, the overruns and the
    real-time factor. ``formation``: the assembly's (default
    :data:`~acouman.control.assembly.DEFAULT_FORMATION`)."""
    import tempfile
    from pathlib import Path

    from ..control.assembly import formation_file, load_formation
    from .runs import load_run_config, simulate

    root = Path(out_root) if out_root else Path(tempfile.mkdtemp(prefix="acouman-bench-period-"))
    cfg = load_run_config(None, task, duration=duration, seed=seed, generators=generators)
    s = simulate(cfg, root / task, formation=load_formation(formation_file(formation)) if task == "assembly" else None)
    res = {"benchmark": "period", "task": task, "machine": machine_info(),
           "settings": {"duration": duration, "seed": seed, "generators": generators,
                        "formation": formation if task == "assembly" else None},
           **period_stages(s["log"]), "overruns": s["overruns"], "realtime_factor": s["realtime_factor"],
           "failed_periods": s["failed_periods"], "log": s["log"]}
    if task == "triangles":
        res["mpc_backend"] = s.get("mpc_backend")
    return res


def bench_shaping(*, periods: int = 400, points: Sequence[int] = (1, 2, 4), seed: int = 100,
                  modes: Sequence[str] = ("amplitude", "gradient"), block: int = 20) -> dict[str, Any]:
    """Field shaping as the loop does it: ``FieldShaper.shape`` each period with warm starts
    and slowly moving points (3 mm/s orbits of 30 mm), end to end (targets in, whole degrees
    and duties out). Compiled and numpy take turns in blocks of ``block`` periods of the same
    path in one run, so that their ratio holds on a loaded machine; ``block=1`` alternates
    every period, which puts the numpy path's large temporaries in the compiled call's cache
    between its periods (a loop running compiled code does not do that). The cold start
    (first period) is left out of the statistics.

    Returns
    -------
    dict
        Per mode and number of points: ``c`` and ``numpy`` {p50_us, p99_us, max_us}, ``ratio_p50``
        (numpy / compiled), mean LM iterations, and whether every period was made (``ok``).
    """
    from ..array import TransducerArray
    from ..shaping import FieldShaper

    array = TransducerArray.acouman16()
    rng = np.random.default_rng(seed)
    res: dict[str, Any] = {"benchmark": "shaping", "machine": machine_info(),
                           "settings": {"periods": periods, "seed": seed, "points": list(points), "block": block},
                           "cases": []}
    clock = time.perf_counter
    for mode in modes:
        for K in points:
            phase0 = rng.uniform(0, 2 * np.pi)
            radius = 0.03
            step = 0.003 * 0.04 / radius  # rad per 40 ms period at 3 mm/s
            tg = (rng.uniform(1200, 2200, K) if mode == "amplitude"
                  else rng.uniform(-4e8, 4e8, (K, 2)))
            shapers = {"c": FieldShaper(array), "numpy": FieldShaper(array, backend="numpy")}
            times: dict[str, list[float]] = {"c": [], "numpy": []}
            iters: list[int] = []
            ok = True
            path = [np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full(K, 0.075)])
                    for a in (phase0 + k * step + np.arange(K) * 2 * np.pi / K for k in range(periods))]
            for b0 in range(0, periods, block):  # blocks of periods, each shaper in turn
                for name, sh in shapers.items():
                    for k in range(b0, min(b0 + block, periods)):
                        t0 = clock()
                        r = sh.solve(mode, path[k], tg)
                        dt = clock() - t0
                        ok &= r.ok
                        if k:
                            times[name].append(dt)
                            if name == "c":
                                iters.append(r.iterations)
            st = {n: {"p50_us": float(np.median(v)) * 1e6, "p99_us": float(np.percentile(v, 99)) * 1e6,
                      "max_us": float(np.max(v)) * 1e6} for n, v in times.items()}
            res["cases"].append({"mode": mode, "points": K, **st,
                                 "ratio_p50": st["numpy"]["p50_us"] / st["c"]["p50_us"],
                                 "iterations_mean": float(np.mean(iters)), "ok": bool(ok),
                                 "backends": shapers["c"].report()["backends"],
                                 "compiled_calls": shapers["c"].compiled_calls})
    return res


def _triangles_run(seed: int, trajectory: str, duration: float, parameters: str | None, root: str,
                   generators: str) -> dict[str, Any]:
    """One seeded triangle run of :func:`bench_triangles`."""
    from pathlib import Path

    from .runs import load_run_config, simulate

    cfg = load_run_config(None, "triangles", trajectory=trajectory, duration=duration, seed=seed,
                          parameters=parameters, generators=generators)
    s = simulate(cfg, Path(root) / f"seed-{seed}")
    return {"seed": seed, **{k: s.get(k) for k in ("rms_position_mm", "rms_orientation_deg", "mpc_backend",
                                                   "compute_ms_p50", "compute_ms_p99", "overruns",
                                                   "failed_periods", "realtime_factor", "shaping", "log")}}


def bench_triangles(*, seeds: Sequence[int] = (0, 1, 2), trajectory: str = "orbit", duration: float = 60.0,
                    parameters: str | None = None, out_root: str | None = None, jobs: int | None = None,
                    backend: dict | None = None, generators: str = "emulated") -> dict[str, Any]:
    """One triangle on ``trajectory`` per seed: tracking (RMS after settling), compute and pace,
    the seeds spread over ``jobs`` workers."""
    import tempfile
    from pathlib import Path

    from .sweeps import sweep

    root = Path(out_root) if out_root else Path(tempfile.mkdtemp(prefix="acouman-bench-triangles-"))
    runs = sweep(_triangles_run, [(int(s), trajectory, duration, parameters, str(root), generators) for s in seeds],
                 jobs, backend)
    return {"benchmark": "triangles", "machine": machine_info(),
            "settings": {"seeds": list(seeds), "trajectory": trajectory, "duration": duration,
                         "parameters": parameters or "simulated-rig (default)", "generators": generators},
            "runs": runs}
