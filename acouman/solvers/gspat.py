"""GS-PAT (Plasencia et al., SIGGRAPH 2020), a peer baseline for multi-point focusing.

Gerchberg-Saxton iterations in the K x K point space: with forward propagators F (K x N) and
the normalised back-propagator B = F^H diag(1/||F_k||^2), the point-space operator R = F B is
iterated as ``p <- A * (R p) / |R p|``, and the phases are ``angle(B p)``. The transducers run
at full power (phase only), so GS-PAT shapes the *relative* amplitudes of the points; it
cannot lower the absolute amplitude to a target, which is what the benchmark's amplitude
error shows.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import InputError
from ..problems.field_problem import FieldProblem
from .common import DEFAULT_TOLERANCE, make_solution
from .result import FieldSolution

__all__ = ["solve_gspat"]


def solve_gspat(
    problem: FieldProblem,
    phases0: np.ndarray | None = None,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    iterations: int = 20,
) -> FieldSolution:
    """Phases by GS-PAT for the amplitude targets of ``problem`` (``phases0`` is ignored)."""
    kinds = [t.kind for t in problem.criterion.targets]
    if "amplitude" not in kinds:
        raise InputError(f"GS-PAT needs amplitude targets; criterion {problem.criterion.name!r} has none")
    t0 = time.perf_counter()
    A = problem.targets[:, kinds.index("amplitude")]
    F = problem.rows[:, problem.criterion.features.index("p")]  # (K, N)
    B = np.conj(F).T / np.maximum(np.einsum("kn,kn->k", F, np.conj(F)).real, 1e-300)  # (N, K)
    R = F @ B
    p = A.astype(complex)
    for _ in range(iterations):
        q = R @ p
        p = A * q / np.maximum(np.abs(q), 1e-300)
    phi = np.angle(B @ p)
    elapsed = time.perf_counter() - t0
    r = problem.residual(phi)
    status = "converged" if np.abs(r).max() <= tolerance else "max_iterations"
    return make_solution(problem, phi, solver="gspat", backend="numpy", status=status,
                         iterations=iterations, evaluations=0, solve_time_s=elapsed,
                         tolerance=tolerance, residual=r)
