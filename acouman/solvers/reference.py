"""Reference solvers used to cross-validate the hand-written ones.

* :func:`solve_least_squares`: scipy's trust-region reflective least squares on the same
  residuals (final solutions are compared by residual norm and achieved field, not by
  phases: with at most 16 residuals and 256 phases the problem is underdetermined).
* :func:`damped_step`: the damped least-squares subproblem of one LM step (3.10),
  ``min ||J d + r||^2 + mu ||d||^2``, solved densely, by CVXPY or by OSQP.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from scipy.optimize import least_squares

from ..errors import SolverError
from ..problems.field_problem import FieldProblem
from .common import DEFAULT_TOLERANCE, make_solution, start_phases
from .result import FieldSolution

__all__ = ["solve_least_squares", "damped_step"]


def solve_least_squares(
    problem: FieldProblem,
    phases0: np.ndarray | None = None,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    max_evaluations: int = 2000,
) -> FieldSolution:
    """scipy.optimize.least_squares (``trf``) on the problem's residuals and Jacobian."""
    phi0 = start_phases(problem, phases0)  # the cold start belongs to the problem: not timed
    t0 = time.perf_counter()
    res = least_squares(
        problem.residual,
        phi0,
        jac=lambda x: problem.residual_and_jacobian(x)[1],
        method="trf",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=max_evaluations,
    )
    elapsed = time.perf_counter() - t0
    r = res.fun
    if np.abs(r).max() <= tolerance:
        status = "converged"
    elif res.status == 0:
        status = "max_iterations"
    elif res.status == 1:
        status = "stationary"
    else:
        status = "small_step"
    return make_solution(
        problem,
        res.x,
        solver="least_squares",
        backend="scipy",
        status=status,
        iterations=int(res.nfev),
        evaluations=int(res.nfev),
        solve_time_s=elapsed,
        tolerance=tolerance,
        residual=r,
    )


def damped_step(
    J: np.ndarray, r: np.ndarray, mu: float, method: Literal["dense", "cvxpy", "osqp"] = "dense"
) -> np.ndarray:
    """The minimiser of ``||J d + r||^2 + mu ||d||^2`` (the LM subproblem 3.10).

    ``dense`` solves the stacked N-column least-squares system ``[J; sqrt(mu) I] d = [-r; 0]``
    (equivalent to ``(J'J + mu I) d = -J' r`` but without squaring the condition number);
    ``cvxpy`` and ``osqp`` solve it as a QP.
    """
    n, N = J.shape
    if method == "dense":
        # the stacked least-squares form [J; sqrt(mu) I] d = [-r; 0], solved by dense SVD
        A = np.vstack([J, np.sqrt(mu) * np.eye(N)])
        b = np.concatenate([-r, np.zeros(N)])
        return np.linalg.lstsq(A, b, rcond=None)[0]
    if method == "cvxpy":
        import cvxpy as cp

        d = cp.Variable(N)
        prob = cp.Problem(cp.Minimize(cp.sum_squares(J @ d + r) + mu * cp.sum_squares(d)))
        prob.solve(solver=cp.CLARABEL)
        if prob.status not in ("optimal",):
            raise SolverError(f"CVXPY did not solve the LM subproblem: {prob.status}")
        return np.asarray(d.value, dtype=float)
    if method == "osqp":
        import osqp
        from scipy import sparse

        # Variables [d; e] with e = J d + r: min e'e + mu d'd, a QP with equality constraints.
        P = sparse.block_diag([2.0 * mu * sparse.eye(N), 2.0 * sparse.eye(n)], format="csc")
        q = np.zeros(N + n)
        A = sparse.hstack([sparse.csc_matrix(J), -sparse.eye(n)], format="csc")
        solver = osqp.OSQP()
        solver.setup(P, q, A, -r, -r, eps_abs=1e-12, eps_rel=1e-12, polishing=True,
                     max_iter=200000, verbose=False)
        try:
            out = solver.solve(raise_error=True)
        except Exception as exc:  # OSQP raises its own error type on failure
            raise SolverError(f"OSQP did not solve the LM subproblem: {exc}") from exc
        return np.asarray(out.x[:N], dtype=float)
    raise SolverError(f"unknown method {method!r} for the damped step")
