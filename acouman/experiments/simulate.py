"""Simulated runs of the sphere loop (``acouman simulate spheres``, ``acouman demo``)."""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields, replace
from datetime import datetime
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..array import AMPLITUDE_CAP, TransducerArray
from ..config import read_toml
from ..control.spheres import SphereController, SphereControllerConfig
from ..control.trajectories import Trajectory, double_link, hold, infinity, switching
from ..errors import ConfigError
from ..field import propagators
from ..models import CONTROL_PERIOD, SPHERE_AMPLITUDE, SPHERE_GRADIENT, SPHERE_PARAMETERS
from ..runtime.log import RunLog, load_log, sigterm_as_interrupt
from ..runtime.loop import SphereLoop
from ..runtime.rig import RigEdges, Ticker, load_rig_config, make_trigger
from ..shaping import FieldShaper
from ..simrig.cameras import CameraConfig, SimulatedCamera
from ..simrig.edges import GENERATOR_KINDS, EmulatedRig, simulated_edges
from ..simrig.plants import PlantConfig, SpherePlant

__all__ = [ "SphereRunConfig", "simulate_spheres", "summarise", "load_run_config", "make_trajectory"]


@contextmanager
def driven(rig, log: RunLog, complete: Callable[[], bool]):
    """The frame of a simulated run's periods: SIGTERM as an interrupt and BLAS on one thread
    inside; on every exit the outputs are switched off through ``rig`` and the log is
    written, ``complete`` telling whether every period ran."""
    from threadpoolctl import threadpool_limits

    try:
        with sigterm_as_interrupt(), threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        try:
            rig.off()
            log.static["outputs_off_at_exit"] = np.array(True)
        finally:
            log.flush(complete=complete())


def make_trajectory(name: str, n: int, period: float | None = None) -> Trajectory:  # noqa: D401
    """A named reference: ``infinity`` (T default 20 s), ``double-link`` (T1 default 60 s),
    ``hold``, or ``switch`` (Infinity, then Double link after half... see figure 4.7d)."""
    if name == "infinity":
        return infinity(n, period=period or 20.0)
    if name == "double-link":
        return double_link(n, period=period or 60.0)
    if name == "hold":
        return hold(n)
    if name == "switch":
        T = period or 20.0
        return switching([(0.0, infinity(n, period=T)), (2 * T, double_link(n, period=3 * T))])
    raise ConfigError(f"unknown trajectory {name!r}; choose infinity, double-link, hold or switch")


