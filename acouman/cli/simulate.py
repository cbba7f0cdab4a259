"""``acouman simulate spheres|triangles|assembly``, ``acouman demo`` and ``acouman figure
pseudo-forces``: closed-loop runs on the simulated rig and the figures of the models."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..config import (
    CONTROLLERS,
    GENERATOR_KINDS,
    MODES,
    PARAMETER_SETS,
    SHAPING,
    SPHERE_TRAJECTORIES,
    TRIANGLE_TRAJECTORIES,
)
from ..errors import ConfigError, InputError
from ..runtime.log import json_text
from .common import _Parser, output_file, periods_in, progress_bar

if TYPE_CHECKING:
    from .common import Registrar, Subparsers


def _print_run_caveats(s: dict[str, Any]) -> None:
    """What makes a seeded run differ from another of the same seed: periods a board did not
    acknowledge (the emulated boards under load), and field shaping off the compiled path."""
    if s.get("failed_periods"):
        print(f"{s['failed_periods']} failed period(s), the first at t = {s['first_failed_period_s']:.2f} s: a board "
              "did not acknowledge and the plant kept the previous phases; from there the run can differ from "
              "another of this seed (--generators direct has no serial path)")
    for note in (s.get("shaping") or {}).get("notes", []):
        print(note)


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
    _print_run_caveats(s)
    print(f"log: {s['log']}")


def _run_spheres(args: argparse.Namespace, mode: str | None = None, out_dir: Path | None = None,
                 progress: bool = False) -> tuple[dict[str, Any], Path]:
    from dataclasses import replace

    from ..experiments.runs import default_run_dir, load_run_config, simulate

    ports = args.generator_ports.split(",") if args.generator_ports else None
    gens = "ports" if ports else args.generators
    cfg = load_run_config(args.config, objects=args.objects, trajectory=args.trajectory, period=args.period,
                          mode=mode or args.mode, duration=args.duration, seed=args.seed, backend=args.backend,
                          generators=gens, generator_ports=ports, camera_kind=args.camera)
    if getattr(args, "parameters", None):
        cfg.controller = replace(cfg.controller, parameters=args.parameters)
    out = out_dir or (Path(args.out) if args.out else default_run_dir(f"spheres-{cfg.mode}"))
    with progress_bar(periods_in(cfg.duration), f"{cfg.mode} control", progress) as update:
        summary = simulate(cfg, out, progress=update)
    return summary, out


def cmd_simulate_spheres(args: argparse.Namespace) -> int:
    from ..experiments.runs import write_summary
    from ..figures.runs import plot_comparison, plot_tracking

    summary, out = _run_spheres(args, progress=not args.json)
    plot_tracking(out / "log.npz", out / "tracking.png")
    if args.plot:
        other = "gradient" if summary["mode"] == "amplitude" else "amplitude"
        s2, out2 = _run_spheres(args, mode=other, out_dir=out / other, progress=not args.json)
        logs = {summary["mode"]: out / "log.npz", other: out2 / "log.npz"}
        plot_comparison(dict(sorted(logs.items())), out / "comparison.png")
        summary["comparison"] = {"figure": str(out / "comparison.png"), other: s2}
        write_summary(summary, out / "summary.json")
    if args.json:
        print(json_text(summary))
    else:
        _print_sphere_summary(summary)
        if args.plot:
            print(f"{other} control on the same case: RMS error (mm) "
                  + ", ".join(f"{v:.2f}" for v in summary["comparison"][other]["rms_error_mm"]))
            print(f"wrote {out / 'tracking.png'} and {out / 'comparison.png'}")
    return 0


def cmd_simulate_assembly(args: argparse.Namespace) -> int:
    from ..config import from_table
    from ..control.assembly import PlannerConfig, load_formation
    from ..experiments.runs import default_run_dir, simulate, write_summary
    from ..experiments.tasks import AssemblyRunConfig

    formation = load_formation(args.formation, waiting_distance=args.waiting_distance)
    planner = {k: getattr(args, k) for k in ("cv", "ca", "cr", "wait_for", "staging_distance", "swirl",
                                             "clearance_pairs", "yield_margin", "yield_slow")
               if getattr(args, k) is not None}
    if args.turn_first is not None:
        planner["turn_first"] = math.radians(args.turn_first)
    if args.second_focus is not None and not 0 <= args.second_focus < 180:
        raise ConfigError(f"--second-focus must be in [0, 180) degrees, got {args.second_focus}")
    if args.turn_veto is not None and not 0 <= args.turn_veto < 180:
        raise ConfigError(f"--turn-veto must be in [0, 180) degrees, got {args.turn_veto}")
    cfg = AssemblyRunConfig(controller=args.controller, duration=args.duration, seed=args.seed,
                            generators=args.generators,
                            backend=args.backend, qr_scale=args.qr_scale,
                            **({} if args.qr_scale_assembled is None else {"qr_scale_assembled": args.qr_scale_assembled}),
                            rigid_groups=args.rigid_groups, qr_scale_turning=args.qr_scale_turning,
                            **({} if args.second_focus is None else {"second_focus": math.radians(args.second_focus)}),
                            **({} if args.turn_veto is None else {"turn_veto": math.radians(args.turn_veto)}),
                            planner=from_table(PlannerConfig, planner),
                            assign=args.assign)
    out = Path(args.out) if args.out else default_run_dir(f"assembly-{formation.name}")
    with progress_bar(periods_in(cfg.duration), formation.name, not args.json) as update:
        s = simulate(cfg, out, formation=formation, progress=update)
    if args.plot:
        from ..figures.runs import animate_assembly, plot_assembly

        plot_assembly(out / "log.npz", out / "assembly.png")
        animate_assembly(out / "log.npz", out / "assembly.gif")
        s["figures"] = [str(out / "assembly.png"), str(out / "assembly.gif")]
        write_summary(s, out / "summary.json")
    if args.json:
        print(json_text(s))
        return 0
    state = f"assembled at t = {s['time_s']:.1f} s" if s["assembled"] else "NOT assembled at the end"
    print(f"{s['formation']}: {s['objects']} triangles, {s['controller']}, seed {s['seed']}: {state}")
    print(f"order: {', '.join(s['order'])}; switched to goal at "
          + ", ".join(f"{k} {v:.1f} s" for k, v in s["switched_at_s"].items()))
    for name, pe, oe in zip(s["names"], s["pose_errors_mm"], s["orientation_errors_deg"]):
        print(f"  {name:>10}: {pe:6.2f} mm, {oe:6.2f} deg from its goal")
    print(f"worst overlap {s['max_overlap_mm']:.3f} mm; compute per period: median {s['compute_ms_p50']:.1f} ms; "
          f"{s['realtime_factor']:.1f}x real time")
    _print_run_caveats(s)
    if args.plot:
        print(f"wrote {out / 'assembly.png'} and {out / 'assembly.gif'}")
    print(f"log: {s['log']}")
    return 0


def cmd_simulate_triangles(args: argparse.Namespace) -> int:
    from ..experiments.runs import default_run_dir, simulate, write_summary
    from ..experiments.tasks import TriangleRunConfig

    cfg = TriangleRunConfig(controller=args.controller, objects=args.objects, trajectory=args.trajectory,
                            duration=args.duration, seed=args.seed, backend=args.backend, qr_scale=args.qr_scale,
                            generators=args.generators, shaping=args.shaping, parameters=args.parameters)
    out = Path(args.out) if args.out else default_run_dir(f"triangles-{cfg.controller}")
    with progress_bar(periods_in(cfg.duration), f"{cfg.controller}", not args.json) as update:
        s = simulate(cfg, out, progress=update)
    if args.plot:
        from ..figures.runs import plot_triangle_comparison

        other = "lqr" if cfg.controller == "mpc" else "mpc"
        cfg2 = TriangleRunConfig(controller=other, objects=args.objects, trajectory=args.trajectory,
                                 duration=args.duration, seed=args.seed, backend=args.backend, qr_scale=args.qr_scale,
                                 generators=args.generators, shaping=args.shaping, parameters=args.parameters)
        s2 = simulate(cfg2, out / other)
        plot_triangle_comparison({"LQR": (out if cfg.controller == "lqr" else out / "lqr") / "log.npz",
                                  "MPC": (out if cfg.controller == "mpc" else out / "mpc") / "log.npz"},
                                 out / "comparison.png")
        s["comparison"] = {"figure": str(out / "comparison.png"), other: s2}
        write_summary(s, out / "summary.json")
    if args.json:
        print(json_text(s))
        return 0
    print(f"{s['controller']} control, {s['trajectory']['name']}, {s['objects']} triangle(s), {s['periods']} periods; "
          f"parameters {s['parameters']}, Q_r x {s['qr_scale']:g}")
    if s["rms_position_mm"][0] is None:
        print("(the run is shorter than the 5 s settling time: no tracking figures)")
    else:
        for i, (p_, o_) in enumerate(zip(s["rms_position_mm"], s["rms_orientation_deg"])):
            print(f"triangle {i + 1}: RMS position error {p_:.2f} mm, RMS orientation error {o_:.1f} deg")
    print(f"compute per period: median {s['compute_ms_p50']:.2f} ms, 99th percentile {s['compute_ms_p99']:.2f} ms, "
          f"{s['overruns']} overrun(s); {s['realtime_factor']:.1f}x faster than real time")
    _print_run_caveats(s)
    print(f"log: {s['log']}")
    return 0


def cmd_figure_pseudo_forces(args: argparse.Namespace) -> int:
    from ..control.triangles import LookupTable, Triangle
    from ..figures.field import plot_pseudo_forces

    table = LookupTable(Triangle(args.base, args.height), m=args.points, offset=args.offset)
    out = output_file(args.out, "--out", ".png")
    plot_pseudo_forces(out, table)
    print(f"wrote {out}")
    return 0


def _read_assembly_results(f: str) -> dict:
    """The JSON written by ``acouman bench assembly --json``.

    Raises
    ------
    InputError
        If ``f`` is not such a file.
    """
    import json

    try:
        res = json.loads(Path(f).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{f}: not a readable bench assembly JSON file ({exc})") from None
    if not isinstance(res, dict) or res.get("benchmark") != "assembly" or not isinstance(res.get("runs"), list):
        raise InputError(f"{f}: not the JSON of `acouman bench assembly --json`")
    return res


def cmd_figure_assembly_times(args: argparse.Namespace) -> int:
    from ..figures.runs import plot_assembly_times

    results = [_read_assembly_results(f) for f in args.results]
    out = output_file(args.out, "--out", ".png")
    summary = plot_assembly_times(results, out)
    for label, s in summary.items():
        med = f"median {s['median_s']:.1f} s" if s["median_s"] is not None else "none assembled"
        print(f"{label}: {s['within_deadline']} of {s['runs']} within {s['deadline_s']:g} s, {med}")
    print(f"wrote {out}")
    return 0


def cmd_figure_assembly_offsets(args: argparse.Namespace) -> int:
    from ..figures.runs import plot_assembly_offsets

    results = [_read_assembly_results(f) for f in args.results]
    for f, res in zip(args.results, results):
        if not any(r.get("log") and Path(str(r["log"])).exists() for r in res["runs"]):
            raise InputError(f"{f}: none of its run logs exists (the logs are where the bench wrote them)")
    out = output_file(args.out, "--out", ".png")
    summary = plot_assembly_offsets(results, out)
    for label, s in summary.items():
        if not s["runs"]:
            raise InputError(f"{label}: no run log of a closed formation found")
        parts = []
        for key in ("succeeded", "failed"):
            v = s[key]
            if v["n"]:
                parts.append(f"{key} {v['n']}: median largest offset {v['after_mm']:.2f} mm 2 s after closing, "
                             f"{v['end_mm']:.2f} mm at the end")
        print(f"{label}: " + "; ".join(parts))
    print(f"wrote {out}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from ..experiments.runs import default_run_dir, load_run_config, write_summary
    from ..figures.runs import animate_run, plot_tracking

    load_run_config(None, duration=args.duration, seed=args.seed, backend=args.backend)  # bad input fails here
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
    write_summary(summary, out / "summary.json")
    _print_sphere_summary(summary)
    print(f"wrote {out}/: log.npz, tracking.png, animation.gif, summary.json")
    return 0


def _register_simulate(sub: Subparsers) -> None:
    sim = sub.add_parser("simulate", help="closed-loop runs on the simulated rig")
    ssub = sim.add_subparsers(dest="simulate_command", parser_class=_Parser)
    p = ssub.add_parser("spheres", help="floating balls (thesis chapter 4)")
    p.add_argument("--objects", type=int, default=None, help="number of balls (default 3)")
    p.add_argument("--trajectory", default=None, choices=SPHERE_TRAJECTORIES)
    p.add_argument("--period", type=float, default=None, help="trajectory period T, s")
    p.add_argument("--mode", default=None, choices=MODES)
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default 60)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--config", metavar="FILE.toml", help="[run], [plant], [camera], [controller] settings")
    p.add_argument("--backend", default=None, choices=["auto", "numpy", "c", "c-float"])
    p.add_argument("--out", help="run folder (default runs/<timestamp>-spheres-<mode>/)")
    p.add_argument("--generators", default=None, choices=GENERATOR_KINDS[:2],
                   help="emulated (default: through four emulated boards on pseudo-terminals in their own "
                        "process) or direct (the plant takes the phases as sent; faster)")
    p.add_argument("--generator-ports", dest="generator_ports", metavar="P1,P2,P3,P4",
                   help="also drive these serial ports (boards in standalone mode); logs generator_ok")
    p.add_argument("--camera", default=None, choices=["model", "render"],
                   help="model: delay and noise (default); render: frames through the OpenCV detector")
    p.add_argument("--plot", action="store_true", help="also run the other mode and write figure 4.7a-b")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--parameters", default=None, choices=PARAMETER_SETS,
                   help="the controller's model parameters: those identified on the simulated rig by "
                   "`acouman identify --iterate` (default) or the thesis's")
    p.set_defaults(func=cmd_simulate_spheres)

    p = ssub.add_parser("triangles", help="floating triangles (thesis chapter 5)")
    p.add_argument("--controller", default="mpc", choices=CONTROLLERS)
    p.add_argument("--qr-scale", dest="qr_scale", type=float, default=None,
                   help="factor on the MPC orientation weight Q_r of (5.38) (default: the best-tracking one for "
                   "the parameters, 10 for simulated-rig, 1 for thesis)")
    p.add_argument("--objects", type=int, default=1)
    p.add_argument("--trajectory", default="orbit", choices=TRIANGLE_TRAJECTORIES,
                   help="orbit (5.41), hold, or steps (random reference steps, an identification experiment)")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", default="auto", choices=["auto", "numpy", "c", "c-float"])
    p.add_argument("--generators", default="emulated", choices=GENERATOR_KINDS[:2],
                   help="emulated (default: through four emulated boards on pseudo-terminals) or direct "
                   "(the plant takes the phases as sent; faster)")
    p.add_argument("--shaping", default="subaperture", choices=SHAPING[::-1],
                   help="high-pressure points from sub-apertures switched on and off (default) or from the "
                   "LM solve of the local-maximum criterion (3.7) on the whole array")
    p.add_argument("--parameters", default=None, choices=PARAMETER_SETS,
                   help="the controller's models: those identified on the simulated rig (default) or the thesis's (5.36)")
    p.add_argument("--out", help="run folder (default runs/<timestamp>-triangles-<controller>/)")
    p.add_argument("--plot", action="store_true", help="also run the other controller and write figure 5.6")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_simulate_triangles)

    p = ssub.add_parser("assembly", help="assemble triangles into a formation (thesis chapter 6)")
    p.add_argument("--formation", required=True, help="formation file (TOML), e.g. examples/formations/four-triangles.toml")
    p.add_argument("--seed", type=int, default=0, help="start poses and noise")
    p.add_argument("--duration", type=float, default=35.0, help="simulated seconds")
    p.add_argument("--controller", default="mpc", choices=CONTROLLERS)
    p.add_argument("--qr-scale", dest="qr_scale", type=float, default=33.0,
                   help="factor on the MPC orientation weight Q_r of (5.38) (default 33)")
    p.add_argument("--qr-scale-assembled", dest="qr_scale_assembled", type=float, default=None,
                   help="the factor while every triangle is at its goal (default 3)")
    p.add_argument("--rigid-groups", dest="rigid_groups", action=argparse.BooleanOptionalAction, default=True,
                   help="give the estimators of triangles in formation one rigid body's inputs (default: on)")
    p.add_argument("--clearance-pairs", dest="clearance_pairs", choices=("goal", "all"), default=None,
                   help="between which triangles the controller keeps its clearance: goal (the default: "
                   "only between two heading for or at their goals) or all")
    p.add_argument("--qr-scale-turning", dest="qr_scale_turning", type=float, default=100.0,
                   help="the factor for a triangle turning in place (default 100)")
    p.add_argument("--second-focus", dest="second_focus", type=float, default=None,
                   help="degrees: a triangle further than this from its reference orientation gets a second "
                   "high-pressure point for torque (0: one point per triangle)")
    p.add_argument("--turn-veto", dest="turn_veto", type=float, default=None,
                   help="degrees: while the whole formation is one rigid group turned more than this, the "
                   "foci that the array's field says turn it further are withdrawn (default: off; 1 for "
                   "the hexagon and the square, docs/assembly.md)")
    p.add_argument("--turn-first", dest="turn_first", type=float, default=None,
                   help="degrees: a triangle further than this from its target orientation turns in place "
                   "before it moves on (default 0: turn while moving; 45 was tried, docs/assembly.md)")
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
    p.add_argument("--yield-margin", dest="yield_margin", type=float, default=None,
                   help="m: a waiting triangle within this of the way of one travelling to its goal gets out "
                   "of it (PlannerConfig.yield_margin; 0 disables)")
    p.add_argument("--yield-slow", dest="yield_slow", action=argparse.BooleanOptionalAction, default=None,
                   help="with --yield-margin: the travelling triangle slows while one is in its way")
    p.add_argument("--swirl", type=float, default=None,
                   help="sideways part of the repulsion that opposes the way to the target (default 1; 0: the thesis)")
    p.add_argument("--backend", default="auto", choices=["auto", "numpy", "c", "c-float"])
    p.add_argument("--generators", default="emulated", choices=GENERATOR_KINDS[:2],
                   help="emulated (default: through four emulated boards on pseudo-terminals) or direct "
                   "(the plant takes the phases as sent; faster)")
    p.add_argument("--out", help="run folder (default runs/<timestamp>-assembly-<formation>/)")
    p.add_argument("--plot", action="store_true", help="write figure 6.2 (assembly.png) and an animation")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_simulate_assembly)


def _register_figure(sub: Subparsers) -> None:
    fig = sub.add_parser("figure", help="figures of the models")
    fsub2 = fig.add_subparsers(dest="figure_command", parser_class=_Parser)
    p = fsub2.add_parser("pseudo-forces", help="figure 5.2: pseudo-forces and torques around a triangle")
    p.add_argument("--out", default="pseudo-forces.png")
    p.add_argument("--base", type=float, default=0.030, help="triangle base, m")
    p.add_argument("--height", type=float, default=0.035, help="triangle height, m")
    p.add_argument("--points", type=int, default=300, help="table size m")
    p.add_argument("--offset", type=float, default=0.004, help="distance of the table's points from the edges, m")
    p.set_defaults(func=cmd_figure_pseudo_forces)
    p = fsub2.add_parser("assembly-times", help="assembly times over seeds per formation, against the thesis's 16 s")
    p.add_argument("results", nargs="+", metavar="JSON", help="files written by `acouman bench assembly --json`")
    p.add_argument("--out", default="assembly-times.png")
    p.set_defaults(func=cmd_figure_assembly_times)
    p = fsub2.add_parser("assembly-offsets", help="how far the pieces of closed formations sit off each other, "
                         "against the time since closing")
    p.add_argument("results", nargs="+", metavar="JSON", help="files written by `acouman bench assembly --json` "
                   "(their run logs must still be where the bench wrote them)")
    p.add_argument("--out", default="assembly-offsets.png")
    p.set_defaults(func=cmd_figure_assembly_offsets)


def _register_demo(sub: Subparsers) -> None:
    p = sub.add_parser("demo", help="three balls on the Infinity trajectory on the simulated rig")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", default="auto", choices=["auto", "numpy", "c", "c-float"])
    p.add_argument("--out", help="run folder (default runs/<timestamp>-demo/)")
    p.add_argument("--parameters", default=None, choices=PARAMETER_SETS,
                   help="the controller's model parameters: those identified on the simulated rig (default) "
                   "or the thesis's")
    p.set_defaults(func=cmd_demo)


#: the top-level commands of this module and how each adds itself to ``acouman``
COMMANDS: dict[str, Registrar] = {"simulate": _register_simulate, "figure": _register_figure, "demo": _register_demo}
