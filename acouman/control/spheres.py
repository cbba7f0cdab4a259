"""The controller for floating spheres (thesis 4.2): predictor, LQR, collision avoidance,
two-dimensional saturation and conversion to field targets."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..array import AMPLITUDE_CAP, DEFAULT_OBJECT_PLANE_Z, GRADIENT_CAP
from ..errors import ConfigError
from ..models import DEAD_ZONE, SPHERE_AMPLITUDE, SPHERE_GRADIENT, AxisModel
from ..shaping import FieldTargets
from .kalman import THESIS_V, THESIS_W_AMPLITUDE, THESIS_W_GRADIENT, DelayedKalmanPredictor
from .lqr import THESIS_Q, dlqr_gain, r_for_no_saturation
from .trajectories import Trajectory

__all__ = ["saturate_2d", "repulsion", "SphereControllerConfig", "SphereController", "SphereControllerReference"]

Mode = Literal["amplitude", "gradient"]


def saturate_2d(u: np.ndarray, u_max: float) -> np.ndarray:
    """Scale each row of ``u`` (n, 2) down to length ``u_max`` where longer (4.13).

    The reference of the saturation inside :meth:`SphereController.control`."""
    u = np.asarray(u, dtype=float)
    norm = np.linalg.norm(u, axis=-1, keepdims=True)
    # the 1e-12 margin keeps the scaled length at or below u_max despite rounding
    scale = np.where(norm > u_max, u_max * (1 - 1e-12) / np.where(norm > 0, norm, 1.0), 1.0)
    return u * scale


def repulsion(positions: np.ndarray, coefficient: float, active: np.ndarray | None = None) -> np.ndarray:
    """``c sum_j (x_i - x_j) / d_ij^3`` for every object (4.9); inactive objects neither push nor feel.

    The reference of the collision avoidance inside :meth:`SphereController.control`."""
    p = np.asarray(positions, dtype=float)
    n = p.shape[0]
    act = np.ones(n, bool) if active is None else np.asarray(active, bool)
    diff = p[:, None, :] - p[None, :, :]
    d = np.linalg.norm(diff, axis=-1)
    mask = act[:, None] & act[None, :] & ~np.eye(n, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(mask, 1.0 / np.maximum(d, 1e-6) ** 3, 0.0)
    return coefficient * np.einsum("ij,ijk->ik", w, np.nan_to_num(diff))


@dataclass
class SphereControllerConfig:
    """Settings of :class:`SphereController` (SI units).

    Attributes
    ----------
    mode : {"amplitude", "gradient"}
        Amplitude fitting (a high-pressure point beside each ball) or gradient fitting.
    model : AxisModel, optional
        Default: the thesis's identified model of the mode.
    R : float, optional
        LQR input weight; default from the rule of 4.3.2 (no saturation below 10 mm error).
    Q : ndarray
        LQR state weight, default diag(1, 10) in mm units (4.18).
    W, V : process and measurement noise of the predictor, default 4.21 and 1.17 mm^2.
    delay : int
        Measurement delay, periods (2).
    offset : float
        Distance R of the high-pressure point from the ball centre, m (4.2).
    repulsion : float
        Collision avoidance coefficient as an acceleration: a ball at distance d from another
        feels ``repulsion / d^2`` m/s^2, m^3/s^2 (4.9).
    z : float
        Height of the object plane, m.
    lost_after : int
        Periods without a detection after which a ball's field point is released.
    feedforward : bool
        Add the model's input for the reference motion, ``(a_ref + d v_ref) / g``, to the LQR
        feedback. Not in the thesis: without it a ball lags a reference moving at 20 mm/s by
        about 2 mm (the drag must be balanced by a position error).
    disturbance : float or None
        Variance per period (m^2/s^4) of an unknown acceleration the predictor estimates as a
        third state (a random walk) and the controller cancels; None for the thesis's
        two-state predictor. Not in the thesis: it absorbs a mismatch between the model's
        gain and the rig's, and the pull of neighbouring balls' fields.
    """

    mode: Mode = "amplitude"
    model: AxisModel | None = None
    R: float | None = None
    Q: np.ndarray = field(default_factory=lambda: THESIS_Q.copy())
    W: np.ndarray | None = None
    V: float = THESIS_V
    delay: int = 2
    offset: float = 0.004
    repulsion: float = 2.0e-6
    z: float = DEFAULT_OBJECT_PLANE_Z
    lost_after: int = 10
    feedforward: bool = True
    disturbance: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("amplitude", "gradient"):
            raise ConfigError(f"mode must be 'amplitude' or 'gradient', got {self.mode!r}")
        if self.model is None:
            self.model = SPHERE_AMPLITUDE if self.mode == "amplitude" else SPHERE_GRADIENT
        if self.W is None:
            self.W = THESIS_W_AMPLITUDE if self.mode == "amplitude" else THESIS_W_GRADIENT
        if not 0 < self.offset < 0.03:
            raise ConfigError(f"offset of the high-pressure point must be in (0, 30 mm), got {self.offset}")
        if self.repulsion < 0:
            raise ConfigError("repulsion must be >= 0")
        if self.lost_after < 1:
            raise ConfigError("lost_after must be at least 1 period")

    @property
    def u_max(self) -> float:
        """Input bound: 1700 Pa above the dead zone (4.11) or the gradient bound (4.12)."""
        return AMPLITUDE_CAP - DEAD_ZONE if self.mode == "amplitude" else GRADIENT_CAP


class SphereController:
    """LQR + delayed Kalman predictor + collision avoidance for ``n`` balls.

    One period is a fixed number of array operations whatever ``n``: the predictor's products
    (:meth:`DelayedKalmanPredictor.update`), the LQR as one product over every ball and axis,
    the repulsion of every pair and the saturation of every ball at once, and the trajectory's
    five times in one evaluation (:meth:`Trajectory.states`). They are the operations of
    :class:`SphereControllerReference` (the controller as first written, with the reference
    predictor, :func:`repulsion` and :func:`saturate_2d`) in the same order, without their
    overhead, so the two give the same numbers bit for bit; the tests hold them to it.
    """

    pose_dims = 2

    def __init__(self, n_objects: int, config: SphereControllerConfig | None = None,
                 trajectory: Trajectory | None = None) -> None:
        self.config = cfg = config or SphereControllerConfig()
        self.n = int(n_objects)
        self.trajectory = trajectory
        if self.n < 1:
            raise ConfigError("at least one object is needed")
        R = cfg.R if cfg.R is not None else r_for_no_saturation(cfg.model, cfg.u_max, 0.010, cfg.Q)
        self.R = float(R)
        self.K = dlqr_gain(cfg.model, cfg.Q, self.R)
        self.predictor = DelayedKalmanPredictor(cfg.model, cfg.W, cfg.V, self.n, cfg.delay, cfg.disturbance)
        self._direction = np.tile([1.0, 0.0], (self.n, 1))
        self.state = np.full((self.n, 2, 2), np.nan)
        self.estimate = np.full((self.n, 2), np.nan)
        self.reference = np.full((self.n, 2), np.nan)
        self.estimate_s = 0.0  # time of the last estimator step, s
        self._last_u = np.zeros((self.n, 2))
        self._pairs = ~np.eye(self.n, dtype=bool)  # every ordered pair of distinct balls
        self._saturated = cfg.u_max * (1 - 1e-12)  # the length of a saturated input (saturate_2d)

    def describe(self) -> dict:
        c = self.config
        return {"mode": c.mode, "model": c.model.as_dict(), "R": self.R, "K": self.K.tolist(),
                "Q": np.asarray(c.Q).tolist(), "W": np.asarray(c.W).tolist(), "V": c.V, "delay": c.delay,
                "offset": c.offset, "repulsion": c.repulsion, "u_max": c.u_max,
                "feedforward": c.feedforward, "disturbance": c.disturbance}

    def record(self) -> dict[str, np.ndarray]:
        """No task-specific log values."""
        return {}

    def coast(self, periods: int) -> None:
        """Predict across ``periods`` periods without a measurement or a new input (the last one
        held); the objects' missed-detection counts are left as they were."""
        nan = np.full((self.n, 2), np.nan)
        for _ in range(periods):
            missed = self.predictor.missed.copy()
            self._predict(nan)
            self.predictor.missed = missed
            self.predictor.push_input(self._last_u)

    def _predict(self, measured: np.ndarray) -> np.ndarray:
        return self.predictor.update(measured)

    def step(self, measured: np.ndarray, t: float) -> FieldTargets:
        """One period at loop time ``t``: the measurement (n, 2; NaN where missed, ``delay``
        periods old) and the trajectory's reference, velocity and acceleration at ``t``."""
        if self.trajectory is None:
            raise ConfigError("the sphere controller needs a trajectory for step(); use control() with references")
        return self.control(measured, *self.trajectory.states(t))

    def control(self, measured: np.ndarray, reference: np.ndarray, reference_velocity: np.ndarray,
                reference_acceleration: np.ndarray | None = None) -> FieldTargets:
        """One period: measurement (n, 2, NaN where missed, ``delay`` periods old), references
        (n, 2), their velocities and accelerations (n, 2) -> field targets. Records the input
        for the predictor."""
        cfg = self.config
        model = cfg.model
        t0 = time.perf_counter()
        est = self._predict(measured)  # (n, 2 axes, [v, x] or [v, x, w])
        self.estimate_s = time.perf_counter() - t0
        self.state = est
        pos = est[:, :, 1]
        self.estimate = pos.copy()
        ref = np.array(reference, dtype=float)
        vref = np.asarray(reference_velocity, dtype=float)
        self.reference = ref
        active = np.isfinite(pos[:, 0]) & (self.predictor.missed < cfg.lost_after)
        # LQR on every ball and axis in one product: u = -K (x - x_ref), x = [v, x]. A ball
        # never seen has NaN here, and 0 at the end as every inactive ball
        xr = np.empty((self.n, 2, 2))
        xr[:, :, 0] = vref
        xr[:, :, 1] = ref
        u = -np.einsum("j,naj->na", self.K[0], est[:, :, :2] - xr)
        if cfg.feedforward:
            acc = 0.0 if reference_acceleration is None else np.asarray(reference_acceleration, dtype=float)
            u += (acc + model.d * vref) / model.g
        if est.shape[2] == 3:  # cancel the estimated unknown acceleration
            u -= est[:, :, 2] / model.g
        if cfg.repulsion > 0 and self.n > 1:
            # collision avoidance (4.9) among the active balls, every pair at once: an
            # acceleration, converted to the mode's input by 1/g
            p = np.where(active[:, None], pos, 0.0)
            diff = p[:, None, :] - p[None, :, :]
            d = np.sqrt((diff * diff).sum(axis=-1))
            w = np.where(self._pairs & active[:, None] & active[None, :], 1.0 / np.maximum(d, 1e-6) ** 3, 0.0)
            u += cfg.repulsion * np.einsum("ij,ijk->ik", w, diff) / model.g
        # two-dimensional saturation of every ball (4.13), then nothing for the inactive ones
        norm = np.sqrt((u * u).sum(axis=1))
        scale = np.where(norm > cfg.u_max, self._saturated / np.maximum(norm, cfg.u_max), 1.0)
        u = np.where(active[:, None], u * scale[:, None], 0.0)
        self.predictor.push_input(u)
        self._last_u = u.copy()
        idx = np.flatnonzero(active)
        pts = np.empty((idx.size, 3))
        pts[:, 2] = cfg.z
        if cfg.mode == "gradient":
            pts[:, :2] = pos[idx]
            return FieldTargets("gradient", idx, pts, None, u[idx], u)
        mag = np.sqrt((u * u).sum(axis=1))
        moving = mag > 1e-9
        # (4.15): the point sits opposite u; a ball at rest keeps its last direction
        self._direction = np.where(moving[:, None], -u / np.where(moving, mag, 1.0)[:, None], self._direction)
        pts[:, :2] = pos[idx] + cfg.offset * self._direction[idx]
        amps = np.minimum(mag[idx] + DEAD_ZONE, AMPLITUDE_CAP)  # (4.16)
        return FieldTargets("amplitude", idx, pts, amps, None, u)


