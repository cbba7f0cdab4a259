"""What the command modules share: the one-line-error parser, number and point parsing, the
array and field-problem options, and the progress bar of the simulated runs."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError

if TYPE_CHECKING:
    from typing import TypeAlias

    from ..array import TransducerArray
    from ..problems import FieldProblem

    #: what ``ArgumentParser.add_subparsers`` returns; each command module adds its commands to it
    Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"
    #: a command module's way to add one top-level command (and its subcommands)
    Registrar: TypeAlias = Callable[[Subparsers], None]

EXIT_USAGE = 2
EXIT_INTERNAL = 1
EXIT_INTERRUPTED = 130

#: the control period of the simulated and the real rig, s (25 Hz)
PERIOD_S = 0.04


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


def check_count(name: str, value: int, low: int = 1) -> int:
    """``value`` of the option ``name`` if it is at least ``low``; else a one-line :class:`InputError`."""
    if value < low:
        raise InputError(f"{name} must be at least {low}, got {value}")
    return value


def check_number(name: str, value: float, *, gt: float | None = None, ge: float | None = None) -> float:
    """``value`` of the option ``name`` if it is finite and above the bound; else a one-line
    :class:`InputError`."""
    if not math.isfinite(value) or (gt is not None and not value > gt) or (ge is not None and not value >= ge):
        bound = f" > {gt:g}" if gt is not None else (f" >= {ge:g}" if ge is not None else "")
        raise InputError(f"{name} must be a finite number{bound}, got {value:g}")
    return value


def output_file(path: str | Path, what: str, suffix: str | None = None) -> Path:
    """The file ``path`` that a command is about to write, its folder made if need be.

    With ``suffix`` (``".png"``) a name without one gets it, so that the message names the
    file that is written (matplotlib would add it silently). A one-line :class:`InputError`
    when ``path`` is a folder or its folder cannot be made or written to.
    """
    import os

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{what} {str(path)!r} is a folder: give a file name")
    if suffix and not p.suffix:
        p = p.with_name(p.name + suffix)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{what} {str(path)!r}: cannot make its folder: {exc.strerror or exc}") from None
    if not os.access(p.parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise InputError(f"{what} {str(path)!r}: not writable")
    return p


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
    from ..problems import load_criteria_file

    added: list[str] = []
    for f in files or []:
        added += load_criteria_file(f)
    return added


def _array(args: argparse.Namespace) -> TransducerArray:
    from ..array import AcousticConstants, TransducerArray

    const = AcousticConstants(
        P0=args.P0, radius=args.radius, frequency=args.frequency, speed_of_sound=args.speed_of_sound
    )
    return TransducerArray.preset(args.array, const)


def _problem(args: argparse.Namespace) -> FieldProblem:
    from ..problems import FieldProblem, get_criterion

    _load_user_criteria(args.criteria)
    crit = get_criterion(args.criterion)
    if not args.point:
        raise InputError("give at least one --point X,Y,Z:TARGET")
    parsed = [parse_point(p, crit.n_targets) for p in args.point]
    pts = np.array([p for p, _ in parsed], dtype=float)
    T = np.array([t for _, t in parsed], dtype=float).reshape(len(parsed), crit.n_targets)
    return FieldProblem(crit, _array(args), pts, T, options=_options(args.option), model=args.model)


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


def periods_in(duration: float) -> int:
    """The number of control periods in ``duration`` seconds."""
    return round(duration / PERIOD_S)


@contextmanager
def progress_bar(total_periods: int, desc: str,
                 enabled: bool = True) -> Iterator[Callable[[int], object] | None]:
    """A tqdm bar on stderr counting periods; yields its ``update`` for the library's ``progress=``.

    Yields None when ``enabled`` is false or there is nothing to count; the bar disappears when done.
    """
    if not enabled:
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(total=total_periods, desc=desc, unit="period", file=sys.stderr, leave=False)
    try:
        yield bar.update if total_periods > 0 else None
    finally:
        bar.close()


_VALUE_OPTIONS = ("--point",)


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
