"""The three tasks, each set up once for the loop: spheres on a trajectory, triangles on a
trajectory, and assembly of triangles into a formation.

A task's configuration (:class:`SphereRunConfig`, :class:`TriangleRunConfig`,
:class:`AssemblyRunConfig`) builds a :class:`Task`: the controller, the field shaper, what the
log records of the set-up, and, for the simulated rig, the plant and camera. The same task runs
on the real rig (:func:`acouman.experiments.runs.run_on_rig`) and on the simulated rig
(:func:`acouman.experiments.runs.simulate`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Callable

import numpy as np

from ..array import TransducerArray
from ..config import (
    BACKENDS,
    GENERATOR_KINDS,
    MAX_DURATION,
    SHAPING,
    SPHERE_TRAJECTORIES,
    TRIANGLE_TRAJECTORIES,
    from_table,
    setting,
)
from ..control.assembler import AssemblyController, check_rigid_correction, check_turn_veto
from ..control.assembly import Formation, PlannerConfig
from ..control.planar import (
    TRIANGLE_PARAMETERS,
    TriangleController,
    TriangleControllerConfig,
    orbit,
    steps,
)
from ..control.spheres import SphereController, SphereControllerConfig
from ..control.targets import Controller
from ..control.trajectories import Trajectory, double_link, hold, infinity, switching
from ..control.triangles import LookupTable
from ..errors import ConfigError
from ..geometry import separation
from ..models import CONTROL_PERIOD, SPHERE_AMPLITUDE, SPHERE_GRADIENT, SPHERE_PARAMETERS
from ..shaping import FieldShaper
from ..simrig.cameras import CameraConfig, SimulatedCamera, TriangleCamera
from ..simrig.contact import ContactConfig
from ..simrig.plants import PlantConfig, SpherePlant, TrianglePlant, TrianglePlantConfig, formation_turns

__all__ = ["SphereRunConfig", "TriangleRunConfig", "AssemblyRunConfig", "Task",
           "build_task", "make_trajectory", "start_positions", "start_poses", "resolve_parameters"]

#: What the controllers' parameters default to where none are named: the values identified on
#: the simulated rig there (``acouman identify``), the thesis's on a real rig without its own.
DEFAULT_PARAMETERS = {"simulated": "simulated-rig", "rig": "thesis"}
#: The MPC orientation weight's factor that tracks the orbit best with each parameter set
#: (docs/triangles.md, figure 5.6).
BEST_QR_SCALE = {"thesis": 1.0, "simulated-rig": 10.0}


def resolve_parameters(name: str | None, where: str) -> str:
    """The parameter set to use: ``name``, or the default for ``where`` (simulated or rig)."""
    return DEFAULT_PARAMETERS[where] if name is None else name


def make_trajectory(name: str, n: int, period: float | None = None) -> Trajectory:
    """A named reference for balls: ``infinity`` (T default 20 s), ``double-link`` (T1 default
    60 s), ``hold``, or ``switch`` (Infinity, then Double link after two periods: figure 4.7d)."""
    if name == "infinity":
        return infinity(n, period=period or 20.0)
    if name == "double-link":
        return double_link(n, period=period or 60.0)
    if name == "hold":
        return hold(n)
    if name == "switch":
        T = period or 20.0
        return switching([(0.0, infinity(n, period=T)), (2 * T, double_link(n, period=3 * T))])
    raise ConfigError(f"unknown trajectory {name!r}; choose {', '.join(SPHERE_TRAJECTORIES)}")


def start_positions(traj: Trajectory, rng: np.random.Generator) -> np.ndarray:
    """The reference at t = 0 plus up to 3 mm of scatter."""
    return traj(0.0) + rng.uniform(-0.003, 0.003, (traj.n, 2))


def _check_run(duration: float, generators: str, backend: str) -> None:
    if not (math.isfinite(duration) and duration >= CONTROL_PERIOD):
        raise ConfigError(f"duration must be at least one period ({CONTROL_PERIOD:g} s) and finite, got {duration}")
    if duration > MAX_DURATION:
        raise ConfigError(f"duration must be at most {MAX_DURATION:g} s (a week), got {duration:g}")
    if generators not in GENERATOR_KINDS:
        raise ConfigError(f"generators must be one of {', '.join(GENERATOR_KINDS)}, got {generators!r}")
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")


@dataclass
class SphereControllerSettings:
    """``[controller]`` of a sphere run: the parameter set (or identified ``d`` and ``g`` of the
    rig), and the controller's settings (:class:`~acouman.control.spheres.SphereControllerConfig`)."""

    parameters: str | None = None
    d: float | None = setting(None, gt=0, le=100, unit="1/s")
    g: float | None = setting(None, ge=-1, le=1)
    R: float | None = setting(None, gt=0)
    V: float | None = setting(None, gt=0, le=1e-2, unit="m^2")
    delay: int | None = setting(None, ge=0, le=25)
    offset: float | None = None
    repulsion: float | None = setting(None, ge=0, le=1e-3, unit="m^3/s^2")
    lost_after: int | None = setting(None, ge=1, le=90000)
    feedforward: bool | None = None
    disturbance: float | None = setting(None, ge=0, le=1.0, unit="m^2/s^4")

    def __post_init__(self) -> None:
        if self.parameters is not None and self.parameters not in SPHERE_PARAMETERS:
            raise ConfigError(f"[controller] parameters must be one of {', '.join(SPHERE_PARAMETERS)}, "
                              f"got {self.parameters!r}")
        if self.g == 0:
            raise ConfigError("g must not be 0 (the input would not move the ball)")

    def config(self, mode: str, where: str) -> SphereControllerConfig:
        """The controller's configuration for ``mode`` on the rig or the simulated rig."""
        name = resolve_parameters(self.parameters, where)
        model = SPHERE_PARAMETERS[name][0 if mode == "amplitude" else 1]
        if self.d is not None or self.g is not None:  # identified parameters of the rig replace the set's
            model = model.with_params(self.d, self.g)
        extra = {k: v for k, v in asdict(self).items() if v is not None and k not in ("parameters", "d", "g")}
        return SphereControllerConfig(mode=mode, model=model, **extra)