class SphereControllerReference(SphereController):
    """The numpy reference of :class:`SphereController`: the same law step by step, with the
    predictor's :meth:`~DelayedKalmanPredictor.update_reference`, the trajectory evaluated at
    each time on its own, and :func:`repulsion` and :func:`saturate_2d`. The tests hold the
    fast controller to it; it is not used in a run."""

    def _predict(self, measured: np.ndarray) -> np.ndarray:
        return self.predictor.update_reference(measured)

    def step(self, measured: np.ndarray, t: float) -> FieldTargets:
        if self.trajectory is None:
            raise ConfigError("the sphere controller needs a trajectory for step(); use control() with references")
        tr = self.trajectory
        return self.control(measured, tr(t), tr.velocity(t), tr.acceleration(t))

    def control(self, measured: np.ndarray, reference: np.ndarray, reference_velocity: np.ndarray,
                reference_acceleration: np.ndarray | None = None) -> FieldTargets:
        cfg = self.config
        t0 = time.perf_counter()
        est = self._predict(measured)  # (n, 2 axes, [v, x])
        self.estimate_s = time.perf_counter() - t0
        self.state = est
        self.estimate = est[:, :, 1].copy()
        self.reference = np.asarray(reference, float).copy()
        active = np.isfinite(est[:, 0, 1]) & (self.predictor.missed < cfg.lost_after)
        xr = np.stack([np.asarray(reference_velocity, float), np.asarray(reference, float)], axis=-1)
        err = est[:, :, :2] - xr  # (n, 2, 2)
        u = -np.einsum("j,naj->na", self.K[0], np.nan_to_num(err))
        if cfg.feedforward:
            acc = np.zeros_like(u) if reference_acceleration is None else np.asarray(reference_acceleration, float)
            u += (acc + cfg.model.d * np.asarray(reference_velocity, float)) / cfg.model.g
        if est.shape[2] == 3:  # cancel the estimated unknown acceleration
            u -= np.nan_to_num(est[:, :, 2]) / cfg.model.g
        pos = est[:, :, 1]
        # collision avoidance: an acceleration, converted to the mode's input by 1/g
        u += repulsion(np.nan_to_num(pos), cfg.repulsion, active) / cfg.model.g
        u = saturate_2d(u, cfg.u_max)
        u[~active] = 0.0
        self.predictor.push_input(u)
        self._last_u = u.copy()
        idx = np.flatnonzero(active)
        z = np.full(idx.size, cfg.z)
        if cfg.mode == "gradient":
            pts = np.column_stack([pos[idx], z])
            return FieldTargets("gradient", idx, pts, None, u[idx].copy(), u)
        mag = np.linalg.norm(u, axis=1)
        moving = mag > 1e-9
        self._direction[moving] = -u[moving] / mag[moving, None]  # (4.15): the point sits opposite u
        pts = np.column_stack([pos[idx] + cfg.offset * self._direction[idx], z])
        amps = np.minimum(mag[idx] + DEAD_ZONE, AMPLITUDE_CAP)  # (4.16)
        return FieldTargets("amplitude", idx, pts, amps, None, u)
