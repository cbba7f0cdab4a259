"""The protocol every controller implements: measured poses in, one :class:`FieldTargets` out."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from ..shaping import FieldTargets

__all__ = ["Controller"]

class Controller(Protocol):
    """One task's controller: estimator, control law and field targets for ``n`` objects.

    After :meth:`step`, ``reference`` and ``estimate`` hold the period's reference and
    estimated poses, (n, pose_dims) each, and ``estimate_s`` the time the estimator took (s).
    """

    n: int
    pose_dims: int
    reference: np.ndarray
    estimate: np.ndarray
    estimate_s: float

    def step(self, measured: np.ndarray, t: float) -> FieldTargets:
        """Measured poses (n, pose_dims; NaN rows missed) at loop time ``t`` (s) -> targets."""

    def describe(self) -> dict[str, Any]:
        """The controller's settings, for the run log."""

    def record(self) -> dict[str, np.ndarray]:
        """Task-specific values of this period for the run log (empty for most tasks)."""

    def coast(self, periods: int) -> None:
        """``periods`` control periods passed without a step (a paced loop's overrun): the
        estimator predicts across them with the inputs held, as the boards held the field."""
