"""Field-shaping solvers: one pure function each, one signature, one result type.

``solve(problem, solver="lm", phases0=None, **options) -> FieldSolution``.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ..errors import InputError
from ..problems.field_problem import FieldProblem
from .bfgs import solve_bfgs
from .common import DEFAULT_TOLERANCE
from .gspat import solve_gspat
from .lm import lm_step, solve_lm
from .reference import damped_step, solve_least_squares
from .result import STATUSES, FieldSolution

__all__ = [
    "SOLVERS",
    "DEFAULT_TOLERANCE",
    "FieldSolution",
    "STATUSES",
    "damped_step",
    "lm_step",
    "solve",
    "solve_bfgs",
    "solve_gspat",
    "solve_least_squares",
    "solve_lm",
]

#: Solver name -> function, the one place solvers are registered.
SOLVERS: dict[str, Callable[..., FieldSolution]] = {
    "lm": solve_lm,
    "bfgs": solve_bfgs,
    "least_squares": solve_least_squares,
    "gspat": solve_gspat,
}


def solve(
    problem: FieldProblem, solver: str = "lm", phases0: np.ndarray | None = None, **options: Any
) -> FieldSolution:
    """Solve ``problem`` with the solver called ``solver`` (see :data:`SOLVERS`)."""
    try:
        fn = SOLVERS[solver]
    except KeyError:
        raise InputError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}") from None
    return fn(problem, phases0, **options)
