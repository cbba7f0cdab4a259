"""``acouman identify`` and ``acouman tune kalman``: identification and Kalman tuning from run logs."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..runtime.log import json_text
from .common import _Parser, output_file

if TYPE_CHECKING:
    from .common import Registrar, Subparsers


def _fmt_params(res: dict[str, Any], names: list[str]) -> str:
    return "; ".join(f"{n}: d = {res[n]['d']:.4g} 1/s, g = {res[n]['g']:.4g}" for n in names)


def cmd_identify(args: argparse.Namespace) -> int:
    from ..control.identify import IdentificationError
    from ..experiments.identification import identify_log, iterate_identification
    from ..experiments.runs import default_run_dir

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
            from ..figures.runs import plot_identification

            plot_identification(res, out / "identification.png")
            res["figure"] = str(out / "identification.png")
        if args.json:
            print(json_text(res))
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
        print(json_text(res))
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
    from ..experiments.identification import tune_kalman_log

    if args.plot:
        args.plot = output_file(args.plot, "--plot", ".png")
    out, curves = tune_kalman_log(args.log, args.rest)
    if args.plot:
        from ..figures.runs import plot_innovation_autocovariance

        plot_innovation_autocovariance(curves, args.plot, title=f"innovations of {args.log}")
        out["figure"] = str(args.plot)
    if args.json:
        print(json_text(out))
    else:
        for name in curves:
            o = out[name]
            print(f"{name}: V = {o['V']:.3g}, q = {o['q']:.3g}, W = {np.array(o['W']).tolist()}, "
                  f"mean |normalised innovation autocovariance| over lags 1-20: {o['whiteness']:.3f}")
        if args.plot:
            print(f"figure: {args.plot}")
    return 0


def _register_identify(sub: Subparsers) -> None:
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


def _register_tune(sub: Subparsers) -> None:
    tune = sub.add_parser("tune", help="tuning procedures (thesis 4.3.2)")
    tsub = tune.add_subparsers(dest="tune_command", parser_class=_Parser)
    p = tsub.add_parser("kalman", help="W by innovation whiteness, V from a run at rest")
    p.add_argument("log", help="log.npz of a closed-loop sphere or triangle run")
    p.add_argument("--rest", metavar="LOG", help="log.npz of a run at rest, for V (default the thesis's: "
                   "1.17 mm^2 for balls, 0.873 mm^2 and 0.001 rad^2 for triangles)")
    p.add_argument("--plot", metavar="PNG", help="write the normalised innovation autocovariance (figures 4.5, 5.5)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_tune_kalman)


#: the top-level commands of this module and how each adds itself to ``acouman``
COMMANDS: dict[str, Registrar] = {"identify": _register_identify, "tune": _register_tune}
