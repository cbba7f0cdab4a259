"""Closed-loop grey-box identification of the axis models (thesis 4.3.1 and 5.3.1).

The structure is fixed by (4.17): ``A = [[-d, 0], [1, 0]]``, ``B = [g, 0]'``; only ``d`` and
``g`` are estimated, from the measured positions and the inputs the controller applied.

The default method is the prediction-error method on the innovations form (what a grey-box
identification with an estimated disturbance model does)::

    xhat[k+1] = Ad xhat[k] + Bd u[k] + K (y[k] - C xhat[k])

with ``(d, g, K)`` chosen to minimise the one-step prediction errors ``y[k] - C xhat[k]``.
Estimating ``K`` lets the method account for process noise, which in closed loop is
correlated with the input; a missed measurement skips the correction. The alternative,
``method="output-error"``, simulates the model over short windows from initial states fitted
by linear least squares and matches the simulated positions to the measured ones; it ignores
process noise and, at the thesis's noise, scatters several times more from seed to seed.

The fit measure is that of the simulated output: 100 (1 - |y - yhat| / |y - mean y|) over
25-period windows whose initial states are fitted (100 % is a perfect fit).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ..errors import IdentificationError
from ..models import CONTROL_PERIOD, AxisModel

__all__ = ["IdentificationError", "AxisFit", "identify_axis", "sphere_data_from_log", "triangle_data_from_log", "subsystem_series", "discrete_process_noise",
           "innovation_whiteness", "normalised_autocovariance", "tune_kalman", "variance_at_rest"]


@dataclass
class AxisFit:
    """Estimated parameters and how well the model explains the data."""

    d: float
    g: float
    fit_percent: float
    residual_rms: float
    windows: int
    samples: int
    method: str = "pem"
    kalman_gain: list[float] | None = None

    def model(self, Ts: float = CONTROL_PERIOD, name: str = "identified") -> AxisModel:
        return AxisModel(self.d, self.g, Ts, name)

    def as_dict(self) -> dict[str, Any]:
        return {"d": self.d, "g": self.g, "fit_percent": self.fit_percent, "residual_rms_m": self.residual_rms,
                "windows": self.windows, "samples": self.samples, "method": self.method,
                "kalman_gain": self.kalman_gain}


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


def _prepare(y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, float)
    u = np.asarray(u, float)
    if y.ndim == 1:
        y, u = y[:, None], u[:, None]
    if y.shape != u.shape:
        raise IdentificationError(f"positions {y.shape} and inputs {u.shape} differ in shape")
    if not np.all(np.isfinite(u)):
        keep = np.all(np.isfinite(u), axis=1)
        if keep.sum() < y.shape[0] // 2:
            raise IdentificationError("more than half of the periods have no valid input")
        u = np.where(np.isfinite(u), u, 0.0)
        y = np.where(keep[:, None], y, np.nan)
    return y, u


def _window_matrices(d: float, g: float, Ts: float, H: int) -> tuple[np.ndarray, np.ndarray]:
    """Position over ``H`` periods from the initial state (``obs``) and from the inputs (``gam``)."""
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


def _window_residuals(d: float, g: float, Y: np.ndarray, U: np.ndarray, Ts: float) -> np.ndarray:
    obs, gam = _window_matrices(d, g, Ts, Y.shape[1])
    forced = U @ gam.T  # (W, H)
    res = []
    for yw, fw in zip(Y, forced):
        ok = np.isfinite(yw)
        z, *_ = np.linalg.lstsq(obs[ok], (yw - fw)[ok], rcond=None)
        res.append((yw - fw - obs @ z)[ok])
    return np.concatenate(res)


def _simulation_fit(d: float, g: float, Y: np.ndarray, U: np.ndarray, Ts: float) -> tuple[float, float]:
    r = _window_residuals(d, g, Y, U, Ts)
    ok = np.isfinite(Y)
    centred = np.concatenate([Y[i][ok[i]] - np.mean(Y[i][ok[i]]) for i in range(len(Y))])
    fit = 100.0 * (1.0 - np.linalg.norm(r) / max(np.linalg.norm(centred), 1e-300))
    return float(fit), float(np.sqrt(np.mean(r**2)))


def _pem_residuals(theta: np.ndarray, y: np.ndarray, u: np.ndarray, Ts: float, g0: float,
                   burn_in: int) -> np.ndarray:
    d, g = float(np.exp(theta[0])), float(theta[1] * g0)
    Ad, Bd = AxisModel(d, g, Ts).discrete
    K = np.array([theta[2], theta[3]])
    T, S = y.shape
    x = np.zeros((2, S))
    first = np.array([y[np.flatnonzero(np.isfinite(y[:, s]))[0], s] if np.isfinite(y[:, s]).any() else 0.0
                      for s in range(S)])
    x[1] = first
    out = np.zeros((T - burn_in, S))
    b = Bd[:, 0]
    for k in range(T):
        e = y[k] - x[1]
        e = np.where(np.isfinite(e), e, 0.0)
        if k >= burn_in:
            out[k - burn_in] = e
        x = Ad @ x + np.outer(b, u[k]) + np.outer(K, e)
    return out.ravel()


def identify_axis(y: np.ndarray, u: np.ndarray, Ts: float = CONTROL_PERIOD, d0: float = 2.0, g0: float = 1.0,
                  window: int = 25, method: str = "pem", max_evaluations: int = 200) -> AxisFit:
    """Estimate ``d`` and ``g`` from positions ``y`` (T, S) and inputs ``u`` (T, S).

    ``y[k]`` is the position at period k (NaN where not measured) and ``u[k]`` the input applied
    during period k; S independent series (objects times axes) share the parameters.

    Parameters
    ----------
    d0, g0 : float
        Initial guess; ``g0`` also sets the scale of ``g`` (its sign is found by the fit).
    window : int
        Length of the windows of the output-error method and of the fit measure, periods.
    method : {"pem", "output-error"}
        Prediction-error method on the innovations form (default) or windowed output error.
    max_evaluations : int
        Budget of the prediction-error fit; a fit that has not converged within it is refused.

    Raises
    ------
    IdentificationError
        When there are fewer than 4 usable windows, the input does not vary, or the fit
        diverges.
    """
    if method not in ("pem", "output-error"):
        raise IdentificationError(f"unknown identification method {method!r}; use pem or output-error")
    if not (np.isfinite(d0) and d0 > 0 and np.isfinite(g0) and g0 != 0):
        raise IdentificationError("the initial guess needs d0 > 0 and a finite, non-zero g0")
    y, u = _prepare(y, u)
    wins = _windows(y, u, window)
    if len(wins) < 4:
        raise IdentificationError(f"too little data: {len(wins)} usable window(s) of {window} periods, need 4")
    U = np.array([w[1] for w in wins])
    Y = np.array([w[0] for w in wins])  # (W, H)
    if np.nanstd(U) <= 1e-12 * max(1.0, np.nanmax(np.abs(U))):
        raise IdentificationError("the input does not vary: no excitation to identify the model from")
    gain: list[float] = []
    if method == "output-error":
        sol = least_squares(lambda th: _window_residuals(float(np.exp(th[0])), float(th[1] * g0), Y, U, Ts),
                            np.array([np.log(d0), 1.0]), x_scale=[0.3, 0.3], method="trf")
        d, g = float(np.exp(sol.x[0])), float(sol.x[1] * g0)
    else:
        burn_in = min(20, y.shape[0] // 10)
        sol = least_squares(_pem_residuals, np.array([np.log(d0), 1.0, 0.5, 0.1]), x_scale="jac",
                            args=(y, u, Ts, g0, burn_in), method="trf", max_nfev=max_evaluations)
        d, g = float(np.exp(sol.x[0])), float(sol.x[1] * g0)
        gain = [float(sol.x[2]), float(sol.x[3])]
    if not (np.isfinite(d) and np.isfinite(g)) or d <= 0:
        raise IdentificationError("the fit diverged: the data do not determine d and g")
    if not sol.success:
        raise IdentificationError(f"the fit did not converge in {sol.nfev} evaluations: the data determine d and g "
                                  "poorly (too little excitation; a run with reference steps excites more)")
    fit, rms = _simulation_fit(d, g, Y, U, Ts)
    return AxisFit(d, g, fit, rms, len(wins), int(np.isfinite(Y).sum()), method, gain)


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


def _unwrap(y: np.ndarray) -> np.ndarray:
    """Unwrap angles (T, S) along time, skipping NaNs."""
    out = y.copy()
    for s in range(y.shape[1]):
        ok = np.isfinite(y[:, s])
        out[ok, s] = np.unwrap(y[ok, s])
    return out


def subsystem_series(values: np.ndarray, angles: bool = True) -> dict[str, np.ndarray]:
    """Per-period values of a run's objects (T, n, 2) or (T, n, 3) as the series of each
    subsystem: ``axis`` (T, 2 n) for balls; ``translation`` (T, 2 n, x and y of every object)
    and ``rotation`` (T, n) for triangles, the orientations unwrapped when ``angles`` (poses,
    not inputs)."""
    v = np.asarray(values, float)
    T = v.shape[0]
    if v.ndim == 3 and v.shape[2] == 3:
        rot = v[:, :, 2]
        return {"translation": v[:, :, :2].reshape(T, -1), "rotation": _unwrap(rot) if angles else rot}
    return {"axis": v.reshape(T, -1)}


def triangle_data_from_log(arrays: dict[str, np.ndarray], delay: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Aligned positions and inputs of a triangle run for the translational subsystem
    (T, 2 n: x and y of every object) and the rotational one (T, n: orientation unwrapped)."""
    for key in ("measured", "u", "t"):
        if key not in arrays:
            raise IdentificationError(f"the log has no {key!r} array; it is not a triangle run log")
    meas, u = np.asarray(arrays["measured"], float), np.asarray(arrays["u"], float)
    if meas.ndim != 3 or meas.shape[2] != 3 or u.shape != meas.shape:
        raise IdentificationError("a triangle log holds poses and inputs of shape (T, n, 3); this one does not")
    T = meas.shape[0]
    if T <= delay + 50:
        raise IdentificationError(f"the log is too short: {T} periods")
    y, uu = subsystem_series(meas[delay:]), subsystem_series(u[: T - delay], angles=False)
    return {name: (y[name], uu[name]) for name in y}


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


