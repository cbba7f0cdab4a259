"""Closed-loop grey-box identification of the axis models (thesis 4.3.1 and 5.3.1).

The structure is fixed by (4.17): ``A = [[-d, 0], [1, 0]]``, ``B = [g, 0]'``; only ``d`` and
``g`` are estimated, from the measured positions and the inputs the controller applied. The
fit is an output-error fit over short windows: within each window the model is simulated
from an initial state that is itself estimated (by linear least squares, so noisy
measurements never enter as initial conditions), and ``(d, g)`` minimise the squared
difference between simulated and measured positions over all windows (variable projection).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ..errors import AcoumanError
from .models import CONTROL_PERIOD, AxisModel

__all__ = ["IdentificationError", "AxisFit", "identify_axis", "sphere_data_from_log", "discrete_process_noise",
           "innovation_whiteness", "tune_kalman", "variance_at_rest"]


class IdentificationError(AcoumanError):
    """The data cannot identify the model: too short, no excitation, missing arrays."""


@dataclass
class AxisFit:
    """Estimated parameters and how well the model explains the data."""

    d: float
    g: float
    fit_percent: float
    residual_rms: float
    windows: int
    samples: int

    def model(self, Ts: float = CONTROL_PERIOD, name: str = "identified") -> AxisModel:
        return AxisModel(self.d, self.g, Ts, name)

    def as_dict(self) -> dict[str, float | int]:
        return {"d": self.d, "g": self.g, "fit_percent": self.fit_percent, "residual_rms_m": self.residual_rms,
                "windows": self.windows, "samples": self.samples}


def _windows(y: np.ndarray, u: np.ndarray, length: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Split (T, S) series into windows of ``length`` with at least half the samples seen."""
    T, S = y.shape
    out = []
    for s in range(S):
        for k in range(0, T - length + 1, length):
            yw, uw = y[k:k + length, s], u[k:k + length, s]
            if np.isfinite(yw).sum() >= length // 2 and np.all(np.isfinite(uw)):
                out.append((yw, uw))
    return out


def identify_axis(y: np.ndarray, u: np.ndarray, Ts: float = CONTROL_PERIOD, d0: float = 2.0, g0: float = 1.0,
                  window: int = 25) -> AxisFit:
    """Estimate ``d`` and ``g`` from positions ``y`` (T, S) and inputs ``u`` (T, S).

    ``y[k]`` is the position at period k (NaN where not measured) and ``u[k]`` the input applied
    during period k; S independent series (objects times axes) share the parameters.

    Raises
    ------
    IdentificationError
        When there are fewer than 4 usable windows or the input does not vary.
    """
    y = np.asarray(y, float)
    u = np.asarray(u, float)
    if y.ndim == 1:
        y, u = y[:, None], u[:, None]
    if y.shape != u.shape:
        raise IdentificationError(f"positions {y.shape} and inputs {u.shape} differ in shape")
    wins = _windows(y, u, window)
    if len(wins) < 4:
        raise IdentificationError(f"too little data: {len(wins)} usable window(s) of {window} periods, need 4")
    U = np.array([w[1] for w in wins])
    if np.nanstd(U) <= 1e-12 * max(1.0, np.nanmax(np.abs(U))):
        raise IdentificationError("the input does not vary: no excitation to identify the model from")
    Y = np.array([w[0] for w in wins])  # (W, H)
    H = window
    u_scale = float(np.nanstd(U))

    def matrices(d: float, g: float):
        m = AxisModel(d, g, Ts)
        Ad, Bd = m.discrete
        C = np.array([0.0, 1.0])
        obs = np.empty((H, 2))
        P = np.eye(2)
        imp = np.empty(H)  # C A^i B
        for i in range(H):
            obs[i] = C @ P
            imp[i] = C @ P @ Bd[:, 0]
            P = Ad @ P
        gam = np.zeros((H, H))
        for i in range(1, H):
            gam[i, :i] = imp[i - 1::-1][:i]
        return obs, gam

    def residuals(theta: np.ndarray) -> np.ndarray:
        d, g = np.exp(theta[0]), theta[1] * g0
        obs, gam = matrices(d, g)
        forced = U @ gam.T  # (W, H)
        res = []
        for yw, fw in zip(Y, forced):
            ok = np.isfinite(yw)
            z, *_ = np.linalg.lstsq(obs[ok], (yw - fw)[ok], rcond=None)
            res.append((yw - fw - obs @ z)[ok])
        return np.concatenate(res)

    theta0 = np.array([np.log(d0), 1.0])
    sol = least_squares(residuals, theta0, x_scale=[0.3, 0.3], method="trf")
    d, g = float(np.exp(sol.x[0])), float(sol.x[1] * g0)
    r = sol.fun
    ok = np.isfinite(Y)
    centred = Y[ok] - np.concatenate([np.full(ok[i].sum(), np.nanmean(Y[i])) for i in range(len(Y))])
    fit = 100.0 * (1.0 - np.linalg.norm(r) / max(np.linalg.norm(centred), 1e-300))
    if not (np.isfinite(d) and np.isfinite(g)) or d <= 0:
        raise IdentificationError("the fit diverged: the data do not determine d and g")
    del u_scale
    return AxisFit(d, g, float(fit), float(np.sqrt(np.mean(r**2))), len(wins), int(ok.sum()))


