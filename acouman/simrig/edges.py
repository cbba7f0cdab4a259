"""The simulated rig's edges of the loop: the plant and camera, behind emulated generator boards or not."""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from ..phases import degrees_to_phases
from .cameras import SimulatedCamera
from .plants import SpherePlant


class SimulatedRig:
    """The edges of the loop in simulation: a camera on a plant that feels the applied field."""

    def __init__(self, plant: SpherePlant, camera: SimulatedCamera) -> None:
        self.plant = plant
        self.camera = camera
        self.applied = np.zeros(plant.array.n)
        self.duties = np.zeros(plant.array.n, dtype=int)  # power-up: every output off
        self.switched_off = False

    def measure(self) -> np.ndarray:
        return self.camera.observe(self.plant.pose)

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        self.applied = np.radians(np.asarray(phases_deg, float))
        self.duties = np.asarray(duties).copy()
        self.switched_off = False
        return True

    def command(self, u: np.ndarray) -> None:
        self.plant.command(u)

    def advance(self, period: float) -> None:
        self.plant.step_driven(self.applied, self.duties, period)

    def truth(self) -> np.ndarray:
        return self.plant.pose.copy()

    def off(self) -> None:
        self.duties = np.zeros_like(self.duties)
        self.switched_off = True


class PortsRig(SimulatedRig):
    """The simulated plant and camera with the phases also sent to external generator ports
    (real boards on a bench, or another emulator) in standalone mode; the plant feels the
    phases as sent and the log records whether the boards acknowledged."""

    def __init__(self, plant: SpherePlant, camera: SimulatedCamera, ports: list[str]) -> None:
        from ..runtime.generators import GeneratorBus

        super().__init__(plant, camera)
        self.bus = GeneratorBus(ports, trigger=None, n_transducers=plant.array.n)
        try:
            self.bus.off()
        except Exception:
            self.bus.close()
            raise

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        super().apply(phases_deg, duties)
        return self.bus.send(phases_deg, duties).ok

    def off(self) -> None:
        super().off()
        try:
            self.bus.off()
        finally:
            self.bus.close()


GENERATOR_KINDS = ("emulated", "direct", "ports")


def simulated_edges(kind: str, plant, camera, ports: list[str] | None = None):
    """The edges of a simulated run: ``emulated`` (the default: the phases cross real
    pseudo-terminal serial ports to four emulated boards in their own process, and the plant
    feels what they acknowledged), ``direct`` (the plant takes the phases as sent, no serial
    path: faster), or ``ports`` (also drive external ports, boards in standalone mode)."""
    if kind == "direct":
        return SimulatedRig(plant, camera)
    if kind == "emulated":
        from .edges import ProcessEmulatedRig

        return ProcessEmulatedRig(plant, camera)
    if kind == "ports":
        if not ports:
            raise ConfigError("generators = ports needs generator_ports")
        return PortsRig(plant, camera, list(ports))
    raise ConfigError(f"generators must be one of {', '.join(GENERATOR_KINDS)}, got {kind!r}")


class EmulatedRig:
    """The simulated rig behind emulated generators: phases go over pseudo-terminal serial
    ports to four emulated boards, and the plant feels what the boards then drive."""

    def __init__(self, plant, camera, boards: int = 4, faults=None, attempts: int = 3) -> None:
        from ..runtime.emulator import GeneratorEmulator
        from ..runtime.generators import GeneratorBus

        self.plant, self.camera = plant, camera
        self.emulator = GeneratorEmulator(boards, chained=True, faults=faults)
        self.bus = GeneratorBus(self.emulator.paths, trigger=self.emulator.trigger, attempts=attempts,
                                n_transducers=plant.array.n)
        self.bus.discover()
        self.bus.off()  # outputs off at start
        self.failed_periods = 0

    def measure(self) -> np.ndarray:
        return self.camera.observe(self.plant.pose)

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        rep = self.bus.send(phases_deg, duties)
        if not rep.ok:
            self.failed_periods += 1
        return rep.ok

    def _driven(self) -> tuple[np.ndarray, np.ndarray]:
        out = self.emulator.outputs()
        ph = np.concatenate([o[0] for o in out])[: self.plant.array.n]
        du = np.concatenate([o[1] for o in out])[: self.plant.array.n]
        return ph, du

    def command(self, u: np.ndarray) -> None:
        self.plant.command(u)

    def advance(self, period: float) -> None:
        ph, du = self._driven()
        self.plant.step_driven(degrees_to_phases(ph), du, period)

    def truth(self) -> np.ndarray:
        return self.plant.pose.copy()

    def off(self) -> None:
        try:
            self.bus.off()
            self.final_outputs_off = self.outputs_off()
        finally:
            self.bus.close()
            self.emulator.close()

    def outputs_off(self) -> bool:
        return all(sum(o[1]) == 0 for o in self.emulator.outputs())


class ProcessEmulatedRig:
    """The simulated rig behind emulated generators running in their own process (standalone
    mode, no trigger line): every period crosses real pseudo-terminal serial ports, without the
    emulator's threads competing with the loop for the interpreter. The plant feels the phases
    the boards acknowledged; the boards are switched off at the end and their final outputs
    checked."""

    def __init__(self, plant, camera, boards: int = 4, attempts: int = 3, faults: dict | None = None) -> None:
        from ..runtime.emulator import EmulatorProcess
        from ..runtime.generators import GeneratorBus

        self.plant, self.camera = plant, camera
        self._proc = EmulatorProcess(boards, faults)
        paths = self._proc.paths
        self.bus = GeneratorBus(paths, trigger=None, attempts=attempts, n_transducers=plant.array.n)
        self.bus.discover()
        self.bus.off()
        self.applied = np.zeros(plant.array.n)
        self.duties = np.zeros(plant.array.n, dtype=int)
        self.failed_periods = 0
        self.final_outputs_off = False

    def measure(self) -> np.ndarray:
        return self.camera.observe(self.plant.pose)

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        rep = self.bus.send(phases_deg, duties)
        if rep.ok:
            self.applied = degrees_to_phases(phases_deg)
            self.duties = np.asarray(duties).copy()
        else:
            self.failed_periods += 1
        return rep.ok

    def command(self, u: np.ndarray) -> None:
        self.plant.command(u)

    def advance(self, period: float) -> None:
        self.plant.step_driven(self.applied, self.duties, period)

    def truth(self) -> np.ndarray:
        return self.plant.pose.copy()

    def off(self) -> None:
        try:
            self.bus.off()
        finally:
            self.bus.close()
            outs = self._proc.stop()
            self.final_outputs_off = outs is not None and all(sum(o[1]) == 0 for o in outs)