@dataclass
class SphereRunConfig:
    """A sphere run: ``[run]``, ``[plant]``, ``[camera]`` and ``[controller]`` of a TOML file,
    with command-line options on top."""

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
    controller: SphereControllerSettings = field(default_factory=SphereControllerSettings)

    def __post_init__(self) -> None:
        if isinstance(self.controller, dict):
            self.controller = from_table(SphereControllerSettings, self.controller, "[controller]")
        if not 1 <= self.objects <= 8:
            raise ConfigError(f"objects must be between 1 and 8, got {self.objects}")
        _check_run(self.duration, self.generators, self.backend)
        if self.mode not in ("amplitude", "gradient"):
            raise ConfigError(f"mode must be amplitude or gradient, got {self.mode!r}")
        if self.trajectory not in SPHERE_TRAJECTORIES:
            raise ConfigError(f"unknown trajectory {self.trajectory!r}; choose {', '.join(SPHERE_TRAJECTORIES)}")
        if self.period is not None and not (math.isfinite(self.period) and 1.0 <= self.period <= 3600.0):
            raise ConfigError(f"period must be between 1 and 3600 s (the trajectory's), got {self.period:g}")
        if self.camera_kind not in ("model", "render"):
            raise ConfigError("camera must be model (delay and noise) or render (frames through the detector)")
        if self.generators == "ports" and not self.generator_ports:
            raise ConfigError("generators = ports needs generator_ports")
        if self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed}")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TriangleRunConfig:
    """A triangle run. ``parameters`` None: the simulated rig's identified models on the
    simulated rig, the thesis's on a real rig; ``qr_scale`` None: the factor on the MPC's
    orientation weight that tracks best with those models (:data:`BEST_QR_SCALE`)."""

    controller: str = "mpc"
    objects: int = 1
    trajectory: str = "orbit"
    radius: float = 0.025
    orbit_period: float = 30.0
    rotation_period: float = 30.0
    duration: float = 60.0
    seed: int = 0
    backend: str = "auto"
    qr_scale: float | None = None
    actuator: str = "field"
    generators: str = "emulated"
    shaping: str = "subaperture"
    parameters: str | None = None
    translation: tuple[float, float] | None = None  # (d_t, g_t) for the controller instead of the set's
    rotation: tuple[float, float] | None = None  # (d_r, g_r)

    def __post_init__(self) -> None:
        if self.actuator not in ("field", "model"):
            raise ConfigError(f"actuator must be field or model, got {self.actuator!r}")
        _check_run(self.duration, self.generators, self.backend)
        if self.shaping not in SHAPING:
            raise ConfigError(f"shaping must be one of {', '.join(SHAPING)}, got {self.shaping!r}")
        if self.parameters is not None and self.parameters not in TRIANGLE_PARAMETERS:
            raise ConfigError(f"parameters must be one of {', '.join(TRIANGLE_PARAMETERS)}, got {self.parameters!r}")
        for name in ("translation", "rotation"):
            v = getattr(self, name)
            if v is not None and not (len(v) == 2 and 0 < v[0] <= 100 and np.isfinite(v[1]) and v[1] != 0
                                      and abs(v[1]) <= 1e3):
                raise ConfigError(f"{name} must be (0 < d <= 100 1/s, 0 < |g| <= 1e3), got {v!r}")
        if self.controller not in ("lqr", "mpc"):
            raise ConfigError(f"controller must be lqr or mpc, got {self.controller!r}")
        if not 1 <= self.objects <= 4:
            raise ConfigError("objects must be between 1 and 4")
        if self.trajectory not in TRIANGLE_TRAJECTORIES:
            raise ConfigError(f"unknown trajectory {self.trajectory!r}; use {', '.join(TRIANGLE_TRAJECTORIES)}")
        if self.qr_scale is not None and not (math.isfinite(self.qr_scale) and self.qr_scale > 0):
            raise ConfigError("qr_scale must be positive")
        if self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed}")


