"""The edges of the loop: where poses come from, where phases go, how time passes.

The loop (:class:`acouman.runtime.loop.Loop`) is the same on the real rig and on the simulated
rig; only its edges differ. The real rig's are :class:`acouman.runtime.rig.RigEdges`; the
simulated rig's live in :mod:`acouman.simrig.edges`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["Edges"]


class Edges(Protocol):
    """What the loop needs from the world, once per period, in this order: :meth:`measure`,
    :meth:`command`, :meth:`apply`, :meth:`truth`, :meth:`advance`; :meth:`off` on every exit."""

    def measure(self) -> np.ndarray:
        """Poses as the sensor reports them now, in world coordinates: (n, 2) x, y for balls,
        (n, 3) x, y, theta (m, rad) for planar objects; NaN rows for missed objects."""

    def command(self, u: np.ndarray) -> None:
        """The controller's inputs of this period, (n, m). Only the simulated rig's idealised
        actuator uses them; real edges ignore them."""

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        """Send the period's phases (whole degrees) and duties; True when every generator
        board acknowledged (and the trigger, where there is one, was pulsed)."""

    def truth(self) -> np.ndarray | None:
        """The true poses where they are known (the simulated rig), else None."""

    def advance(self, period: float) -> None:
        """Let one period pass: the simulated rig integrates its plant; on the real rig time
        passes by itself."""

    #: periods in a row without every board's acknowledgement after which the loop stops
    #: (None: never)
    stop_after_failed: int | None

    def report(self) -> dict:
        """What the edges measured over the run, for its summary: the generators' periods sent,
        acknowledged and applied, the periods each board failed, each board's switch-off
        (empty where there are no boards)."""

    def off(self) -> bool:
        """Switch every output off (duty 0) and release the edges; True only when it was
        measured that every board's outputs are off (every board acknowledged duty 0 on every
        channel, or its recorded outputs say so)."""
