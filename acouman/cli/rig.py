"""``acouman run``, ``acouman rig map``, ``acouman calibrate`` and ``acouman emulate-generators``:
the 25 Hz loop, the rig's set-up procedures and the emulated generator boards."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..config import TASKS
from ..errors import BoardLostError, InputError
from ..runtime.log import json_text
from .common import _float, _Parser, check_number, output_file
from .console import add_console_options, attach_console

#: exit code of a run whose outputs were not measured off at its end
EXIT_OUTPUTS_ON = 3

if TYPE_CHECKING:
    from .common import Registrar, Subparsers


def cmd_calibrate(args: argparse.Namespace) -> int:
    import cv2

    from ..runtime.vision import Calibration, calibrate_from_plate

    if not Path(args.image).is_file():
        raise InputError(f"image {args.image!r} does not exist")
    out = output_file(args.out, "--out")
    if args.gap_mm is not None:
        check_number("--gap-mm", args.gap_mm, gt=2.44)
    img = cv2.imread(args.image)
    if img is None:
        raise InputError(f"cannot read an image from {args.image!r}")
    corr = Calibration.parallax(args.gap_mm) if args.gap_mm else 1.0
    cal = calibrate_from_plate(img, correction=corr)
    cal.save(out)
    c = cal.to_world(img.shape[1] / 2, img.shape[0] / 2)
    print(f"calibration from {args.image}: image centre at world ({c[0] * 1e3:.2f}, {c[1] * 1e3:.2f}) mm, "
          f"parallax correction {corr:.4f}; wrote {out}")
    return 0


def _print_run_summary(s: dict) -> None:
    c50, c99 = s.get("compute_ms_p50"), s.get("compute_ms_p99")
    compute = f"compute median {c50:.2f} ms, p99 {c99:.2f} ms" if c50 is not None else "no period ran"
    print(f"{s['task']} on the {s['where']}: {s.get('periods')} periods "
          f"({'complete' if s.get('complete') else 'interrupted'}), {compute}, {s['overruns']} overrun(s), "
          f"{s['failed_periods']} failed period(s); outputs off at exit (measured): {s['outputs_off_at_exit']}")
    if s.get("rms_error_mm") and s["rms_error_mm"][0] is not None:
        print("RMS error per ball (mm, " + s["error_source"] + "): " + ", ".join(f"{v:.2f}" for v in s["rms_error_mm"]))
    if s.get("rms_position_mm") and s["rms_position_mm"][0] is not None:
        print("RMS error per triangle (" + s["error_source"] + "): " + ", ".join(
            f"{p:.2f} mm / {o:.1f} deg" for p, o in zip(s["rms_position_mm"], s["rms_orientation_deg"])))
    if s["task"] == "assembly":
        state = f"assembled at t = {s['time_s']:.1f} s" if s["assembled"] else "not assembled at the end"
        print(f"{s['formation']}: {state}")
    for note in s.get("notes", []):
        print(f"note: {note}")
    print(f"log: {s['log']}")


def cmd_run(args: argparse.Namespace) -> int:
    if args.config and args.unpaced:
        raise InputError("--unpaced is for the simulated rig only: the real rig runs at 25 Hz")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 0.04):
        raise InputError(f"--duration must be at least one period (0.04 s) and finite, got {args.duration:g}")
    if args.seed is not None and args.seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {args.seed}")
    try:
        s = _run(args)
    except BoardLostError as exc:
        print(f"acouman: error: {exc}; the other boards were switched off and the log is complete",
              file=sys.stderr)
        return EXIT_OUTPUTS_ON
    if args.json:
        print(json_text(s))
    else:
        _print_run_summary(s)
    if not s.get("outputs_off_at_exit"):
        print("acouman: error: the outputs were not measured off at exit: check the boards", file=sys.stderr)
        return EXIT_OUTPUTS_ON
    return 0


def _run(args: argparse.Namespace) -> dict:
    """The run of ``acouman run``: on the rig of --config, else on the simulated rig; with
    --console, the operator's page serves it."""
    if args.console and args.unpaced:
        raise InputError("--console goes with a paced run: drop --unpaced")
    server, operator, on_start = attach_console(args)
    try:
        return _run_task(args, operator, on_start)
    finally:
        if server is not None:
            server.stop()