@dataclass
class AssemblyRunConfig:
    """An assembly run. ``position_tolerance`` (m) and ``orientation_tolerance`` (rad) decide
    when a triangle counts as at its goal. ``qr_scale`` multiplies the MPC's orientation
    weight (33 by default: with the thesis's weights the MPC turns the triangles too slowly
    for assembly, docs/triangles.md). ``qr_scale_assembled`` (3 by default since the fourth
    pass of 2026-12-15; None keeps ``qr_scale``) replaces it while every triangle is at its
    goal: the camera's 1.8 degrees of noise a frame under x 33 kept every MPC of a closed
    formation near full amplitude (docs/assembly.md). ``rigid_groups`` (on by default since
    then) gives the estimators of triangles in formation one rigid body's inputs
    (:class:`~acouman.control.assembler.AssemblyController`): told that its pushes move a
    bonded triangle alone, an estimator believed they worked. ``qr_scale_turning`` (None: keep ``qr_scale``) replaces it
    for a triangle turning in place (``PlannerConfig.turn_first``). The controller uses the thesis's models (5.36), on which the
    planner was tuned. ``second_focus`` (rad; 0 disables), ``second_amplitude`` (Pa),
    ``second_max`` and ``second_force_weight`` give triangles far from their reference
    orientations a second high-pressure point for torque
    (:class:`~acouman.control.planar.TriangleControllerConfig`; on by default since
    2026-12-15: 20 degrees, 2000 Pa, at most two triangles a period, force weight 1,
    docs/assembly.md). ``turn_veto`` (rad; None, the default, disables) withdraws, while the
    whole formation is one rigid group turned more than this from its goals, the foci that
    the array's field says turn it further (:class:`~acouman.control.assembler.AssemblyController`;
    1 degree took the hexagon from 1 to 4 of tuning seeds 0-9 within 60 s, and four triangles
    from 41 to 36 of seeds 0-59 within 30 s, docs/assembly.md). ``rigid_correction`` (None,
    the default, is on wherever ``rigid_groups`` is; since 2026-12-24) sends the triangles of
    a closed formation along the one rigid motion that best carries it onto its goals,
    ``rigid_blend`` (0.25) of the way on to their own goals, fitted to the last
    ``rigid_window`` (25) periods of camera poses
    (:class:`~acouman.control.assembler.AssemblyController`; 67 to 78 of four-triangle
    tuning seeds 0-99 within 30 s, docs/assembly.md, tenth pass)."""

    controller: str = "mpc"
    duration: float = 35.0
    seed: int = 0
    backend: str = "auto"
    qr_scale: float = 33.0
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    position_tolerance: float = 0.0015
    orientation_tolerance: float = math.radians(5.0)
    start_clearance: float = 0.008
    stop_when_assembled: float | None = None
    assign: str = "nearest"
    rotation_cost: float = 0.03
    contact: ContactConfig = field(default_factory=ContactConfig)
    generators: str = "emulated"
    shaping: str = "lm"
    qr_scale_assembled: float | None = 3.0
    qr_scale_turning: float | None = 100.0
    second_focus: float = math.radians(20.0)
    second_amplitude: float = 2000.0
    second_max: int = 2
    second_force_weight: float = 1.0
    second_focus_placed: float | None = None
    rigid_groups: bool = True
    turn_veto: float | None = None
    rigid_correction: bool | None = None
    rigid_blend: float = 0.25
    rigid_window: int = 25

    def __post_init__(self) -> None:
        _check_run(self.duration, self.generators, self.backend)
        check_turn_veto(self.turn_veto, self.rigid_groups)
        if self.rigid_correction is None:  # on wherever there are rigid groups to correct
            self.rigid_correction = self.rigid_groups is True
        check_rigid_correction(self.rigid_correction, self.rigid_blend, self.rigid_window, self.rigid_groups)
        if not isinstance(self.rigid_groups, bool):
            raise ConfigError(f"rigid_groups must be true or false, got {self.rigid_groups!r}")
        if self.controller not in ("lqr", "mpc"):
            raise ConfigError(f"controller must be lqr or mpc, got {self.controller!r}")
        if self.shaping not in SHAPING:
            raise ConfigError(f"shaping must be one of {', '.join(SHAPING)}, got {self.shaping!r}")
        if isinstance(self.planner, dict):
            self.planner = from_table(PlannerConfig, self.planner, "[planner]")
        if isinstance(self.contact, dict):
            self.contact = from_table(ContactConfig, self.contact, "[contact]")
        if not self.position_tolerance > 0 or not self.orientation_tolerance > 0:
            raise ConfigError("tolerances must be positive")
        if not self.qr_scale > 0 or (self.qr_scale_assembled is not None and not self.qr_scale_assembled > 0):
            raise ConfigError("qr_scale and qr_scale_assembled must be positive")
        if self.qr_scale_turning is not None and not self.qr_scale_turning > 0:
            raise ConfigError("qr_scale_turning must be positive")
        if self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed}")
        TriangleControllerConfig(**self.second_foci())  # the controller's checks, once, here

    def second_foci(self) -> dict[str, Any]:
        """The triangle controller's second-focus settings
        (:class:`~acouman.control.planar.TriangleControllerConfig`)."""
        return {"second_focus": self.second_focus, "second_amplitude": self.second_amplitude,
                "second_max": self.second_max, "second_force_weight": self.second_force_weight}


