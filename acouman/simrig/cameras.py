"""Cameras of the simulated rig: delayed noisy measurements, and frames rendered and detected."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..runtime.vision import Calibration, detect_all
from .render import render_frame


@dataclass
class CameraConfig:
    """The simulated camera: delay in periods, noise variance (m^2) per axis, miss probability."""

    delay: int = 2
    noise_variance: float = 1.17e-6
    miss_probability: float = 0.02

    def __post_init__(self) -> None:
        if self.delay < 0:
            raise ConfigError("camera delay must be >= 0 periods")
        if self.noise_variance < 0:
            raise ConfigError("camera noise variance must be >= 0")
        if not 0 <= self.miss_probability < 1:
            raise ConfigError("miss_probability must be in [0, 1)")
        if self.delay > 100 or not self.noise_variance <= 1e-2:
            raise ConfigError(f"camera delay must be at most 100 periods and noise variance at most 1e-2 m^2, got "
                              f"{self.delay}, {self.noise_variance}")


class SimulatedCamera:
    """Reports the true positions of ``delay`` periods ago with noise; NaN for a miss."""

    def __init__(self, n: int, config: CameraConfig | None = None, rng: np.random.Generator | None = None) -> None:
        self.config = config or CameraConfig()
        self.rng = rng or np.random.default_rng()
        self.n = n
        self._buffer: list[np.ndarray] = []

    def observe(self, true_positions: np.ndarray) -> np.ndarray:
        """Take this period's true positions; return the measurement available now (n, 2)."""
        cfg = self.config
        self._buffer.append(np.array(true_positions, float).reshape(self.n, 2))
        if len(self._buffer) <= cfg.delay:
            return np.full((self.n, 2), np.nan)
        seen = self._buffer.pop(0)
        y = seen + self.rng.normal(0.0, math.sqrt(cfg.noise_variance), seen.shape)
        miss = self.rng.random(self.n) < cfg.miss_probability
        y[miss] = np.nan
        return y


class TriangleCamera:
    """Delayed, noisy poses of triangles: position variance ``Vt`` (m^2), angle variance
    ``Vr`` (rad^2), misses with ``miss_probability``; angles reported in [0, 2 pi)."""

    def __init__(self, n: int, delay: int = 2, Vt: float = 0.873e-6, Vr: float = 0.001,
                 miss_probability: float = 0.02, rng: np.random.Generator | None = None) -> None:
        self.n, self.delay, self.Vt, self.Vr, self.miss = n, delay, Vt, Vr, miss_probability
        self.rng = rng or np.random.default_rng()
        self._buffer: list[np.ndarray] = []

    def observe(self, poses: np.ndarray) -> np.ndarray:
        self._buffer.append(np.array(poses, float).reshape(self.n, 3))
        if len(self._buffer) <= self.delay:
            return np.full((self.n, 3), np.nan)
        q = self._buffer.pop(0).copy()
        q[:, :2] += self.rng.normal(0, math.sqrt(self.Vt), (self.n, 2))
        q[:, 2] = np.mod(q[:, 2] + self.rng.normal(0, math.sqrt(self.Vr), self.n), 2 * np.pi)
        q[self.rng.random(self.n) < self.miss] = np.nan
        return q


class RenderedCamera:
    """The simulated camera through the vision path: frames of the balls as they were
    ``delay`` periods ago are rendered, the objects detected by :func:`detect_all`, converted
    to world coordinates and matched to the balls by nearest previous position."""

    def __init__(self, n: int, calibration: Calibration | None = None, delay: int = 2,
                 ball_radius: float = 0.005) -> None:
        s = 0.12 / 480
        self.calibration = calibration or Calibration(np.array([[-s, 0.0, 0.06], [0.0, -s, 0.06], [0.0, 0.0, 1.0]]))
        self.n, self.delay, self.radius = n, delay, ball_radius
        self._buffer: list[np.ndarray] = []
        self._last = np.full((n, 2), np.nan)

    def observe(self, true_positions: np.ndarray) -> np.ndarray:
        from scipy.optimize import linear_sum_assignment

        self._buffer.append(np.array(true_positions, float).reshape(self.n, 2))
        if len(self._buffer) <= self.delay:
            return np.full((self.n, 2), np.nan)
        seen = self._buffer.pop(0)
        frame = render_frame(self.calibration, balls=seen, ball_radius=self.radius, scale=6000.0)
        px = detect_all(frame, self.n)
        world = np.array([self.calibration.to_world(u, v) for u, v in px]).reshape(-1, 2)
        out = np.full((self.n, 2), np.nan)
        if len(world):
            ref = np.where(np.isfinite(self._last), self._last, seen)  # first frame: nearest to the truth
            cost = np.linalg.norm(ref[:, None, :] - world[None, :, :], axis=2)
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows, cols):
                if cost[r, c] < 0.02:
                    out[r] = world[c]
        self._last = np.where(np.isfinite(out), out, self._last)
        return out


