"""The rig runtime: configuration, the real-time ticker, the edges of the real rig, the
simulated rig behind emulated generators, the trigger, and the channel-mapping procedure.

``acouman run --config rig.toml`` drives the real rig; ``acouman run`` alone runs the
simulated rig through the generator emulator on pseudo-terminals, so that every period
crosses the real serial path.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from ..errors import ConfigError
from ..phases import degrees_to_phases
from .tomlfile import read_toml

__all__ = ["Ticker", "RigConfig", "load_rig_config", "GpiodTrigger", "make_trigger", "EmulatedRig", "RigEdges",
           "channel_map_steps"]


class Ticker:
    """Fixed-rate pacing on a grid of deadlines ``t0 + k * period``.

    A period that ends past its deadline is counted as an overrun and the grid is kept (the
    next deadline is the next grid point in the future): the rate is never silently stretched.
    """

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.period, self.clock, self.sleep = period, clock, sleep
        self.t0 = clock()
        self.k = 0
        self.overruns = 0
        self.late: list[float] = []

    def wait(self) -> None:
        self.k += 1
        deadline = self.t0 + self.k * self.period
        now = self.clock()
        if now > deadline:
            self.overruns += 1
            self.late.append(now - deadline)
            self.k = int((now - self.t0) // self.period) + 1
            deadline = self.t0 + self.k * self.period
        self.sleep(max(0.0, deadline - self.clock()))


class GpiodTrigger:
    """The shared TRIGGER line on a Raspberry Pi GPIO, through libgpiod (the ``gpiod`` package):
    a low pulse of ``pulse`` seconds (the boards' G15 pin is pulled up)."""

    def __init__(self, chip: str, line: int, pulse: float = 5e-6) -> None:
        try:
            import gpiod  # noqa: F401
        except ImportError:
            raise ConfigError("trigger 'gpiod' needs the gpiod package (pip install gpiod) and a GPIO chip") from None
        import gpiod
        from gpiod.line import Direction, Value

        self._value = Value
        try:
            self._request = gpiod.request_lines(
                chip, consumer="acouman-trigger",
                config={line: gpiod.LineSettings(direction=Direction.OUTPUT, output_value=Value.ACTIVE)})
        except OSError as exc:
            raise ConfigError(f"cannot claim GPIO line {line} on {chip}: {exc}") from None
        self.line, self.pulse = line, pulse

    def __call__(self) -> None:
        self._request.set_value(self.line, self._value.INACTIVE)
        time.sleep(self.pulse)
        self._request.set_value(self.line, self._value.ACTIVE)


def make_trigger(spec: str) -> Callable[[], None] | None:
    """``none`` (standalone boards) or ``gpiod:/dev/gpiochip0:17``."""
    if spec == "none":
        return None
    if spec.startswith("gpiod:"):
        try:
            _, chip, line = spec.split(":")
            return GpiodTrigger(chip, int(line))
        except ValueError:
            raise ConfigError(f"trigger {spec!r}: expected gpiod:CHIP:LINE, e.g. gpiod:/dev/gpiochip0:17") from None
    raise ConfigError(f"trigger {spec!r}: use 'none' or gpiod:CHIP:LINE")


@dataclass
class RigConfig:
    """A rig, validated once at start. TOML tables: [generators], [positions], [run]."""

    ports: list[str]
    trigger: str = "none"
    attempts: int = 3
    timeout: float = 0.010
    board_map: str | None = None
    positions: str = "shm"
    calibration: str | None = None
    objects: int = 1
    mode: str = "amplitude"
    trajectory: str = "hold"
    period: float | None = None
    lost_after: int = 10
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.ports) < 1:
            raise ConfigError("[generators] ports: give at least one serial port")
        if self.attempts < 1:
            raise ConfigError("[generators] attempts must be at least 1")
        if not self.positions.startswith(("shm", "http")):
            raise ConfigError("[positions] source must be 'shm' or 'http://HOST:PORT/centers'")
        if self.mode not in ("amplitude", "gradient"):
            raise ConfigError("[run] mode must be amplitude or gradient")


def load_rig_config(path: str | Path) -> RigConfig:
    p = Path(path)
    d = read_toml(p, "rig config")
    known = {"generators": {"ports", "trigger", "attempts", "timeout", "board_map"},
             "positions": {"source", "calibration"},
             "run": {"objects", "mode", "trajectory", "period", "lost_after"}}
    for table, keys in d.items():
        if table not in known:
            raise ConfigError(f"{p}: unknown table [{table}]; use {', '.join(known)}")
        bad = set(keys) - known[table]
        if bad:
            raise ConfigError(f"{p}: [{table}] unknown key(s) {', '.join(sorted(bad))}")
    g, pos, run = d.get("generators", {}), d.get("positions", {}), d.get("run", {})
    if "ports" not in g:
        raise ConfigError(f"{p}: [generators] ports is required")
    return RigConfig(ports=list(g["ports"]), trigger=g.get("trigger", "none"), attempts=int(g.get("attempts", 3)),
                     timeout=float(g.get("timeout", 0.010)), board_map=g.get("board_map"),
                     positions=pos.get("source", "shm"), calibration=pos.get("calibration"),
                     objects=int(run.get("objects", 1)), mode=run.get("mode", "amplitude"),
                     trajectory=run.get("trajectory", "hold"), period=run.get("period"),
                     lost_after=int(run.get("lost_after", 10)))


