"""Run drivers: a task through the one loop, on the simulated rig or on a real one, with its
log, its summary and its run folder.

- :func:`simulate` runs a task on the simulated rig (behind emulated generator boards by
  default), unpaced unless asked;
- :func:`run_on_rig` runs a task on the rig of a ``rig.toml``, paced at 25 Hz;
- :func:`run_task` is what both call: the loop, then the summary, which is written even when
  the run was interrupted.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from datetime import datetime
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..array import TransducerArray
from ..config import TASKS, from_table, read_toml
from ..control.assembly import Formation, load_formation
from ..errors import ConfigError, InputError
from ..models import CONTROL_PERIOD
from ..runtime.edges import Edges
from ..runtime.log import LogWriteError, RunLog, json_text
from ..runtime.loop import STAGES, Loop
from ..runtime.operator import OperatorPort
from ..runtime.ticker import Ticker
from ..simrig.edges import simulated_edges
from .summaries import summarise
from .tasks import (
    AssemblyRunConfig,
    SphereRunConfig,
    Task,
    TriangleRunConfig,
    build_task,
)

__all__ = ["run_task", "simulate", "run_on_rig", "default_run_dir", "run_config", "load_run_config",
           "write_summary"]

_log = logging.getLogger("acouman.run")

RunConfig = SphereRunConfig | TriangleRunConfig | AssemblyRunConfig
_CONFIGS: dict[str, type] = {"spheres": SphereRunConfig, "triangles": TriangleRunConfig, "assembly": AssemblyRunConfig}


#: the acouman package this process runs (a summary names it: the ``acouman`` script imports
#: the installed checkout, ``python -m acouman.cli`` the one in the working directory, if any)
_PACKAGE = str(Path(__file__).resolve().parents[1])

#: run folders this process made, so that a run that fails to start removes its own empty folder
_MADE: set[Path] = set()


def default_run_dir(kind: str, root: str | Path = "runs") -> Path:
    """``runs/<timestamp>-<kind>/``, created here so that runs started in the same second
    (in parallel) never share a folder."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{stamp}-{kind}"
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot make the run folder {base}: {exc.strerror or exc}") from None
    p, i = base, 1
    while True:
        try:
            p.mkdir()
            _MADE.add(p.resolve())
            return p
        except FileExistsError:
            p = Path(f"{base}-{i}")
            i += 1
        except OSError as exc:
            raise InputError(f"cannot make the run folder {p}: {exc.strerror or exc}") from None


def _run_folder(out: str | Path) -> Path:
    """The run folder, made if need be; a one-line error when it cannot be."""
    out = Path(out)
    existed = out.is_dir()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot make the run folder {out}: {exc.strerror or exc}") from None
    if not existed:
        _MADE.add(out.resolve())
    return out


@contextmanager
def _starting(out: str | Path) -> Iterator[None]:
    """The start of a run in ``out``: if it fails, a folder this process made for it and that
    is still empty is removed again, so a failed start leaves no empty run folder."""
    try:
        yield
    except BaseException:
        p = Path(out).resolve()
        if p in _MADE and p.is_dir() and not any(p.iterdir()):
            p.rmdir()
            _MADE.discard(p)
        raise


def write_summary(summary: dict[str, Any], path: Path) -> None:
    """``summary.json``: valid JSON (NaN as null); a full disk or a read-only folder is a
    :class:`LogWriteError` naming the file."""
    try:
        path.write_text(json_text(summary, indent=1))
    except OSError as exc:
        path.unlink(missing_ok=True)
        raise LogWriteError(f"cannot write the run summary {path}: {exc.strerror or exc}") from None