@dataclass
class Task:
    """One task, set up for the loop.

    Attributes
    ----------
    name : str
        ``spheres``, ``triangles`` or ``assembly``.
    controller, shaper
        The loop's controller and field shaper.
    config : dict
        What the log records of the set-up (JSON).
    static : dict of arrays
        Arrays the log records once (goals, waiting positions).
    duration : float
        s.
    seed : int
    simulated_rig : callable
        ``simulated_rig(rng) -> (plant, camera)`` at seeded start poses.
    until : callable, optional
        ``until(plant) -> (() -> bool)``: on the simulated rig, stop early when it turns true.
    """

    name: str
    controller: Controller
    shaper: FieldShaper
    config: dict[str, Any]
    static: dict[str, np.ndarray]
    duration: float
    seed: int
    simulated_rig: Callable[[np.random.Generator], tuple[Any, Any]]
    until: Callable[[Any], Callable[[], bool]] | None = None

    @property
    def periods(self) -> int:
        return int(round(self.duration / CONTROL_PERIOD))


def _spheres(cfg: SphereRunConfig, array: TransducerArray, where: str) -> Task:
    traj = make_trajectory(cfg.trajectory, cfg.objects, cfg.period)
    controller = SphereController(cfg.objects, cfg.controller.config(cfg.mode, where), trajectory=traj)
    # amplitude mode: a true local maximum (zero gradient, negative-definite Hessian) pushes
    # more consistently than (3.7): 1.93 against 2.19 mm mean RMS on Infinity (docs/benchmarks.md)
    criteria = {"amplitude": "true_max", "gradient": "gradient"}
    if cfg.criterion:
        criteria[cfg.mode] = cfg.criterion
    shaper = FieldShaper(array, criteria, backend=cfg.backend)

    def simulated_rig(rng: np.random.Generator) -> tuple[SpherePlant, Any]:
        plant_cfg = cfg.plant
        if plant_cfg.actuator == "model" and plant_cfg.model_gain is None:
            plant_cfg = replace(plant_cfg, model_gain=(SPHERE_AMPLITUDE if cfg.mode == "amplitude"
                                                       else SPHERE_GRADIENT).g)
        plant = SpherePlant(array, start_positions(traj, rng), plant_cfg)
        if cfg.camera_kind == "render":
            from ..simrig.cameras import RenderedCamera

            return plant, RenderedCamera(cfg.objects, delay=cfg.camera.delay, ball_radius=cfg.plant.radius)
        return plant, SimulatedCamera(cfg.objects, cfg.camera, rng)

    config = {"run": cfg.as_dict(), "controller": controller.describe(),
              "trajectory": {"name": traj.name, **traj.params}, "criteria": criteria}
    return Task("spheres", controller, shaper, config, {}, cfg.duration, cfg.seed, simulated_rig)