def normalised_autocovariance(innovations: np.ndarray, lags: int = 20) -> np.ndarray:
    """Normalised autocovariance of an innovation sequence at lags 0..``lags`` (1 at lag 0;
    about 0 elsewhere for white noise); NaNs (missed measurements) are dropped."""
    e = np.asarray(innovations, float).reshape(-1)
    e = e[np.isfinite(e)]
    if e.size < 4 * lags:
        raise IdentificationError(f"too few innovations ({e.size}) for {lags} lags")
    e = e - e.mean()
    c0 = e @ e / e.size
    if not c0 > 0:
        raise IdentificationError("the innovations do not vary")
    return np.array([1.0] + [e[:-k] @ e[k:] / e.size / c0 for k in range(1, lags + 1)])


def innovation_whiteness(innovations: np.ndarray, lags: int = 20) -> float:
    """Mean |normalised autocovariance| of an innovation sequence over lags 1..``lags``
    (0 for white noise); NaNs (missed measurements) are dropped."""
    return float(np.mean(np.abs(normalised_autocovariance(innovations, lags)[1:])))


def _replay(y: np.ndarray, u: np.ndarray, model: AxisModel, W: np.ndarray, V: float, delay: int) -> np.ndarray:
    """Innovations (T - 10, S) of the delayed predictor replayed on logged measurements and inputs."""
    from .kalman import DelayedKalmanPredictor

    S = y.shape[1]
    kf = DelayedKalmanPredictor(model, W + 1e-30 * np.eye(2), V, n_objects=S, delay=delay, axes=1)
    innov = np.empty_like(y)
    for k in range(y.shape[0]):
        kf.update(y[k][:, None])
        innov[k] = kf.innovation[:, 0]
        kf.push_input(u[k][:, None])
    return innov[10:]


def tune_kalman(measured: np.ndarray, inputs: np.ndarray, model: AxisModel, V: float, delay: int = 2,
                q_grid: np.ndarray | None = None, lags: int = 20) -> dict:
    """Kalman tuning by innovation whiteness (4.3.2).

    The process noise is ``W(q)`` of (4.20) for a continuous intensity q on the velocity; the
    q whose predictor, replayed on the logged measurements and inputs, leaves the whitest
    innovations (smallest mean |normalised autocovariance| over lags 1..``lags``) is chosen.
    ``measured`` (T, S) as the sensor reported them (``delay`` periods late), ``inputs``
    (T, S) as applied.

    Returns
    -------
    dict
        ``q``, ``W`` (2 x 2), ``V``, ``whiteness`` of the chosen q; ``grid`` and ``scores``;
        ``curves``: the normalised autocovariance (lags 0..``lags``, mean over the series) for
        the chosen q and for q / 100 and q * 100 (figures 4.5, 5.5).
    """
    y = np.asarray(measured, float)
    u = np.asarray(inputs, float)
    if y.ndim != 2 or y.shape != u.shape or y.shape[0] < 100:
        raise IdentificationError("tuning needs at least 100 periods of measurements and inputs of one shape")
    if not (np.isfinite(V) and V > 0):
        raise IdentificationError("V must be positive (the variance of the position measured at rest)")
    u = np.where(np.isfinite(u), u, 0.0)
    grid = np.logspace(-8, 2, 41) if q_grid is None else np.asarray(q_grid, float)
    S = y.shape[1]

    def curve(q: float) -> np.ndarray:
        e = _replay(y, u, model, discrete_process_noise(model, q), V, delay)
        return np.mean([normalised_autocovariance(e[:, s], lags) for s in range(S)], axis=0)

    scores = []
    for q in grid:
        e = _replay(y, u, model, discrete_process_noise(model, q), V, delay)
        scores.append(float(np.mean([innovation_whiteness(e[:, s], lags) for s in range(S)])))
    i = int(np.argmin(scores))
    q = float(grid[i])
    curves = {f"q = {q:.3g} (chosen)": curve(q), f"q = {q / 100:.3g}": curve(q / 100),
              f"q = {q * 100:.3g}": curve(q * 100)}
    return {"q": q, "W": discrete_process_noise(model, q).tolist(), "V": float(V), "whiteness": scores[i],
            "grid": grid.tolist(), "scores": scores, "curves": {k: v.tolist() for k, v in curves.items()}}


def variance_at_rest(measured: np.ndarray) -> float:
    """V: the variance of positions measured while the objects rest (each series' own mean removed)."""
    y = np.asarray(measured, float)
    with warnings.catch_warnings():  # a series never measured is NaN here, and refused below
        warnings.simplefilter("ignore", RuntimeWarning)
        y = y - np.nanmean(y, axis=0)
        v = float(np.nanmean(y**2))
    if not np.isfinite(v) or v <= 0:
        raise IdentificationError("no variation in the measurements at rest")
    return v
