"""The ``acouman`` command line: a thin layer over the library.

Every error the user can cause ends in one line on stderr and exit code 2; nothing prints a
traceback unless ``--debug`` is given.

One module per command group (``field``, ``simulate``, ``rig``, ``identify``, ``codegen``,
``bench``); each lists its top-level commands in ``COMMANDS``, a mapping from the command's name
to the function that adds it to the ``acouman`` parser, and each command is a small function
that calls the library. ``common`` holds what they share.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

from ..errors import AcoumanError
from . import bench, codegen, console, field, identify, rig, simulate

# parse_point stays importable as before: ``from acouman.cli import main, parse_point``
from .common import (
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    _join_negative_values,
    _Parser,
    parse_point,  # noqa: F401
)

if TYPE_CHECKING:
    from .common import Registrar

__all__ = ["main", "build_parser"]

_MODULES = (field, simulate, rig, identify, codegen, bench, console)

#: the order of the commands in ``acouman --help``; commands not listed here follow it
COMMAND_ORDER = ("field", "criteria", "simulate", "figure", "run", "rig", "identify", "tune", "calibrate",
                 "demo", "emulate-generators", "console", "codegen", "bench")


def _registrars() -> dict[str, Registrar]:
    found: dict[str, Registrar] = {}
    for module in _MODULES:
        for name, add in module.COMMANDS.items():
            if name in found:
                raise RuntimeError(f"two command modules define `acouman {name}`")
            found[name] = add
    order = [n for n in COMMAND_ORDER if n in found] + [n for n in found if n not in COMMAND_ORDER]
    return {n: found[n] for n in order}


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``acouman``, with the commands of every command module."""
    parser = _Parser(prog="acouman", description="Contactless acoustic manipulation with a phased array.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    for add in _registrars().values():
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``acouman`` command."""
    parser = build_parser()
    args = parser.parse_args(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
    if not hasattr(args, "func"):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    with warnings.catch_warnings():
        if not args.debug:
            # numpy's warnings about NaN and overflow are two lines each on stderr; what they
            # warn of is checked where it matters (a solve with NaN residuals fails and is
            # reported, a run counts its failed solves), so the user sees that, in one line
            warnings.simplefilter("ignore", RuntimeWarning)
        return _call(args)


def _call(args: argparse.Namespace) -> int:
    """The command of ``args``; every error the user can cause is one line and exit code 2."""
    try:
        return int(args.func(args) or 0)
    except AcoumanError as exc:
        if args.debug:
            raise
        print(f"acouman: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        why = f" ({exc})" if str(exc) else ""
        summary = getattr(exc, "summary", None)  # a run's, written to summary.json and marked interrupted
        if summary:
            print(f"acouman: interrupted{why} after {summary.get('periods')} period(s); outputs off at exit "
                  f"(measured): {summary.get('outputs_off_at_exit')}; log and summary.json written: "
                  f"{summary.get('log')}", file=sys.stderr)
        else:
            print(f"acouman: interrupted{why}; logs are written up to the interruption", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:  # the system refused a file (a full disk, a read-only folder): one line naming it
        if args.debug or not exc.filename:
            if args.debug:
                raise
            print(f"acouman: internal error: {type(exc).__name__}: {exc} (rerun with --debug for a traceback)",
                  file=sys.stderr)
            return EXIT_INTERNAL
        print(f"acouman: error: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # a bug: still one line, with the way to see more
        if args.debug:
            raise
        print(f"acouman: internal error: {type(exc).__name__}: {exc} (rerun with --debug for a traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL

