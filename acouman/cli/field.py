"""``acouman field solve``, ``acouman field plot`` and ``acouman criteria``: field shaping."""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..runtime.log import json_text
from .common import _add_problem_args, _load_user_criteria, _Parser, _problem, check_number, output_file

if TYPE_CHECKING:
    from ..problems import FieldProblem
    from ..solvers import FieldSolution
    from .common import Registrar, Subparsers


def _solve(args: argparse.Namespace) -> tuple[FieldProblem, FieldSolution]:
    from ..solvers import solve

    check_number("--tolerance", args.tolerance, gt=0)
    problem = _problem(args)
    extra = {"backend": args.backend} if args.solver == "lm" else {}
    if args.solver != "lm" and args.backend not in ("auto", "numpy"):
        raise InputError(f"--backend {args.backend} applies to the lm solver only")
    sol = solve(problem, args.solver, tolerance=args.tolerance, **extra)
    if not np.isfinite(sol.max_residual):  # a criterion that gives NaN is bad input, not a result
        origin = f" (from {', '.join(args.criteria)})" if args.criteria else ""
        raise InputError(f"criterion {sol.criterion!r}{origin} gives NaN or infinite residuals at these points: "
                         "no solution")
    return problem, sol


def _summary(problem: FieldProblem, sol: FieldSolution, maxima: np.ndarray | None = None) -> str:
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
    from ..field import local_maximum

    problem, sol = _solve(args)
    maxima = np.array([local_maximum(problem.array, sol.phases, p) for p in sol.points])
    if args.json:
        d = sol.to_dict(problem.array.positions, problem.array.constants.as_dict())
        d["local_maxima"] = [None if not np.all(np.isfinite(m)) else m.tolist() for m in maxima]
        print(json_text(d))
    else:
        print(_summary(problem, sol, maxima))
    return 0


def cmd_field_plot(args: argparse.Namespace) -> int:
    if args.extent is not None and not (math.isfinite(args.extent) and args.extent > 0):
        raise InputError(f"--extent must be a positive number of metres, got {args.extent:g}")
    from ..figures.field import plot_field

    out = output_file(args.out, "--out", ".png")
    problem, sol = _solve(args)
    info = plot_field(problem.array, sol.phases, sol.points, out, extent=args.extent,
                      title=f"{sol.criterion}: |P| at z = {sol.points[0, 2] * 1e3:g} mm")
    print(_summary(problem, sol, info["maxima"]))
    print(f"wrote {out}")
    return 0


def cmd_criteria(args: argparse.Namespace) -> int:
    from ..problems import criteria

    _load_user_criteria(args.criteria)
    items = [c.describe() for c in criteria().values()]
    if args.json:
        print(json_text(items))
        return 0
    for d in items:
        tg = ", ".join(f"{t['name']} [{t['unit']}]" for t in d["targets"]) or "none"
        op = ", ".join(f"{o['name']}={o['default']:g}" for o in d["options"]) or "none"
        print(f"{d['name']:12s} {d['doc']}")
        print(f"{'':12s} features {', '.join(d['features'])}; targets {tg}; options {op}; "
              f"{d['residuals_per_point']} residual(s) per point")
    return 0


def _register_field(sub: Subparsers) -> None:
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


def _register_criteria(sub: Subparsers) -> None:
    p = sub.add_parser("criteria", help="list the registered field-shaping criteria")
    p.add_argument("--criteria", action="append", metavar="FILE.py", help="Python file declaring criteria")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_criteria)


#: the top-level commands of this module and how each adds itself to ``acouman``
COMMANDS: dict[str, Registrar] = {"field": _register_field, "criteria": _register_criteria}
