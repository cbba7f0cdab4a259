"""The control loop shared by the rig and the simulated rig: measure, estimate, control, shape
the field, quantise, send, log. Only the edges (where positions come from, where phases go,
how time passes) differ between the two."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from ..array import AMPLITUDE_CAP
from ..control.spheres import SphereController
from ..control.trajectories import Trajectory
from ..phases import degrees_to_phases, quantise_phases
from ..phases import duties as duty_values
from ..shaping import FieldShaper
from .log import RunLog

__all__ = ["Edges", "SphereLoop", "LoopStats"]


class Edges(Protocol):
    """What a loop needs from the world."""

    def measure(self) -> np.ndarray:
        """Positions (n, 2) as the sensor reports them now (NaN for a missed object)."""

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        """Send phases and duties; True when every generator acknowledged and was triggered."""

    def advance(self, period: float) -> None:
        """Let one period pass (the simulated rig integrates its plant)."""

    def truth(self) -> np.ndarray | None:
        """True positions (n, 2) where known (simulation), else None."""

    def off(self) -> None:
        """Switch every output off (duty 0)."""


@dataclass
class LoopStats:
    """Per-period compute times and deadline accounting."""

    period: float
    compute_s: list[float] = field(default_factory=list)
    overruns: int = 0

    def add(self, seconds: float) -> None:
        self.compute_s.append(seconds)
        if seconds > self.period:
            self.overruns += 1

    def percentiles(self) -> dict[str, float]:
        c = np.array(self.compute_s) * 1e3
        if c.size == 0:
            return {"compute_ms_p50": float("nan"), "compute_ms_p99": float("nan"), "compute_ms_max": float("nan")}
        return {"compute_ms_p50": float(np.percentile(c, 50)), "compute_ms_p99": float(np.percentile(c, 99)),
                "compute_ms_max": float(c.max())}


class SphereLoop:
    """Closed-loop manipulation of floating spheres, one period per :meth:`step`."""

    def __init__(self, controller: SphereController, shaper: FieldShaper, reference: Trajectory, edges: Edges,
                 log: RunLog, period: float) -> None:
        self.controller = controller
        self.shaper = shaper
        self.reference = reference
        self.edges = edges
        self.log = log
        self.period = period
        self.stats = LoopStats(period)
        self.k = 0
        n = controller.n
        self._duties = duty_values(shaper.array.enabled)
        self._nan_points = np.full((n, 3), np.nan)
        self.messages: list[str] = []
        # simulated edges also take the input itself (their idealised actuator uses it)
        self._command = getattr(edges, "command", None)

    def step(self) -> None:
        """One control period."""
        n = self.controller.n
        t = self.k * self.period
        t0 = time.perf_counter()
        measured = self.edges.measure()
        ref = self.reference(t)
        vref = self.reference.velocity(t)
        aref = self.reference.acceleration(t)
        targets = self.controller.step(measured, ref, vref, aref)
        if self._command is not None:
            self._command(targets.u)
        if targets.mode == "amplitude":
            vals = np.minimum(targets.amplitudes, AMPLITUDE_CAP)  # the cap holds whatever happens upstream
            out = self.shaper.solve("amplitude", targets.points, vals)
        else:
            vals = targets.gradients
            out = self.shaper.solve("gradient", targets.points, vals)
        deg = quantise_phases(out["phases"])
        compute = time.perf_counter() - t0
        acked = self.edges.apply(deg, self._duties)
        self.stats.add(compute)
        if out["message"]:
            self.messages.append(f"t={t:.2f}s: {out['message']}")
        truth = self.edges.truth()
        points = self._nan_points.copy()
        points[targets.objects] = targets.points
        amps = np.full(n, np.nan)
        grads = np.full((n, 2), np.nan)
        if targets.mode == "amplitude":
            amps[targets.objects] = vals
        else:
            grads[targets.objects] = vals
        self.log.record(
            t=t, phases=degrees_to_phases(deg), phases_deg=deg.astype(np.int16), points=points, amplitudes=amps,
            gradients=grads, reference=ref, measured=measured,
            true=truth if truth is not None else np.full((n, 2), np.nan),
            estimate=self.controller.estimate[:, :, 1], u=targets.u, compute_s=compute,
            solve_ok=out["ok"], solve_iterations=out["iterations"], generator_ok=acked,
        )
        self.edges.advance(self.period)
        self.k += 1

    def run(self, periods: int, progress: Callable[[int], None] | None = None) -> None:
        """Run ``periods`` periods; outputs are switched off and the log written on every exit."""
        from threadpoolctl import threadpool_limits

        try:
            # The loop's matrices are small (at most 256 x 48): a second BLAS thread only adds
            # synchronisation (measured 20 % slower here), and on the rig the core is shared.
            with threadpool_limits(limits=1, user_api="blas"):
                for _ in range(periods):
                    self.step()
                    if progress is not None:
                        progress(1)
        finally:
            try:
                self.edges.off()
                self.log.static["outputs_off_at_exit"] = np.array(True)
            finally:
                self.log.flush(complete=self.k >= periods)
