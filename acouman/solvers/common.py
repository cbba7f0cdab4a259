"""What every field-shaping solver shares: the start, the stopping rule and the result."""

from __future__ import annotations

import numpy as np

from ..array import AMPLITUDE_CAP
from ..errors import InputError
from ..phases import degrees_to_phases, duties, quantise_phases, wrap
from ..problems.field_problem import FieldProblem
from .result import FieldSolution

__all__ = ["start_phases", "make_solution", "DEFAULT_TOLERANCE"]

#: Default stopping tolerance on max |r_i| of the dimensionless residuals.
DEFAULT_TOLERANCE = 1e-4
#: Relative excess over the amplitude cap that a solve may show before it is flagged: a
#: target of exactly 2500 Pa is met to the solver tolerance, a few 1e-5 either side.
CAP_SLACK = 1e-3


def start_phases(problem: FieldProblem, phases0: np.ndarray | None) -> np.ndarray:
    """The given warm start, checked, or the problem's cold start."""
    if phases0 is None:
        return problem.initial_phases()
    phi = np.array(phases0, dtype=float).reshape(-1)
    if phi.shape[0] != problem.n_phases:
        raise InputError(f"warm start has {phi.shape[0]} phases, the array has {problem.n_phases}")
    if not np.all(np.isfinite(phi)):
        raise InputError("warm-start phases contain NaN or infinity")
    return phi


def make_solution(
    problem: FieldProblem,
    phases: np.ndarray,
    *,
    solver: str,
    backend: str,
    status: str,
    iterations: int,
    evaluations: int,
    solve_time_s: float,
    tolerance: float,
    residual: np.ndarray | None = None,
    warnings: list[str] | None = None,
) -> FieldSolution:
    """Assemble a :class:`FieldSolution`, evaluating the achieved field exactly and quantised."""
    arr = problem.array
    phi = wrap(phases)
    r = problem.residual(phi) if residual is None else residual
    deg = quantise_phases(phi)
    rows = problem.field_rows  # (K, 3, N): P, dP/dx, dP/dy

    def achieved(ph: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = rows @ np.exp(1j * ph)  # (K, 3)
        grad = 2.0 * np.real(np.conj(f[:, :1]) * f[:, 1:])
        return np.abs(f[:, 0]), grad

    amps, grads = achieved(phi)
    amps_q, grads_q = achieved(degrees_to_phases(deg))
    warn = list(warnings or [])
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(phi))):  # NaN is never a solution
        status = "failed"
        warn.append(f"{solver}: the criterion's residuals are not finite (NaN or infinite): no solution")
    for i in np.flatnonzero(amps > AMPLITUDE_CAP * (1.0 + CAP_SLACK)):
        warn.append(
            f"achieved amplitude {amps[i]:.0f} Pa at point {i} exceeds the {AMPLITUDE_CAP:g} Pa cap"
        )
    if status != "converged":
        warn.append(f"{solver} stopped with status {status!r}: max residual {np.abs(r).max():.3g} > {tolerance:g}")
    return FieldSolution(
        criterion=problem.criterion.name,
        solver=solver,
        backend=backend,
        phases=phi,
        phases_deg=deg,
        duties=duties(arr.enabled),
        points=problem.points.copy(),
        targets=problem.target_dict(),
        amplitudes=amps,
        gradients=grads,
        amplitudes_quantised=amps_q,
        gradients_quantised=grads_q,
        cost=0.5 * float(r @ r),
        max_residual=float(np.abs(r).max()) if r.size else 0.0,
        iterations=int(iterations),
        evaluations=int(evaluations),
        status=status,
        solve_time_s=float(solve_time_s),
        setup_time_s=float(getattr(problem, "setup_time_s", 0.0)),
        tolerance=float(tolerance),
        warnings=warn,
    )