def _mpc_backend(backend: str) -> str:
    """The MPC's (and the controllers' pairwise geometry's) backend for a run's ``backend``:
    ``numpy`` forces the reference path, ``c`` insists on the compiled code, anything else
    takes it when a build exists."""
    return {"numpy": "numpy", "c": "c"}.get(backend, "auto")


def _triangles(cfg: TriangleRunConfig, array: TransducerArray, where: str) -> Task:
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
    params = resolve_parameters(cfg.parameters, where)
    mt, mr = TRIANGLE_PARAMETERS[params]
    models = {"translation": mt, "rotation": mr}
    if cfg.translation is not None:
        models["translation"] = mt.with_params(*map(float, cfg.translation))
    if cfg.rotation is not None:
        models["rotation"] = mr.with_params(*map(float, cfg.rotation))
    qr = BEST_QR_SCALE[params] if cfg.qr_scale is None else cfg.qr_scale
    ctrl = TriangleController(n, config=TriangleControllerConfig(controller=cfg.controller, seed=cfg.seed,
                                                                 qr_scale=qr, shaping=cfg.shaping,
                                                                 mpc_backend=_mpc_backend(cfg.backend),
                                                                 geometry_backend=_mpc_backend(cfg.backend), **models),
                              trajectory=traj)
    shaper = FieldShaper(array, {"amplitude": "local_max"}, backend=cfg.backend, start="detune")

    def simulated_rig(rng: np.random.Generator) -> tuple[TrianglePlant, TriangleCamera]:
        q0 = traj(0.0) + np.column_stack([rng.uniform(-0.002, 0.002, (n, 2)), rng.uniform(-0.05, 0.05, n)])
        return TrianglePlant(array, q0, TrianglePlantConfig(actuator=cfg.actuator)), TriangleCamera(n, rng=rng)

    run = {**asdict(cfg), "parameters": params, "qr_scale": qr}
    config = {"run": run, "controller": ctrl.describe(), "trajectory": {"name": traj.name, **traj.params}}
    return Task("triangles", ctrl, shaper, config, {}, cfg.duration, cfg.seed, simulated_rig)


def start_poses(formation: Formation, rng: np.random.Generator, clearance: float = 0.008,
                half_width: float = 0.060, tries: int = 50000) -> np.ndarray:
    """Seeded random start poses, the objects scattered round the formation as they would be
    dropped in the pool: vertices within ``half_width`` of the centre, every object
    ``clearance`` from every other and from every goal."""
    f = formation
    H = half_width
    poses: list[np.ndarray] = []
    for k in range(tries):
        if len(poses) == f.n:
            break
        if k % 500 == 499:
            poses = []  # boxed in by the first ones: start again
        p = np.array([*rng.uniform(-H, H, 2), rng.uniform(0, 2 * np.pi)])
        V = f.triangle.world_vertices(*p)
        if np.abs(V).max() > H:
            continue
        if any(separation(V, f.triangle.world_vertices(*o)) < clearance for o in poses):
            continue
        if any(separation(V, f.vertices(j)) < clearance for j in range(f.n)):
            continue
        poses.append(p)
    if len(poses) < f.n:
        raise ConfigError(f"could not place {f.n} triangles {clearance * 1e3:.0f} mm apart from each other and "
                          f"from the goals within {H * 1e3:.0f} mm of the centre")
    return np.array(poses)


