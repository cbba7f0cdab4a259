"""Controllers for planar objects (thesis 5.2): the identified models, LQR with the
brute-force table selection (5.14-5.18), MPC with PSO over table indices (5.19-5.35), the
orbit trajectory (5.41), and seeded QP instances for the cross-validation suite."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..array import AMPLITUDE_CAP, DEFAULT_OBJECT_PLANE_Z
from ..config import SHAPING
from ..errors import ConfigError
from ..geometry import gyration2, signed_distance
from ..models import CONTROL_PERIOD, DEAD_ZONE, AxisModel
from ..problems.mpc import (
    DP_MAX,
    MPC_WEIGHTS,
    TRIANGLE_ROTATION,
    TRIANGLE_SIM_RIG_ROTATION,
    TRIANGLE_SIM_RIG_TRANSLATION,
    TRIANGLE_TRANSLATION,
    MPCWeights,
    condensed_qp,
    mpc_parameters,
    mpc_structure,
    prediction_matrices,
)
from ..shaping import FieldTargets
from ..solvers.agp import agp
from ..solvers.pso import pso_indices
from .trajectories import Trajectory
from .triangles import LookupTable, rotation

_log = logging.getLogger("acouman.control")

__all__ = ["TRIANGLE_PARAMETERS", "LQR_WEIGHTS", "select_lqr", "steps", "select_lqr_reference", "orbit",
           "qp_instances", "MPCPlanner", "TriangleController", "TriangleControllerConfig", "group_inputs",
           "group_inputs_reference"]

#: parameter sets for the triangle controller: name -> (translation, rotation)
TRIANGLE_PARAMETERS = {"thesis": (TRIANGLE_TRANSLATION, TRIANGLE_ROTATION),
                       "simulated-rig": (TRIANGLE_SIM_RIG_TRANSLATION, TRIANGLE_SIM_RIG_ROTATION)}

#: (5.37): Qt = diag(1, 10) (mm/s, mm), Rt = 40 (kPa^2); Qr = diag(1, 10) (rad/s, rad), Rr = 8e-5.
LQR_WEIGHTS = {"Qt": np.diag([1.0, 10.0]) * 1e6, "Rt": 40.0 * 1e-6, "Qr": np.diag([1.0, 10.0]), "Rr": 8e-5 * 1e-6}


def select_lqr(values: np.ndarray, u_body: np.ndarray, u_theta: float, w_tau: float,
               dp_max: float = DP_MAX) -> tuple[int, float, float]:
    """The table entry and amplitude that best realise the LQR inputs (5.15), by brute force.

    For each entry i the amplitude minimising ``(u_x - f_x dP)^2 + (u_y - f_y dP)^2 +
    w_tau (u_theta - tau dP)^2`` on ``[0, dp_max]`` is the clipped least-squares value
    ``(u_x f_x + u_y f_y + w_tau u_theta tau) / (f_x^2 + f_y^2 + w_tau tau^2)``; the entry with
    the smallest cost wins. (The printed (5.16), an average of ratios, is not this minimiser.)

    Returns (index, dP, cost), all entries evaluated at once.
    """
    fx, fy, tau = values[:, 0], values[:, 1], values[:, 2]
    ux, uy = float(u_body[0]), float(u_body[1])
    den = fx * fx + fy * fy + w_tau * tau * tau
    dp = np.clip((ux * fx + uy * fy + w_tau * u_theta * tau) / np.maximum(den, 1e-300), 0.0, dp_max)
    cost = (ux - fx * dp) ** 2 + (uy - fy * dp) ** 2 + w_tau * (u_theta - tau * dp) ** 2
    i = int(np.argmin(cost))
    return i, float(dp[i]), float(cost[i])


def select_lqr_reference(values: np.ndarray, u_body: np.ndarray, u_theta: float, w_tau: float,
                         dp_max: float = DP_MAX) -> tuple[int, float, float]:
    """The same mixed-integer problem solved another way: a bounded scalar minimisation per entry."""
    from scipy.optimize import minimize_scalar

    best = (-1, 0.0, np.inf)
    for i, (fx, fy, tau) in enumerate(values):
        def c(p, fx=fx, fy=fy, tau=tau):
            return (u_body[0] - fx * p) ** 2 + (u_body[1] - fy * p) ** 2 + w_tau * (u_theta - tau * p) ** 2

        r = minimize_scalar(c, bounds=(0.0, dp_max), method="bounded", options={"xatol": 1e-10})
        cand = min((c(0.0), 0.0), (c(dp_max), dp_max), (r.fun, r.x))
        if cand[0] < best[2]:
            best = (i, float(cand[1]), float(cand[0]))
    return best


def steps(n: int, centres: np.ndarray | None = None, hold: float = 2.0, position: float = 0.008,
          angle: float = np.radians(30.0), seed: int = 0, duration: float = 3600.0) -> Trajectory:
    """An identification experiment: poses that jump every ``hold`` seconds to a random offset
    (uniform, up to ``position`` m in x and y and ``angle`` rad) from ``centres``.

    The steps excite the transients that identify d and g separately (a smooth trajectory
    mostly shows their ratio). They fall half a period after the multiples of ``hold``, so that
    no control period samples a jump.
    """
    _check_positive(hold=hold, position=position, angle=angle)
    c = np.zeros((n, 2)) if centres is None else np.asarray(centres, float).reshape(n, 2)
    rng = np.random.default_rng(seed)
    count = int(np.ceil(duration / hold)) + 2
    offsets = np.concatenate([rng.uniform(-position, position, (count, n, 2)),
                              rng.uniform(-angle, angle, (count, n, 1))], axis=2)
    offsets[0] = 0.0
    base = np.column_stack([c, np.zeros(n)])

    def fn(t: float) -> np.ndarray:
        k = int(np.clip(np.floor((t - CONTROL_PERIOD / 2) / hold) + 1, 0, count - 1))
        return base + offsets[k]

    return Trajectory("steps", n, fn, {"hold": hold, "position": position, "angle": angle, "seed": seed})


def _check_positive(**values: float) -> None:
    for k, v in values.items():
        if not (np.isfinite(v) and v > 0):
            raise ConfigError(f"{k} must be positive, got {v}")


def orbit(n: int, radius: float = 0.025, orbit_period: float = 30.0, rotation_period: float = 30.0,
          centres: np.ndarray | None = None) -> Trajectory:
    """x, y = centre + r (cos, sin)(2 pi / To (t + i To / n)); theta = omega (t + i Tr / n) (5.41).

    Returns a trajectory of (n, 3) poses ``[x, y, theta]``.
    """
    c = np.zeros((n, 2)) if centres is None else np.asarray(centres, float).reshape(n, 2)
    i = np.arange(n)
    om = 2 * np.pi / rotation_period

    def fn(t: float) -> np.ndarray:
        a = 2 * np.pi / orbit_period * (t + i * orbit_period / n)
        th = om * (t + i * rotation_period / n)
        return np.column_stack([c[:, 0] + radius * np.cos(a), c[:, 1] + radius * np.sin(a), th])

    def many(ts: np.ndarray) -> np.ndarray:  # fn at k times: (k, n, 3), the same arithmetic
        t = ts[:, None]
        a = 2 * np.pi / orbit_period * (t + i * orbit_period / n)
        th = om * (t + i * rotation_period / n)
        return np.stack([c[:, 0] + radius * np.cos(a), c[:, 1] + radius * np.sin(a), th], axis=-1)

    return Trajectory("orbit", n, fn, {"radius": radius, "orbit_period": orbit_period,
                                       "rotation_period": rotation_period}, many)


def qp_instances(count: int, seed: int = 0, table: LookupTable | None = None,
                 weights: MPCWeights = MPC_WEIGHTS) -> list[tuple[np.ndarray, np.ndarray]]:
    """Seeded (H, F) of the condensed QP from realistic states: poses near the orbit with up to
    10 mm and 20 degrees of error and realistic velocities, the orbit's references over the
    horizon, and random table sequences."""
    table = table or LookupTable()
    rng = np.random.default_rng(seed)
    traj = orbit(1)
    tr = prediction_matrices(TRIANGLE_TRANSLATION, weights.hp)
    ro = prediction_matrices(TRIANGLE_ROTATION, weights.hp)
    out = []
    for _ in range(count):
        t = rng.uniform(0, 30)
        ref = traj(t)[0]
        x, y = ref[:2] + rng.uniform(-0.010, 0.010, 2)
        th = ref[2] + np.radians(rng.uniform(-20, 20))
        x0 = np.array([rng.normal(0, 0.005), x, rng.normal(0, 0.005), y, rng.normal(0, 0.1), th])
        Xr = np.array([[0.0, *traj(t + CONTROL_PERIOD * (k + 1))[0][:1], 0.0,
                        traj(t + CONTROL_PERIOD * (k + 1))[0][1], 0.0,
                        traj(t + CONTROL_PERIOD * (k + 1))[0][2]] for k in range(weights.hp)])
        Xr = Xr[:, [0, 1, 2, 3, 4, 5]]
        _, vals = table.world(x, y, th)
        idx = rng.integers(0, table.m, weights.hc)
        out.append(condensed_qp(tr, ro, vals[idx], x0, Xr, weights))
    return out


@dataclass
class MPCPlanner:
    """One object's MPC: PSO over table-index sequences, each scored by its condensed QP
    solved with accelerated gradient projection.

    ``backend="c"`` makes each step one call of the compiled step (``acouman codegen``), with
    the models, weights and table as run-time inputs; the build must have this planner's
    structure (horizons, table size, swarm, iterations), else a
    :class:`~acouman.errors.CodegenError`. ``"numpy"`` is the reference path (PSO of
    :func:`~acouman.solvers.pso.pso_indices`, :func:`~acouman.problems.mpc.condensed_qp`,
    :func:`~acouman.solvers.agp.agp`). Both draw the swarm's random numbers from the same
    seeded generator in the same order, so for the same seed they make the same choices.
    """

    table: LookupTable = field(default_factory=LookupTable)
    weights: MPCWeights = MPC_WEIGHTS
    particles: int = 5
    iterations: int = 7
    agp_iterations: int = 35
    seed: int = 0
    backend: str = "numpy"
    translation: AxisModel = TRIANGLE_TRANSLATION
    rotation: AxisModel = TRIANGLE_ROTATION

    def __post_init__(self) -> None:
        self.compiled = None
        self.structure = mpc_structure(self.weights, self.table.m, self.particles, self.iterations,
                                       self.agp_iterations)
        if self.backend == "c":
            from ..codegen.mpc import load_mpc

            self.compiled = load_mpc(structure=self.structure)  # refuses a build of another structure
        elif self.backend != "numpy":
            raise ConfigError(f"MPC backend must be numpy or c, got {self.backend!r}")
        self.tr = prediction_matrices(self.translation, self.weights.hp)
        self.ro = prediction_matrices(self.rotation, self.weights.hp)
        self.rng = np.random.default_rng(self.seed)
        self.previous: np.ndarray | None = None
        self.qps = 0
        self._weights0 = self.weights
        self.qr_scale = 1.0  # factor on the orientation weight relative to the weights made with
        self.params = mpc_parameters(self.translation, self.rotation, self.weights, 1.0)
        self.n_random = 2 * self.particles * self.weights.hc * self.iterations

    def scale_orientation_weight(self, factor: float) -> None:
        """Multiply the orientation weight Q_r by ``factor`` relative to the weights this
        planner was made with (both backends; the compiled one takes the factor as an input)."""
        if not factor > 0:
            raise ConfigError("the orientation weight's factor must be positive")
        w = self._weights0
        self.weights = MPCWeights(w.Qt, w.Qr * factor, w.R, w.hp, w.hc)
        self.qr_scale = float(factor)
        self.params[14] = self.qr_scale

    def near_allowed(self, allowed: np.ndarray | None) -> np.ndarray | None:
        """For each table index the nearest allowed one along the outline (None: all allowed)."""
        if allowed is None or allowed.all():
            return None
        ok = np.flatnonzero(allowed)
        m = self.table.m
        j = np.arange(m)
        pos = np.searchsorted(ok, j)  # the allowed neighbours of j round the outline: ok[pos - 1], ok[pos]
        lo, hi = ok[pos - 1], ok[pos % len(ok)]
        dlo, dhi = np.abs(j - lo), np.abs(j - hi)
        dlo, dhi = np.minimum(dlo, m - dlo), np.minimum(dhi, m - dhi)
        # the nearer one; on a tie the lower index (as argmin over the sorted allowed indices)
        return np.where((dlo < dhi) | ((dlo == dhi) & (lo < hi)), lo, hi)

    def warm(self) -> np.ndarray | None:
        """The warm start of the next step: the previous best shifted by one."""
        return None if self.previous is None else np.concatenate([self.previous[1:], self.previous[-1:]])

    def plan(self, x0: np.ndarray, Xr: np.ndarray, allowed: np.ndarray | None = None,
             world: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, float, int]:
        """Best first high-pressure point (world, (2,)), its amplitude P (Pa), and the table index.

        ``allowed`` (m,) bool restricts the table: every index the swarm visits is replaced by
        the nearest allowed one along the outline. ``world`` is ``table.world`` at the pose of
        ``x0`` when the caller has it already.
        """
        near = self.near_allowed(allowed)
        if self.compiled is not None:
            best, P, _, evals = self.compiled.step(self.params, self.table.values, x0, Xr,
                                                   self.rng.random(self.n_random), self.warm(), near)
            self.qps += evals
            self.previous = best
            k = int(best[0])
            point = world[0][k] if world is not None else self.table.point(x0[1], x0[3], x0[5], k)
            return point, float(P[0]) + DEAD_ZONE, k
        w = self.weights
        pts, vals = world if world is not None else self.table.world(x0[1], x0[3], x0[5])
        sols: dict[tuple, np.ndarray] = {}

        def cost(idx: np.ndarray) -> float:
            if near is not None:
                idx = near[idx]
            H, F = condensed_qp(self.tr, self.ro, vals[idx], x0, Xr, w)
            r = agp(H, F, iterations=self.agp_iterations, step="power")  # the compiled step's step size
            self.qps += 1
            sols[tuple(idx)] = r.x
            return float(0.5 * r.x @ H @ r.x + F @ r.x)

        best, _, _ = pso_indices(cost, self.table.m, w.hc, self.rng, self.particles, self.iterations, self.warm())
        if near is not None:
            best = near[best]
        self.previous = best
        dp = sols.get(tuple(best))
        if dp is None:
            cost(best)
            dp = sols[tuple(best)]
        return pts[best[0]], float(dp[0]) + DEAD_ZONE, int(best[0])


# (5.39)-(5.40) in the thesis's units, converted: translation (mm/s, mm) x 1e-6, rotation (rad/s, rad).
TRIANGLE_W_TRANSLATION = np.array([[0.933, 0.0187], [0.0187, 0.965]]) * 1e-6
TRIANGLE_W_ROTATION = np.array([[5.09, 0.102], [0.102, 5.25]]) * 1e-3
TRIANGLE_V_TRANSLATION = 0.873e-6
TRIANGLE_V_ROTATION = 0.001


@dataclass
class TriangleControllerConfig:
    """Settings of :class:`TriangleController` (SI units, radians).

    ``controller`` is ``lqr`` (5.2.1) or ``mpc`` (5.2.2). The LQR input weights follow the
    thesis's rule of 5.3.2 (no saturation below 10 mm or 5 degrees of error): the printed
    (5.37) values, converted, saturate at 10 mm and 20 times over at 5 degrees.
    ``w_tau`` weighs torque against force in the table selection (5.15), 1/m^2 (not given
    in the thesis; 1e5 held a triangle best among 1e4-1e8 in the simulated rig).
    ``qr_scale`` multiplies the MPC's orientation weight Q_r of (5.38) (1: the thesis's).
    ``clearance`` (m): with several objects, table points closer than this to another
    object (its estimated outline) are not used, since a focus there pushes that object too
    (0 disables).
    ``shaping`` says how the field for the high-pressure points is made (``subaperture``:
    each point from its own transducers; ``lm``: one field-shaping solve), and ``z`` (m) is
    the height of the object plane.

    ``second_focus`` (rad; 0, the default, disables; MPC only) gives an object more than
    this far from its reference orientation a second high-pressure point for torque, beside
    the MPC's: one focus serves moving and turning at once, and where the two conflict the
    MPC turns a triangle at a fraction of the rate it could. The second point is the table
    point, at least ``second_spacing`` (m) from the MPC's and allowed by ``clearance``,
    whose pseudo-torque turns the object the right way, best by the score
    ``sign(e) tau / tau_max + second_force_weight (f . f_mpc) / (|f|_max |f_mpc|)``: as much
    torque as the table has, with a force along the one the MPC chose rather than against
    it. Its amplitude is ``second_amplitude`` (Pa); at most ``second_max`` objects get one in
    a period (those farthest from their reference orientations), since the 16 x 16 array
    makes six high-pressure points of 2500 Pa in one field but not eight. The MPC's
    estimator is given the sum of the two inputs.
    """

    controller: str = "mpc"
    w_tau: float = 1.0e5
    delay: int = 2
    particles: int = 5
    iterations: int = 7
    agp_iterations: int = 35
    lost_after: int = 10
    seed: int = 0
    qr_scale: float = 1.0
    mpc_backend: str = "auto"
    geometry_backend: str = "auto"
    clearance: float = 0.004
    translation: AxisModel = TRIANGLE_TRANSLATION
    rotation: AxisModel = TRIANGLE_ROTATION
    shaping: str = "subaperture"
    z: float = DEFAULT_OBJECT_PLANE_Z
    second_focus: float = 0.0
    second_amplitude: float = 2000.0
    second_max: int = 2
    second_spacing: float = 0.012
    second_force_weight: float = 0.5

    def __post_init__(self) -> None:
        if self.shaping not in SHAPING:
            raise ConfigError(f"shaping must be one of {', '.join(SHAPING)}, got {self.shaping!r}")
        if not self.clearance >= 0:
            raise ConfigError("clearance must be non-negative")
        if self.mpc_backend not in ("auto", "numpy", "c"):
            raise ConfigError("mpc_backend must be auto, numpy or c")
        if self.geometry_backend not in ("auto", "numpy", "c"):
            raise ConfigError("geometry_backend must be auto, numpy or c")
        if not self.qr_scale > 0:
            raise ConfigError("qr_scale must be positive")
        if self.controller not in ("lqr", "mpc"):
            raise ConfigError(f"controller must be lqr or mpc, got {self.controller!r}")
        if self.w_tau <= 0:
            raise ConfigError("w_tau must be positive")
        if not (math.isfinite(self.second_focus) and 0 <= self.second_focus < math.pi):
            raise ConfigError(f"second_focus must be in [0, pi) rad, got {self.second_focus}")
        if not (math.isfinite(self.second_amplitude) and DEAD_ZONE < self.second_amplitude <= AMPLITUDE_CAP):
            raise ConfigError(f"second_amplitude must be in ({DEAD_ZONE:.0f}, {AMPLITUDE_CAP:.0f}] Pa, "
                              f"got {self.second_amplitude}")
        if not (isinstance(self.second_max, int) and self.second_max >= 1):
            raise ConfigError(f"second_max must be a positive whole number, got {self.second_max!r}")
        if not (math.isfinite(self.second_spacing) and self.second_spacing > 0):
            raise ConfigError(f"second_spacing must be positive, got {self.second_spacing}")
        if not (math.isfinite(self.second_force_weight) and self.second_force_weight >= 0):
            raise ConfigError(f"second_force_weight must be non-negative, got {self.second_force_weight}")


class TriangleController:
    """Estimator (three delayed Kalman predictors) and LQR or MPC for ``n`` triangles."""

    pose_dims = 3

    def __init__(self, n: int, table: LookupTable | None = None, config: TriangleControllerConfig | None = None,
                 trajectory: Trajectory | None = None) -> None:
        from .kalman import DelayedKalmanPredictor
        from .lqr import dlqr_gain, r_for_no_saturation

        self.config = cfg = config or TriangleControllerConfig()
        self.n = n
        self.table = table or LookupTable()
        self.trajectory = trajectory
        mt, mr = cfg.translation, cfg.rotation
        self.trans = DelayedKalmanPredictor(mt, TRIANGLE_W_TRANSLATION, TRIANGLE_V_TRANSLATION, n, cfg.delay)
        self.rot = DelayedKalmanPredictor(mr, TRIANGLE_W_ROTATION, TRIANGLE_V_ROTATION, n, cfg.delay, axes=1)
        u_t = float(np.abs(self.table.values[:, :2]).max() * DP_MAX)
        u_r = float(np.abs(self.table.values[:, 2]).max() * DP_MAX)
        self.Rt = r_for_no_saturation(mt, u_t, 0.010, LQR_WEIGHTS["Qt"])
        self.Rr = r_for_no_saturation(mr, u_r, np.radians(5.0), LQR_WEIGHTS["Qr"])
        self.Kt = dlqr_gain(mt, LQR_WEIGHTS["Qt"], self.Rt)[0]
        self.Kr = dlqr_gain(mr, LQR_WEIGHTS["Qr"], self.Rr)[0]
        w = MPC_WEIGHTS
        weights = w if cfg.qr_scale == 1.0 else MPCWeights(w.Qt, w.Qr * cfg.qr_scale, w.R, w.hp, w.hc)
        backend = cfg.mpc_backend
        self.mpc_note = ""
        if backend == "auto":  # the compiled step when a build of this structure exists
            from ..codegen import CodegenError
            from ..codegen.mpc import load_mpc

            try:
                load_mpc(structure=mpc_structure(weights, self.table.m, cfg.particles, cfg.iterations,
                                                 cfg.agp_iterations))
                backend = "c"
            except CodegenError as exc:
                backend, self.mpc_note = "numpy", str(exc)
                if cfg.controller == "mpc":
                    _log.warning("the MPC runs in numpy: %s", exc)
        self.mpc_backend = backend
        from .kernels import geometry_kernels

        self._kernels, self.geometry_note = geometry_kernels(cfg.geometry_backend)
        self.geometry_backend = "c" if self._kernels is not None else "numpy"
        self.planners = [MPCPlanner(self.table, weights, cfg.particles, cfg.iterations, cfg.agp_iterations,
                                    seed=cfg.seed + i, backend=backend, translation=mt, rotation=mr)
                         for i in range(n)]
        self.estimate = np.full((n, 3), np.nan)
        self.reference = np.full((n, 3), np.nan)
        #: (n, n) bool or None: the pairs (object, neighbour) the clearance test applies to
        #: (None: every pair); a supervisor may set it every period
        self.clearance_pairs: np.ndarray | None = None
        #: None, or a callable ``(objects, table indices) -> (n,) bool`` on the MPC's choice: the
        #: objects whose points are withdrawn this period (they get no point and no input)
        self.veto: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
        self.second_point = np.full((n, 2), np.nan)  # this period's second points (second_focus)
        F = self.table.values  # the second focus's score scales: the table's largest torque and force
        self._second_scales = (np.abs(F[:, 2]).max(), np.sqrt(F[:, 0] ** 2 + F[:, 1] ** 2).max())
        #: (n,) rad or None: per-object thresholds of the second focus instead of
        #: ``config.second_focus`` (a supervisor may set them every period)
        self.second_thresholds: np.ndarray | None = None
        self.estimate_s = 0.0  # time of the last estimator step, s
        self._last_u = np.zeros((n, 3))
        #: (n,) int or None: rigid groups for the estimators' inputs (objects with the same
        #: label >= 0 move as one body, -1 alone; a supervisor may set them every period)
        self.input_groups: np.ndarray | None = None
        self._gyration2 = gyration2(self.table.triangle.vertices)  # I / m about the centroid, m^2

    def _allowed(self, i: int, est: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """Which of object i's table points ``pts`` (world) lie at least ``clearance`` from
        every other object (the reference for :meth:`_outlines` and :meth:`_clear`)."""
        ok = np.ones(len(pts), bool)
        tri = self.table.triangle
        for j in range(self.n):
            if j == i or not np.isfinite(est[j]).all():
                continue
            if self.clearance_pairs is not None and not self.clearance_pairs[i, j]:
                continue
            if np.linalg.norm(est[j, :2] - est[i, :2]) > 0.1:
                continue
            ok &= signed_distance(pts, tri.world_vertices(*est[j])) >= self.config.clearance
        return ok

    def _outlines(self, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World vertices (n, 3, 2) and unit outward edge normals (n, 3, 2) of every object at
        its estimate, at once (elementwise as ``world_vertices`` and ``outward_normals``)."""
        return self.table.triangle.outlines_many(np.where(np.isfinite(est), est, 0.0))

    def _clear(self, i: int, est: np.ndarray, pts: np.ndarray, V: np.ndarray, N: np.ndarray) -> np.ndarray:
        """:meth:`_allowed` with every neighbour at once, from :meth:`_outlines`."""
        near = np.isfinite(est).all(axis=1) & (np.linalg.norm(est[:, :2] - est[i, :2], axis=1) <= 0.1)
        if self.clearance_pairs is not None:
            near &= self.clearance_pairs[i]
        near[i] = False
        if not near.any():
            return np.ones(len(pts), bool)
        dist = np.max(np.einsum("mjkd,jkd->mjk", pts[:, None, None, :] - V[None, near], N[near]), axis=2)
        return (dist >= self.config.clearance).all(axis=1)

    def _clear_many(self, rows: np.ndarray, est: np.ndarray, worlds: list) -> list[np.ndarray]:
        """:meth:`_clear` of every object in ``rows`` at once (their table points ``worlds[r][0]``,
        the table's m points each): the generated kernel (``acouman_clearance``) where it is
        built, else :meth:`_clear_many_numpy`; the two agree bit for bit."""
        lib = self._kernels
        if lib is None:
            return self._clear_many_numpy(rows, est, worlds)
        V, N = self._outlines(est)
        P = np.ascontiguousarray(np.stack([w[0] for w in worlds]))  # (a, m, 2)
        a, m = P.shape[0], P.shape[1]
        rws = np.ascontiguousarray(rows, dtype=np.int64)
        e = np.ascontiguousarray(est, dtype=float)
        fin = np.isfinite(e).all(axis=1).astype(np.uint8)
        pairs = None if self.clearance_pairs is None else np.ascontiguousarray(self.clearance_pairs, np.uint8)
        ok = np.empty((a, m), np.uint8)
        lib.clearance(a, m, self.n, rws.ctypes.data, P.ctypes.data, e.ctypes.data, fin.ctypes.data,
                      None if pairs is None else pairs.ctypes.data, V.ctypes.data, N.ctypes.data,
                      float(self.config.clearance), 0.1, ok.ctypes.data)
        return list(ok.view(bool))

    def _clear_many_numpy(self, rows: np.ndarray, est: np.ndarray, worlds: list) -> list[np.ndarray]:
        """The reference of :meth:`_clear_many`: one pass over the (object, neighbour) pairs
        within 0.1 m, the arithmetic of :meth:`_clear` elementwise."""
        V, N = self._outlines(est)
        P = np.stack([w[0] for w in worlds])  # (a, m, 2)
        m = P.shape[1]
        fin = np.isfinite(est).all(axis=1)
        gap = est[None, :, :2] - est[rows, None, :2]
        near = fin[None, :] & (np.sqrt(gap[..., 0] ** 2 + gap[..., 1] ** 2) <= 0.1)  # (a, n)
        if self.clearance_pairs is not None:
            near &= self.clearance_pairs[rows]
        near[np.arange(len(rows)), rows] = False
        if not near.any():
            return [np.ones(m, bool) for _ in rows]
        r, j = np.nonzero(near)  # the (object, neighbour) pairs, by object
        px, py = P[r, :, 0], P[r, :, 1]  # (pairs, m): the long axis last, for numpy's inner loops
        dist = None
        for k in range(3):  # each edge of the neighbour: (p - v) . n, as the einsum of _clear
            vx, vy = V[j, k, 0][:, None], V[j, k, 1][:, None]
            nx, ny = N[j, k, 0][:, None], N[j, k, 1][:, None]
            dk = (px - vx) * nx + (py - vy) * ny
            dist = dk if dist is None else np.maximum(dist, dk)
        bad = dist < self.config.clearance
        ok = np.ones((len(rows), m), bool)
        first = np.flatnonzero(np.r_[True, r[1:] != r[:-1]])
        ok[r[first]] = ~np.logical_or.reduceat(bad, first, axis=0)
        return list(ok)

    def describe(self) -> dict:
        c = self.config
        return {"controller": c.controller, "w_tau": c.w_tau, "clearance": c.clearance, "Rt": self.Rt, "Rr": self.Rr,
                "translation": c.translation.as_dict(), "rotation": c.rotation.as_dict(), "delay": c.delay,
                "Kt": self.Kt.tolist(),
                "Kr": self.Kr.tolist(), "table": {"m": self.table.m, "offset": self.table.offset,
                                                  "model": self.table.model},
                "geometry_backend": self.geometry_backend, "geometry_note": self.geometry_note,
                "mpc": {"hp": MPC_WEIGHTS.hp, "hc": MPC_WEIGHTS.hc, "particles": c.particles, "qr_scale": c.qr_scale,
                        "backend": self.mpc_backend, "backend_note": self.mpc_note,
                        "iterations": c.iterations, "agp_iterations": c.agp_iterations}}

    def step(self, measured: np.ndarray, t: float) -> FieldTargets:
        """Measured poses (n, 3; NaN rows missed) at loop time ``t`` -> the period's field
        targets: :meth:`update`, then :meth:`control` for the trajectory's references."""
        self.update(measured)
        return self.targets(*self.control(t))

    def record(self) -> dict[str, np.ndarray]:
        """With ``second_focus``: each object's second high-pressure point this period
        (``second_point``, (n, 2), NaN where it has none); else no task-specific values."""
        if self.config.second_focus > 0 and self.config.controller == "mpc":
            return {"second_point": self.second_point.copy()}
        return {}

    def coast(self, periods: int) -> None:
        """Predict across ``periods`` periods without a measurement or a new input (the last one
        held); the missed-detection counts are left as they were."""
        for _ in range(periods):
            for pred, u, axes in ((self.trans, self._last_u[:, :2], 2), (self.rot, self._last_u[:, 2:3], 1)):
                missed = pred.missed.copy()
                pred.update(np.full((self.n, axes), np.nan))
                pred.missed = missed
                pred.push_input(u)

    def targets(self, objs: np.ndarray, pts: np.ndarray, amps: np.ndarray, u: np.ndarray) -> FieldTargets:
        """The outcome of :meth:`control` as field targets in the object plane."""
        p3 = np.column_stack([pts, np.full(len(objs), self.config.z)]) if len(objs) else np.zeros((0, 3))
        return FieldTargets("amplitude", objs, p3, amps, None, u, strategy=self.config.shaping)

    def update(self, measured: np.ndarray) -> np.ndarray:
        """Feed one period's measured poses to the predictors; the predicted poses (n, 3)."""
        y = np.asarray(measured, float).reshape(self.n, 3).copy()
        prev_th = self.rot.xd[:, 0, 1]
        ok = np.isfinite(y[:, 2]) & np.isfinite(prev_th)
        y[ok, 2] = prev_th[ok] + (y[ok, 2] - prev_th[ok] + np.pi) % (2 * np.pi) - np.pi  # unwrap
        t0 = time.perf_counter()
        et = self.trans.update(y[:, :2])  # (n, 2, [v, x])
        er = self.rot.update(y[:, 2:3])  # (n, 1, [w, th])
        est = np.column_stack([et[:, 0, 1], et[:, 1, 1], er[:, 0, 1]])
        self.estimate = est
        self._et, self._er = et, er
        self.estimate_s = time.perf_counter() - t0
        return est.copy()

    def horizon(self, t: float) -> np.ndarray:
        """The MPC's references over the horizon at ``t`` for every object (n, hp, 6):
        ``[v_x, x, v_y, y, omega, theta]`` at t + k T_s, k = 1..hp (theta not yet unwrapped
        to the estimate): one evaluation for all steps when the trajectory has ``at`` and
        ``velocity_at``, else one per step for all objects."""
        hp = MPC_WEIGHTS.hp
        out = np.empty((self.n, hp, 6))
        times = t + CONTROL_PERIOD * np.arange(1, hp + 1)
        if hasattr(self.trajectory, "at"):  # every horizon step at once
            out[:, :, 1::2] = np.asarray(self.trajectory.at(times), float).transpose(1, 0, 2)
            out[:, :, 0::2] = np.asarray(self.trajectory.velocity_at(times), float).transpose(1, 0, 2)
            return out
        for h, th in enumerate(times):
            out[:, h, 1::2] = np.asarray(self.trajectory(th), float)
            out[:, h, 0::2] = np.asarray(self.trajectory.velocity(th), float)
        return out

    def control(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The high-pressure points and amplitudes for the latest estimate and the references at ``t``.

        The references over the MPC's horizon come from one vectorised trajectory evaluation
        for all objects and steps, the clearance test takes every neighbour at once, and the
        compiled MPC makes every object's step in one call; what is left per object (the
        pose's table points, the LQR's selection, the point and input of the chosen entry) is
        a few small array operations, written as before so that the numpy path's figures stay
        the same to the last bit."""
        et, er, est = self._et, self._er, self.estimate
        cfg = self.config
        ref = self.trajectory(t)
        vref = self.trajectory.velocity(t)
        # an object without a reference (a supervisor that has not planned it yet) gets no
        # focus: a NaN reference gives a NaN input, which the estimator would keep for good
        active = (np.isfinite(est).all(axis=1) & (self.trans.missed < cfg.lost_after)
                  & np.isfinite(np.asarray(ref, float)).all(axis=1))
        self.reference = np.asarray(ref, float).copy()
        u = np.zeros((self.n, 3))
        X0 = np.column_stack([et[:, 0, 0], et[:, 0, 1], et[:, 1, 0], et[:, 1, 1], er[:, 0, 0], er[:, 0, 1]])
        idx, worlds, allowed = [], [], []
        check = self.n > 1 and cfg.clearance > 0
        rows = np.flatnonzero(active)
        # table points and values at each pose, once
        wp, wf = self.table.world_many(X0[rows][:, (1, 3, 5)])  # each as table.world, bit for bit
        world_of = [(wp[r], wf[r]) for r in range(len(rows))]
        clear = self._clear_many(rows, est, world_of) if check and len(rows) else [None] * len(rows)
        for i, world, ok in zip(rows, world_of, clear):
            if ok is not None and not ok.any():
                continue  # every point would push a neighbour: leave this object to the others
            idx.append(i)
            worlds.append(world)
            allowed.append(ok)
        idx = np.array(idx, int)
        if cfg.controller == "mpc" and len(idx):
            x0 = X0[idx]
            Xr = self.horizon(t)[idx]
            th = x0[:, 5:6]
            Xr[:, :, 5] = th + (Xr[:, :, 5] - th + np.pi) % (2 * np.pi) - np.pi
            ks, Ps = self._plan(idx, x0, Xr, allowed, worlds)
        if cfg.controller == "mpc":
            out = self._inputs_mpc(idx, ks if len(idx) else None, Ps if len(idx) else None, worlds, u)
            self.second_point[:] = np.nan
            if cfg.second_focus > 0 and len(idx):
                sec = self._second_foci(idx, ks, Ps, worlds, allowed, X0[idx], self.reference[idx])
                out = self._with_second(out, sec, worlds)
            if self.veto is not None and len(idx):
                drop = self.veto(idx, np.asarray(ks, int))
                if drop.any():  # those objects get no point, and their estimators no input
                    u[drop] = 0.0
                    keep = ~drop[out[0]]
                    out = (out[0][keep], out[1][keep], out[2][keep], u)
            self._push(u)
            return out
        pts, amps = [], []
        for r, i in enumerate(idx):
            x0 = X0[i]
            th = x0[5]
            if cfg.controller == "lqr":
                th_ref = th + (ref[i, 2] - th + np.pi) % (2 * np.pi) - np.pi
                ex = np.array([x0[0] - vref[i, 0], x0[1] - ref[i, 0]])
                ey = np.array([x0[2] - vref[i, 1], x0[3] - ref[i, 1]])
                eth = np.array([x0[4] - vref[i, 2], th - th_ref])
                uw = np.array([-self.Kt @ ex, -self.Kt @ ey])
                uth = float(-self.Kr @ eth)
                ub = rotation(th).T @ uw  # (5.14)
                ok = allowed[r]
                if ok is None:
                    k, dp, _ = select_lqr(self.table.values, ub, uth, cfg.w_tau)
                else:
                    okk = np.flatnonzero(ok)
                    k, dp, _ = select_lqr(self.table.values[okk], ub, uth, cfg.w_tau)
                    k = int(okk[k])
                point = np.array([x0[1], x0[3]]) + rotation(th) @ self.table.points[k]  # (5.17)
            else:
                k = int(ks[r])
                point = worlds[r][0][k]
                dp = Ps[r] - DEAD_ZONE
            f = self.table.values[k]
            fw = rotation(th) @ f[:2]
            u[i] = [fw[0] * dp, fw[1] * dp, f[2] * dp]
            pts.append(point)
            amps.append(min(dp + DEAD_ZONE, DP_MAX + DEAD_ZONE))
        self._push(u)
        return idx, np.array(pts).reshape(-1, 2), np.array(amps), u

    def rest(self, t: float) -> FieldTargets:
        """A period with every output off: no object gets a point, the estimators are told
        that no input acts, and the references are kept for the log."""
        self.reference = np.asarray(self.trajectory(t), float).copy()
        self.second_point[:] = np.nan
        u = np.zeros((self.n, 3))
        self._push(u)
        return FieldTargets("amplitude", np.zeros(0, int), np.zeros((0, 3)), np.zeros(0), None, u,
                            strategy=self.config.shaping, off=True)

    def _inputs_mpc(self, idx: np.ndarray, ks: np.ndarray | None, Ps: np.ndarray | None, worlds: list, u: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The MPC's chosen table entries ``ks`` and amplitudes ``Ps`` (Pa) of objects ``idx``
        as points, amplitudes and inputs, every object at once: the entry's point and
        world-frame (fx, fy, tau) from the objects' tables (``worlds``, as
        :meth:`LookupTable.world`), times the amplitude above the dead zone."""
        if not len(idx):
            return idx, np.zeros((0, 2)), np.zeros(0), u
        rr = np.arange(len(idx))
        k = np.asarray(ks, int)
        WP = np.stack([w[0] for w in worlds])
        WF = np.stack([w[1] for w in worlds])
        dp = np.asarray(Ps, float) - DEAD_ZONE
        u[idx] = WF[rr, k] * dp[:, None]
        return idx, WP[rr, k], np.minimum(dp + DEAD_ZONE, DP_MAX + DEAD_ZONE), u

    def _second_foci(self, idx: np.ndarray, ks: np.ndarray, Ps: np.ndarray, worlds: list,
                     allowed: list[np.ndarray | None], x0: np.ndarray, ref: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The second high-pressure points of ``second_focus`` (the configuration's docstring):
        which of the rows of ``idx`` get one, and the table index of each; every object at once
        (:meth:`_second_foci_reference` is the same object by object)."""
        cfg = self.config
        e = (ref[:, 2] - x0[:, 5] + np.pi) % (2 * np.pi) - np.pi
        thr = cfg.second_focus if self.second_thresholds is None else self.second_thresholds[idx]
        rows = np.flatnonzero(np.abs(e) > thr)
        if len(rows) > cfg.second_max:  # the farthest from their reference orientations
            rows = np.sort(rows[np.argsort(-np.abs(e[rows]), kind="stable")[:cfg.second_max]])
        if not len(rows):
            return rows, rows
        F, P = self.table.values, self.table.points
        tmax, fmax = self._second_scales
        k = np.asarray(ks, int)[rows]
        sgn = np.sign(e[rows])[:, None]
        fk = F[k, :2]
        nk = np.sqrt(fk[:, 0] ** 2 + fk[:, 1] ** 2)
        along = (np.asarray(Ps, float)[rows] - DEAD_ZONE > 0) & (nk > 0)  # a direction only if it pushes
        dk = np.where(along[:, None], fk / np.where(nk > 0, nk, 1.0)[:, None], 0.0)
        score = sgn * F[None, :, 2] / tmax + cfg.second_force_weight * (
            dk[:, 0:1] * F[None, :, 0] + dk[:, 1:2] * F[None, :, 1]) / fmax
        dx, dy = P[None, :, 0] - P[k, 0:1], P[None, :, 1] - P[k, 1:2]
        ok = (dx * dx + dy * dy >= cfg.second_spacing ** 2) & (sgn * F[None, :, 2] > 0)
        for r, rr in enumerate(rows):
            if allowed[rr] is not None:
                ok[r] &= allowed[rr]
        score = np.where(ok, score, -np.inf)
        j = np.argmax(score, axis=1)
        good = ok[np.arange(len(rows)), j]
        return rows[good], j[good]

    def _second_foci_reference(self, idx: np.ndarray, ks: np.ndarray, Ps: np.ndarray, worlds: list,
                               allowed: list[np.ndarray | None], x0: np.ndarray, ref: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_second_foci` object by object and table point by table point (the tests'
        reference)."""
        cfg = self.config
        F, P = self.table.values, self.table.points
        tmax = max(abs(v) for v in F[:, 2])
        fmax = max(math.hypot(a, b) for a, b in F[:, :2])
        errors = [(ref[r, 2] - x0[r, 5] + math.pi) % (2 * math.pi) - math.pi for r in range(len(idx))]
        thr = [cfg.second_focus if self.second_thresholds is None else self.second_thresholds[i] for i in idx]
        cand = [r for r in range(len(idx)) if abs(errors[r]) > thr[r]]
        cand = sorted(sorted(cand, key=lambda r: -abs(errors[r]))[:cfg.second_max])
        rows, picks = [], []
        for r in cand:
            k = int(ks[r])
            sgn = math.copysign(1.0, errors[r])
            fk = F[k, :2]
            nk = math.hypot(*fk)
            d = fk / nk if (Ps[r] - DEAD_ZONE > 0 and nk > 0) else np.zeros(2)
            best, bj = -math.inf, None
            for j in range(len(P)):
                if sgn * F[j, 2] <= 0 or math.dist(P[j], P[k]) < cfg.second_spacing:
                    continue
                if allowed[r] is not None and not allowed[r][j]:
                    continue
                sc = sgn * F[j, 2] / tmax + cfg.second_force_weight * (d[0] * F[j, 0] + d[1] * F[j, 1]) / fmax
                if sc > best:
                    best, bj = sc, j
            if bj is not None:
                rows.append(r)
                picks.append(bj)
        return np.array(rows, int), np.array(picks, int)

    def _with_second(self, out: tuple, sec: tuple[np.ndarray, np.ndarray], worlds: list) -> tuple:
        """The MPC's points, amplitudes and inputs with the second points ``sec`` added: their
        world points after the first ones (the field targets list an object twice), their
        inputs added to the objects' inputs."""
        idx, pts, amps, u = out
        rows, j = sec
        if not len(rows):
            return out
        WP = np.stack([worlds[r][0][jj] for r, jj in zip(rows, j)])
        WF = np.stack([worlds[r][1][jj] for r, jj in zip(rows, j)])
        a = self.config.second_amplitude
        u[idx[rows]] += WF * (a - DEAD_ZONE)
        self.second_point[idx[rows]] = WP
        return (np.concatenate([idx, idx[rows]]), np.vstack([pts, WP]),
                np.concatenate([amps, np.full(len(rows), a)]), u)

    def _plan(self, idx: np.ndarray, x0: np.ndarray, Xr: np.ndarray, allowed: list[np.ndarray | None],
              worlds: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        """The MPC step of objects ``idx``: first table index and amplitude P (Pa) of each; the
        compiled path in one call for all of them."""
        planners = [self.planners[i] for i in idx]
        comp = planners[0].compiled
        if comp is None:
            out = [pl.plan(x0[r], Xr[r], allowed[r], worlds[r]) for r, pl in enumerate(planners)]
            return np.array([o[2] for o in out], int), np.array([o[1] for o in out])
        hc, m = comp.hc, comp.m
        warm = np.full((len(idx), hc), -1)
        near = None
        for r, pl in enumerate(planners):
            w = pl.warm()
            if w is not None:
                warm[r] = w
            nr = pl.near_allowed(allowed[r])
            if nr is not None:
                if near is None:
                    near = np.full((len(idx), m), -1)
                near[r] = nr
        best, P, _, evals = comp.step_many(np.stack([pl.params for pl in planners]), self.table.values, x0, Xr,
                                           np.stack([pl.rng.random(pl.n_random) for pl in planners]), warm, near)
        for r, pl in enumerate(planners):
            pl.previous = best[r]
            pl.qps += int(evals[r])
        return best[:, 0], P[:, 0] + DEAD_ZONE

    def _push(self, u: np.ndarray) -> None:
        if self.input_groups is not None:
            u = group_inputs(u, self.estimate[:, :2], self.input_groups, self.trans.model.g, self.rot.model.g,
                             self._gyration2)
        self.trans.push_input(u[:, :2])
        self.rot.push_input(u[:, 2:3])
        self._last_u = u


def group_inputs(u: np.ndarray, positions: np.ndarray, groups: np.ndarray, g_t: float, g_r: float,
                 gyration2: float) -> np.ndarray:
    """The inputs (n, 3) that give each object of a rigid group the motion the group makes.

    An object's estimator predicts its motion from its own input, ``g_t u_f`` and ``g_r u_tau``
    (the axis models' gains), as if it were free. Bonded to others, it moves with them: the
    group's centroid accelerates with the mean of the members' accelerations, and the group
    turns with the members' torques and the moments of their forces about its centroid over
    the group's inertia (``gyration2`` = I / m of one member, m^2; equal members). Each member
    gets the input its own model needs to make that motion (the centripetal part, at the
    turning rates of a formation, is left out). A member without a finite position, or in
    a group of one, keeps its input.

    Parameters
    ----------
    u : (n, 3) inputs [fx, fy, tau] in the world frame, as pushed to the estimators
    positions : (n, 2) m, the objects' estimated centroids
    groups : (n,) int, the group of each object, -1 alone
    g_t, g_r : float, the translation and rotation models' input gains
    gyration2 : float, m^2
    """
    u = np.asarray(u, float)
    out = u.copy()
    p = np.asarray(positions, float)
    g = np.where(np.isfinite(p).all(axis=1), np.asarray(groups, int), -1)
    rows = np.flatnonzero(g >= 0)
    if not len(rows):
        return out
    _, inv = np.unique(g[rows], return_inverse=True)
    many = np.bincount(inv) >= 2  # a group of one moves as its own input says
    keep = many[inv]
    rows, inv = rows[keep], (np.cumsum(many) - 1)[inv[keep]]  # the groups of two or more, 0..k-1
    if not len(rows):
        return out
    count = np.bincount(inv).astype(float)
    uf, ut, pr = u[rows, :2], u[rows, 2], p[rows]
    cx, cy = np.bincount(inv, pr[:, 0]) / count, np.bincount(inv, pr[:, 1]) / count
    rx, ry = pr[:, 0] - cx[inv], pr[:, 1] - cy[inv]
    fx, fy = np.bincount(inv, uf[:, 0]) / count, np.bincount(inv, uf[:, 1]) / count
    torque = np.bincount(inv, ut)
    moment = np.bincount(inv, rx * uf[:, 1] - ry * uf[:, 0])
    spread = np.bincount(inv, rx * rx + ry * ry)
    alpha = (g_r * torque + g_t * moment / gyration2) / (count + spread / gyration2)  # rad/s^2
    a = alpha[inv]
    out[rows, 0] = fx[inv] - a * ry / g_t
    out[rows, 1] = fy[inv] + a * rx / g_t
    out[rows, 2] = a / g_r
    return out


def group_inputs_reference(u: np.ndarray, positions: np.ndarray, groups: np.ndarray, g_t: float, g_r: float,
                           gyration2: float) -> np.ndarray:
    """:func:`group_inputs` group by group and member by member (the reference of the tests)."""
    u = np.asarray(u, float)
    out = u.copy()
    for label in sorted(set(int(x) for x in groups if x >= 0)):
        members = [i for i in range(len(u)) if groups[i] == label and np.isfinite(positions[i]).all()]
        if len(members) < 2:
            continue
        c = np.mean([positions[i] for i in members], axis=0)
        f = np.mean([u[i, :2] for i in members], axis=0)
        num, den = 0.0, 0.0
        for i in members:
            r = positions[i] - c
            num += g_r * u[i, 2] + g_t * (r[0] * u[i, 1] - r[1] * u[i, 0]) / gyration2
            den += 1.0 + (r @ r) / gyration2
        alpha = num / den
        for i in members:
            r = positions[i] - c
            acc = g_t * f + alpha * np.array([-r[1], r[0]])
            out[i] = [acc[0] / g_t, acc[1] / g_t, alpha / g_r]
    return out
