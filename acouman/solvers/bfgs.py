"""The BFGS baseline (the thesis's comparison in 3.5): scipy's BFGS on the same cost."""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from ..problems.field_problem import FieldProblem
from .common import DEFAULT_TOLERANCE, make_solution, start_phases
from .result import FieldSolution

__all__ = ["solve_bfgs"]


def solve_bfgs(
    problem: FieldProblem,
    phases0: np.ndarray | None = None,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    max_iterations: int = 2000,
) -> FieldSolution:
    """Minimise ``0.5 ||r(phi)||^2`` with scipy's BFGS and the analytic gradient ``J' r``.

    It stops under the same rule as :func:`acouman.solvers.solve_lm` (every
    ``|r_i| <= tolerance``), so that the two are compared at the same accuracy.
    """
    phi0 = start_phases(problem, phases0)  # the cold start belongs to the problem: not timed
    t0 = time.perf_counter()
    last: dict[str, np.ndarray] = {}
    evals = [0]

    def fun(phi: np.ndarray) -> tuple[float, np.ndarray]:
        r, J = problem.residual_and_jacobian(phi)
        evals[0] += 1
        last["x"], last["r"] = phi.copy(), r
        return 0.5 * float(r @ r), J.T @ r

    done = [False]

    def callback(intermediate_result) -> None:
        x = intermediate_result.x
        r = last["r"] if np.array_equal(x, last.get("x")) else problem.residual(x)
        if np.abs(r).max() <= tolerance:
            done[0] = True
            raise StopIteration

    r0 = problem.residual(phi0)
    if np.abs(r0).max() <= tolerance:
        res_x, nit, status = phi0, 0, "converged"
    else:
        res = minimize(
            fun, phi0, jac=True, method="BFGS", callback=callback,
            options={"maxiter": max_iterations, "gtol": 1e-12},
        )
        res_x, nit = res.x, int(res.nit)
        if done[0]:
            status = "converged"
        elif res.status == 1:
            status = "max_iterations"
        elif res.status == 2:
            status = "small_step"  # precision loss in the line search
        else:
            status = "stationary"
    elapsed = time.perf_counter() - t0
    return make_solution(
        problem,
        res_x,
        solver="bfgs",
        backend="scipy",
        status=status,
        iterations=nit,
        evaluations=evals[0],
        solve_time_s=elapsed,
        tolerance=tolerance,
    )
