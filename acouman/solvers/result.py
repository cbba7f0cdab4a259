"""One result type for every field-shaping solver."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FieldSolution", "STATUSES"]

#: The fixed set of statuses every solver maps its own outcomes onto.
STATUSES = (
    "converged",  # every residual within tolerance
    "stationary",  # the gradient vanished before the residuals did (a local minimum)
    "small_step",  # the steps became too small to make progress
    "max_iterations",  # the iteration budget ran out
    "failed",  # the solver reported an error
)


@dataclass
class FieldSolution:
    """The outcome of one field-shaping solve.

    Attributes
    ----------
    criterion, solver, backend : str
        What was solved, by which algorithm, on which backend (``numpy``, ``scipy``, ``c``...).
    phases : ndarray (N,)
        Phases in radians, wrapped to [0, 2*pi).
    phases_deg : ndarray of int (N,)
        The phases as the generators take them (whole degrees of delay).
    duties : ndarray of int (N,)
        180 for driven channels, 0 for disabled ones.
    points : ndarray (K, 3)
        Control points, m.
    targets : dict of str to ndarray (K,)
        The targets by name, SI units.
    amplitudes, gradients : ndarray (K,), (K, 2)
        Achieved |P| (Pa) and [d/dx, d/dy] |P|^2 (Pa^2/m) with the exact phases.
    amplitudes_quantised, gradients_quantised : ndarray
        The same with the phases rounded to whole degrees.
    cost : float
        0.5 * ||r||^2 of the dimensionless residuals.
    max_residual : float
        max |r_i|.
    iterations, evaluations : int
        Solver iterations and residual evaluations.
    status : str
        One of :data:`STATUSES`.
    solve_time_s : float
        Wall time of the solve itself, s.
    setup_time_s : float
        Time to build the problem (propagators), s.
    warnings : list of str
        Anything the user should know about this result (never silent).
    """

    criterion: str
    solver: str
    backend: str
    phases: np.ndarray
    phases_deg: np.ndarray
    duties: np.ndarray
    points: np.ndarray
    targets: dict[str, np.ndarray]
    amplitudes: np.ndarray
    gradients: np.ndarray
    amplitudes_quantised: np.ndarray
    gradients_quantised: np.ndarray
    cost: float
    max_residual: float
    iterations: int
    evaluations: int
    status: str
    solve_time_s: float
    setup_time_s: float = 0.0
    tolerance: float = 0.0
    warnings: list[str] = field(default_factory=list)

    @property
    def success(self) -> bool:
        """True when the solver converged to the requested tolerance."""
        return self.status == "converged"

    @property
    def quantisation_amplitude_change(self) -> np.ndarray:
        """Relative change of the achieved amplitudes caused by rounding to whole degrees."""
        return self.amplitudes_quantised / np.maximum(self.amplitudes, 1e-300) - 1.0

    def to_dict(self, transducers: np.ndarray | None = None, constants: dict | None = None) -> dict[str, Any]:
        """A JSON-friendly dictionary (lists of floats, SI units, phases in radians)."""
        out: dict[str, Any] = {
            "criterion": self.criterion,
            "solver": self.solver,
            "backend": self.backend,
            "status": self.status,
            "success": self.success,
            "phases": self.phases.tolist(),
            "phases_deg": self.phases_deg.tolist(),
            "duties": self.duties.tolist(),
            "points": self.points.tolist(),
            "targets": {k: v.tolist() for k, v in self.targets.items()},
            "amplitudes": self.amplitudes.tolist(),
            "gradients": self.gradients.tolist(),
            "amplitudes_quantised": self.amplitudes_quantised.tolist(),
            "gradients_quantised": self.gradients_quantised.tolist(),
            "quantisation_amplitude_change": self.quantisation_amplitude_change.tolist(),
            "cost": self.cost,
            "max_residual": self.max_residual,
            "tolerance": self.tolerance,
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "solve_time_s": self.solve_time_s,
            "setup_time_s": self.setup_time_s,
            "warnings": list(self.warnings),
        }
        if transducers is not None:
            out["transducers"] = np.asarray(transducers).tolist()
        if constants is not None:
            out["constants"] = dict(constants)
        return out