def run_task(task: Task, edges: Edges, out: str | Path, *, where: str, array: TransducerArray,
             extra_config: dict[str, Any] | None = None, ticker: Ticker | None = None,
             progress: Callable[[int], None] | None = None, until: Callable[[], bool] | None = None,
             outcome: Callable[[], dict[str, Any]] | None = None,
             operator: OperatorPort | None = None) -> dict[str, Any]:
    """Run ``task`` through the loop on ``edges``; write ``log.npz`` and ``summary.json`` in
    ``out`` (the summary also when the run is interrupted) and return the summary.
    ``operator``: a console's port (:mod:`acouman.console`); its stop request ends the run."""
    out = _run_folder(out)
    config = {"task": task.name, "where": where, **task.config, "array": array.describe(), "period": CONTROL_PERIOD,
              "stages": list(STAGES), **(extra_config or {})}
    log = RunLog(out / "log.npz", {"transducers": array.positions, **task.static}, config)
    loop = Loop(task.controller, task.shaper, edges, log, CONTROL_PERIOD, ticker, operator)
    task.shaper.prepare()  # a first-use build happens here, not in a period
    summary: dict[str, Any] = {}
    interrupted: str | None = None
    try:
        loop.run(task.periods, progress, until)
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: the summary says so, the caller is told
        interrupted = str(exc) or "SIGINT"
        exc.summary = summary  # type: ignore[attr-defined]
        raise
    finally:
        if loop.result is not None and len(log):
            summary.update(summarise(out / "log.npz", array))
            summary.update(loop.result.summary())
            summary.update({"task": task.name, "where": where, "log": str(out / "log.npz"),
                            "generators": edges.report(), "shaping": task.shaper.report(),
                            "package": _PACKAGE, "interrupted": interrupted})
            if outcome is not None:
                summary.update(outcome())
            write_summary(summary, out / "summary.json")
    return summary


def simulate(cfg: RunConfig, out: str | Path, *, formation: Formation | None = None,
             array: TransducerArray | None = None, progress: Callable[[int], None] | None = None,
             paced: bool = False, operator: OperatorPort | None = None,
             on_start: Callable[[Task, Any, Edges], None] | None = None) -> dict[str, Any]:
    """Run the task of ``cfg`` on the simulated rig: seeded start poses, the plant and camera,
    behind the edges ``cfg.generators`` names; unpaced unless ``paced``. ``operator`` attaches
    a console (its sleep paces the loop, so an emergency stop acts at once); ``on_start(task,
    plant, edges)`` is called before the first period."""
    array = array or TransducerArray.acouman16()
    out = _run_folder(out)  # before any board is started
    with _starting(out):
        task = build_task(cfg, array, formation, "simulated")
        rng = np.random.default_rng(cfg.seed)
        plant, camera = task.simulated_rig(rng)
        edges = simulated_edges(cfg.generators, plant, camera, getattr(cfg, "generator_ports", None))
    where = {"emulated": "simulated rig behind emulated generators", "direct": "simulated rig",
             "ports": "simulated rig, phases also sent to external ports"}[cfg.generators]

    def outcome() -> dict[str, Any]:
        from ..simrig.surface import compiled_surface

        # the plant's |P|^2 (the balls' rims, the triangles' edges) runs compiled where the library
        # is built; a fallback is logged and shown here
        field = "c" if compiled_surface() is not None else "numpy (no compiled kernel)"
        res: dict[str, Any] = {"plant": plant.describe(), "plant_field": field}
        if task.name == "assembly":
            sup = task.controller.supervisor
            f = task.controller.formation
            res.update({"bonds_broken": plant.contacts.broken if plant.contacts else 0,
                        "switched_at_s": {f.names[i]: v for i, v in sorted(sup.switched_at.items())},
                        "attached_early": [f.names[i] for i in sup.attached],
                        "turn_vetoes": int(task.controller.vetoed), "yields": int(sup.yields),
                        "rigid_corrections": int(task.controller.corrected)})
        return res

    if on_start is not None:
        on_start(task, plant, edges)
    try:
        return run_task(task, edges, out, where=where, array=array, extra_config={"plant": plant.describe()},
                        ticker=_ticker(operator) if paced else None, progress=progress,
                        until=task.until(plant) if task.until else None, outcome=outcome, operator=operator)
    finally:
        from ..runtime.emulator import await_stopped

        await_stopped()  # the board process has exited (after the loop's timing) before the caller goes on


def _ticker(operator: OperatorPort | None) -> Ticker:
    """25 Hz pacing; with a console, its sleep (an emergency stop wakes the loop)."""
    return Ticker(CONTROL_PERIOD) if operator is None else Ticker(CONTROL_PERIOD, sleep=operator.sleep)