def _run_task(args: argparse.Namespace, operator: Any, on_start: Any) -> dict:
    from ..control.assembly import formation_file, load_formation
    from ..experiments.runs import default_run_dir, load_run_config, run_on_rig, simulate
    from .common import progress_bar

    task = args.task
    if args.config:
        # the rig's [run] task, unless given here; checked once by the loader
        out = Path(args.out) if args.out else default_run_dir(f"run-{task or 'rig'}")
        return run_on_rig(args.config, out, task=task, duration=args.duration, formation=args.formation,
                          trajectory=args.trajectory, seed=args.seed, operator=operator, on_start=on_start)
    task = task or "spheres"
    if args.formation and task != "assembly":
        raise InputError("--formation goes with --task assembly")
    form = None
    if task == "assembly":
        form = load_formation(formation_file(args.formation))
    overrides = {"duration": args.duration, "seed": args.seed, "trajectory": args.trajectory}
    cfg = load_run_config(args.sim_config, task, **overrides)
    out = Path(args.out) if args.out else default_run_dir(f"run-{task}")
    with progress_bar(int(round(cfg.duration / 0.04)), task, args.progress and not args.json) as update:
        return simulate(cfg, out, formation=form, progress=update, paced=not args.unpaced, operator=operator,
                        on_start=on_start)


def cmd_rig_map(args: argparse.Namespace) -> int:
    from ..runtime.generators import GeneratorBus
    from ..runtime.rig import channel_map_steps, load_rig_config
    from ..runtime.trigger import make_trigger

    if not 1 <= args.transducers <= 256:
        raise InputError(f"--transducers must be between 1 and 256, got {args.transducers}")
    check_number("--dwell", args.dwell, ge=0)
    g = load_rig_config(args.config).generators
    bus = GeneratorBus(g.ports, trigger=make_trigger(g.trigger), attempts=g.attempts, timeout=g.timeout)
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


def cmd_emulate_generators(args: argparse.Namespace) -> int:
    import os
    import signal
    import time as _time

    from ..runtime.emulator import GeneratorEmulator, exit_with_parent, parse_faults, record_applications

    if args.seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {args.seed}")
    faults = parse_faults(args.faults, seed=args.seed)
    if not 1 <= args.boards <= 16:
        raise InputError("--boards must be between 1 and 16")
    if args.duration is not None:
        check_number("--duration", args.duration, gt=0)
    if args.record:
        args.record = str(output_file(args.record, "--record", ".npz"))
    standalone = args.standalone
    if args.config:  # the mode the rig's trigger needs: no trigger line, boards standalone
        from ..runtime.rig import load_rig_config

        trigger = load_rig_config(args.config).generators.trigger
        if args.standalone and trigger != "none":
            raise InputError(f"{args.config} pulses a trigger ({trigger}): its boards run chained, not --standalone")
        standalone = trigger == "none"
    if args.trigger_socket and standalone:
        raise InputError("--trigger-socket is the trigger line of chained boards: not with standalone boards")
    if args.trigger_socket and os.path.exists(args.trigger_socket):
        raise InputError(f"--trigger-socket {args.trigger_socket}: the path exists already")
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    if args.exit_with_parent:
        exit_with_parent()
    emu = GeneratorEmulator(args.boards, chained=not standalone, faults=faults)
    if args.trigger_socket:
        emu.serve_trigger(args.trigger_socket)
    print(f"{args.boards} emulated generator board(s), {'standalone' if standalone else 'chained'} mode "
          f"(board 0 is the master); ports:", flush=True)
    for p in emu.paths:
        print(p, flush=True)
    t_end = None if args.duration is None else _time.monotonic() + args.duration
    try:
        while not stop and (t_end is None or _time.monotonic() < t_end):
            _time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
        if args.trigger_socket:
            try:
                os.unlink(args.trigger_socket)
            except OSError:
                pass
        for st in emu.states:
            print(f"board {st.index}: {st.frames_good} good frame(s), {st.frames_bad} bad, "
                  f"{len(st.applied)} application(s); line faults: {st.bytes_lost} byte(s) lost, "
                  f"{st.bytes_corrupted} corrupted", file=sys.stderr)
        if args.record:
            record_applications(emu.states, args.record, emu.triggers)
            print(f"applications recorded in {args.record}", file=sys.stderr)
    return 0