def sphere_data_from_log(arrays: dict[str, np.ndarray], delay: int) -> tuple[np.ndarray, np.ndarray]:
    """Aligned positions and inputs (T, 2 K) of a sphere run: ``measured[k]`` sees the position of
    period ``k - delay``, so it is shifted back; ``u`` is the input applied in each period."""
    for key in ("measured", "u", "t"):
        if key not in arrays:
            raise IdentificationError(f"the log has no {key!r} array; it is not a sphere run log")
    meas, u = arrays["measured"], arrays["u"]
    T = meas.shape[0]
    if T <= delay + 50:
        raise IdentificationError(f"the log is too short: {T} periods")
    y = meas[delay:]  # y[k] = x(k) + noise
    uu = u[: T - delay]
    return y.reshape(y.shape[0], -1), uu.reshape(uu.shape[0], -1)


def discrete_process_noise(model: AxisModel, q: float, Gamma: np.ndarray | None = None) -> np.ndarray:
    """W = integral_0^Ts exp(A t) Gamma q Gamma' exp(A' t) dt (4.20), exactly, by Van Loan's
    method: the matrix exponential of [[-A, G q G'], [0, A']] Ts."""
    from scipy.linalg import expm

    A = model.A
    G = np.array([[1.0], [0.0]]) if Gamma is None else np.asarray(Gamma, float).reshape(2, 1)
    Qc = G @ G.T * float(q)
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    E = expm(M * model.Ts)
    Phi = E[n:, n:].T
    W = Phi @ E[:n, n:]
    return 0.5 * (W + W.T)


def innovation_whiteness(innovations: np.ndarray, lags: int = 20) -> float:
    """Mean |normalised autocovariance| of an innovation sequence over lags 1..``lags``
    (0 for white noise); NaNs (missed measurements) are dropped."""
    e = np.asarray(innovations, float).reshape(-1)
    e = e[np.isfinite(e)]
    if e.size < 4 * lags:
        raise IdentificationError(f"too few innovations ({e.size}) for {lags} lags")
    e = e - e.mean()
    c0 = e @ e / e.size
    return float(np.mean([abs(e[:-k] @ e[k:] / e.size / c0) for k in range(1, lags + 1)]))


def tune_kalman(measured: np.ndarray, inputs: np.ndarray, model: AxisModel, V: float, delay: int = 2,
                q_grid: np.ndarray | None = None, lags: int = 20) -> dict:
    """Kalman tuning by innovation whiteness (4.3.2): the process noise is ``W(q)`` of (4.20)
    for a continuous intensity q on the velocity; the q whose predictor, replayed on the logged
    measurements and inputs, leaves the whitest innovations (smallest mean normalised
    autocovariance) is chosen. ``measured`` (T, S) as the sensor reported them, ``inputs``
    (T, S) as applied."""
    from .kalman import DelayedKalmanPredictor

    y = np.asarray(measured, float)
    u = np.asarray(inputs, float)
    if y.ndim != 2 or y.shape != u.shape or y.shape[0] < 100:
        raise IdentificationError("tuning needs at least 100 periods of measurements and inputs of one shape")
    if not (np.isfinite(V) and V > 0):
        raise IdentificationError("V must be positive (the variance of the position measured at rest)")
    grid = np.logspace(-8, 2, 41) if q_grid is None else np.asarray(q_grid, float)
    S = y.shape[1]
    best = None
    scores = []
    for q in grid:
        W = discrete_process_noise(model, q)
        kf = DelayedKalmanPredictor(model, W + 1e-30 * np.eye(2), V, n_objects=S, delay=delay, axes=1)
        innov = []
        for k in range(y.shape[0]):
            kf.update(y[k][:, None])
            innov.append(kf.innovation[:, 0].copy())
            kf.push_input(u[k][:, None])
        e = np.array(innov)[10:]
        score = float(np.mean([innovation_whiteness(e[:, s] / np.sqrt(V), lags) for s in range(S)]))
        scores.append(score)
        if best is None or score < best[1]:
            best = (q, score, W)
    return {"q": float(best[0]), "W": best[2].tolist(), "V": float(V), "whiteness": best[1],
            "grid": grid.tolist(), "scores": scores}


def variance_at_rest(measured: np.ndarray) -> float:
    """V: the variance of positions measured while the objects rest (each series' own mean removed)."""
    y = np.asarray(measured, float)
    y = y - np.nanmean(y, axis=0)
    v = float(np.nanmean(y**2))
    if not np.isfinite(v) or v <= 0:
        raise IdentificationError("no variation in the measurements at rest")
    return v
