"""One call from targets to phases: build the problem, solve it, return the result."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .array import TransducerArray
from .field import DirectivityModel
from .problems import FieldProblem
from .solvers import FieldSolution, solve

__all__ = ["shape_field", "FieldShaper"]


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


class FieldShaper:
    """Per-period field shaping for a controller: one warm-started solve of all objects' targets.

    Keeps the last good phases: a solve that fails (bad input, non-convergence) leaves them in
    place for the period, and the outcome says so.

    Parameters
    ----------
    array : TransducerArray
    criteria : mapping of mode to criterion name
        Default ``{"amplitude": "local_max", "gradient": "gradient"}``.
    backend : str
        LM backend (``auto`` uses the compiled build when it is current).
    tolerance : float
        LM stopping tolerance.
    max_iterations : int
        LM iteration budget per period.
    start : {"blur", "detune"}
        Cold start of the first solve (see :class:`acouman.problems.FieldProblem`).
    """

    def __init__(self, array: TransducerArray, criteria: Mapping[str, str] | None = None,
                 backend: str = "auto", tolerance: float = 1e-4, max_iterations: int = 30,
                 accept_residual: float = 1e-2, start: str = "blur") -> None:
        from .problems import get_criterion

        self.array = array
        self.criteria = dict(criteria or {"amplitude": "local_max", "gradient": "gradient"})
        for name in self.criteria.values():
            get_criterion(name)
        self.backend = backend
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.accept_residual = accept_residual
        self.start = start
        self.phases = np.zeros(array.n)
        self.has_solution = False

    def solve(self, mode: str, points: np.ndarray, targets: np.ndarray) -> dict[str, Any]:
        """Solve for this period; returns ``phases`` (rad) and ``ok``, ``status``, ``iterations``,
        ``backend``, ``message``. With no points the last phases are kept (``ok`` True)."""
        from .errors import AcoumanError

        if len(points) == 0:
            return {"phases": self.phases.copy(), "ok": True, "status": "idle", "iterations": 0,
                    "backend": "none", "message": "", "solution": None}
        try:
            problem = FieldProblem(self.criteria[mode], self.array, points, targets, start=self.start)
            sol = solve(problem, "lm", self.phases if self.has_solution else None,
                        tolerance=self.tolerance, max_iterations=self.max_iterations, backend=self.backend)
        except AcoumanError as exc:
            return {"phases": self.phases.copy(), "ok": False, "status": "failed", "iterations": 0,
                    "backend": "none", "message": str(exc), "solution": None}
        ok = bool(np.all(np.isfinite(sol.phases))) and (sol.success or sol.max_residual <= self.accept_residual)
        if ok:
            self.phases = sol.phases.copy()
            self.has_solution = True
        msg = "" if ok else f"solve {sol.status}, max residual {sol.max_residual:.2g}: kept the last phases"
        return {"phases": self.phases.copy(), "ok": ok, "status": sol.status, "iterations": sol.iterations,
                "backend": sol.backend, "message": msg, "solution": sol}
