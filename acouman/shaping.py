"""One call from targets to phases: build the problem, solve it, return the result."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .array import TransducerArray
from .field import DirectivityModel
from .problems import FieldProblem
from .solvers import FieldSolution, solve

__all__ = ["shape_field"]


def shape_field(
    points: Any,
    targets: Any,
    criterion: str = "local_max",
    *,
    array: TransducerArray | None = None,
    solver: str = "lm",
    phases0: np.ndarray | None = None,
    options: Mapping[str, float] | None = None,
    model: DirectivityModel = "exact",
    **solver_options: Any,
) -> FieldSolution:
    """Find phases that make the field ``criterion`` asks for at ``points``.

    Parameters
    ----------
    points : array_like (K, 3)
        Control points, m.
    targets : array_like (K, n_targets) or mapping
        Per-point targets in SI units (amplitudes in Pa, gradients of |P|^2 in Pa^2/m).
    criterion : str
        A registered criterion: ``amplitude``, ``local_max`` (default), ``gradient``,
        ``true_max`` or one of your own.
    array : TransducerArray, optional
        Default: the 16 x 16 AcouMan array.
    solver : str
        ``lm`` (default), ``bfgs`` or ``least_squares``.
    phases0 : ndarray (N,), optional
        Warm start, rad.
    options : mapping, optional
        Criterion options (for example ``{"wp": 2.0}``).
    model : {"exact", "table"}
        Directivity model.

    Returns
    -------
    FieldSolution

    Examples
    --------
    >>> sol = shape_field([[0.0, 0.0, 0.075]], [2000.0])
    >>> round(float(sol.amplitudes[0]))
    2000
    """
    array = array or TransducerArray.acouman16()
    problem = FieldProblem(criterion, array, points, targets, options=options, model=model)
    return solve(problem, solver, phases0, **solver_options)