def run_config(task: str, run: dict[str, Any], controller: dict[str, Any] | None = None, where: str = "config",
               /, **overrides: Any) -> RunConfig:
    """The configuration of ``task`` from the tables of a file (``[run]``, and ``[controller]``
    for the rig's identified parameters), with ``overrides`` (command-line options; None
    values are left out) on top; every key checked against the task's configuration."""
    if task not in TASKS:
        raise ConfigError(f"{where}: [run] task must be one of {', '.join(TASKS)}, got {task!r}")
    table = {k: v for k, v in run.items() if k not in ("task", "formation")}
    table.update({k: v for k, v in overrides.items() if v is not None})
    controller = dict(controller or {})
    if task == "spheres":
        if controller:
            table["controller"] = {**controller, **table.get("controller", {})}
    elif controller:
        for key in ("parameters", "translation", "rotation"):
            if key in controller:
                table.setdefault(key, controller.pop(key))
        if controller:
            raise ConfigError(f"{where}: [controller] unknown key(s) {', '.join(sorted(controller))} for the "
                              f"{task} task; known: parameters, translation, rotation")
    return from_table(_CONFIGS[task], table, f"{where}: [run]")


def load_run_config(path: str | Path | None, task: str = "spheres", /, **overrides: Any) -> RunConfig:
    """A run configuration from a TOML file (``[run]``, and for spheres ``[plant]``, ``[camera]``,
    ``[controller]``), with command-line ``overrides`` on top."""
    data: dict[str, Any] = {} if path is None else read_toml(path, "config file")
    where = str(path) if path is not None else "options"
    allowed = {"run", "plant", "camera", "controller"} if task == "spheres" else {"run", "controller"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown table(s) {', '.join(unknown)}; use {', '.join(sorted(allowed))}")
    for name, value in data.items():
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: [{name}] must be a table, got {type(value).__name__}")
    run = dict(data.get("run", {}))
    for name in ("plant", "camera"):
        if name in data:
            run[name] = data[name]
    return run_config(task, run, data.get("controller"), where, **overrides)


def run_on_rig(config: str | Path, out: str | Path, *, task: str | None = None, duration: float | None = None,
               formation: str | None = None, trajectory: str | None = None, seed: int | None = None,
               progress: Callable[[int], None] | None = None, operator: OperatorPort | None = None,
               on_start: Callable[[Task, Any, Edges], None] | None = None) -> dict[str, Any]:
    """Run a task on the real rig of ``config`` (``rig.toml``), paced at 25 Hz.

    The task comes from ``task`` or ``[run] task`` (default spheres); the run's settings from
    ``[run]``, the rig's identified parameters from ``[controller]``. Without them the
    thesis's parameters are used, and the summary's ``notes`` say so.
    """
    from ..runtime.rig import RigEdges, load_rig_config

    with _starting(out):
        rig = load_rig_config(config)
        name = task or rig.run.get("task", "spheres")
        fpath = formation or rig.run.get("formation")
        overrides: dict[str, Any] = {"duration": duration, "seed": seed}
        if trajectory is not None:
            overrides["trajectory"] = trajectory
        cfg = run_config(name, rig.run, rig.controller, str(config), **overrides)
        form = None
        if name == "assembly":
            if fpath is None:
                raise ConfigError(f"{config}: the assembly task needs a formation ([run] formation or --formation)")
            form = load_formation(fpath)
        notes = []
        if rig.generators.trigger == "none":
            notes.append("trigger = 'none': the boards must run standalone (applying each frame on receipt); chained "
                         "boards would acknowledge every frame and apply none, which the host cannot see")
        if not rig.controller:
            notes.append(f"{config} has no [controller] parameters identified on this rig: the thesis's are used "
                         "(acouman identify writes them)")
        array = TransducerArray.acouman16()
        out = _run_folder(out)
        t = build_task(cfg, array, form, "rig")
        edges = RigEdges.open(rig, t.controller.n, t.controller.pose_dims, array.n)
    if not rig.controller:
        _log.warning(notes[-1])  # once the rig is open: a start that fails says one line only
    where = f"rig on {', '.join(rig.ports)}"
    if on_start is not None:
        on_start(t, None, edges)
    return run_task(t, edges, out, where=where, array=array, ticker=_ticker(operator), progress=progress,
                    operator=operator,
                    extra_config={"rig": {"config": str(config), "generators": asdict(rig.generators),
                                          "positions": asdict(rig.positions)}, "notes": notes},
                    outcome=lambda: {"notes": notes})
