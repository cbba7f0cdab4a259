"""The simulated rig's edges of the loop: a camera on a plant that feels the field of the phases
it is driven with, behind emulated generator boards (the default), directly, or behind
external generator ports.

Every class implements :class:`acouman.runtime.edges.Edges`, so the loop that runs the real
rig runs the simulated one unchanged.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config import GENERATOR_KINDS
from ..errors import ConfigError
from ..phases import degrees_to_phases
from ..runtime.emulator import EmulatorProcess
from ..runtime.generators import GeneratorBus

__all__ = ["GENERATOR_KINDS", "DirectEdges", "EmulatedEdges", "PortsEdges", "simulated_edges"]


class _PlantEdges:
    """Measure through the camera, drive the plant with what the boards took, report the truth."""

    stop_after_failed: int | None = None  # a simulated run goes on through failed periods

    def __init__(self, plant: Any, camera: Any) -> None:
        self.plant = plant
        self.camera = camera
        self.applied = np.zeros(plant.array.n)
        self.duties = np.zeros(plant.array.n, dtype=np.int64)  # power-up: every output off

    def measure(self) -> np.ndarray:
        return self.camera.observe(self.plant.pose)

    def command(self, u: np.ndarray) -> None:
        """The plant's idealised actuator (``actuator = "model"``) takes the inputs themselves."""
        self.plant.command(u)

    def _take(self, phases_deg: np.ndarray, duties: np.ndarray) -> None:
        self.applied = degrees_to_phases(phases_deg)
        self.duties = np.asarray(duties).copy()

    def truth(self) -> np.ndarray:
        return self.plant.pose.copy()

    def advance(self, period: float) -> None:
        self.plant.step_driven(self.applied, self.duties, period)

    def report(self) -> dict:
        """No boards behind the plant: nothing to report."""
        return {}


class DirectEdges(_PlantEdges):
    """No serial path: the plant takes the phases and duties as sent (the fastest)."""

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        self._take(phases_deg, duties)
        return True

    def off(self) -> bool:
        """The plant's duties set to 0; measured as the plant's own duties."""
        self.duties = np.zeros_like(self.duties)
        return bool(np.all(self.duties == 0))


class EmulatedEdges(_PlantEdges):
    """The phases cross real pseudo-terminal serial ports to emulated boards running in their
    own process (standalone mode, no trigger line); the plant feels the phases the boards
    acknowledged. At the end the boards are switched off and their final outputs read back."""

    def __init__(self, plant: Any, camera: Any, boards: int = 4, attempts: int = 3,
                 faults: dict | None = None) -> None:
        super().__init__(plant, camera)
        self._proc = EmulatorProcess(boards, faults)
        try:
            self.bus = GeneratorBus(self._proc.paths, trigger=None, attempts=attempts, n_transducers=plant.array.n)
            self.bus.discover()
            self.bus.off()
        except Exception:
            self._proc.stop()
            raise
        #: the boards' final (phases, duties) as they reported them, after :meth:`off`
        self.final_outputs: list | None = None

    def report(self) -> dict:
        return self.bus.report()

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        ok = self.bus.send(phases_deg, duties).ok
        if ok:
            self._take(phases_deg, duties)
        return ok

    def off(self) -> bool:
        """Duty 0 to every board; True when every board acknowledged it and the boards' own
        final outputs have every duty at 0."""
        acked = False
        try:
            acked = self.bus.off()
        finally:
            self.bus.close()
            self.final_outputs = self._proc.stop(wait=False)  # read back; the child exits on its own
        if acked:
            self.duties = np.zeros_like(self.duties)
        outs = self.final_outputs
        return bool(acked and outs is not None and all(sum(o[1]) == 0 for o in outs))


class PortsEdges(_PlantEdges):
    """The simulated plant and camera, with the phases also sent to external generator ports
    (boards on a bench, or another emulator) in standalone mode; the plant feels the phases as
    sent, and the log records whether the boards acknowledged."""

    def __init__(self, plant: Any, camera: Any, ports: list[str]) -> None:
        super().__init__(plant, camera)
        self.bus = GeneratorBus(ports, trigger=None, n_transducers=plant.array.n)
        try:
            self.bus.off()
        except Exception:
            self.bus.close()
            raise

    def report(self) -> dict:
        return self.bus.report()

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        self._take(phases_deg, duties)
        return self.bus.send(phases_deg, duties).ok

    def off(self) -> bool:
        """Duty 0 to every board; True when every board acknowledged it."""
        self.duties = np.zeros_like(self.duties)
        try:
            return bool(self.bus.off())
        finally:
            self.bus.close()


def simulated_edges(kind: str, plant: Any, camera: Any, ports: list[str] | None = None) -> _PlantEdges:
    """The edges of a simulated run: ``emulated`` (the default: four emulated boards on
    pseudo-terminals in their own process), ``direct`` (no serial path) or ``ports`` (also
    drive external ports, boards in standalone mode)."""
    if kind == "direct":
        return DirectEdges(plant, camera)
    if kind == "emulated":
        return EmulatedEdges(plant, camera)
    if kind == "ports":
        if not ports:
            raise ConfigError("generators = ports needs generator_ports")
        return PortsEdges(plant, camera, list(ports))
    raise ConfigError(f"generators must be one of {', '.join(GENERATOR_KINDS)}, got {kind!r}")
