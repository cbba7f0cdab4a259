"""``acouman bench field|period|shaping|mpc|assembly|spheres|triangles|faults|soak|console``: the
benchmarks behind docs/benchmarks.md."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

from ..config import GENERATOR_KINDS, MODES, PARAMETER_SETS, TASKS, TRIANGLE_TRAJECTORIES
from ..experiments.sweeps import parallel_backend, parse_seeds
from ..errors import InputError
from ..runtime.log import json_text
from .common import _float, _load_user_criteria, _Parser
from .console import add_bench_console

if TYPE_CHECKING:
    from .common import Registrar, Subparsers


def cmd_bench_field(args: argparse.Namespace) -> int:
    from ..experiments.bench import bench_field
    from ..figures.field import plot_benchmark

    _load_user_criteria(args.criteria)
    names = args.criterion or None
    if args.repeats < 1 or not 1 <= args.max_points <= 16:
        raise InputError("--repeats must be >= 1 and --max-points between 1 and 16")
    res = bench_field(max_points=args.max_points, repeats=args.repeats, seed=args.seed,
                      criteria_names=names, solvers=args.solver, progress=not args.quiet)
    if args.json:
        Path(args.json).write_text(json_text(res, indent=1))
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


def cmd_bench_spheres(args: argparse.Namespace) -> int:
    from ..experiments.bench import bench_spheres

    ctrl = {}
    for item in args.controller or []:
        if "=" not in item:
            raise InputError(f"--controller {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        ctrl[k] = _float(v, f"--controller {item!r}")
    if args.parameters:
        ctrl["parameters"] = args.parameters
    res = bench_spheres(seeds=parse_seeds(args.seeds), duration=args.duration, controller=ctrl or None,
                        modes=args.mode or ("amplitude", "gradient"), criterion=args.criterion, jobs=args.jobs,
                        backend=parallel_backend(args.parallel_backend, args.scheduler))
    if args.json:
        Path(args.json).write_text(json_text(res, indent=1))
    print(f"{'mode':10s} {'seed':>4s} {'RMS error per ball (mm)':>26s} {'min dist':>9s} {'x real time':>11s} "
          f"{'max cmd Pa':>10s} {'field 5 %':>9s}")
    for r in res["runs"]:
        rms = ", ".join(f"{v:.2f}" for v in r["rms_error_mm"])
        cmd = "" if r["max_commanded_amplitude_pa"] is None else f"{r['max_commanded_amplitude_pa']:.0f}"
        fm = "" if r["field_match_fraction"] is None else f"{100 * r['field_match_fraction']:.1f} %"
        print(f"{r['mode']:10s} {r['seed']:4d} {rms:>26s} {r['min_distance_mm']:9.1f} {r['realtime_factor']:11.1f} "
              f"{cmd:>10s} {fm:>9s}")
    return 0


def assembly_settings(items: list[str]) -> dict:
    """``--set NAME=VALUE`` items as a table of :class:`~acouman.experiments.tasks.AssemblyRunConfig`
    settings (``planner.NAME`` and ``contact.NAME`` in their sub-tables), each VALUE read as a
    TOML value (``true``, ``3.0``, ``"first"``; a bare word is a string), checked once here."""
    import tomllib

    from ..config import from_table
    from ..experiments.tasks import AssemblyRunConfig

    table: dict = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise InputError(f"--set {item!r}: expected NAME=VALUE, e.g. rigid_groups=false or planner.turn_priority=true")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        *parents, key = name.strip().split(".")
        if not parents and key in ("seed", "duration"):
            raise InputError(f"--set {item!r}: give the seeds and the duration with --seeds and --duration")
        if len(parents) > 1 or (parents and parents[0] not in ("planner", "contact")):
            raise InputError(f"--set {item!r}: a setting of the run, or planner.NAME or contact.NAME")
        (table.setdefault(parents[0], {}) if parents else table)[key] = value
    from_table(AssemblyRunConfig, table, "--set")  # a wrong name, type or value fails here, once
    return table


def cmd_bench_assembly(args: argparse.Namespace) -> int:
    from ..control.assembly import formation_file, load_formation
    from ..experiments.bench import bench_assembly

    args.formation = formation_file(args.formation)
    load_formation(args.formation)  # a bad file fails here, once
    overrides = assembly_settings(args.set or [])
    if args.generators != "emulated":
        overrides["generators"] = args.generators
    res = bench_assembly(args.formation, seeds=parse_seeds(args.seeds), duration=args.duration,
                         deadline=args.deadline, jobs=args.jobs, out_root=args.out, overrides=overrides or None,
                         backend=parallel_backend(args.parallel_backend, args.scheduler))
    if args.json:
        Path(args.json).write_text(json_text(res, indent=1))
    print(f"{'seed':>4} {'assembled':>9} {'time (s)':>8}  worst error (mm, deg)  overlap (mm)")
    for r in res["runs"]:
        t = f"{r['time_s']:.1f}" if r["time_s"] is not None else "-"
        print(f"{r['seed']:>4} {str(r['assembled']):>9} {t:>8}  {max(r['pose_errors_mm']):6.2f} "
              f"{max(r['orientation_errors_deg']):6.2f}          {r['max_overlap_mm']:.3f}")
    tm = res["time_s"]
    lo, hi = res["success_interval"]
    print(f"success (assembled within {args.deadline:.0f} s): {res['success_rate'] * 100:.0f} % of {len(res['runs'])} "
          f"seeds (95 % interval {lo * 100:.0f}-{hi * 100:.0f} %)"
          + (f"; time median {tm['median']:.1f} s, range {tm['min']:.1f}-{tm['max']:.1f} s" if tm else ""))
    print(f"wall time {res['wall_s']:.1f} s, {args.generators} generators")
    return 0


def cmd_bench_compare(args: argparse.Namespace) -> int:
    from ..experiments.stats import compare_sweeps

    if not (math.isfinite(args.alpha) and 0 < args.alpha < 1):
        raise InputError(f"--alpha must be between 0 and 1, got {args.alpha:g}")
    docs = []
    for path in (args.first, args.second):
        try:
            docs.append(json.loads(Path(path).read_text()))
        except OSError as exc:
            raise InputError(f"{path}: cannot read it ({exc.strerror or exc})") from None
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise InputError(f"{path}: not a JSON file") from None
    c = compare_sweeps(*docs)
    if args.json:
        Path(args.json).write_text(json_text(c, indent=1))
    for name, path in (("first", args.first), ("second", args.second)):
        r = c[name]
        lo, hi = r["interval"]
        med = f"{r['median_both_s']:.1f} s" if r["median_both_s"] is not None else "-"
        print(f"{name:>6}: {r['successes']:3d} of {c['seeds']} seeds (95 % interval {lo * 100:.0f}-{hi * 100:.0f} %), "
              f"median on the seeds both won {med}  {path}")
    print(f"both won {c['both']}; only the first {len(c['only_first'])} {c['only_first']}; "
          f"only the second {len(c['only_second'])} {c['only_second']}")
    verdict = "they differ" if c["p_value"] < args.alpha else "not told apart"
    print(f"McNemar's exact test on the {len(c['only_first']) + len(c['only_second'])} seeds they disagree on: "
          f"p = {c['p_value']:.3g} ({verdict} at {args.alpha:g})")
    return 0


def cmd_bench_triangles(args: argparse.Namespace) -> int:
    from ..experiments.bench import bench_triangles

    if not (math.isfinite(args.duration) and args.duration >= 1.0):
        raise InputError(f"--duration must be at least 1 s, got {args.duration:g}")
    res = bench_triangles(seeds=parse_seeds(args.seeds), trajectory=args.trajectory, duration=args.duration,
                          parameters=args.parameters, jobs=args.jobs, out_root=args.out,
                          backend=parallel_backend(args.parallel_backend, args.scheduler))
    if args.json:
        Path(args.json).write_text(json_text(res, indent=1))
    print(f"{'seed':>5} {'RMS position (mm)':>18} {'RMS angle (deg)':>16} {'p99 (ms)':>9} {'x real time':>11}  MPC")
    def worst(v: list | None) -> str:
        v = [x for x in (v or []) if x is not None]
        return f"{max(v):.2f}" if v else "-"

    for r in res["runs"]:
        print(f"{r['seed']:>5} {worst(r['rms_position_mm']):>18} {worst(r['rms_orientation_deg']):>16} "
              f"{r['compute_ms_p99']:9.2f} {r['realtime_factor']:11.1f}  {r['mpc_backend']}")
    print("(RMS after the settling time; '-' for a run shorter than it)")
    return 0


def _sweep_options(p: argparse.ArgumentParser) -> None:
    from ..experiments.sweeps import default_jobs

    p.add_argument("--jobs", type=int, default=None,
                   help=f"runs in parallel (default every core: {default_jobs()} here)")
    p.add_argument("--parallel-backend", choices=["loky", "threading", "dask", "ray"], default=None,
                   help="joblib backend (default loky: processes on this machine); dask and ray run on a cluster")
    p.add_argument("--scheduler", metavar="ADDRESS", help="with --parallel-backend dask: the scheduler, e.g. "
                   "tcp://10.0.0.5:8786")


def cmd_bench_period(args: argparse.Namespace) -> int:
    from ..experiments.bench import bench_period

    if not (math.isfinite(args.duration) and args.duration >= 1.0):
        raise InputError(f"--duration must be at least 1 s, got {args.duration:g}")
    if args.seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {args.seed}")
    res = bench_period(args.task, duration=args.duration, seed=args.seed, generators=args.generators,
                       formation=args.formation)
    if args.json:
        Path(args.json).write_text(json_text(res, indent=1))
    print(f"{res['task']}: {args.duration:g} s, seed {args.seed}, through {args.generators} generators"
          + (f"; MPC {res['mpc_backend']}" if res.get("mpc_backend") else ""))
    print(f"{'stage':>10} {'p50 (ms)':>9} {'p99 (ms)':>9} {'max (ms)':>9}")
    for name, st in [*res["stages"].items(), ("period", res["period"]), ("compute", res["compute"])]:
        print(f"{name:>10} {st['p50_ms']:9.3f} {st['p99_ms']:9.3f} {st['max_ms']:9.3f}")
    print(f"overruns {res['overruns']}, failed periods {res['failed_periods']}, "
          f"{res['realtime_factor']:.1f}x real time (the period is measure to log, compute measure to quantise; "
          "advance is the simulated plant)")
    return 0


def cmd_bench_shaping(args: argparse.Namespace) -> int:
    from ..experiments.bench import bench_shaping

    if args.periods < 2:
        raise InputError(f"--periods must be at least 2, got {args.periods}")
    if args.block < 1:
        raise InputError(f"--block must be at least 1, got {args.block}")
    res = bench_shaping(periods=args.periods, seed=args.seed, block=args.block)
    if args.json:
        Path(args.json).write_text(json_text(res, indent=1))
    print(f"FieldShaper.shape per period, warm, points moving 3 mm/s ({args.periods} periods, seed {args.seed}, "
          f"compiled and numpy in turns of {args.block})")
    print(f"{'mode':>9} {'K':>2} {'compiled p50/p99 (us)':>22} {'numpy p50/p99 (us)':>20} {'ratio':>6} {'iter':>5}")
    for c in res["cases"]:
        print(f"{c['mode']:>9} {c['points']:>2} {c['c']['p50_us']:>10.0f} / {c['c']['p99_us']:<9.0f} "
              f"{c['numpy']['p50_us']:>8.0f} / {c['numpy']['p99_us']:<9.0f} {c['ratio_p50']:>6.1f} "
              f"{c['iterations_mean']:>5.1f}" + ("" if c["ok"] else "  (a period failed)")
              + ("" if c["compiled_calls"] == args.periods - 1 else f"  (compiled in {c['compiled_calls']} periods)"))
    return 0


def cmd_bench_mpc(args: argparse.Namespace) -> int:
    from ..experiments.bench import bench_mpc

    if args.instances < 1 or args.steps < 1:
        raise InputError("--instances and --steps must be at least 1")
    if not (math.isfinite(args.qr_scale) and args.qr_scale > 0):
        raise InputError(f"--qr-scale must be positive, got {args.qr_scale:g}")
    res = bench_mpc(instances=args.instances, steps=args.steps, parameters=args.parameters, qr_scale=args.qr_scale)
    if args.json:
        Path(args.json).write_text(json_text(res, indent=1))
    st = res["step_time_s"]
    comp = ("not built (run acouman codegen)" if st["c"] is None else
            f"{st['c'] * 1e3:.3f} ms, {res['speedup']:.0f}x faster, the same choice in "
            f"{res['same_choices'] * 100:.0f} % of {res['steps'] + 1} steps")
    print(f"one MPC step ({res['qps_per_step']} QPs + table look-ups), {res['models']['parameters']} models, "
          f"Q_r x {res['models']['qr_scale']:g} (run-time inputs of the compiled step): "
          f"numpy {st['numpy'] * 1e3:.2f} ms median; compiled {comp}")
    ref = res["reference_35_qps_s"]
    print(f"35 QPs: AGP (numpy) {ref['agp_numpy'] * 1e3:.2f} ms, OSQP from Python {ref['osqp_python'] * 1e3:.2f} ms")
    hc = res["hessian_condition"]
    print(f"AGP, 35 iterations, on {res['instances']} QPs: relative suboptimality max "
          f"{res['agp_rel_suboptimality_max']:.2e}, median {res['agp_rel_suboptimality_median']:.2e}; "
          f"cond(H) {hc['min']:.2f}-{hc['max']:.2f}")
    return 0


def _probability(text: str, name: str) -> float:
    p = _float(text, name)
    if not (math.isfinite(p) and 0 <= p <= 0.5):
        raise InputError(f"{name} must be a per-byte probability between 0 and 0.5, got {text}")
    return p


def cmd_bench_faults(args: argparse.Namespace) -> int:
    from ..experiments.reliability import bench_faults
    from .common import progress_bar

    if args.periods < 1:
        raise InputError(f"--periods must be at least 1, got {args.periods}")
    if args.seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.attempts < 1:
        raise InputError(f"--attempts must be at least 1, got {args.attempts}")
    if not (math.isfinite(args.budget) and 0.001 <= args.budget <= 0.040):
        raise InputError(f"--budget must be between 0.001 and 0.040 s, got {args.budget:g}")
    lost, corrupt = _probability(args.lost, "--lost"), _probability(args.corrupt, "--corrupt")
    with progress_bar(args.periods, "faults", args.progress) as update:
        res = bench_faults(args.periods, lost, corrupt, chained=args.chained, seed=args.seed, attempts=args.attempts,
                           budget=args.budget, progress=update)
    if args.json:
        Path(args.json).write_text(json_text(res, indent=1))
    st = res["settings"]
    print(f"{res['periods']} periods, {st['mode']}, {st['lost_per_byte']:g} lost and {st['corrupt_per_byte']:g} "
          f"corrupted per byte (seed {st['seed']}); line faults injected: {sum(res['bytes_lost'])} bytes lost, "
          f"{sum(res['bytes_corrupted'])} corrupted")
    rows = [("acknowledged", f"{res['acknowledged']} ({res['acknowledged_share']:.2%})"),
            ("applied on every board", f"{res['periods_applied']} ({res['applied_share']:.2%})"),
            ("failed periods", f"{res['failed_periods']} (per board {res['failed_periods_per_board']})"),
            ("applications recorded", str(res["applications"])),
            ("wrong frames applied", f"{res['wrong']} (two or more bytes corrupted, CRC missed: "
                                     f"{res['wrong_corrupted']}; a byte lost and another fault: "
                                     f"{res['wrong_misaligned']}; begun misaligned after earlier faults: "
                                     f"{res['wrong_inherited']})")]
    if st["mode"] == "standalone":
        rows.append(("  of them replaced within their period", f"{res['wrong_replaced_within_period']} "
                     f"(longest driven {res['wrong_longest_s'] * 1e3:.1f} ms)"))
    else:
        rows.append(("triggered periods with another period's or wrong data", str(res["triggered_wrong"])))
    rows += [("acceptances seen in resynchronisation", str(res["unexpected_accepts"])),
             ("serial time per period (ms)", f"p50 {res['send_ms']['p50']:.2f}, p99 {res['send_ms']['p99']:.2f}, "
                                             f"max {res['send_ms']['max']:.2f}"),
             ("outputs off at the end (per board)", str(res["outputs_off_per_board"])),
             ("wall time", f"{res['wall_s']:.0f} s")]
    w = max(len(a) for a, _ in rows)
    for a, b in rows:
        print(f"{a:<{w}}  {b}")
    return 0


def cmd_bench_soak(args: argparse.Namespace) -> int:
    from ..experiments.reliability import bench_soak
    from ..runtime.emulator import parse_faults

    if not (math.isfinite(args.minutes) and 0 < args.minutes <= 24 * 60):
        raise InputError(f"--minutes must be between 0 and 1440, got {args.minutes:g}")
    parse_faults(args.faults)  # bad syntax fails here, before anything starts
    res = bench_soak(args.minutes, faults=args.faults or "", task=args.task, chained=args.chained, seed=args.seed,
                     folder=args.out)
    if args.json:
        print(json_text(res))
    else:
        mib = 1024 * 1024
        rows = [("periods", f"{res['periods']} of {res['planned']}" + ("" if res["complete"] else " (stopped early)")),
                ("overruns", str(res["overruns"])), ("missed periods", str(res["missed_periods"])),
                ("failed periods", str(res["failed_periods"])),
                ("wrong frames applied", f"{res['wrong_frames']} of {res['applications']} applications"),
                ("compute p50 / p99 (ms)", f"{res['compute_ms_p50']:.2f} / {res['compute_ms_p99']:.2f}"
                 if res["compute_ms_p50"] is not None else "-"),
                ("log stage p99 (ms)", f"{res['log_ms_p99']:.3f}" if res["log_ms_p99"] is not None else "-"),
                ("log size", f"{res['log_bytes'] / mib:.2f} MiB"),
                ("RSS first / last period", f"{res['rss_start_bytes'] / mib:.1f} / {res['rss_end_bytes'] / mib:.1f} MiB "
                                            f"(growth {res['rss_growth_bytes'] / mib:+.2f} MiB; "
                                            f"{res['rss_after_run_bytes'] / mib:.1f} MiB with the log joined)"),
                ("outputs off at exit", str(res["outputs_off_at_exit"])), ("run folder", res["folder"])]
        if res["error"]:
            rows.append(("stopped by", res["error"]))
        w = max(len(a) for a, _ in rows)
        for a, b in rows:
            print(f"{a:<{w}}  {b}")
    return 0 if res["outputs_off_at_exit"] else 3


def _register_bench(sub: Subparsers) -> None:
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
    p = bsub.add_parser("period", help="the time of each stage of the control period in a seeded simulated run")
    p.add_argument("--task", choices=TASKS, default="spheres")
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--generators", choices=GENERATOR_KINDS[:2], default="emulated")
    p.add_argument("--formation", default=None, help="with --task assembly (default "
                   "examples/formations/four-triangles.toml)")
    p.add_argument("--json", metavar="FILE", help="write task, stages {name: {p50_ms, p99_ms, max_ms}}, period, "
                   "compute (measure to quantise), overruns, realtime_factor")
    p.set_defaults(func=cmd_bench_period)
    p = bsub.add_parser("shaping", help="field shaping per period, compiled end to end against numpy")
    p.add_argument("--periods", type=int, default=400)
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--block", type=int, default=20,
                   help="periods per turn of each path (1: alternate every period)")
    p.add_argument("--json", metavar="FILE")
    p.set_defaults(func=cmd_bench_shaping)
    p = bsub.add_parser("mpc", help="one MPC step, AGP against OSQP and an exact solver")
    p.add_argument("--instances", type=int, default=200)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--parameters", default="simulated-rig", choices=PARAMETER_SETS,
                   help="the models of the MPC (default: those identified on the simulated rig)")
    p.add_argument("--qr-scale", dest="qr_scale", type=float, default=10.0,
                   help="factor on the orientation weight Q_r (default 10, the simulated rig's best)")
    p.add_argument("--json", metavar="FILE")
    p.set_defaults(func=cmd_bench_mpc)
    p = bsub.add_parser("assembly", help="issue target for assembly: success rate and time over seeds")
    p.add_argument("--formation", default=None, help="default examples/formations/four-triangles.toml")
    p.add_argument("--seeds", default="10", help="N (seeds 0..N-1, default 10), A-B (inclusive) or A,B,C")
    p.add_argument("--duration", type=float, default=35.0)
    p.add_argument("--deadline", type=float, default=30.0, help="success: assembled by this time (s)")
    p.add_argument("--generators", choices=["emulated", "direct"], default="emulated",
                   help="emulated boards on pseudo-terminals (default) or direct (the plant takes the phases as "
                   "sent: faster, and a run's outcome does not depend on the machine's load)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a run setting for every seed (AssemblyRunConfig), e.g. rigid_groups=false, "
                   "qr_scale_assembled=33 or planner.turn_priority=true; repeat for more")
    _sweep_options(p)
    p.add_argument("--out", help="folder for the runs (default a temporary one)")
    p.add_argument("--json", help="write the results to this file")
    p.set_defaults(func=cmd_bench_assembly)
    p = bsub.add_parser("compare", help="two bench assembly results (--json files) on their common seeds: "
                                        "intervals, the seeds only one won, McNemar's exact test")
    p.add_argument("first")
    p.add_argument("second")
    p.add_argument("--alpha", type=float, default=0.05, help="the test's level (default 0.05)")
    p.add_argument("--json", help="write the comparison to this file")
    p.set_defaults(func=cmd_bench_compare)
    p = bsub.add_parser("spheres", help="issue targets for spheres: 3 balls on Infinity, both modes")
    p.add_argument("--seeds", default="3", help="N (seeds 0..N-1, default 3), A-B (inclusive) or A,B,C")
    _sweep_options(p)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--controller", action="append", metavar="NAME=VALUE",
                   help="controller setting, e.g. g=9.4e-5 for an identified gain (applies to every mode run)")
    p.add_argument("--mode", action="append", choices=MODES, help="limit to these modes")
    p.add_argument("--criterion", help="field criterion of amplitude mode (default true_max)")
    p.add_argument("--parameters", default=None, choices=PARAMETER_SETS,
                   help="the controller's model parameters: those identified on the simulated rig by "
                   "`acouman identify --iterate` (default) or the thesis's")
    p.add_argument("--json", metavar="FILE")
    p.set_defaults(func=cmd_bench_spheres)
    p = bsub.add_parser("triangles", help="one triangle on a trajectory per seed: tracking and pace")
    p.add_argument("--seeds", default="3", help="N (seeds 0..N-1, default 3), A-B (inclusive) or A,B,C")
    p.add_argument("--trajectory", choices=TRIANGLE_TRAJECTORIES, default="orbit")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--parameters", default=None, choices=PARAMETER_SETS)
    p.add_argument("--out", help="folder for the runs (default a temporary one)")
    p.add_argument("--json", metavar="FILE")
    _sweep_options(p)
    p.set_defaults(func=cmd_bench_triangles)
    add_bench_console(bsub)  # `acouman bench console` lives in cli/console.py
    p = bsub.add_parser("faults", help="the generator driver against emulated boards with per-byte line faults: "
                        "wrong frames applied, periods acknowledged and applied")
    p.add_argument("--periods", type=int, default=20000)
    p.add_argument("--lost", default="0.001", help="probability of a byte lost on the line (default 0.001)")
    p.add_argument("--corrupt", default="0.001", help="probability of a byte with a bit flipped (default 0.001)")
    p.add_argument("--chained", action="store_true", help="boards hold their registers until the trigger")
    p.add_argument("--seed", type=int, default=0, help="seed of the phases and of the faults")
    p.add_argument("--attempts", type=int, default=3, help="tries per frame (rig.toml [generators] attempts)")
    p.add_argument("--budget", type=float, default=0.020, help="a period's serial time budget, s (default 0.020)")
    p.add_argument("--progress", action="store_true", help="a progress bar on stderr")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    p.set_defaults(func=cmd_bench_faults)
    p = bsub.add_parser("soak", help="a paced rig run against emulated boards and a shared-memory pose service: "
                        "periods, overruns, failed periods, wrong frames, log size, memory growth")
    p.add_argument("--minutes", type=float, required=True)
    p.add_argument("--faults", default=None, help="the boards' line faults, as emulate-generators --faults")
    p.add_argument("--task", choices=["spheres", "triangles"], default="spheres")
    p.add_argument("--chained", action="store_true", help="boards chained behind a trigger line (else standalone)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    p.add_argument("--out", default=None, help="folder for the run, the record and the rig.toml (default temporary)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    p.set_defaults(func=cmd_bench_soak)


#: the top-level commands of this module and how each adds itself to ``acouman``
COMMANDS: dict[str, Registrar] = {"bench": _register_bench}
