"""The real rig: its configuration (``rig.toml``), its edges of the loop (poses from the position
service through the camera calibration, phases to the generator boards), and the
channel-mapping procedure.

``acouman run --config rig.toml`` drives the real rig with the same loop as the simulated rig.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..config import read_toml
from ..errors import ConfigError, PositionSourceError

_log = logging.getLogger("acouman.rig")

__all__ = ["GeneratorsConfig", "PositionsConfig", "RigConfig", "load_rig_config", "RigEdges", "channel_map_steps"]


@dataclass
class GeneratorsConfig:
    """``[generators]``: the boards' serial ports (board 0 first), the trigger (``none`` for
    standalone boards, or ``gpiod:CHIP:LINE``), tries per frame, the reply timeout (s), an
    optional board map file, the time a period's serial work may take (``budget``, s) and how
    many periods in a row may go unacknowledged before the run stops with every output off
    (``stop_after_failed``)."""

    ports: list[str] = field(default_factory=list)
    trigger: str = "none"
    attempts: int = 3
    timeout: float = 0.010
    board_map: str | None = None
    budget: float = 0.020
    stop_after_failed: int = 25

    def __post_init__(self) -> None:
        if not (math.isfinite(self.budget) and 0.001 <= self.budget <= 0.040):
            raise ConfigError(f"[generators] budget must be between 0.001 and 0.040 s (the period), got {self.budget}")
        if self.stop_after_failed < 1:
            raise ConfigError("[generators] stop_after_failed must be at least 1 period")
        if not self.ports:
            raise ConfigError("[generators] ports: give at least one serial port")
        if self.attempts < 1:
            raise ConfigError("[generators] attempts must be at least 1")
        if not (math.isfinite(self.timeout) and 0 < self.timeout <= 1.0):
            raise ConfigError(f"[generators] timeout must be in (0, 1] s, got {self.timeout}")


@dataclass
class PositionsConfig:
    """``[positions]``: where poses come from (``shm``, ``http://HOST:PORT/centers``, or the
    built-in detector on ``camera:DEVICE``) and the camera calibration file. Poses that do not
    change for ``stale_after`` seconds (a service that stopped writing) or a source that cannot
    be read count as missed: the objects release their field points; after ``stop_after``
    seconds of that the run stops with every output off."""

    source: str = "shm"
    calibration: str | None = None
    stale_after: float = 0.5
    stop_after: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stale_after) and self.stale_after > 0):
            raise ConfigError(f"[positions] stale_after must be positive (s), got {self.stale_after}")
        if not (math.isfinite(self.stop_after) and self.stop_after >= self.stale_after):
            raise ConfigError(f"[positions] stop_after must be at least stale_after (s), got {self.stop_after}")
        if not self.source.startswith(("shm", "http", "camera:")):
            raise ConfigError("[positions] source must be 'shm', 'http://HOST:PORT/centers' or 'camera:DEVICE'")


@dataclass
class RigConfig:
    """A rig, validated once at start: ``[generators]``, ``[positions]``, and the tables of the
    run (``[run]`` with ``task``, ``[controller]`` with the rig's identified parameters) that
    :func:`acouman.experiments.runs.run_on_rig` reads into the task's own configuration."""

    generators: GeneratorsConfig
    positions: PositionsConfig = field(default_factory=PositionsConfig)
    run: dict[str, Any] = field(default_factory=dict)
    controller: dict[str, Any] = field(default_factory=dict)
    path: str = "rig.toml"

    @property
    def ports(self) -> list[str]:
        return self.generators.ports


def load_rig_config(path: str | Path) -> RigConfig:
    """Read and validate ``rig.toml``; a :class:`ConfigError` naming the file, table and key."""
    from ..config import from_table

    p = Path(path)
    d = read_toml(p, "rig config")
    known = ("generators", "positions", "run", "controller")
    for table, value in d.items():
        if table not in known:
            raise ConfigError(f"{p}: unknown table [{table}]; use {', '.join(known)}")
        if not isinstance(value, dict):
            raise ConfigError(f"{p}: [{table}] must be a table, got {type(value).__name__}")
    if "generators" not in d:
        raise ConfigError(f"{p}: [generators] ports is required")
    gens = from_table(GeneratorsConfig, d["generators"], f"{p}: [generators]")
    pos = from_table(PositionsConfig, d.get("positions", {}), f"{p}: [positions]")
    return RigConfig(gens, pos, dict(d.get("run", {})), dict(d.get("controller", {})), str(p))


class RigEdges:
    """The real rig's edges: poses from the position service (pixels to world by the
    calibration; angles too, for planar objects), phases to the generator boards; time passes
    by itself (the loop's ticker paces it).

    Parameters
    ----------
    reader
        A position source with ``read() -> (n, 3)`` pixels and radians (NaN rows missed).
    calibration : Calibration
    bus : GeneratorBus
        Discovered, every output off.
    pose_dims : int
        2 for balls (x, y), 3 for planar objects (x, y, theta).
    """

    def __init__(self, reader: Any, calibration: Any, bus: Any, pose_dims: int = 2, stale_after: float = 0.5,
                 stop_after: float = 1.0, period: float = 0.040) -> None:
        self.reader, self.calibration, self.bus = reader, calibration, bus
        self.pose_dims = pose_dims
        self.period = period
        self._stale = max(1, int(round(stale_after / period)))
        self._stop = max(self._stale, int(round(stop_after / period)))
        self._last_raw: np.ndarray | None = None
        self._same = 0  # periods the source gave the very same values
        self._bad = 0  # periods in a row without usable poses (unreadable or stale)
        self.source_problems = 0
        #: periods in a row without every board's acknowledgement after which the loop stops
        self.stop_after_failed: int | None = None

    @classmethod
    def open(cls, cfg: RigConfig, objects: int, pose_dims: int, n_transducers: int) -> "RigEdges":
        """The rig of ``cfg``: the calibration read, the position source opened, the boards
        opened, switched off and discovered; whatever was opened is closed again on failure.
        Port latency warnings are logged."""
        from .generators import BoardMap, GeneratorBus, latency_warning
        from .positions import make_position_source
        from .trigger import make_trigger
        from .vision import Calibration

        if cfg.positions.calibration is None:
            raise ConfigError(f"{cfg.path}: [positions] calibration: a calibration file is needed (acouman calibrate)")
        cal = Calibration.load(cfg.positions.calibration)
        g = cfg.generators
        trigger = make_trigger(g.trigger)
        bmap = BoardMap.load(g.board_map, n_transducers, len(g.ports)) if g.board_map else None
        for w in (latency_warning(port) for port in g.ports):
            if w:
                _log.warning(w)
        reader = make_position_source(cfg.positions.source, objects)
        try:
            bus = GeneratorBus(g.ports, trigger=trigger, attempts=g.attempts, timeout=g.timeout,
                               n_transducers=n_transducers, board_map=bmap)
        except Exception:
            getattr(reader, "close", lambda: None)()
            raise
        try:
            bus.off()
            bus.discover()
        except Exception:
            bus.close()
            getattr(reader, "close", lambda: None)()
            raise
        bus.budget = g.budget  # from here on every period's serial work has its deadline
        edges = cls(reader, cal, bus, pose_dims, stale_after=cfg.positions.stale_after,
                    stop_after=cfg.positions.stop_after)
        edges.stop_after_failed = g.stop_after_failed
        return edges

    def measure(self) -> np.ndarray:
        """World poses; NaN rows for missed objects. A source that cannot be read, or whose
        values have not changed for ``stale_after``, gives NaN for every object; after
        ``stop_after`` of that a :class:`PositionSourceError` stops the run."""
        problem = ""
        try:
            raw = np.asarray(self.reader.read(), float)
        except PositionSourceError as exc:
            raw, problem = None, str(exc)
        if raw is not None:
            same = self._last_raw is not None and np.array_equal(raw, self._last_raw, equal_nan=True)
            self._same = self._same + 1 if same and np.isfinite(raw).any() else 0
            self._last_raw = raw.copy()
            if self._same >= self._stale:
                problem = f"the position service's poses have not changed for {self._same * self.period:.2f} s"
        if problem:
            self._bad += 1
            self.source_problems += 1
            if self._bad >= self._stop:
                raise PositionSourceError(f"{problem}; no usable poses for {self._bad * self.period:.2f} s: the run "
                                          "stops with every output off")
            n = self._last_raw.shape[0] if self._last_raw is not None else self.reader.objects
            return np.full((n, self.pose_dims), np.nan)
        self._bad = 0
        out = np.full((raw.shape[0], self.pose_dims), np.nan)
        for i, (u, v, th) in enumerate(raw[:, :3]):
            if np.isfinite(u) and np.isfinite(v):
                out[i, :2] = self.calibration.to_world(u, v)
                if self.pose_dims == 3 and np.isfinite(th):
                    out[i, 2] = self.calibration.angle_to_world(u, v, th)
        return out

    def command(self, u: np.ndarray) -> None:
        """The real rig has no idealised actuator: the inputs only go to the log."""

    def apply(self, phases_deg: np.ndarray, duties: np.ndarray) -> bool:
        return self.bus.send(phases_deg, duties).ok

    def truth(self) -> None:
        return None

    def report(self) -> dict:
        return self.bus.report()

    def advance(self, period: float) -> None:
        """Time passes by itself on the rig; the ticker paces the loop."""

    def off(self) -> bool:
        """Duty 0 to every board; True only when every board acknowledged it on every channel."""
        try:
            return bool(self.bus.off())
        finally:
            self.bus.close()
            close = getattr(self.reader, "close", None)
            if close is not None:
                close()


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
