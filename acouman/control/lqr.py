"""LQR state feedback for the two-state axis models (thesis 4.2.2, 4.3.2, 5.2.1)."""

from __future__ import annotations

import control
import numpy as np

from ..errors import ConfigError
from ..models import AxisModel

__all__ = ["THESIS_Q", "dlqr_gain", "r_for_no_saturation", "step_peak_input"]

#: Q = diag(1, 10) in the thesis's units (mm/s, mm) (4.18), converted to SI states (m/s, m).
THESIS_Q = np.diag([1.0, 10.0]) * 1e6


def dlqr_gain(model: AxisModel, Q: np.ndarray = THESIS_Q, R: float = 1.0) -> np.ndarray:
    """Discrete LQR gain K (1 x 2) for ``u = -K (x - x_ref)`` (python-control ``dlqr``)."""
    if not (np.isfinite(R) and R > 0):
        raise ConfigError(f"LQR weight R must be positive, got {R}")
    Ad, Bd = model.discrete
    K, _, _ = control.dlqr(Ad, Bd, Q, R)
    return np.asarray(K).reshape(1, 2)


def step_peak_input(model: AxisModel, K: np.ndarray, error: float, steps: int = 200) -> float:
    """Largest |u| of the unsaturated closed loop started at a position error ``error`` (m)."""
    Ad, Bd = model.discrete
    x = np.array([0.0, float(error)])
    peak = 0.0
    for _ in range(steps):
        u = float(-(K @ x)[0])
        peak = max(peak, abs(u))
        x = Ad @ x + Bd[:, 0] * u
    return peak


def r_for_no_saturation(model: AxisModel, u_max: float, error: float = 0.010, Q: np.ndarray = THESIS_Q,
                        bounds: tuple[float, float] = (1e-30, 1e30)) -> float:
    """The smallest R whose LQR does not saturate for position errors up to ``error`` (4.3.2).

    The rule of the thesis: with Q fixed, R is set so that the control action stays within
    ``u_max`` when the position error is below 10 mm (5 degrees for rotation). Found by
    bisection in log R on the peak input of the closed-loop response to a step of ``error``.
    """
    lo, hi = np.log10(bounds[0]), np.log10(bounds[1])
    if step_peak_input(model, dlqr_gain(model, Q, 10**hi), error) > u_max:
        raise ConfigError("no R in the search range keeps the input within u_max")
    if step_peak_input(model, dlqr_gain(model, Q, 10**lo), error) <= u_max:
        return float(10**lo)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if step_peak_input(model, dlqr_gain(model, Q, 10**mid), error) > u_max:
            lo = mid
        else:
            hi = mid
    return float(10**hi)