def _register_run(sub: Subparsers) -> None:
    p = sub.add_parser("run", help="the 25 Hz loop of any task: on the rig with --config, else the simulated rig "
                                   "behind emulated generators")
    p.add_argument("--config", metavar="rig.toml", help="the rig: [generators], [positions], [run], [controller]")
    p.add_argument("--task", choices=TASKS, default=None,
                   help="spheres, triangles or assembly (default: [run] task of rig.toml, else spheres)")
    p.add_argument("--formation", metavar="FILE", help="with --task assembly: the formation file "
                   "(default examples/formations/four-triangles.toml on the simulated rig)")
    p.add_argument("--trajectory", default=None,
                   help="the task's reference: infinity, double-link, hold, switch (spheres); orbit, hold, steps "
                   "(triangles)")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the task's, 60 s; 35 s for assembly)")
    p.add_argument("--seed", type=int, default=None, help="start poses and noise on the simulated rig (default 0)")
    p.add_argument("--sim-config", dest="sim_config", metavar="run.toml", default=None,
                   help="without --config: the simulated run's [run], [plant], [camera], [controller] tables")
    p.add_argument("--out", help="run folder (default runs/<timestamp>-run-<task>/)")
    p.add_argument("--unpaced", action="store_true", help="do not wait for the 40 ms ticks (simulated rig only)")
    p.add_argument("--progress", action="store_true", help="a progress bar on stderr (simulated rig)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_console_options(p)
    p.set_defaults(func=cmd_run)


def _register_rig(sub: Subparsers) -> None:
    rig = sub.add_parser("rig", help="rig set-up procedures")
    rsub = rig.add_subparsers(dest="rig_command", parser_class=_Parser)
    p = rsub.add_parser("map", help="switch on one channel at a time to find the transducer-to-channel map")
    p.add_argument("--config", required=True, metavar="rig.toml")
    p.add_argument("--transducers", type=int, default=256)
    p.add_argument("--dwell", type=float, default=0.0, help="seconds per channel instead of waiting for Enter")
    p.set_defaults(func=cmd_rig_map)


def _register_calibrate(sub: Subparsers) -> None:
    p = sub.add_parser("calibrate", help="camera calibration from an image of the 8 x 8 dot plate")
    p.add_argument("image", help="image of the plate laid on the transducers")
    p.add_argument("--out", default="calibration.json")
    p.add_argument("--gap-mm", dest="gap_mm", type=float, default=None,
                   help="panel gap h in mm for the parallax correction (h - 2.44)/(h - 2.44 + 64); default none")
    p.set_defaults(func=cmd_calibrate)


def _register_emulate_generators(sub: Subparsers) -> None:
    p = sub.add_parser("emulate-generators", help="emulated FPGA generator boards on pseudo-terminals")
    p.add_argument("--boards", type=int, default=4)
    p.add_argument("--faults", help="fault probabilities, e.g. lost=0.05,corrupt=0.05,silence=0.01 per frame, "
                   "byte_lost=0.001,byte_corrupt=0.001 per byte on the line (both directions; a corrupted byte has "
                   "one bit flipped); seeded by --seed")
    p.add_argument("--standalone", action="store_true", help="apply frames on receipt (no trigger line)")
    p.add_argument("--config", metavar="rig.toml", help="take the mode from the rig's trigger: standalone for "
                   "trigger = 'none', chained otherwise")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injection (default 0)")
    p.add_argument("--duration", type=float, default=None, help="seconds to run (default: until stopped)")
    p.add_argument("--record", metavar="FILE.npz", help="at exit, write every board's applications (time, phases, "
                   "duties, the trigger pulse and the line faults that touched them) to this file")
    p.add_argument("--trigger-socket", dest="trigger_socket", metavar="PATH",
                   help="chained boards: their TRIGGER line as a Unix socket at PATH (rig.toml trigger = 'unix:PATH')")
    p.add_argument("--exit-with-parent", dest="exit_with_parent", action="store_true",
                   help="stop (and write --record) when the parent process dies, even by SIGKILL")
    p.set_defaults(func=cmd_emulate_generators)


#: the top-level commands of this module and how each adds itself to ``acouman``
COMMANDS: dict[str, Registrar] = {"run": _register_run, "rig": _register_rig, "calibrate": _register_calibrate,
                                  "emulate-generators": _register_emulate_generators}
