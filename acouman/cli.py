"""The ``acouman`` command line: a thin layer over the library.

Every error the user can cause ends in one line on stderr and exit code 2; nothing prints a
traceback unless ``--debug`` is given.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .errors import AcoumanError, InputError

__all__ = ["main"]

EXIT_USAGE = 2
EXIT_INTERNAL = 1


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def _float(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{what}: {text!r} is not finite")
    return v


def parse_point(spec: str, n_targets: int) -> tuple[list[float], list[float]]:
    """Parse ``X,Y,Z:T1[,T2...]`` (metres, then the criterion's targets in SI units)."""
    if ":" not in spec:
        raise InputError(f"--point {spec!r}: expected X,Y,Z:TARGET (metres, then SI targets)")
    left, right = spec.split(":", 1)
    xyz = [_float(t, f"--point {spec!r}") for t in left.split(",")]
    if len(xyz) != 3:
        raise InputError(f"--point {spec!r}: expected three coordinates X,Y,Z in metres")
    tg = [_float(t, f"--point {spec!r}") for t in right.split(",")] if right.strip() else []
    if len(tg) != n_targets:
        raise InputError(f"--point {spec!r}: the criterion takes {n_targets} target value(s) per point, got {len(tg)}")
    return xyz, tg


def _options(items: Sequence[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(f"--option {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        out[k.strip()] = _float(v, f"--option {item!r}")
    return out


def _load_user_criteria(files: Sequence[str] | None) -> list[str]:
    from .problems import load_criteria_file

    added: list[str] = []
    for f in files or []:
        added += load_criteria_file(f)
    return added


def _array(args: argparse.Namespace):
    from .array import AcousticConstants, TransducerArray

    const = AcousticConstants(
        P0=args.P0, radius=args.radius, frequency=args.frequency, speed_of_sound=args.speed_of_sound
    )
    return TransducerArray.preset(args.array, const)


def _problem(args: argparse.Namespace):
    from .problems import FieldProblem, get_criterion

    _load_user_criteria(args.criteria)
    crit = get_criterion(args.criterion)
    if not args.point:
        raise InputError("give at least one --point X,Y,Z:TARGET")
    parsed = [parse_point(p, crit.n_targets) for p in args.point]
    pts = np.array([p for p, _ in parsed], dtype=float)
    T = np.array([t for _, t in parsed], dtype=float).reshape(len(parsed), crit.n_targets)
    return FieldProblem(crit, _array(args), pts, T, options=_options(args.option), model=args.model)


def _solve(args: argparse.Namespace):
    from .solvers import solve

    problem = _problem(args)
    extra = {"backend": args.backend} if args.solver == "lm" else {}
    if args.solver != "lm" and args.backend not in ("auto", "numpy"):
        raise InputError(f"--backend {args.backend} applies to the lm solver only")
    sol = solve(problem, args.solver, tolerance=args.tolerance, **extra)
    return problem, sol


def _summary(problem, sol, maxima: np.ndarray | None = None) -> str:
    lines = [
        f"criterion {sol.criterion}  solver {sol.solver} ({sol.backend})  status {sol.status}  "
        f"iterations {sol.iterations}  solve {sol.solve_time_s * 1e3:.3f} ms",
        f"{'point (mm)':>26}  {'|P| (Pa)':>9}  {'|P| 1deg':>9}  {'d|P|2/dx':>10}  {'d|P|2/dy':>10}  targets",
    ]
    names = list(sol.targets)
    for i, p in enumerate(sol.points):
        tg = ", ".join(f"{n}={sol.targets[n][i]:g}" for n in names)
        lines.append(
            f"({p[0] * 1e3:7.2f}, {p[1] * 1e3:7.2f}, {p[2] * 1e3:6.2f})  {sol.amplitudes[i]:9.1f}  "
            f"{sol.amplitudes_quantised[i]:9.1f}  {sol.gradients[i, 0]:10.3e}  {sol.gradients[i, 1]:10.3e}  {tg}"
        )
        if maxima is not None:
            m = maxima[i]
            off = "none within 5 mm" if not np.all(np.isfinite(m)) else f"{np.linalg.norm(m - p) * 1e3:.3f} mm away"
            lines.append(f"{'':26}  local maximum of |P|: {off}")
    q = np.abs(sol.quantisation_amplitude_change).max() * 100
    lines.append(f"rounding to whole degrees changes the amplitudes by at most {q:.3f} %")
    lines += [f"warning: {w}" for w in sol.warnings]
    return "\n".join(lines)


def cmd_field_solve(args: argparse.Namespace) -> int:
    from .field import local_maximum

    problem, sol = _solve(args)
    maxima = np.array([local_maximum(problem.array, sol.phases, p) for p in sol.points])
    if args.json:
        d = sol.to_dict(problem.array.positions, problem.array.constants.as_dict())
        d["local_maxima"] = [None if not np.all(np.isfinite(m)) else m.tolist() for m in maxima]
        print(json.dumps(d))
    else:
        print(_summary(problem, sol, maxima))
    return 0


def cmd_field_plot(args: argparse.Namespace) -> int:
    from .figures.field import plot_field

    problem, sol = _solve(args)
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    info = plot_field(problem.array, sol.phases, sol.points, out, extent=args.extent,
                      title=f"{sol.criterion}: |P| at z = {sol.points[0, 2] * 1e3:g} mm")
    print(_summary(problem, sol, info["maxima"]))
    print(f"wrote {out}")
    return 0


def cmd_criteria(args: argparse.Namespace) -> int:
    from .problems import criteria

    _load_user_criteria(args.criteria)
    items = [c.describe() for c in criteria().values()]
    if args.json:
        print(json.dumps(items))
        return 0
    for d in items:
        tg = ", ".join(f"{t['name']} [{t['unit']}]" for t in d["targets"]) or "none"
        op = ", ".join(f"{o['name']}={o['default']:g}" for o in d["options"]) or "none"
        print(f"{d['name']:12s} {d['doc']}")
        print(f"{'':12s} features {', '.join(d['features'])}; targets {tg}; options {op}; "
              f"{d['residuals_per_point']} residual(s) per point")
    return 0


def cmd_bench_field(args: argparse.Namespace) -> int:
    from .experiments.bench import bench_field
    from .figures.field import plot_benchmark

    _load_user_criteria(args.criteria)
    names = args.criterion or None
    if args.repeats < 1 or not 1 <= args.max_points <= 16:
        raise InputError("--repeats must be >= 1 and --max-points between 1 and 16")
    res = bench_field(max_points=args.max_points, repeats=args.repeats, seed=args.seed,
                      criteria_names=names, solvers=args.solver, progress=not args.quiet)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    plot = Path(args.plot)
    plot_benchmark(res["cases"] + res["peers"], plot)
    print(f"{'criterion':12s} {'n':>2s} {'solver':12s} {'median ms':>10s} {'min':>8s} {'max':>8s} "
          f"{'iter':>5s} {'success':>7s} {'amp. err':>9s}")
    for c in res["cases"] + res["peers"]:
        err = "" if c["amplitude_error_median"] is None else f"{c['amplitude_error_median']:9.2e}"
        print(f"{c['criterion']:12s} {c['n_points']:2d} {c['solver']:12s} {c['median_s'] * 1e3:10.3f} "
              f"{c['min_s'] * 1e3:8.3f} {c['max_s'] * 1e3:8.3f} {c['iterations_median']:5.0f} "
              f"{c['success_rate']:7.0%} {err}")
    for s in res["speedups"]:
        parts = [f"{k} {v:.1f}x" for k, v in s.items() if k not in ("criterion", "n_points")]
        print(f"speed-up, {s['criterion']}, {s['n_points']} point(s): " + ", ".join(parts))
    eff = res.get("compiled_efficiency")
    if eff:
        print(f"compiled LM ({eff['criterion']}, {eff['n_points']} points): {eff['flops_per_iteration']} flops "
              f"per iteration in {eff['time_per_iteration_s'] * 1e6:.1f} us = {eff['gflops']:.2f} GFLOP/s; "
              f"one-core dgemm {eff['dgemm_gflops_one_core']:.2f} GFLOP/s")
    for s in res["skipped"]:
        print(f"skipped {s}")
    print(f"wrote {plot}" + (f" and {args.json}" if args.json else ""))
    return 0


def cmd_codegen(args: argparse.Namespace) -> int:
    from .codegen import codegen, compare, load

    _load_user_criteria(args.criteria)
    out = Path(args.out) if args.out else None
    precision = "float" if args.float else "double"
    rep = codegen(out=out, precision=precision, target=args.target, force=args.force, driver=args.driver)
    print(f"sources   {rep.out / precision}  (generated: {', '.join(rep.generated) or 'none'}; "
          f"unchanged: {', '.join(rep.unchanged) or 'none'})")
    print(f"library   {rep.library}  ({'compiled' if rep.built else 'up to date, not recompiled'})")
    from .codegen.mpc import build_mpc

    mpc_lib = build_mpc(rep.out, precision, args.target)
    print(f"MPC       {mpc_lib}  (the condensed QP and 35 AGP iterations of one table sequence)")
    if args.target == "native":
        lib = load(rep.out, precision, "native")
        tol = 1e-4 if precision == "float" else 1e-10
        bad = []
        for name in sorted(lib.functions):
            cmp = compare(lib, name)
            worst = max(cmp["residual_rel_diff"], cmp["jacobian_rel_diff"])
            print(f"compare   {name:14s} max rel. difference to CasADi {worst:.2e}")
            if worst > tol:
                bad.append(name)
        if bad:
            raise AcoumanError(f"compiled code differs from its CasADi source beyond {tol:g}: {', '.join(bad)}")
    return 0


def _print_sphere_summary(s: dict[str, Any]) -> None:
    print(f"{s['mode']} control, {s['trajectory']['name']}, {s['objects']} ball(s), {s['periods']} periods "
          f"({'complete' if s['complete'] else 'interrupted'})")
    if s["rms_error_mm"] and s["rms_error_mm"][0] is None:
        print("(the run is shorter than the 5 s settling time: no tracking figures)")
    else:
        print(f"{'ball':>4}  {'RMS error (mm)':>14}  {'max error (mm)':>14}")
        for i, (r, m) in enumerate(zip(s["rms_error_mm"], s["max_error_mm"])):
            print(f"{i + 1:>4}  {r:14.2f}  {m:14.2f}")
    if s.get("min_distance_mm") is not None:
        print(f"closest approach of two balls: {s['min_distance_mm']:.1f} mm")
    if s.get("max_commanded_amplitude_pa") is not None:
        print(f"largest commanded amplitude {s['max_commanded_amplitude_pa']:.0f} Pa (cap {s['amplitude_cap_pa']:.0f}); "
              f"field within 5 % of the command in {100 * s['field_match_fraction']:.1f} % of periods")
    print(f"compute per period: median {s['compute_ms_p50']:.2f} ms, 99th percentile {s['compute_ms_p99']:.2f} ms, "
          f"{s['overruns']} overrun(s); {s['realtime_factor']:.1f}x faster than real time")
    if s.get("n_messages"):
        print(f"{s['n_messages']} period(s) kept their last phases (see summary.json)")
    print(f"log: {s['log']}")


def _run_spheres(args: argparse.Namespace, mode: str | None = None, out_dir: Path | None = None,
                 progress: bool = False):
    from .experiments.simulate import default_run_dir, load_run_config, simulate_spheres

    ports = args.generator_ports.split(",") if args.generator_ports else None
    gens = "ports" if ports else args.generators
    cfg = load_run_config(args.config, objects=args.objects, trajectory=args.trajectory, period=args.period,
                          mode=mode or args.mode, duration=args.duration, seed=args.seed, backend=args.backend,
                          generators=gens, generator_ports=ports, camera_kind=args.camera)
    if getattr(args, "parameters", None):
        cfg.controller = {**cfg.controller, "parameters": args.parameters}
    out = out_dir or (Path(args.out) if args.out else default_run_dir(f"spheres-{cfg.mode}"))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(round(cfg.duration / 0.04)), desc=f"{cfg.mode} control", unit="period",
                   file=sys.stderr, leave=False)
    try:
        summary = simulate_spheres(cfg, out, progress=bar.update if bar else None)
    finally:
        if bar is not None:
            bar.close()
    return summary, out


def cmd_simulate_spheres(args: argparse.Namespace) -> int:
    from .figures.runs import plot_comparison, plot_tracking

    summary, out = _run_spheres(args, progress=not args.json)
    plot_tracking(out / "log.npz", out / "tracking.png")
    if args.plot:
        other = "gradient" if summary["mode"] == "amplitude" else "amplitude"
        s2, out2 = _run_spheres(args, mode=other, out_dir=out / other, progress=not args.json)
        logs = {summary["mode"]: out / "log.npz", other: out2 / "log.npz"}
        plot_comparison(dict(sorted(logs.items())), out / "comparison.png")
        summary["comparison"] = {"figure": str(out / "comparison.png"), other: s2}
        (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        _print_sphere_summary(summary)
        if args.plot:
            print(f"{other} control on the same case: RMS error (mm) "
                  + ", ".join(f"{v:.2f}" for v in summary["comparison"][other]["rms_error_mm"]))
            print(f"wrote {out / 'tracking.png'} and {out / 'comparison.png'}")
    return 0


def cmd_simulate_assembly(args: argparse.Namespace) -> int:
    from .control.assembly import PlannerConfig, load_formation
    from .experiments.assembly import AssemblyRunConfig, simulate_assembly
    from .experiments.simulate import default_run_dir

    formation = load_formation(args.formation, waiting_distance=args.waiting_distance)
    planner = {k: getattr(args, k) for k in ("cv", "ca", "cr", "wait_for", "staging_distance", "swirl")
               if getattr(args, k) is not None}
    cfg = AssemblyRunConfig(controller=args.controller, duration=args.duration, seed=args.seed,
                            generators=args.generators,
                            backend=args.backend, qr_scale=args.qr_scale, qr_scale_assembled=args.qr_scale_assembled,
                            planner=PlannerConfig(**planner),
                            assign=args.assign)
    out = Path(args.out) if args.out else default_run_dir(f"assembly-{formation.name}")
    bar = None
    if not args.json:
        from tqdm import tqdm

        bar = tqdm(total=int(round(cfg.duration / 0.04)), desc=formation.name, unit="period", file=sys.stderr,
                   leave=False)
    try:
        s = simulate_assembly(formation, cfg, out, progress=bar.update if bar else None)
    finally:
        if bar is not None:
            bar.close()
    if args.plot:
        from .figures.runs import animate_assembly, plot_assembly

        plot_assembly(out / "log.npz", out / "assembly.png")
        animate_assembly(out / "log.npz", out / "assembly.gif")
        s["figures"] = [str(out / "assembly.png"), str(out / "assembly.gif")]
        (out / "summary.json").write_text(json.dumps(s, indent=1, default=float))
    if args.json:
        print(json.dumps(s, default=float))
        return 0
    state = f"assembled at t = {s['time_s']:.1f} s" if s["assembled"] else "NOT assembled at the end"
    print(f"{s['formation']}: {s['objects']} triangles, {s['controller']}, seed {s['seed']}: {state}")
    print(f"order: {', '.join(s['order'])}; switched to goal at "
          + ", ".join(f"{k} {v:.1f} s" for k, v in s["switched_at_s"].items()))
    for name, pe, oe in zip(s["names"], s["pose_errors_mm"], s["orientation_errors_deg"]):
        print(f"  {name:>10}: {pe:6.2f} mm, {oe:6.2f} deg from its goal")
    print(f"worst overlap {s['max_overlap_mm']:.3f} mm; compute per period: median {s['compute_ms_p50']:.1f} ms; "
          f"{s['realtime_factor']:.1f}x real time")
    if args.plot:
        print(f"wrote {out / 'assembly.png'} and {out / 'assembly.gif'}")
    print(f"log: {s['log']}")
    return 0


def cmd_simulate_triangles(args: argparse.Namespace) -> int:
    from .experiments.simulate import TriangleRunConfig, default_run_dir, simulate_triangles

    cfg = TriangleRunConfig(controller=args.controller, objects=args.objects, trajectory=args.trajectory,
                            duration=args.duration, seed=args.seed, backend=args.backend, qr_scale=args.qr_scale,
                            generators=args.generators, shaping=args.shaping, parameters=args.parameters)
    out = Path(args.out) if args.out else default_run_dir(f"triangles-{cfg.controller}")
    bar = None
    if not args.json:
        from tqdm import tqdm

        bar = tqdm(total=int(round(cfg.duration / 0.04)), desc=f"{cfg.controller}", unit="period",
                   file=sys.stderr, leave=False)
    try:
        s = simulate_triangles(cfg, out, progress=bar.update if bar else None)
    finally:
        if bar is not None:
            bar.close()
    if args.plot:
        from .figures.runs import plot_triangle_comparison

        other = "lqr" if cfg.controller == "mpc" else "mpc"
        cfg2 = TriangleRunConfig(controller=other, objects=args.objects, trajectory=args.trajectory,
                                 duration=args.duration, seed=args.seed, backend=args.backend, qr_scale=args.qr_scale,
                                 generators=args.generators, shaping=args.shaping, parameters=args.parameters)
        s2 = simulate_triangles(cfg2, out / other)
        plot_triangle_comparison({"LQR": (out if cfg.controller == "lqr" else out / "lqr") / "log.npz",
                                  "MPC": (out if cfg.controller == "mpc" else out / "mpc") / "log.npz"},
                                 out / "comparison.png")
        s["comparison"] = {"figure": str(out / "comparison.png"), other: s2}
        (out / "summary.json").write_text(json.dumps(s, indent=1, default=float))
    if args.json:
        print(json.dumps(s, default=float))
        return 0
    print(f"{s['controller']} control, {s['trajectory']['name']}, {s['objects']} triangle(s), {s['periods']} periods")
    if s["rms_position_mm"][0] is None:
        print("(the run is shorter than the 5 s settling time: no tracking figures)")
    else:
        for i, (p_, o_) in enumerate(zip(s["rms_position_mm"], s["rms_orientation_deg"])):
            print(f"triangle {i + 1}: RMS position error {p_:.2f} mm, RMS orientation error {o_:.1f} deg")
    print(f"compute per period: median {s['compute_ms_p50']:.2f} ms, 99th percentile {s['compute_ms_p99']:.2f} ms, "
          f"{s['overruns']} overrun(s); {s['realtime_factor']:.1f}x faster than real time")
    print(f"log: {s['log']}")
    return 0


def cmd_figure_pseudo_forces(args: argparse.Namespace) -> int:
    from .control.triangles import LookupTable, Triangle
    from .figures.field import plot_pseudo_forces

    table = LookupTable(Triangle(args.base, args.height), m=args.points, offset=args.offset)
    plot_pseudo_forces(args.out, table)
    print(f"wrote {args.out}")
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    import cv2

    from .runtime.vision import Calibration, calibrate_from_plate

    img = cv2.imread(args.image)
    if img is None:
        raise InputError(f"cannot read an image from {args.image!r}")
    corr = Calibration.parallax(args.gap_mm) if args.gap_mm else 1.0
    cal = calibrate_from_plate(img, correction=corr)
    cal.save(args.out)
    c = cal.to_world(img.shape[1] / 2, img.shape[0] / 2)
    print(f"calibration from {args.image}: image centre at world ({c[0] * 1e3:.2f}, {c[1] * 1e3:.2f}) mm, "
          f"parallax correction {corr:.4f}; wrote {args.out}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from .experiments.simulate import default_run_dir, run

    if args.config and args.unpaced:
        raise InputError("--unpaced is for the simulated rig only: the real rig runs at 25 Hz")
    if not args.duration > 0:
        raise InputError("--duration must be positive")
    out = Path(args.out) if args.out else default_run_dir("run")
    s = run(args.config, args.duration, out, seed=args.seed, paced=not args.unpaced)
    if args.json:
        print(json.dumps(s, default=float))
    else:
        print(f"{s['where']}: {s.get('periods')} periods, compute median {s['compute_ms_p50']:.2f} ms, "
              f"p99 {s['compute_ms_p99']:.2f} ms, {s['overruns']} overrun(s), {s['failed_periods']} failed period(s); "
              f"outputs off at exit: {s['outputs_off_at_exit']}; log {s['log']}")
    return 0


def cmd_rig_map(args: argparse.Namespace) -> int:
    from .runtime.generators import GeneratorBus
    from .runtime.rig import channel_map_steps, load_rig_config, make_trigger

    cfg = load_rig_config(args.config)
    bus = GeneratorBus(cfg.ports, trigger=make_trigger(cfg.trigger), attempts=cfg.attempts, timeout=cfg.timeout)
    try:
        bus.discover()
        for i in channel_map_steps(args.transducers, bus):
            board, channel = divmod(i, 64)
            msg = f"transducer {i}: board {board}, channel {channel} is on"
            if args.dwell > 0:
                print(msg, flush=True)
                import time as _time

                _time.sleep(args.dwell)
            else:
                input(msg + " - note which transducer sounds, then press Enter (Ctrl-C stops) ")
    finally:
        bus.close()
    print("every output is off")
    return 0


def _fmt_params(res: dict, names: list[str]) -> str:
    return "; ".join(f"{n}: d = {res[n]['d']:.4g} 1/s, g = {res[n]['g']:.4g}" for n in names)


def cmd_identify(args: argparse.Namespace) -> int:
    from .control.identify import IdentificationError
    from .experiments.identification import identify_log, iterate_identification
    from .experiments.simulate import default_run_dir

    if args.iterate:
        if args.log:
            raise IdentificationError("--iterate runs its own experiments on the simulated rig; give no LOG")
        out = Path(args.out) if args.out else default_run_dir(f"identify-{args.model}")
        res = iterate_identification(args.model, out, iterations=args.iterations, duration=args.duration,
                                     actuator=args.actuator, start_scale=args.start_scale, tolerance=args.tolerance,
                                     seed=args.seed, method=args.method,
                                     progress=None if args.json else (lambda msg: print(msg, flush=True)))
        res["out"] = str(out)
        if args.plot:
            from .figures.runs import plot_identification

            plot_identification(res, out / "identification.png")
            res["figure"] = str(out / "identification.png")
        if args.json:
            print(json.dumps(res, default=float))
        else:
            names = list(res["final"])
            state = "settled" if res["settled"] else f"not settled within {args.tolerance:.0%}"
            print(f"after {len(res['history'])} iteration(s), {state}: {_fmt_params(res['final'], names)}")
            if "plant" in res:
                print("plant: " + _fmt_params(res["plant"], names))
            print(f"runs and identification.json in {out}" + (f"; figure {res['figure']}" if args.plot else ""))
        return 0
    if not args.log:
        raise IdentificationError("give a run's LOG, or --iterate to run the iterative procedure on the simulated rig")
    res = identify_log(args.log, args.model, args.method)
    if args.json:
        print(json.dumps(res, default=float))
        return 0
    names = [n for n in ("axis", "translation", "rotation") if n in res]
    for n in names:
        f = res[n]
        thesis = res["thesis"][n]
        plant = f", plant {res['plant'][n]['d']:.4g}, {res['plant'][n]['g']:.4g}" if "plant" in res else ""
        label = args.model if n == "axis" else f"{args.model} {n}"
        print(f"{label}: d = {f['d']:.4g} 1/s, g = {f['g']:.4g} (thesis {thesis['d']:.4g}, {thesis['g']:.4g}{plant}); "
              f"fit {f['fit_percent']:.1f} % over {f['windows']} windows, residual {f['residual_rms_m'] * 1e3:.3g} "
              f"{'mrad' if n == 'rotation' else 'mm'} RMS")
    return 0


def cmd_tune_kalman(args: argparse.Namespace) -> int:
    from .experiments.identification import tune_kalman_log

    out, curves = tune_kalman_log(args.log, args.rest)
    if args.plot:
        from .figures.runs import plot_innovation_autocovariance

        plot_innovation_autocovariance(curves, args.plot, title=f"innovations of {args.log}")
        out["figure"] = str(args.plot)
    if args.json:
        print(json.dumps(out))
    else:
        for name in curves:
            o = out[name]
            print(f"{name}: V = {o['V']:.3g}, q = {o['q']:.3g}, W = {np.array(o['W']).tolist()}, "
                  f"mean |normalised innovation autocovariance| over lags 1-20: {o['whiteness']:.3f}")
        if args.plot:
            print(f"figure: {args.plot}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .experiments.simulate import default_run_dir
    from .figures.runs import animate_run, plot_tracking

    ns = argparse.Namespace(config=None, objects=3, trajectory="infinity", period=20.0, mode="amplitude",
                            duration=args.duration, seed=args.seed, backend=args.backend, out=None,
                            generators=None, generator_ports=None, camera=None, parameters=args.parameters)
    out = Path(args.out) if args.out else default_run_dir("demo")
    print(f"acouman demo: three balls on the Infinity trajectory (40 mm, T = 20 s) for {args.duration:g} s "
          "on the simulated rig", file=sys.stderr)
    summary, out = _run_spheres(ns, out_dir=out, progress=True)
    plot_tracking(out / "log.npz", out / "tracking.png", title="acouman demo: amplitude control, Infinity, 3 balls")
    frames = animate_run(out / "log.npz", out / "animation.gif")
    summary["figures"] = {"tracking": str(out / "tracking.png"), "animation": str(out / "animation.gif"),
                          "animation_frames": frames}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    _print_sphere_summary(summary)
    print(f"wrote {out}/: log.npz, tracking.png, animation.gif, summary.json")
    return 0


def cmd_bench_spheres(args: argparse.Namespace) -> int:
    from .experiments.bench import bench_spheres

    ctrl = {}
    for item in args.controller or []:
        if "=" not in item:
            raise InputError(f"--controller {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        ctrl[k] = _float(v, f"--controller {item!r}")
    if args.parameters:
        ctrl["parameters"] = args.parameters
    res = bench_spheres(seeds=list(range(args.seeds)), duration=args.duration, controller=ctrl or None,
                        modes=args.mode or ("amplitude", "gradient"), criterion=args.criterion)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1, default=float))
    print(f"{'mode':10s} {'seed':>4s} {'RMS error per ball (mm)':>26s} {'min dist':>9s} {'x real time':>11s} "
          f"{'max cmd Pa':>10s} {'field 5 %':>9s}")
    for r in res["runs"]:
        rms = ", ".join(f"{v:.2f}" for v in r["rms_error_mm"])
        cmd = "" if r["max_commanded_amplitude_pa"] is None else f"{r['max_commanded_amplitude_pa']:.0f}"
        fm = "" if r["field_match_fraction"] is None else f"{100 * r['field_match_fraction']:.1f} %"
        print(f"{r['mode']:10s} {r['seed']:4d} {rms:>26s} {r['min_distance_mm']:9.1f} {r['realtime_factor']:11.1f} "
              f"{cmd:>10s} {fm:>9s}")
    return 0


def cmd_emulate_generators(args: argparse.Namespace) -> int:
    import signal
    import time as _time

    from .runtime.emulator import Faults, GeneratorEmulator

    faults = Faults(seed=args.seed)
    for item in (args.faults.split(",") if args.faults else []):
        if "=" not in item:
            raise InputError(f"--faults {item!r}: expected lost=P, corrupt=P or silence=P")
        k, v = item.split("=", 1)
        if k not in ("lost", "corrupt", "silence"):
            raise InputError(f"--faults: unknown fault {k!r}; use lost, corrupt, silence")
        p = _float(v, f"--faults {item!r}")
        if not 0 <= p <= 1:
            raise InputError(f"--faults {item!r}: a probability between 0 and 1")
        setattr(faults, k, p)
    if not 1 <= args.boards <= 16:
        raise InputError("--boards must be between 1 and 16")
    emu = GeneratorEmulator(args.boards, chained=not args.standalone, faults=faults)
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    print(f"{args.boards} emulated generator board(s), {'standalone' if args.standalone else 'chained'} mode "
          f"(board 0 is the master); ports:", flush=True)
    for p in emu.paths:
        print(p, flush=True)
    try:
        while not stop:
            _time.sleep(0.2)
            if args.duration is not None:
                args.duration -= 0.2
                if args.duration <= 0:
                    break
    except KeyboardInterrupt:
        pass
    finally:
        for st in emu.states:
            print(f"board {st.index}: {st.frames_good} good frame(s), {st.frames_bad} bad, "
                  f"{len(st.applied)} application(s)", file=sys.stderr)
        emu.close()
    return 0


def cmd_bench_assembly(args: argparse.Namespace) -> int:
    from .control.assembly import load_formation
    from .experiments.bench import bench_assembly

    load_formation(args.formation)  # a bad file fails here, once
    res = bench_assembly(args.formation, seeds=range(args.seeds), duration=args.duration, deadline=args.deadline,
                         workers=args.workers, out_root=args.out)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1, default=float))
    print(f"{'seed':>4} {'assembled':>9} {'time (s)':>8}  worst error (mm, deg)  overlap (mm)")
    for r in res["runs"]:
        t = f"{r['time_s']:.1f}" if r["time_s"] is not None else "-"
        print(f"{r['seed']:>4} {str(r['assembled']):>9} {t:>8}  {max(r['pose_errors_mm']):6.2f} "
              f"{max(r['orientation_errors_deg']):6.2f}          {r['max_overlap_mm']:.3f}")
    tm = res["time_s"]
    print(f"success (assembled within {args.deadline:.0f} s): {res['success_rate'] * 100:.0f} % of {len(res['runs'])} "
          f"seeds" + (f"; time median {tm['median']:.1f} s, range {tm['min']:.1f}-{tm['max']:.1f} s" if tm else ""))
    return 0


def cmd_bench_mpc(args: argparse.Namespace) -> int:
    from .experiments.bench import bench_mpc

    res = bench_mpc(instances=args.instances, steps=args.steps)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    st = res["step_time_s"]
    comp = "not built (run acouman codegen)" if st["c"] is None else f"{st['c'] * 1e3:.3f} ms"
    print(f"one MPC step ({res['qps_per_step']} QPs + table look-ups): numpy {st['numpy'] * 1e3:.2f} ms median; "
          f"compiled {comp}")
    ref = res["reference_35_qps_s"]
    print(f"35 QPs: AGP (numpy) {ref['agp_numpy'] * 1e3:.2f} ms, OSQP from Python {ref['osqp_python'] * 1e3:.2f} ms")
    hc = res["hessian_condition"]
    print(f"AGP, 35 iterations, on {res['instances']} QPs: relative suboptimality max "
          f"{res['agp_rel_suboptimality_max']:.2e}, median {res['agp_rel_suboptimality_median']:.2e}; "
          f"cond(H) {hc['min']:.2f}-{hc['max']:.2f}")
    return 0


def _add_problem_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--criterion", default="local_max", help="registered criterion (default local_max)")
    p.add_argument("--point", action="append", metavar="X,Y,Z:TARGET",
                   help="control point in metres and its targets in SI units, e.g. 0.01,0,0.075:2000; "
                        "for the gradient criterion X,Y,Z:GX,GY in Pa^2/m; repeat for more points")
    p.add_argument("--option", action="append", metavar="NAME=VALUE", help="criterion option, e.g. wp=2")
    p.add_argument("--solver", default="lm", choices=["lm", "bfgs", "least_squares", "gspat"])
    p.add_argument("--backend", default="auto", choices=["auto", "numpy", "c", "c-float"],
                   help="LM implementation: auto uses the compiled build when it is current")
    p.add_argument("--tolerance", type=float, default=1e-4, help="stop when every |residual| <= this")
    p.add_argument("--model", default="exact", choices=["exact", "table"], help="directivity model")
    p.add_argument("--criteria", action="append", metavar="FILE.py", help="Python file declaring criteria")
    _add_array_args(p)


def _add_array_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--array", default="acouman16", choices=["acouman16", "aa4cc2019"])
    p.add_argument("--P0", type=float, default=5.0, help="transducer amplitude at 1 m, Pa*m (default 5)")
    p.add_argument("--radius", type=float, default=0.005, help="piston radius, m (default 0.005)")
    p.add_argument("--frequency", type=float, default=40e3, help="Hz (default 40000)")
    p.add_argument("--speed-of-sound", dest="speed_of_sound", type=float, default=343.0,
                   help="m/s (default 343)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="acouman", description="Contactless acoustic manipulation with a phased array.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)

    field = sub.add_parser("field", help="shape the acoustic field")
    fsub = field.add_subparsers(dest="field_command", parser_class=_Parser)
    p = fsub.add_parser("solve", help="find phases for control points and print the achieved field")
    _add_problem_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_field_solve)
    p = fsub.add_parser("plot", help="solve, then write a PNG of |P| in the object plane")
    _add_problem_args(p)
    p.add_argument("--out", default="field.png", help="PNG file (default field.png)")
    p.add_argument("--extent", type=float, default=None,
                   help="half-width of a square centred on the array, m (default: around the points)")
    p.set_defaults(func=cmd_field_plot)

    p = sub.add_parser("criteria", help="list the registered field-shaping criteria")
    p.add_argument("--criteria", action="append", metavar="FILE.py", help="Python file declaring criteria")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_criteria)

    sim = sub.add_parser("simulate", help="closed-loop runs on the simulated rig")
    ssub = sim.add_subparsers(dest="simulate_command", parser_class=_Parser)
    p = ssub.add_parser("spheres", help="floating balls (thesis chapter 4)")
    p.add_argument("--objects", type=int, default=None, help="number of balls (default 3)")
    p.add_argument("--trajectory", default=None, choices=["infinity", "double-link", "hold", "switch"])
    p.add_argument("--period", type=float, default=None, help="trajectory period T, s")
    p.add_argument("--mode", default=None, choices=["amplitude", "gradient"])
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default 60)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--config", metavar="FILE.toml", help="[run], [plant], [camera], [controller] settings")
    p.add_argument("--backend", default=None, choices=["auto", "numpy", "c", "c-float"])
    p.add_argument("--out", help="run folder (default runs/<timestamp>-spheres-<mode>/)")
    p.add_argument("--generators", default=None, choices=["emulated", "direct"],
                   help="emulated (default: through four emulated boards on pseudo-terminals in their own "
                        "process) or direct (the plant takes the phases as sent; faster)")
    p.add_argument("--generator-ports", dest="generator_ports", metavar="P1,P2,P3,P4",
                   help="also drive these serial ports (boards in standalone mode); logs generator_ok")
    p.add_argument("--camera", default=None, choices=["model", "render"],
                   help="model: delay and noise (default); render: frames through the OpenCV detector")
    p.add_argument("--plot", action="store_true", help="also run the other mode and write figure 4.7a-b")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--parameters", default=None, choices=["thesis", "simulated-rig"],
                   help="the controller's model parameters: the thesis's (default) or those identified on "
                   "the simulated rig by `acouman identify --iterate`")
    p.set_defaults(func=cmd_simulate_spheres)

    p = ssub.add_parser("triangles", help="floating triangles (thesis chapter 5)")
    p.add_argument("--controller", default="mpc", choices=["lqr", "mpc"])
    p.add_argument("--qr-scale", dest="qr_scale", type=float, default=1.0,
                   help="factor on the MPC orientation weight Q_r of (5.38)")
    p.add_argument("--objects", type=int, default=1)
    p.add_argument("--trajectory", default="orbit", choices=["orbit", "hold", "steps"],
                   help="orbit (5.41), hold, or steps (random reference steps, an identification experiment)")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", default="auto", choices=["auto", "numpy", "c", "c-float"])
    p.add_argument("--generators", default="emulated", choices=["emulated", "direct"],
                   help="emulated (default: through four emulated boards on pseudo-terminals) or direct "
                   "(the plant takes the phases as sent; faster)")
    p.add_argument("--shaping", default="subaperture", choices=["subaperture", "lm"],
                   help="high-pressure points from sub-apertures switched on and off (default) or from the "
                   "LM solve of the local-maximum criterion (3.7) on the whole array")
    p.add_argument("--parameters", default="thesis", choices=["thesis", "simulated-rig"],
                   help="the controller's models: the thesis's (5.36) or those identified on the simulated rig")
    p.add_argument("--out", help="run folder (default runs/<timestamp>-triangles-<controller>/)")
    p.add_argument("--plot", action="store_true", help="also run the other controller and write figure 5.6")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_simulate_triangles)

    p = ssub.add_parser("assembly", help="assemble triangles into a formation (thesis chapter 6)")
    p.add_argument("--formation", required=True, help="formation file (TOML), e.g. examples/formations/four-triangles.toml")
    p.add_argument("--seed", type=int, default=0, help="start poses and noise")
    p.add_argument("--duration", type=float, default=35.0, help="simulated seconds")
    p.add_argument("--controller", default="mpc", choices=["lqr", "mpc"])
    p.add_argument("--qr-scale", dest="qr_scale", type=float, default=33.0,
                   help="factor on the MPC orientation weight Q_r of (5.38) (default 33)")
    p.add_argument("--qr-scale-assembled", dest="qr_scale_assembled", type=float, default=10.0,
                   help="the factor while every triangle is at its goal (default 10)")
    p.add_argument("--waiting-distance", dest="waiting_distance", type=float, default=None,
                   help="m; overrides the formation file's")
    p.add_argument("--cv", type=float, default=None, help="retained velocity of (6.1)-(6.3) (default 0.8)")
    p.add_argument("--ca", type=float, default=None, help="attraction of (6.1)-(6.3) (default 0.2)")
    p.add_argument("--cr", type=float, default=None, help="repulsion of (6.1), m^3 (default 4e-8)")
    p.add_argument("--assign", default="nearest", choices=["nearest", "file"],
                   help="which triangle takes which goal (default: the nearest assignment)")
    p.add_argument("--wait-for", dest="wait_for", default=None, choices=["neighbours", "all"],
                   help="rule 2 waits for the earlier objects a triangle touches (neighbours, default) "
                   "or for all earlier objects (all, the thesis)")
    p.add_argument("--staging-distance", dest="staging_distance", type=float, default=None,
                   help="m from the goal where the others wait until the objects they wait for are placed "
                   "(default 0.020; 0: straight to the waiting positions)")
    p.add_argument("--swirl", type=float, default=None,
                   help="sideways part of the repulsion that opposes the way to the target (default 1; 0: the thesis)")
    p.add_argument("--backend", default="auto", choices=["auto", "numpy", "c", "c-float"])
    p.add_argument("--generators", default="emulated", choices=["emulated", "direct"],
                   help="emulated (default: through four emulated boards on pseudo-terminals) or direct "
                   "(the plant takes the phases as sent; faster)")
    p.add_argument("--out", help="run folder (default runs/<timestamp>-assembly-<formation>/)")
    p.add_argument("--plot", action="store_true", help="write figure 6.2 (assembly.png) and an animation")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_simulate_assembly)

    fig = sub.add_parser("figure", help="figures of the models")
    fsub2 = fig.add_subparsers(dest="figure_command", parser_class=_Parser)
    p = fsub2.add_parser("pseudo-forces", help="figure 5.2: pseudo-forces and torques around a triangle")
    p.add_argument("--out", default="pseudo-forces.png")
    p.add_argument("--base", type=float, default=0.030, help="triangle base, m")
    p.add_argument("--height", type=float, default=0.035, help="triangle height, m")
    p.add_argument("--points", type=int, default=300, help="table size m")
    p.add_argument("--offset", type=float, default=0.004, help="distance of the table's points from the edges, m")
    p.set_defaults(func=cmd_figure_pseudo_forces)

    p = sub.add_parser("run", help="the 25 Hz loop: on the rig with --config, else the simulated rig "
                                   "behind emulated generators")
    p.add_argument("--config", metavar="rig.toml", help="[generators], [positions], [run]")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="run folder (default runs/<timestamp>-run/)")
    p.add_argument("--unpaced", action="store_true", help="do not wait for the 40 ms ticks (simulated rig only)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_run)

    rig = sub.add_parser("rig", help="rig set-up procedures")
    rsub = rig.add_subparsers(dest="rig_command", parser_class=_Parser)
    p = rsub.add_parser("map", help="switch on one channel at a time to find the transducer-to-channel map")
    p.add_argument("--config", required=True, metavar="rig.toml")
    p.add_argument("--transducers", type=int, default=256)
    p.add_argument("--dwell", type=float, default=0.0, help="seconds per channel instead of waiting for Enter")
    p.set_defaults(func=cmd_rig_map)

    p = sub.add_parser("identify", help="grey-box identification of d and g from a run's log, or the iterative "
                       "procedure on the simulated rig (thesis 4.3.1, 5.3.1)")
    p.add_argument("log", nargs="?", help="log.npz of a closed-loop run")
    p.add_argument("--model", required=True, choices=["sphere-amplitude", "sphere-gradient", "triangle"])
    p.add_argument("--method", default="pem", choices=["pem", "output-error"],
                   help="prediction error on the innovations form (default) or windowed output error")
    p.add_argument("--iterate", action="store_true",
                   help="run, identify, redesign, run again on the simulated rig until the estimates settle")
    p.add_argument("--iterations", type=int, default=5, help="with --iterate: most runs")
    p.add_argument("--duration", type=float, default=60.0, help="with --iterate: seconds per run")
    p.add_argument("--actuator", default="field", choices=["field", "model"],
                   help="with --iterate: the simulated rig's field physics, or the idealised actuator "
                   "whose parameters are known")
    p.add_argument("--start-scale", dest="start_scale", type=float, default=1.0,
                   help="with --iterate: the first guess is the thesis's d and g times this")
    p.add_argument("--tolerance", type=float, default=0.02, help="with --iterate: settled below this relative change")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="with --iterate: folder for the runs (default runs/<timestamp>-identify-<model>/)")
    p.add_argument("--plot", action="store_true", help="with --iterate: write the estimates per iteration "
                   "(figures 4.4, 5.4)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_identify)

    tune = sub.add_parser("tune", help="tuning procedures (thesis 4.3.2)")
    tsub = tune.add_subparsers(dest="tune_command", parser_class=_Parser)
    p = tsub.add_parser("kalman", help="W by innovation whiteness, V from a run at rest")
    p.add_argument("log", help="log.npz of a closed-loop sphere or triangle run")
    p.add_argument("--rest", metavar="LOG", help="log.npz of a run at rest, for V (default the thesis's: "
                   "1.17 mm^2 for balls, 0.873 mm^2 and 0.001 rad^2 for triangles)")
    p.add_argument("--plot", metavar="PNG", help="write the normalised innovation autocovariance (figures 4.5, 5.5)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_tune_kalman)

    p = sub.add_parser("calibrate", help="camera calibration from an image of the 8 x 8 dot plate")
    p.add_argument("image", help="image of the plate laid on the transducers")
    p.add_argument("--out", default="calibration.json")
    p.add_argument("--gap-mm", dest="gap_mm", type=float, default=None,
                   help="panel gap h in mm for the parallax correction (h - 2.44)/(h - 2.44 + 64); default none")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("demo", help="three balls on the Infinity trajectory on the simulated rig")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", default="auto", choices=["auto", "numpy", "c", "c-float"])
    p.add_argument("--out", help="run folder (default runs/<timestamp>-demo/)")
    p.add_argument("--parameters", default=None, choices=["thesis", "simulated-rig"],
                   help="the controller's model parameters: the thesis's (default) or those identified on "
                   "the simulated rig")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("emulate-generators", help="emulated FPGA generator boards on pseudo-terminals")
    p.add_argument("--boards", type=int, default=4)
    p.add_argument("--faults", help="e.g. lost=0.05,corrupt=0.05,silence=0.01 (per-frame probabilities)")
    p.add_argument("--standalone", action="store_true", help="apply frames on receipt (no trigger line)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=None, help="seconds to run (default: until stopped)")
    p.set_defaults(func=cmd_emulate_generators)

    p = sub.add_parser("codegen", help="generate, compile and check C code for the registered problems")
    p.add_argument("--out", help="output folder (default: generated/ of the checkout, or $ACOUMAN_GENERATED)")
    p.add_argument("--criteria", action="append", metavar="FILE.py", help="Python file declaring criteria")
    p.add_argument("--float", action="store_true", help="single precision instead of double")
    p.add_argument("--target", default="native", choices=["native", "aarch64"],
                   help="native compiler, or the aarch64 cross compiler for a Raspberry Pi 4")
    p.add_argument("--force", action="store_true", help="regenerate and recompile even when hashes match")
    p.add_argument("--driver", action="store_true", help="also build the stand-alone driver program")
    p.set_defaults(func=cmd_codegen)

    bench = sub.add_parser("bench", help="benchmarks (figures for docs/benchmarks.md)")
    bsub = bench.add_subparsers(dest="bench_command", parser_class=_Parser)
    p = bsub.add_parser("field", help="figure 3.4: field-shaping solve times, LM against BFGS")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    p.add_argument("--plot", default="bench-field.png", help="PNG file (default bench-field.png)")
    p.add_argument("--repeats", type=int, default=20, help="instances per case (default 20)")
    p.add_argument("--max-points", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--criterion", action="append", help="limit to these criteria (repeatable)")
    p.add_argument("--solver", action="append", choices=["lm-numpy", "lm-c", "bfgs-scipy", "gspat-numpy"],
                   help="limit to these rows (default all; lm-c only when a current build exists)")
    p.add_argument("--criteria", action="append", metavar="FILE.py", help="Python file declaring criteria")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_bench_field)
    p = bsub.add_parser("mpc", help="one MPC step, AGP against OSQP and an exact solver")
    p.add_argument("--instances", type=int, default=200)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--json", metavar="FILE")
    p.set_defaults(func=cmd_bench_mpc)
    p = bsub.add_parser("assembly", help="issue target for assembly: success rate and time over seeds")
    p.add_argument("--formation", default="examples/formations/four-triangles.toml")
    p.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    p.add_argument("--duration", type=float, default=35.0)
    p.add_argument("--deadline", type=float, default=30.0, help="success: assembled by this time (s)")
    p.add_argument("--workers", type=int, default=2, help="processes in parallel")
    p.add_argument("--out", help="folder for the runs (default a temporary one)")
    p.add_argument("--json", help="write the results to this file")
    p.set_defaults(func=cmd_bench_assembly)
    p = bsub.add_parser("spheres", help="issue targets for spheres: 3 balls on Infinity, both modes")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--controller", action="append", metavar="NAME=VALUE",
                   help="controller setting, e.g. g=9.4e-5 for an identified gain (applies to every mode run)")
    p.add_argument("--mode", action="append", choices=["amplitude", "gradient"], help="limit to these modes")
    p.add_argument("--criterion", help="field criterion of amplitude mode (default true_max)")
    p.add_argument("--parameters", default=None, choices=["thesis", "simulated-rig"],
                   help="the controller's model parameters: the thesis's (default) or those identified on "
                   "the simulated rig by `acouman identify --iterate`")
    p.add_argument("--json", metavar="FILE")
    p.set_defaults(func=cmd_bench_spheres)
    return parser


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    """Let ``--point -0.02,0,0.075:2000`` through: argparse would take the value for an option."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if tok in _VALUE_OPTIONS and len(nxt) > 1 and nxt[0] == "-" and (nxt[1].isdigit() or nxt[1] == "."):
            out.append(f"{tok}={nxt}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


_VALUE_OPTIONS = ("--point",)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``acouman`` command."""
    parser = build_parser()
    args = parser.parse_args(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
    if not hasattr(args, "func"):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except AcoumanError as exc:
        if args.debug:
            raise
        print(f"acouman: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        why = f" ({exc})" if str(exc) else ""
        print(f"acouman: interrupted{why}; outputs are off and logs are written up to the interruption",
              file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one line, with the way to see more
        if args.debug:
            raise
        print(f"acouman: internal error: {type(exc).__name__}: {exc} (rerun with --debug for a traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
