"""Assembly of triangles into a formation on the simulated rig (thesis chapter 6).

The same loop as the triangle runs: delayed noisy camera, Kalman predictors, MPC (or LQR)
per triangle, one field solve per period, the plant moved by the field the quantised phases
make; in between, the :class:`~acouman.control.assembly.AssemblySupervisor` turns estimates
into references. The plant has contact and adhesion between triangles.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..array import TransducerArray
from ..control.assembly import AssemblySupervisor, Formation, PlannerConfig, _wrap
from ..errors import ConfigError
from ..geometry import separation
from ..models import CONTROL_PERIOD
from ..runtime.log import RunLog, load_log
from ..shaping import FieldShaper
from ..simrig.contact import ContactConfig

__all__ = ["AssemblyRunConfig", "simulate_assembly", "summarise_assembly", "start_poses"]


@dataclass
class AssemblyRunConfig:
    """A simulated assembly run. ``position_tolerance`` (m) and ``orientation_tolerance``
    (rad) decide when a triangle counts as at its goal. ``qr_scale`` multiplies the MPC's
    orientation weight (33 by default: with the thesis's weights the MPC turns the triangles
    too slowly for assembly, docs/triangles.md). ``qr_scale_assembled`` (None: keep
    ``qr_scale``) replaces it while every triangle is at its goal: the bonded formation turns
    as one body, far slower than one triangle, and the weight tuned for one triangle makes
    it wobble by a few degrees and up to 1.5 mm."""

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
    qr_scale_assembled: float | None = 10.0

    def __post_init__(self) -> None:
        if self.generators not in ("emulated", "direct"):
            raise ConfigError(f"generators must be emulated or direct, got {self.generators!r}")
        if self.controller not in ("lqr", "mpc"):
            raise ConfigError(f"controller must be lqr or mpc, got {self.controller!r}")
        if not self.duration > 0:
            raise ConfigError("duration must be positive")
        if isinstance(self.planner, dict):
            self.planner = PlannerConfig(**self.planner)
        if isinstance(self.contact, dict):
            self.contact = ContactConfig(**self.contact)
        if not self.position_tolerance > 0 or not self.orientation_tolerance > 0:
            raise ConfigError("tolerances must be positive")
        if not self.qr_scale > 0 or (self.qr_scale_assembled is not None and not self.qr_scale_assembled > 0):
            raise ConfigError("qr_scale and qr_scale_assembled must be positive")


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


def simulate_assembly(formation: Formation, cfg: AssemblyRunConfig, out_dir: str | Path,
                      array: TransducerArray | None = None,
                      progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Assemble ``formation`` on the simulated rig; write ``log.npz`` and ``summary.json``."""
    from ..control.planar import TriangleController, TriangleControllerConfig
    from ..phases import degrees_to_phases
    from ..simrig.cameras import TriangleCamera
    from ..simrig.edges import simulated_edges
    from ..simrig.plants import TrianglePlant, TrianglePlantConfig
    from .simulate import driven, shape_foci

    array = array or TransducerArray.acouman16()
    rng = np.random.default_rng(cfg.seed)
    f = formation
    n = f.n
    q0 = start_poses(f, rng, cfg.start_clearance)
    plant = TrianglePlant(array, q0, TrianglePlantConfig(base=f.triangle.base, height=f.triangle.height,
                                                              contact=cfg.contact))
    camera = TriangleCamera(n, rng=rng)
    sup = AssemblySupervisor(f, cfg.planner, assign=cfg.assign, rotation_cost=cfg.rotation_cost)
    from ..control.triangles import LookupTable

    table = LookupTable(f.triangle)
    ctrl = TriangleController(n, table=table, config=TriangleControllerConfig(controller=cfg.controller,
                                                                                seed=cfg.seed, qr_scale=cfg.qr_scale),
                              trajectory=sup.reference)
    shaper = FieldShaper(array, {"amplitude": "local_max"}, backend=cfg.backend, start="detune")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = asdict(cfg)
    config = {"run": run, "formation": f.describe(), "plant": plant.describe(), "controller": ctrl.describe(),
              "array": array.describe(), "period": CONTROL_PERIOD, "start": q0.tolist()}
    log = RunLog(out / "log.npz", {"transducers": array.positions, "goals": f.goals, "waiting": f.waiting}, config)
    periods = int(round(cfg.duration / CONTROL_PERIOD))
    compute: list[float] = []
    t_wall = time.perf_counter()
    k = 0
    z = plant.config.z
    together = 0
    closed = False
    rig = simulated_edges(cfg.generators, plant, camera)
    with driven(rig, log, lambda: k + 1 >= periods or (cfg.stop_when_assembled is not None
                                                      and together * CONTROL_PERIOD >= cfg.stop_when_assembled)):
        for k in range(periods):
            t = k * CONTROL_PERIOD
            t0 = time.perf_counter()
            meas = rig.measure()
            est = ctrl.update(meas)
            ref = sup.plan(t, est)
            if cfg.controller == "mpc" and cfg.qr_scale_assembled is not None and sup.closed() != closed:
                closed = sup.closed()  # the weights change only when the formation closes or opens
                for planner in ctrl.planners:
                    planner.scale_orientation_weight(cfg.qr_scale_assembled / cfg.qr_scale if closed else 1.0)
            objs, pts, amps, u = ctrl.control(t)
            res, deg, points, amp_log = shape_foci(shaper, objs, pts, amps, z, n, cfg.shaping)
            compute.append(time.perf_counter() - t0)
            acked = rig.apply(deg, res["duties"])
            slot = sup.slot if sup.slot is not None else np.full(n, -1)
            log.record(t=t, phases=degrees_to_phases(deg), points=points, amplitudes=amp_log, reference=ref,
                       measured=meas, true=plant.q.copy(), estimate=est, goal=sup.goals_of_objects(),
                       slot=slot.copy(), stage=sup.stage_of_objects(), overlap=_max_overlap(f, plant.q),
                       bonds=len(plant.contacts.bonds) if plant.contacts else 0,
                       compute_s=compute[-1], solve_ok=res["ok"], generator_ok=acked,
                       duties=res["duties"].astype(np.int16))
            rig.advance(CONTROL_PERIOD)
            if progress is not None:
                progress(1)
            if cfg.stop_when_assembled is not None:
                together = together + 1 if sup.slot is not None and _at_goals(
                    f.goals[sup.slot], plant.q, cfg).all() else 0
                if together * CONTROL_PERIOD >= cfg.stop_when_assembled:
                    break
    wall = time.perf_counter() - t_wall
    summary = summarise_assembly(out / "log.npz", cfg.position_tolerance, cfg.orientation_tolerance)
    c = np.array(compute) * 1e3
    summary.update({"compute_ms_p50": float(np.percentile(c, 50)), "compute_ms_p99": float(np.percentile(c, 99)),
                    "overruns": int(np.sum(c > CONTROL_PERIOD * 1e3)),
                    "realtime_factor": (k + 1) * CONTROL_PERIOD / wall,
                    "bonds_broken": plant.contacts.broken if plant.contacts else 0,
                    "switched_at_s": {f.names[i]: v for i, v in sorted(sup.switched_at.items())},
                    "attached_early": [f.names[i] for i in sup.attached],
                    "log": str(out / "log.npz")})
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary


