"""The assembly task's controller (thesis 6.1): each period the supervisor turns the estimated
poses into references, and the triangle controller turns those into field targets."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..shaping import FieldTargets
from .assembly import AssemblySupervisor, Formation, PlannerConfig
from .planar import TriangleController, TriangleControllerConfig
from .triangles import LookupTable

__all__ = ["AssemblyController"]


class AssemblyController:
    """The triangle controller steered by an :class:`~acouman.control.assembly.AssemblySupervisor`.

    Parameters
    ----------
    formation : Formation
    config : TriangleControllerConfig
        The controller of every triangle (its ``qr_scale`` is the MPC's orientation-weight
        factor while the formation is open).
    planner : PlannerConfig
    assign, rotation_cost
        How the supervisor assigns goals to objects (see the supervisor).
    qr_scale_assembled : float or None
        The MPC's orientation-weight factor while every triangle is at its goal (None: keep
        ``config.qr_scale``); the weights change only when the formation closes or opens.
    table : LookupTable, optional
        Default: the table of the formation's triangle.
    """

    pose_dims = 3

    def __init__(self, formation: Formation, config: TriangleControllerConfig, planner: PlannerConfig,
                 assign: str = "nearest", rotation_cost: float = 0.03, qr_scale_assembled: float | None = None,
                 table: LookupTable | None = None) -> None:
        self.formation = formation
        self.supervisor = AssemblySupervisor(formation, planner, assign=assign, rotation_cost=rotation_cost)
        self.triangles = TriangleController(formation.n, table=table or LookupTable(formation.triangle),
                                            config=config, trajectory=self.supervisor.reference)
        self.n = formation.n
        self.qr_scale_assembled = qr_scale_assembled
        self._closed = False

    @property
    def estimate(self) -> np.ndarray:
        return self.triangles.estimate

    @property
    def reference(self) -> np.ndarray:
        return self.triangles.reference

    @property
    def estimate_s(self) -> float:
        return self.triangles.estimate_s

    def step(self, measured: np.ndarray, t: float) -> FieldTargets:
        """Estimate, plan the references, then control every triangle towards them."""
        tri = self.triangles
        est = tri.update(measured)
        self.supervisor.plan(t, est)
        scale = self.qr_scale_assembled
        if tri.config.controller == "mpc" and scale is not None and self.supervisor.closed() != self._closed:
            self._closed = self.supervisor.closed()
            for planner in tri.planners:
                planner.scale_orientation_weight(scale / tri.config.qr_scale if self._closed else 1.0)
        return tri.targets(*tri.control(t))

    def coast(self, periods: int) -> None:
        """The triangles' estimators predict across ``periods`` periods (the plan waits)."""
        self.triangles.coast(periods)

    def record(self) -> dict[str, np.ndarray]:
        """The goal (n, 3), goal index (n,; -1 before the assignment) and stage (n,) of each object."""
        sup = self.supervisor
        slot = sup.slot if sup.slot is not None else np.full(self.n, -1)
        return {"goal": sup.goals_of_objects(), "slot": slot.copy(), "stage": sup.stage_of_objects()}

    def describe(self) -> dict[str, Any]:
        return {**self.triangles.describe(), "qr_scale_assembled": self.qr_scale_assembled}
