"""References changed at run time: an operator holds objects where they point, or switches the
trajectory, without the controllers knowing.

A :class:`HeldTrajectory` is a :class:`~acouman.control.trajectories.Trajectory` (the sphere
and triangle controllers consult theirs through their one ``trajectory`` attribute) whose
positions are the base trajectory's except for the objects an operator holds, which stay at
their held positions (zero velocity and acceleration follow from the central differences).
The period's cost is one ``np.where`` over (n, d), no per-object loop.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .trajectories import Trajectory

__all__ = ["HeldTrajectory", "install_override"]


class HeldTrajectory(Trajectory):
    """``base`` with some objects held at fixed positions.

    Parameters
    ----------
    base : Trajectory
        What every object not held follows; replace it with :meth:`switch`.
    dims : int
        Pose dimensions (2: x, y; 3: x, y, theta). A hold sets x and y; theta, where there is
        one, follows the base.
    """

    def __init__(self, base: Trajectory, dims: int = 2) -> None:
        self.base = base
        self.dims = dims
        self.held = np.zeros(base.n, bool)
        self._at = np.zeros((base.n, dims))
        self._mask = np.zeros((base.n, dims), bool)
        super().__init__(base.name, base.n, self._positions, dict(base.params))

    def _positions(self, t: float) -> np.ndarray:
        return np.where(self._mask, self._at, self.base.fn(t))

    def hold(self, i: int, x: float, y: float) -> None:
        """Hold object ``i`` at (x, y) m from now on."""
        if not 0 <= i < self.n:
            raise InputError(f"object {i} does not exist (0..{self.n - 1})")
        if not (np.isfinite(x) and np.isfinite(y)):
            raise InputError("a held position must be finite")
        at, mask = self._at.copy(), self._mask.copy()  # swapped whole: a reader never sees half a hold
        at[i, :2] = (x, y)
        mask[i, :2] = True
        self._at, self._mask = at, mask
        self.held = mask[:, 0].copy()

    def release(self, i: int | None = None) -> None:
        """Let object ``i`` (every object when None) follow the base trajectory again."""
        mask = self._mask.copy()
        if i is None:
            mask[:] = False
        else:
            mask[i] = False
        self._mask = mask
        self.held = mask[:, 0].copy()

    def switch(self, base: Trajectory) -> None:
        """Follow ``base`` from now on (the holds stay)."""
        if base.n != self.n:
            raise InputError(f"the new trajectory has {base.n} objects, the run {self.n}")
        self.base = base
        self.name, self.params = base.name, dict(base.params)


def install_override(controller: object) -> HeldTrajectory | None:
    """Wrap ``controller.trajectory`` in a :class:`HeldTrajectory` (once) and return it; None
    when the controller follows no trajectory (assembly plans its own references)."""
    traj = getattr(controller, "trajectory", None)
    if traj is None:
        return None
    if isinstance(traj, HeldTrajectory):
        return traj
    dims = int(getattr(controller, "pose_dims", 2))
    wrapped = HeldTrajectory(traj, dims)
    controller.trajectory = wrapped  # type: ignore[attr-defined]
    return wrapped