def _at_goals(goals: np.ndarray, q: np.ndarray, cfg: AssemblyRunConfig) -> np.ndarray:
    pe = np.linalg.norm(q[:, :2] - goals[:, :2], axis=1)
    oe = np.abs(_wrap(q[:, 2] - goals[:, 2]))
    return (pe <= cfg.position_tolerance) & (oe <= cfg.orientation_tolerance)


def _max_overlap(f: Formation, q: np.ndarray) -> float:
    worst = 0.0
    for i in range(f.n):
        for j in range(i + 1, f.n):
            if np.linalg.norm(q[i, :2] - q[j, :2]) < 0.05:
                worst = max(worst, -separation(f.triangle.world_vertices(*q[i]), f.triangle.world_vertices(*q[j])))
    return worst


def summarise_assembly(log_path: str | Path, position_tolerance: float = 0.0015,
                       orientation_tolerance: float = math.radians(5.0)) -> dict[str, Any]:
    """Final pose errors, whether and when the formation was assembled (every triangle within
    the tolerances from then to the end), the order used, the worst overlap."""
    a, config = load_log(log_path)
    fd = config["formation"]
    t = a["t"]
    slot = a["slot"][-1] if len(t) else np.full(len(fd["names"]), -1)
    assigned = bool(np.all(slot >= 0))
    obj = np.argsort(slot) if assigned else np.arange(len(slot))  # the object at each goal
    q = a["true"][:, obj]  # by goal
    goals = np.asarray(a["goals"])
    pe = np.linalg.norm(q[:, :, :2] - goals[None, :, :2], axis=2)
    oe = np.abs(_wrap(q[:, :, 2] - goals[None, :, 2]))
    ok = ((pe <= position_tolerance) & (oe <= orientation_tolerance)).all(axis=1) & np.all(a["slot"] >= 0, axis=1)
    assembled = bool(ok[-1]) if len(ok) else False
    time_s = None
    if assembled:
        bad = np.flatnonzero(~ok)
        first = bad[-1] + 1 if len(bad) else 0
        time_s = float(t[first])
    return {
        "formation": fd["name"], "objects": len(fd["names"]), "names": fd["names"], "order": fd["order"],
        "controller": config["run"]["controller"], "seed": config["run"]["seed"],
        "periods": int(a["periods"]), "complete": bool(a["complete"]),
        "assembled": assembled, "time_s": time_s,
        "assignment": {fd["names"][g]: int(obj[g]) for g in range(len(obj))} if assigned else None,
        "pose_errors_mm": [float(v) * 1e3 for v in pe[-1]] if len(pe) else [],
        "orientation_errors_deg": [float(np.degrees(v)) for v in oe[-1]] if len(oe) else [],
        "tolerances": {"position_mm": position_tolerance * 1e3, "orientation_deg": math.degrees(orientation_tolerance)},
        "max_overlap_mm": float(np.max(a["overlap"])) * 1e3 if len(t) else 0.0,
        "max_commanded_amplitude_pa": float(np.nanmax(a["amplitudes"])) if np.isfinite(a["amplitudes"]).any()
        else None,
    }
