"""Straight-line Python generated from a CasADi SX function.

Calling a CasADi function from Python costs 40-60 us in argument conversion alone, more than
the arithmetic of a whole criterion. For the numpy path acouman turns the SX algorithm of a
criterion's point function into plain Python source (one statement per SX instruction, on
floats), compiled once with :func:`compile`. The same instruction list is what CasADi's C code
generator walks, so the two backends compute the same operations in the same order.
"""

from __future__ import annotations

from typing import Callable

import casadi as ca

from ..errors import CriterionDefinitionError

__all__ = ["python_function"]

_BIN = {
    ca.OP_ADD: "{0} + {1}",
    ca.OP_SUB: "{0} - {1}",
    ca.OP_MUL: "{0} * {1}",
    ca.OP_DIV: "{0} / {1}",
    ca.OP_POW: "_pow({0}, {1})",
    ca.OP_CONSTPOW: "_pow({0}, {1})",
    ca.OP_FMIN: "({0} if {0} <= {1} else {1})",
    ca.OP_FMAX: "({0} if {0} >= {1} else {1})",
    ca.OP_ATAN2: "_m.atan2({0}, {1})",
    ca.OP_LT: "float({0} < {1})",
    ca.OP_LE: "float({0} <= {1})",
    ca.OP_EQ: "float({0} == {1})",
    ca.OP_NE: "float({0} != {1})",
    ca.OP_AND: "float(bool({0}) and bool({1}))",
    ca.OP_OR: "float(bool({0}) or bool({1}))",
    ca.OP_IF_ELSE_ZERO: "({1} if {0} else 0.0)",
    ca.OP_COPYSIGN: "_m.copysign({0}, {1})",
    ca.OP_FMOD: "_m.fmod({0}, {1})",
    ca.OP_HYPOT: "_m.hypot({0}, {1})",
}
_UN = {
    ca.OP_ASSIGN: "{0}",
    ca.OP_NEG: "-{0}",
    ca.OP_SQ: "{0} * {0}",
    ca.OP_TWICE: "2.0 * {0}",
    ca.OP_INV: "1.0 / {0}",
    ca.OP_SQRT: "_m.sqrt({0})",
    ca.OP_EXP: "_m.exp({0})",
    ca.OP_LOG: "_m.log({0})",
    ca.OP_SIN: "_m.sin({0})",
    ca.OP_COS: "_m.cos({0})",
    ca.OP_TAN: "_m.tan({0})",
    ca.OP_ASIN: "_m.asin({0})",
    ca.OP_ACOS: "_m.acos({0})",
    ca.OP_ATAN: "_m.atan({0})",
    ca.OP_SINH: "_m.sinh({0})",
    ca.OP_COSH: "_m.cosh({0})",
    ca.OP_TANH: "_m.tanh({0})",
    ca.OP_ASINH: "_m.asinh({0})",
    ca.OP_ACOSH: "_m.acosh({0})",
    ca.OP_ATANH: "_m.atanh({0})",
    ca.OP_FABS: "abs({0})",
    ca.OP_FLOOR: "float(_m.floor({0}))",
    ca.OP_CEIL: "float(_m.ceil({0}))",
    ca.OP_SIGN: "_sign({0})",
    ca.OP_NOT: "float(not {0})",
    ca.OP_ERF: "_m.erf({0})",
    ca.OP_LOG1P: "_m.log1p({0})",
    ca.OP_EXPM1: "_m.expm1({0})",
}


def _pow(a: float, b: float) -> float:
    return a**b


def _sign(a: float) -> float:
    return 1.0 if a > 0 else (-1.0 if a < 0 else 0.0)


def python_source(fn: ca.Function, name: str = "f") -> str:
    """Python source of ``fn``: ``def name(in0, in1, ...)`` returning a tuple of output lists.

    Inputs are sequences of the nonzeros of each input (column-major); outputs are lists of
    the nonzeros of each output.
    """
    if not fn.is_a("SXFunction"):
        raise CriterionDefinitionError(f"{fn.name()} is not an SX function")
    n_in, n_out = fn.n_in(), fn.n_out()
    lines = [f"def {name}({', '.join(f'a{i}' for i in range(n_in))}):"]
    for o in range(n_out):
        lines.append(f"    o{o} = [0.0] * {fn.nnz_out(o)}")
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins = fn.instruction_input(k)
        out = fn.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"    w{out[0]} = a{ins[0]}[{ins[1]}]")
        elif op == ca.OP_OUTPUT:
            lines.append(f"    o{out[0]}[{out[1]}] = w{ins[0]}")
        elif op == ca.OP_CONST:
            lines.append(f"    w{out[0]} = {float(fn.instruction_constant(k))!r}")
        elif op in _BIN:
            expr = _BIN[op].format(f"w{ins[0]}", f"w{ins[1]}")
            lines.append(f"    w{out[0]} = {expr}")
        elif op in _UN:
            lines.append(f"    w{out[0]} = {_UN[op].format(f'w{ins[0]}')}")
        else:
            raise CriterionDefinitionError(
                f"{fn.name()}: SX operation {op} has no Python translation; "
                "use the casadi backend for this criterion"
            )
    lines.append(f"    return ({', '.join(f'o{o}' for o in range(n_out))},)")
    return "\n".join(lines) + "\n"


def python_function(fn: ca.Function) -> Callable[..., tuple[list[float], ...]]:
    """Compile ``fn`` to a plain Python function of nonzero sequences (see :func:`python_source`)."""
    import math

    src = python_source(fn, "f")
    # constants print as ``nan`` and ``inf`` (a criterion may hold them): give the names a value
    namespace: dict = {"_m": math, "_pow": _pow, "_sign": _sign, "nan": math.nan, "inf": math.inf}
    exec(compile(src, f"<acouman generated {fn.name()}>", "exec"), namespace)
    return namespace["f"]
