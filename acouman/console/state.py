"""What a console serves: the run (one at a time, on the simulated rig or the rig of a
``rig.toml``, or one started elsewhere and attached), the operator lock, the token, and the
notes shown on the page.

Threads: the run's loop runs in the command's main thread (it handles SIGTERM and Ctrl-C as
every run does): :meth:`ConsoleSession.serve_runs` takes the runs the page starts; the web
server runs in another thread; they meet only in the run's
:class:`~acouman.runtime.operator.OperatorPort`.
"""

from __future__ import annotations

import logging
import queue
import secrets
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..control.assembly import default_formations, load_formation
from ..control.override import HeldTrajectory, install_override
from ..errors import AcoumanError, InputError
from ..experiments.runs import default_run_dir, run_config, run_on_rig, simulate
from ..experiments.tasks import Task
from ..runtime.operator import OperatorPort
from . import commands as C

__all__ = ["ConsoleSession", "RunState", "Lock", "default_formations"]

_log = logging.getLogger("acouman.console")


class Lock:
    """One operator at a time: the client holding it steers, every other one watches. Taking it
    needs the token when there is one; it frees when its holder releases it or disconnects."""

    def __init__(self, token: str | None) -> None:
        self.token = token
        self.holder: str | None = None
        self._mutex = threading.Lock()

    def take(self, client: str, token: Any = None) -> None:
        with self._mutex:
            if self.token is not None and not (isinstance(token, str) and secrets.compare_digest(token, self.token)):
                raise InputError("control needs the token printed when the console started")
            if self.holder is not None and self.holder != client:
                raise InputError("another operator holds control; watch, or ask them to release it")
            self.holder = client

    def release(self, client: str) -> None:
        with self._mutex:
            if self.holder == client:
                self.holder = None

    def check(self, client: str) -> None:
        if self.holder != client:
            raise InputError("take control first: another operator holds it" if self.holder is not None
                             else "take control first")


@dataclass
class RunState:
    """The run being served: its task, port, and where its pieces are."""

    task: Task
    port: OperatorPort
    held: HeldTrajectory | None
    plant: Any
    edges: Any
    out: Path | None
    started: float
    make_controller: Callable[[str], Any] | None = None


class ConsoleSession:
    """The console's state.

    Parameters
    ----------
    rig_config : path, optional
        A ``rig.toml``: runs go to that rig (:func:`~acouman.experiments.runs.run_on_rig`);
        without it, to the simulated rig behind ``generators``.
    generators, generator_ports
        The simulated rig's generator path (``emulated``, ``direct`` or ``ports``).
    token : str, optional
        Needed to take control (None: none needed, the console binds to localhost).
    duration : float
        s, the longest a run started from the page lasts.
    runs_root : path
        Where runs started from the page write their folders (and where replay looks).
    """

    def __init__(self, *, rig_config: str | Path | None = None, generators: str = "emulated",
                 generator_ports: list[str] | None = None, token: str | None = None, duration: float = 600.0,
                 runs_root: str | Path = "runs", formations: str | Path | None = None) -> None:
        self.rig_config = rig_config
        self.generators, self.generator_ports = generators, generator_ports
        self.lock = Lock(token)
        self.duration = duration
        self.runs_root = Path(runs_root)
        self.formations = Path(formations) if formations else default_formations()
        self.run: RunState | None = None
        self.attached = False
        self._pending: queue.Queue[Callable[[], None]] = queue.Queue()
        self._active = False
        self.notes: list[str] = []
        self.last_log: Path | None = None
        self.summary: dict[str, Any] | None = None
        self.run_id = 0

    # ------------------------------------------------------------ notes
    def note(self, text: str) -> None:
        _log.info(text)
        self.notes.append(f"{time.strftime('%H:%M:%S')} {text}")
        del self.notes[:-50]

    @property
    def running(self) -> bool:
        return self.run is not None and (self.attached or self._active)

    @property
    def busy(self) -> bool:
        """A run is going on or about to start."""
        return self._active or not self._pending.empty()

    def serve_runs(self, timeout: float = 0.5) -> bool:
        """Run the next run the page started, in this (the main) thread; False when none came
        within ``timeout`` s."""
        try:
            body = self._pending.get(timeout=timeout)
        except queue.Empty:
            return False
        body()
        return True

    def formation_files(self) -> list[str]:
        return sorted(p.name for p in self.formations.glob("*.toml")) if self.formations.is_dir() else []

    def logs(self) -> list[str]:
        """Finished runs' logs under the runs folder, newest first."""
        if not self.runs_root.is_dir():
            return []
        found = sorted(self.runs_root.glob("*/log.npz"), key=lambda p: p.stat().st_mtime, reverse=True)
        return [str(p) for p in found[:30]]

    # ------------------------------------------------------------ runs
    def on_start(self, port: OperatorPort, out: Path | None, where: str) -> Callable[[Task, Any, Any], None]:
        """The callback a run driver calls with its task before the first period."""

        def started(task: Task, plant: Any, edges: Any) -> None:
            held = install_override(task.controller)
            make = None
            if task.name == "spheres":
                make = _sphere_factory(task, held, where)
            self.run = RunState(task, port, held, plant, edges, out, time.monotonic(), make)
            self.run_id += 1
            self.note(f"{task.name} run started" + (f" in {out}" if out else ""))

        return started

    def attach(self, port: OperatorPort, where: str = "rig") -> Callable[[Task, Any, Any], None]:
        """For ``acouman run --console``: the run is started by the command (on the rig or the
        simulated rig, ``where``), the console serves it."""
        self.attached = True
        return self.on_start(port, None, where)

    def start(self, spec: dict[str, Any]) -> None:
        """Start a run from the page: ``task`` spheres, triangles or assembly, with
        ``trajectory``, ``period``, ``mode``, ``objects`` or ``formation``."""
        if self.attached:
            raise InputError("this console serves a run started by acouman run: it cannot start another")
        if self.busy:
            raise InputError("a run is going on: stop it first")
        task = spec.get("task", "spheres")
        overrides: dict[str, Any] = {"duration": self.duration}
        formation = None
        if task == "spheres":
            objects = spec.get("objects", 1)
            if isinstance(objects, bool) or not isinstance(objects, int) or not 1 <= objects <= 8:
                raise InputError(f"objects must be an integer from 1 to 8, got {objects!r}")
            traj = spec.get("trajectory", "infinity")
            if traj not in ("infinity", "double-link", "hold"):
                raise InputError(f"a sphere run starts on infinity, double-link or hold, got {traj!r}")
            overrides.update(objects=objects, trajectory=traj, mode=spec.get("mode", "amplitude"))
            if traj != "hold":
                overrides["period"] = C.trajectory_period(spec.get("period", 20.0 if traj == "infinity" else 60.0))
        elif task == "triangles":
            overrides.update(trajectory="orbit", orbit_period=C.trajectory_period(spec.get("period", 30.0)))
        elif task == "assembly":
            name = spec.get("formation")
            if name not in self.formation_files():
                raise InputError(f"unknown formation {name!r}; choose {', '.join(self.formation_files())}")
            formation = self.formations / name
        else:
            raise InputError(f"unknown task {task!r}; use spheres, triangles or assembly")
        cfg = form = None
        if self.rig_config is None:
            if self.generator_ports and task == "spheres":  # external boards: the sphere task's config has them
                overrides.update(generators="ports", generator_ports=self.generator_ports)
            else:
                overrides["generators"] = "emulated" if self.generators == "ports" else self.generators
            try:
                cfg = run_config(task, {}, None, "console", **overrides)
                form = load_formation(formation) if formation is not None else None
            except AcoumanError as exc:
                raise InputError(str(exc)) from None
        port = OperatorPort()
        out = default_run_dir(f"console-{task}", self.runs_root)
        self.summary = None

        def body() -> None:
            self._active = True
            try:
                if self.rig_config is None:
                    self.summary = simulate(cfg, out, formation=form, paced=True, operator=port,
                                            on_start=self.on_start(port, out, "simulated"))
                else:
                    rig_over = {k: overrides[k] for k in ("trajectory",) if k in overrides}
                    self.summary = run_on_rig(self.rig_config, out, task=task, duration=self.duration,
                                              formation=str(formation) if formation else None, operator=port,
                                              on_start=self.on_start(port, out, "rig"), **rig_over)
                self.note(f"run ended: outputs off {self.summary.get('outputs_off_at_exit')}; log {out / 'log.npz'}")
            except Exception as exc:  # shown on the page; the run driver has switched the outputs off
                self.note(f"run failed: {exc}")
                _log.exception("console run failed")
            finally:
                self._active = False
                self.last_log = out / "log.npz"

        self._pending.put(body)

    def stop(self) -> None:
        if self.run is None or not self.running:
            raise InputError("no run is going on")
        self.run.port.request_stop()
        self.note("stop requested")

    def emergency_stop(self) -> None:
        if self.run is None or not self.running:
            raise InputError("no run is going on: every output is off")
        self.run.port.emergency_stop()
        self.note("EMERGENCY STOP: every output off")

    def clear_emergency_stop(self) -> None:
        if self.run is None:
            raise InputError("no run is going on")
        self.run.port.clear_emergency_stop()
        self.note("emergency stop cleared: the controller drives the outputs again")

    def submit(self, name: str, build: Callable[[RunState], C.Command]) -> int:
        """Check and build a command for the run and queue it for the loop; the period of the
        loop's latest snapshot when it was queued (-1 before the first)."""
        if self.run is None or not self.running:
            raise InputError("no run is going on")
        cmd = build(self.run)
        snap = self.run.port.latest()
        self.run.port.submit(name, cmd)
        return -1 if snap is None else snap.k


def _sphere_factory(task: Task, held: HeldTrajectory | None, where: str) -> Callable[[str], Any]:
    """Sphere controllers of the other mode on the same trajectory, with the run's settings."""
    from ..control.spheres import SphereController
    from ..experiments.tasks import SphereControllerSettings

    run = task.config.get("run", {})
    settings = run.get("controller", {})
    n = task.controller.n

    def make(mode: str) -> Any:
        s = SphereControllerSettings(**settings) if isinstance(settings, dict) else SphereControllerSettings()
        return SphereController(n, s.config(mode, where), trajectory=held if held is not None else
                                task.controller.trajectory)

    return make


def new_token() -> str:
    return secrets.token_urlsafe(12)


def finite_rows(a: np.ndarray | None) -> Any:
    """Rows of ``a`` rounded to 0.01 mm (m), NaN as None: what the page draws."""
    if a is None:
        return None
    return [[None if not np.isfinite(v) else round(float(v), 5) for v in row] for row in np.atleast_2d(a)]
