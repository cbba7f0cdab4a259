"""Levenberg-Marquardt with the kernel trick (thesis 3.3, equations 3.10-3.18).

The damped step ``(J'J + mu I_N) dp = -J' r`` over N = 256 phases is solved in the n-dimensional
residual space: ``dp = -J' (J J' + mu I_n)^-1 r`` (3.13), with ``J J' + mu I_n = R1' R1`` from
the QR factorisation of the stacked matrix ``[J'; sqrt(mu) I_n]`` (3.14-3.17), so one step
costs O(N n^2) instead of O(N^3). The damping follows Nielsen's gain-ratio rule.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import lapack

from ..errors import InputError, SolverError
from ..problems.field_problem import FieldProblem
from .common import DEFAULT_TOLERANCE, make_solution, start_phases
from .result import FieldSolution

__all__ = ["solve_lm", "lm_step"]


def lm_step(J: np.ndarray, r: np.ndarray, mu: float) -> np.ndarray:
    """One damped least-squares step by the kernel trick (3.18).

    Parameters
    ----------
    J : ndarray (n, N)
        Jacobian of the residuals.
    r : ndarray (n,)
        Residuals ``f(p) - y``.
    mu : float
        Damping, > 0.

    Returns
    -------
    ndarray (N,)
        ``-J' R1^-1 R1'^-1 r``, the minimiser of ``||J d + r||^2 + mu ||d||^2``.
    """
    n, N = J.shape
    stacked = np.empty((N + n, n), order="F")  # (3.14)
    stacked[:N] = J.T
    stacked[N:] = np.sqrt(mu) * np.eye(n)
    qr, _tau, _work, info = lapack.dgeqrf(stacked, overwrite_a=1)
    if info != 0:
        raise SolverError(f"QR factorisation failed (LAPACK info {info})")
    R1 = np.triu(qr[:n])  # J J' + mu I = R1' R1 (3.17)
    w, info1 = lapack.dtrtrs(R1, r, trans=1)
    y, info2 = lapack.dtrtrs(R1, w)
    if info1 != 0 or info2 != 0:
        raise SolverError("singular triangular factor in the LM step")
    return -(J.T @ y)  # (3.18)


def solve_lm(
    problem: FieldProblem,
    phases0: np.ndarray | None = None,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    max_iterations: int = 100,
    mu0: float | None = None,
    gtol: float = 1e-12,
    xtol: float = 1e-10,
    backend: str = "auto",
) -> FieldSolution:
    """Solve a field-shaping problem by Levenberg-Marquardt with the kernel trick.

    Parameters
    ----------
    problem : FieldProblem
        The instance to solve.
    phases0 : ndarray (N,), optional
        Warm start in radians (for example the previous period's phases).
    tolerance : float
        Converged when every dimensionless residual satisfies ``|r_i| <= tolerance``.
    max_iterations : int
        Budget of LM iterations (accepted or rejected steps).
    mu0 : float, optional
        Initial damping; default ``1e-3 * max(diag(J J'))``.
    gtol : float
        Stop as ``stationary`` when ``max |J' r| <= gtol`` before the residuals are small.
    xtol : float
        Stop as ``small_step`` when the step norm falls below ``xtol``.
    backend : {"auto", "numpy", "c", "c-float"}
        ``auto`` runs the compiled solver of ``acouman codegen`` when its build is present and
        current, else the numpy path, and says so in the result's warnings; ``c`` and
        ``c-float`` insist on the compiled double or float build and raise
        :class:`acouman.codegen.CodegenError` if it is missing or stale.

    Returns
    -------
    FieldSolution
        ``backend`` tells which implementation ran.
    """
    if max_iterations < 1:
        raise InputError("max_iterations must be at least 1")
    if backend not in ("auto", "numpy", "c", "c-float"):
        raise InputError(f"unknown LM backend {backend!r}; use auto, numpy, c or c-float")
    note = None
    phases0 = start_phases(problem, phases0)  # the cold start belongs to the problem: not timed
    t_dispatch = time.perf_counter()  # the compiled path's time includes finding the build
    if backend != "numpy":
        from ..codegen import CodegenError, load

        try:
            compiled = load(precision="float" if backend == "c-float" else "double").get(
                problem.criterion.name)
        except CodegenError as exc:
            if backend != "auto":
                raise
            note = f"compiled LM not used ({exc}); solved on the numpy path"
        else:
            return _solve_compiled(problem, compiled, phases0, tolerance, max_iterations, mu0, gtol, xtol,
                                   "c-float" if backend == "c-float" else "c", t_dispatch)
    sol = _solve_numpy(problem, phases0, tolerance, max_iterations, mu0, gtol, xtol)
    if note:
        sol.warnings.append(note)
    return sol


def _solve_compiled(problem, compiled, phases0, tolerance, max_iterations, mu0, gtol, xtol, name, t0):
    from ..codegen import LM_STATUS

    phi0 = start_phases(problem, phases0)
    rre, rim, tg, op = problem.packed(compiled.dtype)
    phi = np.empty(problem.n_phases, compiled.dtype)
    r = np.empty(problem.n_residuals, compiled.dtype)
    code, it, evals = compiled.lm(
        rre, rim, tg, op, problem.array.constants.wavenumber, np.ascontiguousarray(phi0, compiled.dtype),
        max_iterations=max_iterations, tolerance=tolerance, mu0=mu0 or 0.0, gtol=gtol, xtol=xtol,
        out_phi=phi, out_r=r,
    )
    elapsed = time.perf_counter() - t0
    problem.n_evaluations += evals
    status = LM_STATUS.get(code, "failed")
    return make_solution(problem, phi.astype(float), solver="lm", backend=name, status=status,
                         iterations=it, evaluations=evals, solve_time_s=elapsed, tolerance=tolerance,
                         residual=r.astype(float))


def _solve_numpy(problem, phases0, tolerance, max_iterations, mu0, gtol, xtol):
    t0 = time.perf_counter()
    phi = start_phases(problem, phases0)
    r, J = problem.residual_and_jacobian(phi)
    evals = 1
    JJt_diag = np.einsum("ij,ij->i", J, J)
    mu = float(mu0) if mu0 is not None else 1e-3 * float(max(JJt_diag.max(), 1e-12))
    nu = 2.0
    cost = 0.5 * float(r @ r)
    status = "max_iterations"
    it = 0
    while it < max_iterations:
        if np.abs(r).max() <= tolerance:
            status = "converged"
            break
        g = J.T @ r
        if np.abs(g).max() <= gtol:
            status = "stationary"
            break
        it += 1
        step = lm_step(J, r, mu)
        if np.linalg.norm(step) <= xtol:
            status = "small_step"
            break
        phi_new = phi + step
        r_new, J_new = problem.residual_and_jacobian(phi_new)
        evals += 1
        cost_new = 0.5 * float(r_new @ r_new)
        predicted = 0.5 * float(step @ (mu * step - g))
        rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
        if rho > 0.0:
            phi, r, J, cost = phi_new, r_new, J_new, cost_new
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
        else:
            mu *= nu
            nu *= 2.0
    else:
        if np.abs(r).max() <= tolerance:
            status = "converged"
    elapsed = time.perf_counter() - t0
    return make_solution(
        problem,
        phi,
        solver="lm",
        backend="numpy",
        status=status,
        iterations=it,
        evaluations=evals,
        solve_time_s=elapsed,
        tolerance=tolerance,
        residual=r,
    )