class EmulatedRig:
    """The simulated rig behind emulated generators: phases go over pseudo-terminal serial
    ports to four emulated boards, and the plant feels what the boards then drive."""

    def __init__(self, plant, camera, boards: int = 4, faults=None, attempts: int = 3) -> None:
        from .emulator import GeneratorEmulator
        from .generators import GeneratorBus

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
        from .emulator import EmulatorProcess
        from .generators import GeneratorBus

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


class RigEdges:
    """The real rig: positions from the service (pixels -> world by the calibration), phases to
    the generator boards, real-time pacing."""

    def __init__(self, cfg: RigConfig, reader, calibration, bus) -> None:
        self.cfg, self.reader, self.calibration, self.bus = cfg, reader, calibration, bus
        self.failed_periods = 0

    def measure(self) -> np.ndarray:
        raw = self.reader.read()[:, :2]
        out = np.full((raw.shape[0], 2), np.nan)
        for i, (u, v) in enumerate(raw):
            if np.isfinite(u) and np.isfinite(v):
                out[i] = self.calibration.to_world(u, v)
        return out

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        rep = self.bus.send(phases_deg, duties)
        if not rep.ok:
            self.failed_periods += 1
        return rep.ok

    def advance(self, period: float) -> None:  # pacing is the ticker's
        pass

    def truth(self) -> None:
        return None

    def off(self) -> None:
        try:
            self.bus.off()
        finally:
            self.bus.close()


def channel_map_steps(n_transducers: int, bus) -> Iterator[int]:
    """Switch on one channel at a time (all phases 0) so that a rig owner can see which
    transducer answers; yields the transducer index before moving on; every output off at the end."""
    try:
        for i in range(n_transducers):
            duties = np.zeros(n_transducers, int)
            duties[i] = 180
            bus.send(np.zeros(n_transducers, int), duties)
            yield i
    finally:
        bus.off()


def run(config: str | Path | None, duration: float, out_dir: str | Path, seed: int = 0, paced: bool = True,
        progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """``acouman run``: the sphere loop on the real rig (``config``) or, without one, on the
    simulated rig behind emulated generators; paced at 25 Hz by a :class:`Ticker`."""
    import json

    from ..array import TransducerArray
    from ..control.spheres import SphereController, SphereControllerConfig
    from ..control.models import CONTROL_PERIOD
    from ..shaping import FieldShaper
    from .log import RunLog, sigterm_as_interrupt
    from .loop import SphereLoop
    from .sim import SimulatedCamera, SpherePlant
    from .simulate import make_trajectory, start_positions, summarise

    array = TransducerArray.acouman16()
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if config is None:
        n, mode, trajectory = 3, "amplitude", "infinity"
        traj = make_trajectory(trajectory, n)
        edges = EmulatedRig(SpherePlant(array, start_positions(traj, rng)), SimulatedCamera(n, rng=rng))
        where = "simulated rig behind emulated generators"
    else:
        from .generators import GeneratorBus, latency_warning
        from .positions import HttpPositionReader, ShmPositionReader
        from .vision import Calibration

        cfg = load_rig_config(config)
        n, mode = cfg.objects, cfg.mode
        traj = make_trajectory(cfg.trajectory, n, cfg.period)
        if cfg.calibration is None:
            raise ConfigError("[positions] calibration: a calibration file is needed (acouman calibrate)")
        cal = Calibration.load(cfg.calibration)
        reader = ShmPositionReader(n) if cfg.positions == "shm" else HttpPositionReader(n, cfg.positions)
        warnings = [w for w in (latency_warning(p) for p in cfg.ports) if w]
        for w in warnings:
            print(f"warning: {w}")
        from .generators import BoardMap

        bmap = BoardMap.load(cfg.board_map, array.n, len(cfg.ports)) if cfg.board_map else None
        bus = GeneratorBus(cfg.ports, trigger=make_trigger(cfg.trigger), attempts=cfg.attempts, timeout=cfg.timeout,
                           n_transducers=array.n, board_map=bmap)
        try:
            bus.off()
            bus.discover()
        except Exception:
            bus.close()
            raise
        edges = RigEdges(cfg, reader, cal, bus)
        where = f"rig on {', '.join(cfg.ports)}"
    controller = SphereController(n, SphereControllerConfig(mode=mode))
    shaper = FieldShaper(array, {"amplitude": "true_max", "gradient": "gradient"})
    log = RunLog(out / "log.npz", {"transducers": array.positions},
                 {"run": {"mode": mode, "objects": n, "duration": duration, "where": where, "config": str(config)},
                  "trajectory": {"name": traj.name, **traj.params}, "controller": controller.describe()})
    loop = SphereLoop(controller, shaper, traj, edges, log, CONTROL_PERIOD)
    ticker = Ticker(CONTROL_PERIOD) if paced else None

    def tick(k: int) -> None:
        if ticker is not None:
            ticker.wait()
        if progress is not None:
            progress(k)

    with sigterm_as_interrupt():
        loop.run(int(round(duration / CONTROL_PERIOD)), tick)
    summary = summarise(out / "log.npz", array) if config is None else {"periods": loop.k}
    summary.update(loop.stats.percentiles())
    summary.update({"where": where, "overruns": loop.stats.overruns + (ticker.overruns if ticker else 0),
                    "failed_periods": getattr(edges, "failed_periods", 0), "log": str(out / "log.npz"),
                    "outputs_off_at_exit": bool(getattr(edges, "final_outputs_off", True))})
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary
