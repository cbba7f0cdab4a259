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

from ..config import read_toml
from ..errors import ConfigError

__all__ = ["Ticker", "RigConfig", "load_rig_config", "GpiodTrigger", "make_trigger", "RigEdges",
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