@dataclass
class SphereRunConfig:
    """Everything a simulated sphere run needs; built from CLI options and an optional TOML file."""

    objects: int = 3
    trajectory: str = "infinity"
    period: float | None = None
    mode: str = "amplitude"
    duration: float = 60.0
    seed: int = 0
    backend: str = "auto"
    criterion: str | None = None
    generators: str = "emulated"
    generator_ports: list[str] | None = None
    camera_kind: str = "model"
    plant: PlantConfig = field(default_factory=PlantConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    controller: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        params = self.controller.get("parameters", "thesis")
        if params not in SPHERE_PARAMETERS:
            raise ConfigError(f"[controller] parameters must be one of {', '.join(SPHERE_PARAMETERS)}, "
                              f"got {params!r}")
        if not 1 <= self.objects <= 8:
            raise ConfigError(f"objects must be between 1 and 8, got {self.objects}")
        if not self.duration > 0:
            raise ConfigError("duration must be positive")
        if self.mode not in ("amplitude", "gradient"):
            raise ConfigError(f"mode must be amplitude or gradient, got {self.mode!r}")
        if self.period is not None and not self.period > 0:
            raise ConfigError("period must be positive")
        if self.camera_kind not in ("model", "render"):
            raise ConfigError("camera must be model (delay and noise) or render (frames through the detector)")
        if self.generators not in GENERATOR_KINDS:
            raise ConfigError(f"generators must be one of {', '.join(GENERATOR_KINDS)}")
        if self.generators == "ports" and not self.generator_ports:
            raise ConfigError("generators = ports needs generator_ports")

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return d


def _dataclass_from(cls, table: dict[str, Any], where: str):
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
    try:
        return cls(**table)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load_run_config(path: str | Path | None, **overrides: Any) -> SphereRunConfig:
    """Read a TOML file ([run], [plant], [camera], [controller] tables), apply CLI overrides."""
    data: dict[str, Any] = {}
    if path is not None:
        data = read_toml(path, "config file")
    unknown = sorted(set(data) - {"run", "plant", "camera", "controller"})
    if unknown:
        raise ConfigError(f"config: unknown table(s) {', '.join(unknown)}; use run, plant, camera, controller")
    run = dict(data.get("run", {}))
    run.update({k: v for k, v in overrides.items() if v is not None})
    plant = _dataclass_from(PlantConfig, data.get("plant", {}), "[plant]")
    camera = _dataclass_from(CameraConfig, data.get("camera", {}), "[camera]")
    controller = dict(data.get("controller", {}))
    allowed = {"R", "V", "delay", "offset", "repulsion", "lost_after", "feedforward", "disturbance", "d", "g",
               "parameters"}
    bad = sorted(set(controller) - allowed)
    if bad:
        raise ConfigError(f"[controller]: unknown key(s) {', '.join(bad)}; known: {', '.join(sorted(allowed))}")
    return _dataclass_from(SphereRunConfig, {**run, "plant": plant, "camera": camera, "controller": controller},
                           "[run]")


def start_positions(traj: Trajectory, rng: np.random.Generator) -> np.ndarray:
    """The reference at t = 0 plus up to 3 mm of scatter."""
    return traj(0.0) + rng.uniform(-0.003, 0.003, (traj.n, 2))


def simulate_spheres(cfg: SphereRunConfig, out_dir: str | Path, array: TransducerArray | None = None,
                     progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run the sphere loop on the simulated rig; write ``log.npz`` into ``out_dir``; return the summary."""
    array = array or TransducerArray.acouman16()
    rng = np.random.default_rng(cfg.seed)
    traj = make_trajectory(cfg.trajectory, cfg.objects, cfg.period)
    plant_cfg = cfg.plant
    if plant_cfg.actuator == "model" and plant_cfg.model_gain is None:
        plant_cfg = replace(plant_cfg, model_gain=(SPHERE_AMPLITUDE if cfg.mode == "amplitude" else SPHERE_GRADIENT).g)
    plant = SpherePlant(array, start_positions(traj, rng), plant_cfg)
    if cfg.camera_kind == "render":
        from ..simrig.cameras import RenderedCamera

        camera = RenderedCamera(cfg.objects, delay=cfg.camera.delay, ball_radius=cfg.plant.radius)
    else:
        camera = SimulatedCamera(cfg.objects, cfg.camera, rng)
    ctrl = dict(cfg.controller)
    base = SPHERE_PARAMETERS[ctrl.pop("parameters", "thesis")][0 if cfg.mode == "amplitude" else 1]
    ctrl["model"] = base
    if "d" in ctrl or "g" in ctrl:  # identified parameters of the rig replace the set's
        ctrl["model"] = base.with_params(ctrl.pop("d", None), ctrl.pop("g", None))
    ctrl_cfg = SphereControllerConfig(mode=cfg.mode, **ctrl)
    controller = SphereController(cfg.objects, ctrl_cfg)
    # amplitude mode: a true local maximum (zero gradient, negative-definite Hessian) pushes
    # more consistently than (3.7): 1.93 against 2.19 mm mean RMS on Infinity (docs/benchmarks.md)
    criteria = {"amplitude": "true_max", "gradient": "gradient"}
    if cfg.criterion:
        criteria[cfg.mode] = cfg.criterion
    shaper = FieldShaper(array, criteria, backend=cfg.backend)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = {"run": cfg.as_dict(), "plant": plant.describe(), "controller": controller.describe(),
              "trajectory": {"name": traj.name, **traj.params}, "array": array.describe(),
              "criteria": criteria, "period": CONTROL_PERIOD}
    log = RunLog(out / "log.npz", {"transducers": array.positions}, config)
    rig = simulated_edges(cfg.generators, plant, camera, cfg.generator_ports)
    loop = SphereLoop(controller, shaper, traj, rig, log, CONTROL_PERIOD)
    periods = int(round(cfg.duration / CONTROL_PERIOD))
    t0 = time.perf_counter()
    with sigterm_as_interrupt():
        loop.run(periods, progress)
    wall = time.perf_counter() - t0
    summary = summarise(out / "log.npz", array)
    summary.update(loop.stats.percentiles())
    summary.update({"overruns": loop.stats.overruns, "realtime_factor": cfg.duration / wall,
                    "wall_time_s": wall, "plant": plant.describe(), "log": str(out / "log.npz"),
                    "messages": loop.messages[:20], "n_messages": len(loop.messages)})
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary


def achieved_amplitudes(arrays: dict[str, np.ndarray], array: TransducerArray) -> np.ndarray:
    """|P| that the logged phases make at the logged commanded points (T, K); NaN where none."""
    pts = arrays["points"]
    T, K, _ = pts.shape
    out = np.full((T, K), np.nan)
    u = np.exp(1j * arrays["phases"])
    for k in range(T):
        ok = np.all(np.isfinite(pts[k]), axis=1)
        if ok.any():
            out[k, ok] = np.abs(propagators(array, pts[k, ok]).m @ u[k])
    return out


def summarise(log_path: str | Path, array: TransducerArray | None = None, settle: float = 5.0) -> dict[str, Any]:
    """Tracking and safety figures of a sphere run from its log alone."""
    arrays, config = load_log(log_path)
    array = array or TransducerArray.acouman16()
    t = arrays["t"]
    late = t >= settle
    err = np.linalg.norm(arrays["true"] - arrays["reference"], axis=2) * 1e3  # (T, K) mm
    true = arrays["true"]
    K = true.shape[1]
    dmin = np.inf
    for i in range(K):
        for j in range(i + 1, K):
            dmin = min(dmin, float(np.min(np.linalg.norm(true[:, i] - true[:, j], axis=1))))
    cmd = arrays["amplitudes"]
    res: dict[str, Any] = {
        "mode": config["run"]["mode"], "trajectory": config["trajectory"], "objects": K,
        "periods": int(arrays["periods"]), "complete": bool(arrays["complete"]),
        "rms_error_mm": [float(np.sqrt(np.mean(err[late, i] ** 2))) if late.any() else None for i in range(K)],
        "max_error_mm": [float(np.max(err[late, i])) if late.any() else None for i in range(K)],
        "min_distance_mm": float(dmin * 1e3) if np.isfinite(dmin) else None,
        "solve_failures": int(np.sum(~arrays["solve_ok"])),
        "missed_detections": int(np.sum(~np.isfinite(arrays["measured"][:, :, 0]))),
    }
    if np.isfinite(cmd).any():
        got = achieved_amplitudes(arrays, array)
        rel = np.abs(got / cmd - 1)
        commanded = np.isfinite(cmd).any(axis=1)
        ok = np.all((rel <= 0.05) | ~np.isfinite(cmd), axis=1)
        res["max_commanded_amplitude_pa"] = float(np.nanmax(cmd))
        res["amplitude_cap_pa"] = AMPLITUDE_CAP
        res["field_match_fraction"] = float(ok[commanded].mean()) if commanded.any() else float("nan")
        res["max_achieved_amplitude_pa"] = float(np.nanmax(got))
    else:
        res["max_commanded_amplitude_pa"] = None
    return res


def default_run_dir(kind: str, root: str | Path = "runs") -> Path:
    """``runs/<timestamp>-<kind>/``, created here so that runs started in the same second
    (in parallel) never share a folder."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{stamp}-{kind}"
    base.parent.mkdir(parents=True, exist_ok=True)
    p, i = base, 1
    while True:
        try:
            p.mkdir()
            return p
        except FileExistsError:
            p = Path(f"{base}-{i}")
            i += 1


@dataclass
class TriangleRunConfig:
    """A simulated triangle run."""

    controller: str = "mpc"
    objects: int = 1
    trajectory: str = "orbit"
    radius: float = 0.025
    orbit_period: float = 30.0
    rotation_period: float = 30.0
    duration: float = 60.0
    seed: int = 0
    backend: str = "auto"
    qr_scale: float = 1.0
    actuator: str = "field"
    generators: str = "emulated"
    shaping: str = "subaperture"
    parameters: str = "thesis"
    translation: tuple[float, float] | None = None  # (d_t, g_t) for the controller instead of (5.36)
    rotation: tuple[float, float] | None = None  # (d_r, g_r)

    def __post_init__(self) -> None:
        if self.actuator not in ("field", "model"):
            raise ConfigError(f"actuator must be field or model, got {self.actuator!r}")
        if self.generators not in ("emulated", "direct"):
            raise ConfigError(f"generators must be emulated or direct, got {self.generators!r}")
        if self.shaping not in ("subaperture", "lm"):
            raise ConfigError(f"shaping must be subaperture or lm, got {self.shaping!r}")
        from ..control.planar import TRIANGLE_PARAMETERS

        if self.parameters not in TRIANGLE_PARAMETERS:
            raise ConfigError(f"parameters must be one of {', '.join(TRIANGLE_PARAMETERS)}, got {self.parameters!r}")
        for name in ("translation", "rotation"):
            v = getattr(self, name)
            if v is not None and not (len(v) == 2 and v[0] > 0 and np.isfinite(v[1]) and v[1] != 0):
                raise ConfigError(f"{name} must be (d > 0, g != 0), got {v!r}")
        if self.controller not in ("lqr", "mpc"):
            raise ConfigError(f"controller must be lqr or mpc, got {self.controller!r}")
        if not 1 <= self.objects <= 4:
            raise ConfigError("objects must be between 1 and 4")
        if self.trajectory not in ("orbit", "hold", "steps"):
            raise ConfigError(f"unknown trajectory {self.trajectory!r}; use orbit, hold or steps")
        if not self.duration > 0:
            raise ConfigError("duration must be positive")


def simulate_triangles(cfg: TriangleRunConfig, out_dir: str | Path, array: TransducerArray | None = None,
                       progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run the triangle loop on the simulated rig; write ``log.npz``; return the summary."""
    from ..control.planar import (
        TRIANGLE_PARAMETERS,
        TriangleController,
        TriangleControllerConfig,
        orbit,
        steps,
    )
    from ..control.trajectories import Trajectory
    from ..phases import degrees_to_phases
    from ..simrig.cameras import TriangleCamera
    from ..simrig.plants import TrianglePlant, TrianglePlantConfig

    array = array or TransducerArray.acouman16()
    rng = np.random.default_rng(cfg.seed)
    n = cfg.objects
    centres = np.zeros((n, 2)) if n == 1 else np.column_stack([np.linspace(-0.03, 0.03, n), np.zeros(n)])
    if cfg.trajectory == "orbit":
        traj = orbit(n, cfg.radius if n == 1 else min(cfg.radius, 0.012), cfg.orbit_period, cfg.rotation_period,
                     centres)
    elif cfg.trajectory == "steps":
        traj = steps(n, centres, seed=cfg.seed, duration=cfg.duration)
    else:
        poses = np.column_stack([centres, np.zeros(n)])
        traj = Trajectory("hold", n, lambda t: poses.copy(), {"poses": poses.tolist()})
    q0 = traj(0.0) + np.column_stack([rng.uniform(-0.002, 0.002, (n, 2)), rng.uniform(-0.05, 0.05, n)])
    plant = TrianglePlant(array, q0, TrianglePlantConfig(actuator=cfg.actuator))
    camera = TriangleCamera(n, rng=rng)
    mt, mr = TRIANGLE_PARAMETERS[cfg.parameters]
    models = {"translation": mt, "rotation": mr}
    if cfg.translation is not None:
        models["translation"] = mt.with_params(*map(float, cfg.translation))
    if cfg.rotation is not None:
        models["rotation"] = mr.with_params(*map(float, cfg.rotation))
    ctrl = TriangleController(n, config=TriangleControllerConfig(controller=cfg.controller, seed=cfg.seed,
                                                                 qr_scale=cfg.qr_scale, **models), trajectory=traj)
    shaper = FieldShaper(array, {"amplitude": "local_max"}, backend=cfg.backend, start="detune")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = {"run": asdict(cfg), "plant": plant.describe(), "controller": ctrl.describe(),
              "trajectory": {"name": traj.name, **traj.params}, "array": array.describe(), "period": CONTROL_PERIOD}
    log = RunLog(out / "log.npz", {"transducers": array.positions}, config)
    periods = int(round(cfg.duration / CONTROL_PERIOD))
    compute = []
    t_wall = time.perf_counter()
    k = 0
    rig = simulated_edges(cfg.generators, plant, camera)
    with driven(rig, log, lambda: k + 1 >= periods):
        for k in range(periods):
            t = k * CONTROL_PERIOD
            t0 = time.perf_counter()
            meas = rig.measure()
            objs, pts, amps, u = ctrl.step(meas, t)
            res, deg, points, amp_log = shape_foci(shaper, objs, pts, amps, plant.config.z, n, cfg.shaping)
            compute.append(time.perf_counter() - t0)
            rig.command(u)
            acked = rig.apply(deg, res["duties"])
            log.record(t=t, phases=degrees_to_phases(deg), points=points, amplitudes=amp_log,
                       reference=traj(t), measured=meas, true=plant.q.copy(), estimate=ctrl.estimate.copy(),
                       u=u, compute_s=compute[-1], solve_ok=res["ok"], solve_iterations=res["iterations"],
                       generator_ok=acked, duties=res["duties"].astype(np.int16))
            rig.advance(CONTROL_PERIOD)
            if progress is not None:
                progress(1)
    wall = time.perf_counter() - t_wall
    summary = summarise_triangles(out / "log.npz")
    c = np.array(compute) * 1e3
    summary.update({"compute_ms_p50": float(np.percentile(c, 50)), "compute_ms_p99": float(np.percentile(c, 99)),
                    "overruns": int(np.sum(c > CONTROL_PERIOD * 1e3)), "realtime_factor": cfg.duration / wall,
                    "plant": plant.describe(), "log": str(out / "log.npz")})
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary


def shape_foci(shaper: FieldShaper, objs: np.ndarray, pts: np.ndarray, amps: np.ndarray, z: float,
               n: int, method: str = "lm") -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """One period's field for the triangles' high-pressure points: the solve (with the
    ``duties`` to send), the phases to send (whole degrees), and the points (n, 3) and
    amplitudes (n,) per object for the log (NaN for objects without a focus)."""
    from ..phases import DUTY_OFF, DUTY_ON, quantise_phases

    p3 = np.column_stack([pts, np.full(len(objs), z)]) if len(objs) else np.zeros((0, 3))
    if method == "subaperture":
        from ..shaping import subaperture_foci

        if len(objs):
            ph, on, achieved = subaperture_foci(shaper.array, p3, amps)
        else:
            ph, on, achieved = np.zeros(shaper.array.n), np.zeros(shaper.array.n, bool), np.zeros(0)
        res = {"phases": ph, "ok": True, "status": "subaperture", "iterations": 0, "message": "",
               "duties": np.where(on, DUTY_ON, DUTY_OFF).astype(np.int64), "achieved": achieved}
    elif method == "lm":
        res = shaper.solve("amplitude", p3, amps)
        # every enabled output on; none while there is no solution yet (the first solve failed)
        on = shaper.array.enabled if res["ok"] or shaper.has_solution else np.zeros(shaper.array.n, bool)
        res["duties"] = np.where(on, DUTY_ON, DUTY_OFF).astype(np.int64)
    else:
        raise ConfigError(f"unknown field shaping {method!r}; use lm or subaperture")
    phases = quantise_phases(res["phases"])
    points = np.full((n, 3), np.nan)
    amp_log = np.full(n, np.nan)
    if len(objs):
        points[objs] = p3
        amp_log[objs] = amps
    return res, phases, points, amp_log


def summarise_triangles(log_path: str | Path, settle: float = 5.0) -> dict[str, Any]:
    """Position and orientation tracking of a triangle run from its log."""
    a, config = load_log(log_path)
    t = a["t"]
    late = t >= settle
    pe = np.linalg.norm(a["true"][:, :, :2] - a["reference"][:, :, :2], axis=2) * 1e3
    oe = np.degrees(np.abs((a["true"][:, :, 2] - a["reference"][:, :, 2] + np.pi) % (2 * np.pi) - np.pi))
    K = pe.shape[1]
    return {
        "controller": config["run"]["controller"], "objects": K, "periods": int(a["periods"]),
        "complete": bool(a["complete"]), "trajectory": config["trajectory"],
        "rms_position_mm": [float(np.sqrt(np.mean(pe[late, i] ** 2))) if late.any() else None for i in range(K)],
        "rms_orientation_deg": [float(np.sqrt(np.mean(oe[late, i] ** 2))) if late.any() else None
                                for i in range(K)],
        "max_commanded_amplitude_pa": float(np.nanmax(a["amplitudes"])) if np.isfinite(a["amplitudes"]).any() else None,
    }


def run(config: str | Path | None, duration: float, out_dir: str | Path, seed: int = 0, paced: bool = True,
        progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """``acouman run``: the sphere loop on the real rig (``config``) or, without one, on the
    simulated rig behind emulated generators; paced at 25 Hz by a :class:`Ticker`."""
    import json

    from ..array import TransducerArray
    from ..control.spheres import SphereController, SphereControllerConfig
    from ..models import CONTROL_PERIOD
    from ..runtime.log import RunLog, sigterm_as_interrupt
    from ..runtime.loop import SphereLoop
    from ..shaping import FieldShaper
    from ..simrig.cameras import SimulatedCamera
    from ..simrig.plants import SpherePlant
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
        from ..runtime.generators import GeneratorBus, latency_warning
        from ..runtime.positions import HttpPositionReader, ShmPositionReader
        from ..runtime.vision import Calibration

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
        from ..runtime.generators import BoardMap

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