def _assembly(cfg: AssemblyRunConfig, formation: Formation, array: TransducerArray, where: str) -> Task:
    from ..control.assembly import symmetry_period
    from .summaries import at_goals

    f = formation
    table = LookupTable(f.triangle)
    ctrl = AssemblyController(f, TriangleControllerConfig(controller=cfg.controller, seed=cfg.seed,
                                                          qr_scale=cfg.qr_scale, shaping=cfg.shaping,
                                                          mpc_backend=_mpc_backend(cfg.backend),
                                                          geometry_backend=_mpc_backend(cfg.backend),
                                                          **cfg.second_foci()),
                              cfg.planner, assign=cfg.assign, rotation_cost=cfg.rotation_cost,
                              qr_scale_assembled=cfg.qr_scale_assembled, table=table,
                              qr_scale_turning=cfg.qr_scale_turning, second_focus_placed=cfg.second_focus_placed,
                              rigid_groups=cfg.rigid_groups, turn_veto=cfg.turn_veto,
                              rigid_correction=cfg.rigid_correction, rigid_blend=cfg.rigid_blend,
                              rigid_window=cfg.rigid_window,
                              turn_model=None if cfg.turn_veto is None else (
                                  lambda: formation_turns(array, f, ctrl.triangles.table, ctrl.triangles.config.z)))
    if cfg.turn_veto is not None:
        ctrl.field_turns()  # here, not in the period where the veto first acts (0.6-1.1 s of field integrals)
    shaper = FieldShaper(array, {"amplitude": "local_max"}, backend=cfg.backend, start="detune")
    def simulated_rig(rng: np.random.Generator) -> tuple[TrianglePlant, TriangleCamera]:
        q0 = start_poses(f, rng, cfg.start_clearance)
        config["start"] = q0.tolist()
        plant = TrianglePlant(array, q0, TrianglePlantConfig(base=f.triangle.base, height=f.triangle.height,
                                                             contact=cfg.contact))
        return plant, TriangleCamera(f.n, rng=rng)

    until = None
    if cfg.stop_when_assembled is not None:
        hold_periods = cfg.stop_when_assembled / CONTROL_PERIOD

        def until(plant: TrianglePlant) -> Callable[[], bool]:
            together = [0]
            sup = ctrl.supervisor

            def done() -> bool:
                ok = sup.slot is not None and at_goals(f.goals[sup.slot], plant.q, cfg.position_tolerance,
                                                       cfg.orientation_tolerance, symmetry_period(f.triangle)).all()
                together[0] = together[0] + 1 if ok else 0
                return together[0] >= hold_periods

            return done

    config = {"run": asdict(cfg), "formation": f.describe(), "controller": ctrl.describe()}
    return Task("assembly", ctrl, shaper, config, {"goals": f.goals, "waiting": f.waiting}, cfg.duration,
                cfg.seed, simulated_rig, until)


def build_task(cfg: SphereRunConfig | TriangleRunConfig | AssemblyRunConfig, array: TransducerArray | None = None,
               formation: Formation | None = None, where: str = "simulated") -> Task:
    """The task a run configuration describes, for the simulated rig (``where="simulated"``)
    or a real one (``"rig"``): the two differ only in the parameters' default."""
    array = array or TransducerArray.acouman16()
    if where not in DEFAULT_PARAMETERS:
        raise ConfigError(f"where must be simulated or rig, got {where!r}")
    if isinstance(cfg, SphereRunConfig):
        return _spheres(cfg, array, where)
    if isinstance(cfg, TriangleRunConfig):
        return _triangles(cfg, array, where)
    if isinstance(cfg, AssemblyRunConfig):
        if formation is None:
            raise ConfigError("the assembly task needs a formation file")
        return _assembly(cfg, formation, array, where)
    raise ConfigError(f"not a run configuration: {type(cfg).__name__}")
