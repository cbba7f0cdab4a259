"""The Kalman predictor that compensates the two-period measurement delay (thesis 4.2.1, 4.8)."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ..errors import ConfigError
from ..models import AxisModel

__all__ = ["augmented", "steady_state_gain", "DelayedKalmanPredictor", "THESIS_W_AMPLITUDE", "THESIS_W_GRADIENT",
           "THESIS_V"]

# 4.21 in the thesis's units (mm/s, mm): every entry is a product of two mm-based states, so
# the SI covariance is 1e-6 times the printed one.
THESIS_W_AMPLITUDE = np.array([[12.0, 0.12], [0.12, 0.00162]]) * 1e-6
THESIS_W_GRADIENT = np.array([[24.7, 0.247], [0.247, 0.00333]]) * 1e-6
#: Measurement noise variance, m^2 (4.3.2: 1.17 mm^2).
THESIS_V = 1.17e-6


def augmented(model: AxisModel) -> tuple[np.ndarray, np.ndarray]:
    """ZOH model with a third state, an unknown acceleration ``w`` (a random walk):
    ``v' = -d v + g u + w``, ``x' = v``, ``w' = 0``; states ``[v, x, w]``."""
    from scipy.linalg import expm

    A = np.array([[-model.d, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    B = np.array([[model.g], [0.0], [0.0]])
    E = expm(np.block([[A, B], [np.zeros((1, 4))]]) * model.Ts)
    return E[:3, :3], E[:3, 3]


def steady_state_gain(model: AxisModel, W: np.ndarray, V: float,
                      Ad: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Filter gain M and a-priori covariance P of the steady-state Kalman filter.

    ``P`` solves the filter Riccati equation; ``M = P C' (C P C' + V)^-1`` corrects a prior
    with a measurement. ``Ad`` overrides the model's own discrete matrix (augmented models).
    """
    Ad = model.discrete[0] if Ad is None else Ad
    ns = Ad.shape[0]
    C = np.zeros((1, ns))
    C[0, 1] = 1.0
    W = np.asarray(W, dtype=float)
    if W.shape != (ns, ns) or not np.allclose(W, W.T) or np.linalg.eigvalsh(W).min() < 0:
        raise ConfigError(f"process noise W must be a symmetric positive semi-definite {ns}x{ns} matrix")
    if not (np.isfinite(V) and V > 0):
        raise ConfigError(f"measurement noise V must be positive, got {V}")
    try:
        P = scipy.linalg.solve_discrete_are(Ad.T, C.T, W, np.array([[V]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(f"{model.name}: no steady-state Kalman filter for W, V = {V:g} ({exc})") from None
    M = P @ C.T / (C @ P @ C.T + V).item()
    return M[:, 0], P


class DelayedKalmanPredictor:
    """Per-object, per-axis estimator for a measurement ``delay`` periods old.

    Each period: the measurement of ``x(t - delay)`` corrects the delayed estimate, which is
    then propagated ``delay`` periods with the inputs already applied:
    ``x(t) = A^2 x(t-2) + A B u(t-2) + B u(t-1)`` for delay 2 (4.8). A missing measurement
    (NaN) skips the correction.

    Parameters
    ----------
    model : AxisModel
    W, V : process and measurement noise covariances (SI)
    n_objects : int
    delay : int
        Measurement delay in periods (2 on the rig).
    """

    def __init__(self, model: AxisModel, W: np.ndarray, V: float, n_objects: int, delay: int = 2,
                 disturbance: float | None = None, axes: int = 2) -> None:
        if delay < 0:
            raise ConfigError("delay must be >= 0")
        self.model = model
        self.delay = int(delay)
        if disturbance is None:
            self.Ad, Bd = model.discrete
            self.Bd = Bd[:, 0]
            Wa = np.asarray(W, float)
        else:
            if not disturbance > 0:
                raise ConfigError("the disturbance variance per period must be positive")
            self.Ad, self.Bd = augmented(model)
            Wa = np.zeros((3, 3))
            Wa[:2, :2] = W
            Wa[2, 2] = disturbance
        self.ns = self.Ad.shape[0]
        self.M, self.P = steady_state_gain(model, Wa, V, self.Ad)
        self.n = int(n_objects)
        self.axes = int(axes)
        # delayed estimates x(t - delay | t - delay) per object and axis: (n, axes, states)
        self.xd = np.full((self.n, self.axes, self.ns), np.nan)
        # inputs applied in the last ``delay + 1`` periods, newest last: (delay + 1, n, axes)
        self.u_hist = np.zeros((self.delay + 1, self.n, self.axes))
        self.missed = np.zeros(self.n, dtype=int)
        self.innovation = np.full((self.n, self.axes), np.nan)

    def reset(self, positions: np.ndarray) -> None:
        """Start at rest at ``positions`` (n, 2)."""
        self.xd[:] = 0.0
        self.xd[:, :, 1] = positions
        self.u_hist[:] = 0.0
        self.missed[:] = 0

    def update(self, measured: np.ndarray) -> np.ndarray:
        """Take the (delayed) measurement of this period and return current estimates (n, axes, ns).

        The returned array holds ``[v, x]`` (and ``w`` with a disturbance state) per object and
        axis at the current time. Every object and axis at once: one product for the time
        update and one per period of the delay, the same operations as
        :meth:`update_reference` (so the same numbers, bit for bit) with the bookkeeping of
        objects never seen done only while there are any.
        """
        y = np.asarray(measured, dtype=float).reshape(self.n, self.axes)
        A, B = self.Ad, self.Bd
        # time update of the delayed estimate with the input applied delay+1 periods ago
        prior = np.einsum("ij,naj->nai", A, self.xd) + self.u_hist[0][:, :, None] * B
        seen = np.isfinite(y).all(axis=1)
        first = np.isnan(self.xd[:, 0, 1])
        if first.any():  # an object seen for the first time starts at rest where it is seen
            start = first & seen
            prior[start] = 0.0
            prior[start, :, 1] = y[start]
            correct = seen & ~first
        else:
            correct = seen
        innov = y - prior[:, :, 1]
        prior += np.where(correct[:, None, None], innov[:, :, None] * self.M, 0.0)
        self.xd = prior
        self.missed = np.where(seen, 0, self.missed + 1)
        self.innovation = np.where(seen[:, None], innov, np.nan)
        # propagate delay periods with the inputs applied since
        x = prior if self.delay else prior.copy()
        for k in range(1, self.delay + 1):
            x = np.einsum("ij,naj->nai", A, x) + self.u_hist[k][:, :, None] * B
        return x

    def update_reference(self, measured: np.ndarray) -> np.ndarray:
        """The numpy reference of :meth:`update` (the predictor as first written); the tests
        hold the two to the same result.

        The returned array holds ``[v, x]`` (and ``w`` with a disturbance state) per object and
        axis at the current time.
        """
        y = np.asarray(measured, dtype=float).reshape(self.n, self.axes)
        A, B = self.Ad, self.Bd
        # time update of the delayed estimate with the input applied delay+1 periods ago
        prior = np.einsum("ij,naj->nai", A, self.xd) + self.u_hist[0][:, :, None] * B
        first = np.isnan(self.xd[:, 0, 1])
        seen = np.all(np.isfinite(y), axis=1)
        start = np.zeros(y[first & seen].shape + (self.ns,))
        start[..., 1] = y[first & seen]
        prior[first & seen] = start
        innov = y - prior[:, :, 1]
        corr = np.where(seen[:, None, None] & ~first[:, None, None], innov[:, :, None] * self.M, 0.0)
        self.xd = prior + corr
        self.missed = np.where(seen, 0, self.missed + 1)
        self.innovation = np.where(seen[:, None], innov, np.nan)
        # propagate delay periods with the inputs applied since
        x = self.xd.copy()
        for k in range(1, self.delay + 1):
            x = np.einsum("ij,naj->nai", A, x) + self.u_hist[k][:, :, None] * B
        return x

    def push_input(self, u: np.ndarray) -> None:
        """Record the input applied this period (n, 2)."""
        h = self.u_hist
        h[:-1] = h[1:]  # the oldest drops out (numpy copies overlapping slices correctly)
        h[-1] = np.asarray(u, dtype=float).reshape(self.n, self.axes)
