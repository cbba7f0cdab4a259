"""``acouman codegen``: generate, compile and check the C code of the registered problems."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import AcoumanError
from .common import _load_user_criteria

if TYPE_CHECKING:
    from .common import Registrar, Subparsers


def cmd_codegen(args: argparse.Namespace) -> int:
    from ..codegen import codegen, compare, load

    _load_user_criteria(args.criteria)
    out = Path(args.out) if args.out else None
    precision = "float" if args.float else "double"
    rep = codegen(out=out, precision=precision, target=args.target, force=args.force, driver=args.driver)
    print(f"sources   {rep.out / precision}  (generated: {', '.join(rep.generated) or 'none'}; "
          f"unchanged: {', '.join(rep.unchanged) or 'none'})")
    print(f"library   {rep.library}  ({'compiled' if rep.built else 'up to date, not recompiled'})")
    from ..codegen.mpc import build_mpc

    mpc_lib = build_mpc(rep.out, precision, args.target, driver=args.driver)
    print(f"MPC       {mpc_lib}  (one MPC step: the swarm, condensed QPs and AGP; models, weights and "
          "table at run time)")
    if args.target == "native":
        lib = load(rep.out, precision, "native")
        tol = 1e-4 if precision == "float" else 1e-10
        bad = []
        for name in sorted(lib.functions):
            cmp = compare(lib, name)
            if not cmp["finite"]:
                print(f"compare   {name:14s} NaN or infinite values at the sampled inputs: not compared")
                bad.append(name)
                continue
            worst = max(cmp["residual_rel_diff"], cmp["jacobian_rel_diff"])
            print(f"compare   {name:14s} max rel. difference to CasADi {worst:.2e}")
            if worst > tol:
                bad.append(name)
        if bad:
            raise AcoumanError(f"compiled code differs from its CasADi source beyond {tol:g}, or gives NaN: "
                               f"{', '.join(bad)}")
    return 0


def _register_codegen(sub: Subparsers) -> None:
    p = sub.add_parser("codegen", help="generate, compile and check C code for the registered problems")
    p.add_argument("--out", help="output folder (default: generated/ of the checkout, or $ACOUMAN_GENERATED)")
    p.add_argument("--criteria", action="append", metavar="FILE.py", help="Python file declaring criteria")
    p.add_argument("--float", action="store_true", help="single precision instead of double")
    p.add_argument("--target", default="native", choices=["native", "aarch64"],
                   help="native compiler, or the aarch64 cross compiler for a Raspberry Pi 4")
    p.add_argument("--force", action="store_true", help="regenerate and recompile even when hashes match")
    p.add_argument("--driver", action="store_true", help="also build the stand-alone driver program")
    p.set_defaults(func=cmd_codegen)


#: the top-level commands of this module and how each adds itself to ``acouman``
COMMANDS: dict[str, Registrar] = {"codegen": _register_codegen}
