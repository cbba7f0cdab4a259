"""``acouman console``: the operator's page in a browser, served beside the loop; and the
``--console`` of ``acouman run``, which serves the same page for that one run."""

from __future__ import annotations

import argparse
import ipaddress
import sys
from typing import TYPE_CHECKING, Any

from ..config import GENERATOR_KINDS, TASKS
from ..errors import InputError
from .common import _Parser  # noqa: F401  (the parser class every command uses)

if TYPE_CHECKING:
    from ..console.server import ConsoleServer
    from ..console.state import ConsoleSession
    from .common import Subparsers

__all__ = ["COMMANDS", "open_console", "add_console_options"]


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def open_console(session: "ConsoleSession", host: str, port: int) -> "ConsoleServer":
    """Start the server for ``session``; print where it listens (and the token, where one is
    needed: on any address but the loopback)."""
    from ..console.server import ConsoleServer

    if not 0 <= port <= 65535:
        raise InputError(f"--port must be 0 to 65535, got {port}")
    server = ConsoleServer(session, host, port).start()
    print(f"acouman console on {server.url}", flush=True)
    if session.lock.token is not None:
        print(f"control token: {session.lock.token} (observers watch without it)", flush=True)
    return server


def _token(host: str) -> str | None:
    from ..console.state import new_token

    return None if _loopback(host) else new_token()


def cmd_console(args: argparse.Namespace) -> int:
    from ..console.state import ConsoleSession

    if not (args.duration > 0.04 and args.duration < 1e6):
        raise InputError(f"--duration must be more than one period, got {args.duration:g}")
    ports = args.generator_ports.split(",") if args.generator_ports else None
    session = ConsoleSession(rig_config=args.config, generators=args.generators, generator_ports=ports,
                             token=_token(args.host), duration=args.duration, runs_root=args.runs,
                             formations=args.formations)
    server = open_console(session, args.host, args.port)
    try:
        if args.task:
            spec: dict[str, Any] = {"task": args.task, "objects": args.objects}
            if args.task == "assembly":
                spec["formation"] = args.formation or (session.formation_files() or [None])[0]
            session.start(spec)
        while True:  # the runs started from the page run here, in the main thread
            session.serve_runs()
    except KeyboardInterrupt:  # a run going on has switched its outputs off and written its log
        pass
    finally:
        server.stop()
    print("console stopped", file=sys.stderr)
    return 0


def add_console_options(p: argparse.ArgumentParser) -> None:
    """``--console``, ``--host``, ``--port`` for ``acouman run``."""
    p.add_argument("--console", action="store_true", help="serve the operator's page for this run")
    p.add_argument("--host", default="127.0.0.1", help="with --console: address to listen on (default 127.0.0.1; "
                   "any other address prints a token that control needs)")
    p.add_argument("--port", type=int, default=8000, help="with --console: port (default 8000)")


