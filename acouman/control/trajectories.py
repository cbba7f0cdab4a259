"""Reference trajectories (thesis 4.4 and 5.4): Infinity (4.22), Double link (4.23), hold,
orbit (5.41), and switching between them (figure 4.7d)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..errors import ConfigError

__all__ = ["Trajectory", "infinity", "double_link", "hold", "switching"]


@dataclass
class Trajectory:
    """Positions (n, 2) in m of ``n`` objects as a function of time, and their velocities.

    ``many``, where given, is the same function at several times at once: times (m,) ->
    positions (m, n, 2), each row what ``fn`` gives at that time; :meth:`states` then
    evaluates the period's five times in one call.
    """

    name: str
    n: int
    fn: Callable[[float], np.ndarray]
    params: dict = field(default_factory=dict)
    many: Callable[[np.ndarray], np.ndarray] | None = None

    def __call__(self, t: float) -> np.ndarray:
        return self.fn(float(t))

    def states(self, t: float, h_velocity: float = 1e-4, h_acceleration: float = 1e-3
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at ``t``, each (n, 2): the values of
        ``self(t)``, :meth:`velocity` and :meth:`acceleration` (the same central differences),
        from one evaluation at the five times they need where the trajectory has ``many``."""
        t = float(t)
        times = t + np.array([0.0, h_velocity, -h_velocity, h_acceleration, -h_acceleration])
        if self.many is not None:
            p = self.many(times)
        else:  # no batched form: the five times one by one
            p = np.stack([self.fn(float(s)) for s in times])
        vel = (p[1] - p[2]) / (2 * h_velocity)
        acc = (p[3] - 2 * p[0] + p[4]) / (h_acceleration * h_acceleration)
        return p[0], vel, acc

    def velocity(self, t: float, h: float = 1e-4) -> np.ndarray:
        """Central difference of the position, m/s."""
        return (self.fn(t + h) - self.fn(t - h)) / (2 * h)

    def at(self, times: np.ndarray) -> np.ndarray:
        """Positions at each of ``times`` (k,): (k, n, dims)."""
        times = np.asarray(times, float)
        if self.many is not None:
            return self.many(times)
        return np.stack([self.fn(float(t)) for t in times])

    def velocity_at(self, times: np.ndarray, h: float = 1e-4) -> np.ndarray:
        """:meth:`velocity` at each of ``times`` (k,): (k, n, dims)."""
        times = np.asarray(times, float)
        return (self.at(times + h) - self.at(times - h)) / (2 * h)

    def acceleration(self, t: float, h: float = 1e-3) -> np.ndarray:
        """Second central difference of the position, m/s^2."""
        return (self.fn(t + h) - 2 * self.fn(t) + self.fn(t - h)) / (h * h)


def _check(n: int, **positive: float) -> None:
    if n < 1:
        raise ConfigError("a trajectory needs at least one object")
    for k, v in positive.items():
        if not (np.isfinite(v) and v > 0):
            raise ConfigError(f"trajectory parameter {k} must be positive, got {v}")


def infinity(n: int, rx: float = 0.040, ry: float = 0.040, period: float = 20.0) -> Trajectory:
    """x = rx cos(theta_i), y = ry sin(2 theta_i), theta_i = 2 pi / T (t + i T / n) (4.22)."""
    _check(n, rx=rx, ry=ry, period=period)
    shift = np.arange(n) * period / n  # object i runs i T / n ahead

    def at(t: float | np.ndarray) -> np.ndarray:  # (n, 2) at a time, (m, n, 2) at times (m,)
        th = 2 * np.pi / period * (np.asarray(t, float)[..., None] + shift)
        out = np.empty(th.shape + (2,))
        out[..., 0] = rx * np.cos(th)
        out[..., 1] = ry * np.sin(2 * th)
        return out

    return Trajectory("infinity", n, at, {"rx": rx, "ry": ry, "period": period}, many=at)


def double_link(n: int, r1: float = 0.030, r2: float = 0.020, period: float = 60.0, ratio: float = 3.0) -> Trajectory:
    """The end of a two-link arm (4.23): link 1 of radius r1 and period T1 = ``period``,
    link 2 of radius r2 and period T2 = T1 / ``ratio``, object i shifted by i T2 / n."""
    _check(n, r1=r1, r2=r2, period=period, ratio=ratio)
    T1, T2 = period, period / ratio
    shift = np.arange(n) * T2 / n  # object i runs i T2 / n ahead on the second link

    def at(t: float | np.ndarray) -> np.ndarray:  # (n, 2) at a time, (m, n, 2) at times (m,)
        t = np.asarray(t, float)[..., None]
        a1 = 2 * np.pi / T1 * t
        a2 = 2 * np.pi / T2 * (t + shift)
        out = np.empty(a2.shape + (2,))
        out[..., 0] = r1 * np.cos(a1) + r2 * np.cos(a2)
        out[..., 1] = r1 * np.sin(a1) + r2 * np.sin(a2)
        return out

    return Trajectory("double-link", n, at, {"r1": r1, "r2": r2, "period": period, "ratio": ratio}, many=at)


def hold(n: int, positions: Sequence[Sequence[float]] | None = None, radius: float = 0.030) -> Trajectory:
    """Fixed positions; by default a regular polygon of ``radius``."""
    if positions is None:
        a = 2 * np.pi * np.arange(n) / n
        pos = np.column_stack([radius * np.cos(a), radius * np.sin(a)]) if n > 1 else np.zeros((1, 2))
    else:
        pos = np.array(positions, float).reshape(n, 2)

    return Trajectory("hold", n, lambda t: pos.copy(), {"positions": pos.tolist()},
                      many=lambda ts: np.broadcast_to(pos, (len(ts),) + pos.shape).copy())


def switching(parts: Sequence[tuple[float, Trajectory]], blend: float = 4.0) -> Trajectory:
    """Follow ``parts[k][1]`` from time ``parts[k][0]`` on (figure 4.7d).

    At each switch the reference moves from the old trajectory to the new one over ``blend``
    seconds (a smooth-step mix of the two), so that no ball is asked to jump 80 mm at once;
    ``blend = 0`` switches abruptly.
    """
    if not parts or parts[0][0] != 0:
        raise ConfigError("a switching trajectory starts with a part at t = 0")
    starts = [p[0] for p in parts]
    if any(b <= a for a, b in zip(starts, starts[1:])):
        raise ConfigError("switching times must increase")
    if blend < 0:
        raise ConfigError("blend must be >= 0 s")
    n = parts[0][1].n

    def fn(t: float) -> np.ndarray:
        k = max(int(np.searchsorted(starts, t, side="right") - 1), 0)
        new = parts[k][1](t)
        if k == 0 or blend == 0 or t - starts[k] >= blend:
            return new
        s = (t - starts[k]) / blend
        w = s * s * (3 - 2 * s)
        return (1 - w) * parts[k - 1][1](t) + w * new

    return Trajectory("switching", n, fn, {"parts": [(s, p.name) for s, p in parts], "blend": blend})


