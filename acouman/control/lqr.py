"""LQR state feedback for the two-state axis models (thesis 4.2.2, 4.3.2, 5.2.1)."""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from ..models import AxisModel

__all__ = ["THESIS_Q", "dlqr_gain", "r_for_no_saturation", "step_peak_input"]

#: Q = diag(1, 10) in the thesis's units (mm/s, mm) (4.18), converted to SI states (m/s, m).
THESIS_Q = np.diag([1.0, 10.0]) * 1e6


def dlqr_gain(model: AxisModel, Q: np.ndarray = THESIS_Q, R: float = 1.0) -> np.ndarray:
    """Discrete LQR gain K (1 x 2) for ``u = -K (x - x_ref)``: ``(B'XB + R)^-1 B'XA`` with X
    the discrete Riccati solution (SciPy's ``solve_discrete_are``), python-control's ``dlqr``
    to about 1e-12 (tested) without its import's cost."""
    from scipy.linalg import solve, solve_discrete_are

    if not (np.isfinite(R) and R > 0):
        raise ConfigError(f"LQR weight R must be positive, got {R}")
    Ad, Bd = model.discrete
    Rm = np.array([[float(R)]])
    try:
        with np.errstate(all="ignore"):  # a failure comes out as the one line below, not as warnings
            X = solve_discrete_are(Ad, Bd, np.asarray(Q, float), Rm)
            K = solve(Bd.T @ X @ Bd + Rm, Bd.T @ X @ Ad)
    except (np.linalg.LinAlgError, ValueError) as exc:  # e.g. a gain too small to steer in floating point
        raise ConfigError(f"{model.name}: no LQR gain for d = {model.d:g}, g = {model.g:g} ({exc})") from None
    if not np.isfinite(K).all():
        raise ConfigError(f"{model.name}: no finite LQR gain for d = {model.d:g}, g = {model.g:g}")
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


#: r_for_no_saturation's results by its inputs: every controller of a process built on the
#: same model asks the same question, and each answer costs about 80 Riccati solutions
_R_RULE: dict[tuple, float] = {}


def r_for_no_saturation(model: AxisModel, u_max: float, error: float = 0.010, Q: np.ndarray = THESIS_Q,
                        bounds: tuple[float, float] = (1e-30, 1e30)) -> float:
    """The smallest R whose LQR does not saturate for position errors up to ``error`` (4.3.2).

    The rule of the thesis: with Q fixed, R is set so that the control action stays within
    ``u_max`` when the position error is below 10 mm (5 degrees for rotation). Found by
    bisection in log R on the peak input of the closed-loop response to a step of ``error``,
    until the midpoint is one of the ends (further steps would change nothing); the answer is
    kept for the same inputs, and the Riccati solutions of the bisection run on one BLAS
    thread (a second one only adds synchronisation to 2 x 2 matrices).
    """
    from threadpoolctl import threadpool_limits

    Qa = np.asarray(Q, dtype=float)
    key = (model.d, model.g, model.Ts, float(u_max), float(error), Qa.shape, Qa.tobytes(),
           float(bounds[0]), float(bounds[1]))
    if key in _R_RULE:
        return _R_RULE[key]
    lo, hi = np.log10(bounds[0]), np.log10(bounds[1])
    with threadpool_limits(limits=1, user_api="blas"):
        if step_peak_input(model, dlqr_gain(model, Qa, 10**hi), error) > u_max:
            raise ConfigError("no R in the search range keeps the input within u_max")
        if step_peak_input(model, dlqr_gain(model, Qa, 10**lo), error) <= u_max:
            R = float(10**lo)
        else:
            for _ in range(80):
                mid = 0.5 * (lo + hi)
                if mid in (lo, hi):  # converged to adjacent floats: the ends stay as they are
                    break
                if step_peak_input(model, dlqr_gain(model, Qa, 10**mid), error) > u_max:
                    lo = mid
                else:
                    hi = mid
            R = float(10**hi)
    _R_RULE[key] = R
    return R
