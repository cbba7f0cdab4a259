"""The operator's commands, checked as the command line checks its options and built, off the
loop's thread, into callables the loop runs between periods (:class:`~acouman.runtime.operator.OperatorPort`).

Every check raises :class:`~acouman.errors.InputError` with a one-line message, which the
console shows on the page; nothing unchecked reaches the loop.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from ..array import AMPLITUDE_CAP, DEFAULT_OBJECT_PLANE_Z
from ..control.assembly import MANIPULATION_HALF_WIDTH
from ..control.override import HeldTrajectory
from ..control.planar import orbit
from ..control.trajectories import Trajectory
from ..errors import AcoumanError, InputError
from ..experiments.tasks import make_trajectory
from ..runtime.operator import PointTarget

__all__ = ["POOL_HALF_WIDTH", "CONSOLE_TRAJECTORIES", "number", "position", "amplitude", "trajectory_period",
           "build_trajectory", "hold_command", "release_command", "trajectory_command", "point_command",
           "mode_command"]

#: Half the side of the area a target may be set in, m: the manipulation area (100 x 100 mm).
POOL_HALF_WIDTH = MANIPULATION_HALF_WIDTH
#: The trajectories the page offers.
CONSOLE_TRAJECTORIES = ("infinity", "double-link", "orbit")

Command = Callable[[Any], None]


def number(value: Any, name: str) -> float:
    """``value`` as a finite float, or a one-line error naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise InputError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except ValueError:
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{name} must be finite, got {value!r}")
    return v


def position(x: Any, y: Any) -> tuple[float, float]:
    """A target (x, y) in m, inside the pool's manipulation area."""
    xv, yv = number(x, "x"), number(y, "y")
    h = POOL_HALF_WIDTH
    if abs(xv) > h or abs(yv) > h:
        raise InputError(f"target ({xv * 1e3:.1f}, {yv * 1e3:.1f}) mm is outside the pool's "
                         f"{2 * h * 1e3:.0f} x {2 * h * 1e3:.0f} mm manipulation area")
    return xv, yv


def amplitude(value: Any) -> float:
    """A pressure amplitude in Pa, positive and at most the cap."""
    a = number(value, "amplitude")
    if not 0 < a <= AMPLITUDE_CAP:
        raise InputError(f"amplitude must be in (0, {AMPLITUDE_CAP:g}] Pa, got {a:g} Pa")
    return a


def trajectory_period(value: Any) -> float:
    """A trajectory's period in s, 2 to 600."""
    T = number(value, "period")
    if not 2.0 <= T <= 600.0:
        raise InputError(f"period must be between 2 and 600 s, got {T:g} s")
    return T


def _object(value: Any, n: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
        raise InputError(f"object must be an integer, got {value!r}")
    i = int(value)
    if not 0 <= i < n:
        raise InputError(f"object {i} does not exist: the run has {n} (0..{n - 1})")
    return i


def build_trajectory(name: Any, period: Any, n: int, dims: int) -> Trajectory:
    """Infinity, Double link or orbit of ``n`` objects with the period ``period`` (s); for
    balls (``dims`` 2) the orbit's positions only."""
    if name not in CONSOLE_TRAJECTORIES:
        raise InputError(f"unknown trajectory {name!r}; choose {', '.join(CONSOLE_TRAJECTORIES)}")
    T = trajectory_period(period)
    if name == "orbit":
        centres = np.zeros((n, 2)) if n == 1 else np.column_stack([np.linspace(-0.03, 0.03, n), np.zeros(n)])
        orb = orbit(n, 0.025 if n == 1 else 0.012, T, T, centres)
        if dims == 3:
            return orb
        return Trajectory("orbit", n, lambda t: orb(t)[:, :2], {"period": T})
    if dims != 2:
        raise InputError(f"{name} is a trajectory for balls; triangles follow an orbit")
    return make_trajectory(name, n, T)


def _held(held: HeldTrajectory | None) -> HeldTrajectory:
    if held is None:
        raise InputError("this task plans its own references: no target can be set")
    return held


def hold_command(held: HeldTrajectory | None, obj: Any, x: Any, y: Any) -> Command:
    """Hold object ``obj`` at (x, y) (hold mode)."""
    h = _held(held)
    i = _object(obj, h.n)
    xv, yv = position(x, y)
    return lambda loop: h.hold(i, xv, yv)


def release_command(held: HeldTrajectory | None, obj: Any = None) -> Command:
    """Let object ``obj`` (every object when None) follow the trajectory again."""
    h = _held(held)
    i = None if obj is None else _object(obj, h.n)
    return lambda loop: h.release(i)


def trajectory_command(held: HeldTrajectory | None, name: Any, period: Any) -> Command:
    """Follow another trajectory (the holds are released)."""
    h = _held(held)
    traj = build_trajectory(name, period, h.n, h.dims)

    def apply(loop: Any) -> None:
        h.release()
        h.switch(traj)

    return apply


def point_command(x: Any, y: Any, amp: Any, criteria: dict[str, str]) -> Command:
    """Drive one high-pressure point of ``amp`` Pa at (x, y) in the object plane instead of the
    controller's targets."""
    if "amplitude" not in criteria:
        raise InputError("this task's field shaper has no amplitude criterion: no pressure point")
    xv, yv = position(x, y)
    p = PointTarget(xv, yv, DEFAULT_OBJECT_PLANE_Z, amplitude(amp))

    def apply(loop: Any) -> None:
        loop.operator.point = p

    return apply


def point_off_command() -> Command:
    """Back to the controller's targets."""

    def apply(loop: Any) -> None:
        loop.operator.point = None

    return apply


def mode_command(mode: Any, make_controller: Callable[[str], Any] | None, current: str,
                 criteria: dict[str, str] | None = None) -> Command:
    """Switch the sphere controller between amplitude and gradient mode: a new controller of
    that mode, on the same (held) trajectory, replaces the loop's between two periods (its
    estimator starts again from the next measurement)."""
    if mode not in ("amplitude", "gradient"):
        raise InputError(f"mode must be amplitude or gradient, got {mode!r}")
    if make_controller is None:
        raise InputError("only the sphere task has an amplitude and a gradient mode")
    if criteria is not None and mode not in criteria:
        raise InputError(f"this run's field shaper has no {mode} criterion")
    try:
        ctrl = make_controller(mode)
    except AcoumanError as exc:
        raise InputError(str(exc)) from None

    def apply(loop: Any) -> None:
        loop.operator.point = None
        loop.controller = ctrl

    return apply