def attach_console(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """For ``acouman run --console``: (server, operator port, on_start) or three Nones."""
    if not getattr(args, "console", False):
        return None, None, None
    from ..console.state import ConsoleSession
    from ..runtime.operator import OperatorPort

    session = ConsoleSession(token=_token(args.host))
    port = OperatorPort()
    on_start = session.attach(port, "rig" if getattr(args, "config", None) else "simulated")
    server = open_console(session, args.host, args.port)
    return server, port, on_start


def cmd_bench_console(args: argparse.Namespace) -> int:
    from ..console.bench import bench_console
    from ..runtime.log import json_text

    if not (args.duration >= 2.0 and args.duration <= 3600) or not 1 <= args.pairs <= 20:
        raise InputError("--duration must be 2 to 3600 s and --pairs 1 to 20")
    def cpus(text: str | None, what: str) -> set[int] | None:
        if text is None:
            return None
        import os

        try:
            got = {int(v) for v in text.split(",")}
        except ValueError:
            raise InputError(f"{what} {text!r}: give CPU numbers, e.g. 0 or 0,1") from None
        if not got or not got <= os.sched_getaffinity(0):
            raise InputError(f"{what} {text!r}: this process may use CPUs {sorted(os.sched_getaffinity(0))}")
        return got

    r = bench_console(args.duration, args.pairs, args.seed, browsers=not args.no_browsers, out=args.out,
                      loop_cpus=cpus(args.loop_cpus, "--loop-cpus"), browser_cpus=cpus(args.browser_cpus,
                                                                                     "--browser-cpus"))
    if args.json:
        from pathlib import Path

        Path(args.json).write_text(json_text(r, indent=1))
    for name in ("without", "with"):
        for row in r["runs"][name]:
            extra = ""
            if name == "with":
                extra = f", server CPU {100 * row['server_cpu_share']:.1f} % of a core, {row['states_sent']} states sent"
                if row.get("browsers_cpu_share") is not None:
                    extra += f", browsers {100 * row['browsers_cpu_share']:.0f} % of a core"
            print(f"{name:>7} console: p50 {row['compute_ms_p50']:.2f} ms, p99 {row['compute_ms_p99']:.2f} ms, "
                  f"{row['overruns']} overrun(s), {row['periods']} periods{extra}")
    print(f"p99 with/without: {r['p99_ratio']:.3f} (medians of {r['pairs']} run(s) each); overruns (median) "
          f"{r['overruns_median']['without']:g} without, {r['overruns_median']['with']:g} with; watchers: {r['clients']}; "
          f"CPUs: run {r['cpus']['loop']}, browsers {r['cpus']['browsers']}")
    return 0


def add_bench_console(bsub: Any) -> None:
    """``acouman bench console``, added to ``acouman bench``."""
    p = bsub.add_parser("console", help="the loop's compute p99 and overruns with the console and two browsers "
                                        "against without; the server's CPU share")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per run (default 20)")
    p.add_argument("--pairs", type=int, default=2, help="runs without and with, alternately (default 2 each)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-browsers", action="store_true", help="two websocket clients instead of chromium pages")
    p.add_argument("--loop-cpus", default=None, metavar="0", help="CPUs of the run (loop, server, emulated boards)")
    p.add_argument("--browser-cpus", default=None, metavar="1",
                   help="CPUs of the browsers: other cores stand for the lab's other machines")
    p.add_argument("--out", default=None, help="folder for the runs (default a temporary one)")
    p.add_argument("--json", metavar="FILE")
    p.set_defaults(func=cmd_bench_console)


def _register(sub: "Subparsers") -> None:
    p = sub.add_parser("console", help="the operator's page: live view, steering, emergency stop, calibration, replay")
    p.add_argument("--config", metavar="rig.toml", help="runs go to this rig (default: the simulated rig)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; any other prints a token that control needs)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    p.add_argument("--task", choices=TASKS, default=None, help="start this task at once (else from the page)")
    p.add_argument("--objects", type=int, default=1, help="with --task spheres: balls (default 1)")
    p.add_argument("--formation", default=None, help="with --task assembly: a formation file name of --formations")
    p.add_argument("--formations", default=None, metavar="DIR",
                   help="formation files offered on the page (default examples/formations)")
    p.add_argument("--generators", choices=GENERATOR_KINDS, default="emulated",
                   help="the simulated rig's generator path (default emulated boards in another process)")
    p.add_argument("--generator-ports", dest="generator_ports", default=None, metavar="P1,P2,P3,P4",
                   help="simulated rig: also drive these serial ports (boards or an emulator) with the sphere task")
    p.add_argument("--duration", type=float, default=600.0, help="longest run started from the page, s (default 600)")
    p.add_argument("--runs", default="runs", metavar="DIR", help="run folders (and the logs offered for replay)")
    p.set_defaults(func=cmd_console)


COMMANDS = {"console": _register}
