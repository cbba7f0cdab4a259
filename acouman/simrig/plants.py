"""The simulated rig: floating balls in a pool, moved by the field the sent phases make, and a
delayed, noisy camera that sometimes misses a ball.

The plant is physics, not the controller's model: the force on a ball is proportional to the
mean of -grad |P|^2 over its footprint on the water (the waterline circle of a floating
polypropylene ball), computed from the field of the phases as sent (whole degrees), with
linear drag, ball-ball and wall contact.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache

import numpy as np

from ..array import DEFAULT_OBJECT_PLANE_Z, TransducerArray
from ..config import from_table
from ..errors import ConfigError
from ..field import propagators
from ..models import CONTROL_PERIOD, SPHERE_GRADIENT
from .contact import ContactConfig, TriangleContacts
from .surface import surface_abs2

__all__ = [
    "PlantConfig",
    "SpherePlant",
    "TrianglePlant",
    "TrianglePlantConfig",
    "calibrate_force_gain",
    "calibrate_triangle_gains",
    "footprint_gradient",
    "footprint_gradient_reference",
    "triangle_wrench",
    "triangle_wrench_reference",
    "waterline_radius",
]


def waterline_radius(radius: float, density_ratio: float) -> float:
    """Radius of the waterline circle of a floating sphere of relative density ``density_ratio``."""
    if not 0 < density_ratio < 1:
        raise ConfigError("a floating ball needs a density ratio between 0 and 1")
    # exposed cap of height h = a r holds (1 - density_ratio) of the volume: a^2 (3 - a) = 4 (1 - rho)
    lo, hi = 0.0, 2.0
    for _ in range(60):
        a = 0.5 * (lo + hi)
        if a * a * (3 - a) < 4 * (1 - density_ratio):
            lo = a
        else:
            hi = a
    return radius * math.sqrt(max(0.0, 1 - (1 - a) ** 2))


@dataclass
class PlantConfig:
    """Parameters of the simulated pool and balls (SI units).

    Attributes
    ----------
    radius : float
        Ball radius, m (10 mm polypropylene balls).
    density_ratio : float
        Ball density over water density (polypropylene 0.9); sets the footprint.
    drag : float
        Linear drag rate, 1/s (the gradient model's identified 2.20).
    force_gain : float, optional
        Acceleration per Pa^2/m of footprint-mean gradient, m/s^2 / (Pa^2/m); default calibrated
        so that commanded gradients act with the gradient model's gain (-0.122 mm/s^2 per kPa^2/m).
    rim_points : int
        Quadrature points on the footprint's rim (the mean gradient over a disc is
        ``(2/r) mean(|P|^2 n)`` on its rim, by the divergence theorem).
    pool_half_width : float
        The pool's walls are at +-this, m.
    substeps : int
        Integration steps per control period (contacts are resolved at each).
    z : float
        Height of the water surface above the array, m.
    actuator : {"field", "model"}
        ``field`` (default): the ball feels the footprint-mean force of the field the phases
        make. ``model``: an idealised actuator for validating identification and controller
        design: the ball accelerates by exactly ``model_gain`` times the input the controller
        commanded (the run mode's model, 4.5 or 4.7, with ``drag`` as d); the field is still
        solved and logged, and outputs switched off still exert nothing.
    model_gain : float, optional
        g of the ``model`` actuator, in the mode's input units; default the thesis's g of the
        run's mode.
    """

    radius: float = 0.005
    density_ratio: float = 0.9
    drag: float = SPHERE_GRADIENT.d
    force_gain: float | None = None
    rim_points: int = 12
    pool_half_width: float = 0.060
    substeps: int = 8
    z: float = DEFAULT_OBJECT_PLANE_Z
    actuator: str = "field"
    model_gain: float | None = None

    def __post_init__(self) -> None:
        if self.actuator not in ("field", "model"):
            raise ConfigError(f"actuator must be field or model, got {self.actuator!r}")
        if self.model_gain is not None and not (np.isfinite(self.model_gain) and self.model_gain != 0):
            raise ConfigError("model_gain must be finite and non-zero")
        if not 0 < self.radius < 0.05:
            raise ConfigError(f"ball radius must be in (0, 50 mm), got {self.radius}")
        if self.drag <= 0:
            raise ConfigError("drag must be positive")
        if self.rim_points < 8:
            raise ConfigError("rim_points must be at least 8")
        if self.pool_half_width <= 2 * self.radius:
            raise ConfigError("the pool is too small for a ball")
        if self.substeps < 1:
            raise ConfigError("substeps must be at least 1")
        if self.force_gain is not None and not self.force_gain > 0:
            raise ConfigError("force_gain must be positive")
        # upper limits: beyond them a run hangs (substeps, rim points) or the model is meaningless
        for name, top in (("drag", 100.0), ("rim_points", 1000), ("substeps", 1000), ("pool_half_width", 0.5)):
            if not getattr(self, name) <= top:
                raise ConfigError(f"{name} must be at most {top:g}, got {getattr(self, name)!r}")
        if not 0 < self.z <= 0.5:
            raise ConfigError(f"z (the water surface above the array) must be in (0, 0.5] m, got {self.z!r}")

    @property
    def footprint(self) -> float:
        return waterline_radius(self.radius, self.density_ratio)


def _rim(n: int) -> np.ndarray:
    a = 2 * np.pi * (np.arange(n) + 0.5) / n
    return np.column_stack([np.cos(a), np.sin(a)])


def footprint_gradient(array: TransducerArray, phases: np.ndarray, positions: np.ndarray, radius: float,
                       z: float, rim_points: int = 12) -> np.ndarray:
    """Mean of grad |P|^2 over discs of ``radius`` centred at ``positions`` (n, 2), Pa^2/m.

    The mean over a disc is ``(2/r) mean(|P|^2 n)`` on its rim (divergence theorem), at
    ``rim_points`` points per ball, all balls' rims in one :func:`~acouman.simrig.surface.surface_abs2`
    call: the generated kernel where the library is built, else numpy (logged once). Equal to
    :func:`footprint_gradient_reference` to about 1e-14 relative.
    """
    pos = np.asarray(positions, float).reshape(-1, 2)
    nrm = _rim(rim_points)
    pts = np.empty((pos.shape[0], rim_points, 3))
    pts[:, :, :2] = pos[:, None, :] + radius * nrm[None, :, :]
    pts[:, :, 2] = z
    f = surface_abs2(array, phases, pts.reshape(-1, 3)).reshape(pos.shape[0], rim_points)
    return (2.0 / radius) * (f @ nrm) / rim_points


def footprint_gradient_reference(array: TransducerArray, phases: np.ndarray, positions: np.ndarray, radius: float,
                                 z: float, rim_points: int = 12) -> np.ndarray:
    """:func:`footprint_gradient` through the full propagator matrix (the reference the tests
    compare the plant's evaluation with)."""
    pos = np.asarray(positions, float).reshape(-1, 2)
    nrm = _rim(rim_points)
    pts = (pos[:, None, :] + radius * nrm[None, :, :]).reshape(-1, 2)
    pts3 = np.column_stack([pts, np.full(pts.shape[0], z)])
    p = propagators(array, pts3).m @ np.exp(1j * np.asarray(phases, float))
    f = (p.real**2 + p.imag**2).reshape(pos.shape[0], rim_points)
    return (2.0 / radius) * np.einsum("nq,qk->nk", f, nrm) / rim_points


@lru_cache(maxsize=16)
def _calibrated_gain(array_key: tuple, radius: float, z: float, rim_points: int, samples: int) -> float:
    from ..problems import FieldProblem
    from ..solvers import solve_lm

    array = _ARRAYS[array_key]
    rng = np.random.default_rng(4242)
    num = den = 0.0
    for _ in range(samples):
        p = rng.uniform(-0.04, 0.04, 2)
        mag, th = rng.uniform(1e8, 9e8), rng.uniform(0, 2 * np.pi)
        g = np.array([mag * np.cos(th), mag * np.sin(th)])
        sol = solve_lm(FieldProblem("gradient", array, [[p[0], p[1], z]], [g]), backend="numpy")
        G = footprint_gradient(array, sol.phases, p[None, :], radius, z, rim_points)[0]
        num += float(G @ g)
        den += float(G @ G)
    # least-squares fit of  g_model * g_commanded  =  -force_gain * G
    return float(-SPHERE_GRADIENT.g * num / den)


_ARRAYS: dict[tuple, TransducerArray] = {}


def _array_key(array: TransducerArray) -> tuple:
    """A hashable identity of an array for the calibration caches (and a registry entry)."""
    key = (array.name, array.n, float(np.abs(array.positions).sum()), tuple(array.constants.as_dict().values()),
           int(array.enabled.sum()))
    _ARRAYS[key] = array
    return key


def calibrate_force_gain(array: TransducerArray, radius: float, z: float = DEFAULT_OBJECT_PLANE_Z,
                         rim_points: int = 12, samples: int = 40) -> float:
    """The plant's force gain that makes commanded gradients act as the gradient model says.

    Solves ``samples`` seeded random gradient-fitting problems, measures the footprint-mean
    gradient each produces, and fits the gain by least squares (cached per array and radius).
    """
    key = _array_key(array)
    return _calibrated_gain(key, float(radius), float(z), int(rim_points), int(samples))


class _Driven:
    """What the generators drive: channels with duty 0 do not radiate."""

    array: TransducerArray

    def step(self, phases, Ts: float = CONTROL_PERIOD) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def step_free(self, Ts: float = CONTROL_PERIOD) -> None:
        """Advance ``Ts`` with every output off."""
        self.step(None, Ts)

    def step_driven(self, phases: np.ndarray, duties: np.ndarray, Ts: float = CONTROL_PERIOD) -> None:
        """Advance ``Ts`` under what the generators drive: channels with duty 0 do not radiate;
        with every channel off only drag and contacts act."""
        on = np.asarray(duties) > 0
        if not on.any():
            self.step_free(Ts)
            return
        arr = self.array
        if not on.all():
            self.array = arr.with_enabled(arr.enabled & on)
        try:
            self.step(phases, Ts)
        finally:
            self.array = arr


class SpherePlant(_Driven):
    """Balls on the water: positions and velocities (n, 2), advanced one period at a time."""

    def __init__(self, array: TransducerArray, positions: np.ndarray, config: PlantConfig | None = None) -> None:
        self.array = array
        self.config = cfg = config or PlantConfig()
        self.p = np.array(positions, float).reshape(-1, 2)
        self.v = np.zeros_like(self.p)
        self.n = self.p.shape[0]
        self.footprint = cfg.footprint
        self.commanded = np.zeros((self.n, 2))
        self._pairs = np.triu_indices(self.n, 1)
        if cfg.actuator == "model" and cfg.model_gain is None:
            raise ConfigError("the model actuator needs model_gain (the run sets the mode's g)")
        self.gain = cfg.force_gain if cfg.force_gain is not None or cfg.actuator == "model" else calibrate_force_gain(
            array, self.footprint, cfg.z, cfg.rim_points)
        self._resolve_contacts()

    def describe(self) -> dict:
        d = asdict(self.config)
        d.update({"footprint_radius": self.footprint, "force_gain": self.gain, "n_balls": self.n})
        return d

    @property
    def pose(self) -> np.ndarray:
        """What the camera sees: the balls' positions (n, 2), m."""
        return self.p

    def command(self, u: np.ndarray) -> None:
        """The input the controller commanded this period (n, 2); only the ``model`` actuator uses it."""
        self.commanded = np.nan_to_num(np.asarray(u, float).reshape(self.n, 2))

    def acceleration(self, phases: np.ndarray, positions: np.ndarray) -> np.ndarray:
        if self.config.actuator == "model":
            return self.config.model_gain * self.commanded
        G = footprint_gradient(self.array, phases, positions, self.footprint, self.config.z, self.config.rim_points)
        return -self.gain * G

    def step(self, phases: np.ndarray, Ts: float = CONTROL_PERIOD) -> None:
        """Advance ``Ts`` with the field of ``phases`` (rad, as applied) held constant.

        The field force is evaluated once, at the midpoint of the period predicted from the
        drift under drag (second order: the field's own contribution to the midpoint,
        ``a Ts^2 / 8``, is at most about 20 um, against a field that varies over millimetres);
        drag is integrated exactly; contacts are resolved at every substep.
        """
        cfg = self.config
        d = cfg.drag
        e = math.exp(-d * Ts / 2)
        mid = self.p + self.v * (1 - e) / d
        a = self.acceleration(phases, mid)
        if self._advance_clear(a, Ts):
            return
        h = Ts / cfg.substeps
        eh = math.exp(-d * h)
        for _ in range(cfg.substeps):
            # exact solution of v' = -d v + a over h
            dp = self.v * (1 - eh) / d + a * (h - (1 - eh) / d) / d
            self.v = self.v * eh + a * (1 - eh) / d
            self.p = self.p + dp
            self._resolve_contacts()

    def _advance_clear(self, a: np.ndarray, Ts: float, margin: float = 0.002) -> bool:
        """Advance ``Ts`` in one exact step when no ball can touch another or a wall during
        it (start and end at least ``margin`` clear of contact; a ball moves well under a
        millimetre per period), which gives the same motion as the substeps; False, with
        nothing changed, otherwise."""
        cfg = self.config
        d = cfg.drag
        e = math.exp(-d * Ts)
        v1 = self.v * e + a * (1 - e) / d
        p1 = self.p + self.v * (1 - e) / d + a * (Ts - (1 - e) / d) / d
        lim = cfg.pool_half_width - cfg.radius - margin
        if np.abs(self.p).max() > lim or np.abs(p1).max() > lim:
            return False
        if self.n > 1:
            gap = (2 * cfg.radius + margin) ** 2
            i, j = self._pairs
            for q in (self.p, p1):
                diff = q[i] - q[j]
                if (diff**2).sum(-1).min() < gap:
                    return False
        self.p, self.v = p1, v1
        return True

    def step_free(self, Ts: float = CONTROL_PERIOD) -> None:
        """Advance ``Ts`` with every output off: drag and contacts only."""
        cfg = self.config
        h = Ts / cfg.substeps
        eh = math.exp(-cfg.drag * h)
        for _ in range(cfg.substeps):
            self.p = self.p + self.v * (1 - eh) / cfg.drag
            self.v = self.v * eh
            self._resolve_contacts()

    def _resolve_contacts(self) -> None:
        """Keep balls inside the pool and apart: push overlapping pairs apart along their
        centre line and remove the approaching part of their relative velocity (inelastic)."""
        r, L = self.config.radius, self.config.pool_half_width - self.config.radius
        if np.abs(self.p).max(initial=0.0) > L:
            for k in range(2):
                lo, hi = self.p[:, k] < -L, self.p[:, k] > L
                self.p[lo, k], self.p[hi, k] = -L, L
                self.v[lo & (self.v[:, k] < 0), k] = 0.0
                self.v[hi & (self.v[:, k] > 0), k] = 0.0
        if self.n < 2:
            return
        i, j = self._pairs
        dvec = self.p[j] - self.p[i]
        if np.hypot(dvec[:, 0], dvec[:, 1]).min() >= 2 * r:
            return  # no pair overlaps: the pass below would change nothing
        self._push_apart()

    def _push_apart(self) -> None:
        """Up to three passes over the pairs: each overlapping pair is pushed apart along its
        centre line, half each, and the approaching part of its relative velocity removed."""
        r = self.config.radius
        for _ in range(3):
            moved = False
            for i in range(self.n):
                for j in range(i + 1, self.n):
                    dvec = self.p[j] - self.p[i]
                    dist = float(np.hypot(*dvec))
                    if dist < 2 * r:
                        nvec = dvec / dist if dist > 1e-12 else np.array([1.0, 0.0])
                        push = 0.5 * (2 * r - dist) * nvec
                        self.p[i] -= push
                        self.p[j] += push
                        rel = float((self.v[j] - self.v[i]) @ nvec)
                        if rel < 0:
                            self.v[i] += 0.5 * rel * nvec
                            self.v[j] -= 0.5 * rel * nvec
                        moved = True
            if not moved:
                break

    def _advance_clear_reference(self, a: np.ndarray, Ts: float, margin: float = 0.002) -> bool:
        """:meth:`_advance_clear` as first written (the tests' reference)."""
        cfg = self.config
        d = cfg.drag
        e = math.exp(-d * Ts)
        v1 = self.v * e + a * (1 - e) / d
        p1 = self.p + self.v * (1 - e) / d + a * (Ts - (1 - e) / d) / d
        lim = cfg.pool_half_width - cfg.radius - margin
        if np.abs(self.p).max() > lim or np.abs(p1).max() > lim:
            return False
        if self.n > 1:
            gap = (2 * cfg.radius + margin) ** 2
            for q in (self.p, p1):
                diff = q[:, None, :] - q[None, :, :]
                d2 = (diff**2).sum(-1)[np.triu_indices(self.n, 1)]
                if d2.min() < gap:
                    return False
        self.p, self.v = p1, v1
        return True

    def _resolve_contacts_reference(self) -> None:
        """:meth:`_resolve_contacts` as first written, without its shortcuts (the tests'
        reference): the walls every time, then the pair passes (:meth:`_push_apart`) whether
        or not a pair overlaps."""
        L = self.config.pool_half_width - self.config.radius
        for k in range(2):
            lo, hi = self.p[:, k] < -L, self.p[:, k] > L
            self.p[lo, k], self.p[hi, k] = -L, L
            self.v[lo & (self.v[:, k] < 0), k] = 0.0
            self.v[hi & (self.v[:, k] > 0), k] = 0.0
        self._push_apart()

# ------------------------------------------------------------------------------- triangles
@dataclass
class TrianglePlantConfig:
    """Parameters of simulated floating triangles (SI units).

    The force is ``-k_t`` times the integral of grad |P|^2 over the triangle, the torque about
    the centroid ``-k_r`` times the integral of ``r x grad |P|^2``; both integrals are taken on
    the boundary (divergence and Green's theorems) with ``edge_points`` Gauss points per edge.
    ``k_t`` and ``k_r`` default to values calibrated so that high-pressure points of the
    lookup table act as the thesis's identified models (5.36) say on average.

    ``actuator = "model"`` replaces the field by an idealised actuator (for validating
    identification and controller design): the accelerations are exactly ``g_t`` and ``g_r``
    (``model_gains``, default the thesis's 5.36) times the force and torque inputs the
    controller commanded, with ``drag`` and ``rotational_drag`` as d_t and d_r.
    """

    base: float = 0.030
    height: float = 0.035
    drag: float = 0.814
    rotational_drag: float = 1.16
    force_gain: float | None = None
    torque_gain: float | None = None
    edge_points: int = 12
    pool_half_width: float = 0.060
    substeps: int = 4
    z: float = DEFAULT_OBJECT_PLANE_Z
    contact: ContactConfig | None = field(default_factory=ContactConfig)
    actuator: str = "field"
    model_gains: tuple[float, float] = (5.99e-6, 0.0243)

    def __post_init__(self) -> None:
        if self.actuator not in ("field", "model"):
            raise ConfigError(f"actuator must be field or model, got {self.actuator!r}")
        self.model_gains = tuple(float(g) for g in self.model_gains)
        if len(self.model_gains) != 2 or not all(np.isfinite(g) and g != 0 for g in self.model_gains):
            raise ConfigError("model_gains must be two finite, non-zero gains (translation, rotation)")
        if isinstance(self.contact, dict):
            self.contact = from_table(ContactConfig, self.contact, "[contact]")
        if self.drag <= 0 or self.rotational_drag <= 0:
            raise ConfigError("drags must be positive")
        if self.edge_points < 4:
            raise ConfigError("edge_points must be at least 4")


@lru_cache(maxsize=8)
def _edge_rule(edge_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    g, w = np.polynomial.legendre.leggauss(edge_points)
    return 0.5 * (g + 1), 0.5 * w


def triangle_wrench(array: TransducerArray, phases: np.ndarray, poses: np.ndarray, tri, z: float,
                    edge_points: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Integrals over each triangle (poses (n, 3)) of grad |P|^2 (n, 2) and of r x grad |P|^2 (n,).

    Both are taken on the boundary: ``int grad f dA = oint f n ds`` and
    ``int r x grad f dA = -oint f (r . t) ds`` (r from the centroid, t the edge's direction
    along the vertex order, n its outward normal), with ``edge_points`` Gauss points per edge;
    every triangle's edges in one :func:`~acouman.simrig.surface.surface_abs2` call. Equal to
    :func:`triangle_wrench_reference` to about 1e-14 relative.
    """
    g, w = _edge_rule(edge_points)
    poses = np.asarray(poses, float).reshape(-1, 3)
    n = poses.shape[0]
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    Vl = tri.vertices
    V = np.empty((n, 3, 2))  # world vertices, as tri.world_vertices
    V[:, :, 0] = Vl[None, :, 0] * c[:, None] - Vl[None, :, 1] * s[:, None] + poses[:, None, 0]
    V[:, :, 1] = Vl[None, :, 0] * s[:, None] + Vl[None, :, 1] * c[:, None] + poses[:, None, 1]
    E = np.roll(V, -1, axis=1) - V  # edge i from vertex i to vertex i + 1
    L = np.sqrt(E[..., 0] ** 2 + E[..., 1] ** 2)  # (n, 3)
    t = E / L[..., None]
    q = V[:, :, None, :] + g[None, None, :, None] * E[:, :, None, :]  # (n, 3, m, 2)
    pts = np.empty((n * 3 * edge_points, 3))
    pts[:, :2] = q.reshape(-1, 2)
    pts[:, 2] = z
    f = surface_abs2(array, phases, pts).reshape(n, 3, edge_points)
    ccw = tri._ccw  # the vertex order's orientation is kept by rotations
    sgn = 1.0 if ccw else -1.0
    nv = sgn * np.stack([t[..., 1], -t[..., 0]], -1)  # outward normals (n, 3, 2)
    r = q - poses[:, None, None, :2]
    rt = r[..., 0] * t[:, :, None, 0] + r[..., 1] * t[:, :, None, 1]  # (n, 3, m)
    grad = ((L * (f @ w))[..., None] * nv).sum(axis=1)
    curl = -sgn * (L * ((f * rt) @ w)).sum(axis=1)
    return grad, curl


def triangle_wrench_reference(array: TransducerArray, phases: np.ndarray, poses: np.ndarray, tri, z: float,
                    edge_points: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """:func:`triangle_wrench` object by object and edge by edge through the full propagator
    matrix (the reference the tests compare the plant's evaluation with)."""
    g, w = np.polynomial.legendre.leggauss(edge_points)
    g, w = 0.5 * (g + 1), 0.5 * w
    poses = np.asarray(poses, float).reshape(-1, 3)
    pts, meta = [], []
    for x, y, th in poses:
        V = tri.world_vertices(x, y, th)
        c = np.array([x, y])
        for i in range(3):
            a, b = V[i], V[(i + 1) % 3]
            L = np.linalg.norm(b - a)
            t = (b - a) / L
            q = a + g[:, None] * (b - a)
            pts.append(q)
            meta.append((t, L, q - c))
    P = np.vstack(pts)
    f = np.abs(propagators(array, np.column_stack([P, np.full(P.shape[0], z)])).m @ np.exp(1j * phases)) ** 2
    f = f.reshape(len(poses), 3, edge_points)
    grad = np.zeros((len(poses), 2))
    curl = np.zeros(len(poses))
    for k in range(len(poses)):
        for i in range(3):
            t, L, r = meta[3 * k + i]
            ccw = tri._ccw  # the vertex order's orientation is kept by rotations
            n = np.array([t[1], -t[0]]) if ccw else np.array([-t[1], t[0]])
            sgn = 1.0 if ccw else -1.0
            fi = f[k, i]
            grad[k] += L * (w @ fi) * n  # int grad f dA = oint f n ds
            curl[k] += -sgn * L * (w * fi) @ (r @ t)  # int r x grad f dA = -oint f (r . t) ds
    return grad, curl


class TrianglePlant(_Driven):
    """Floating triangles: poses ``[x, y, theta]`` and rates (n, 3), advanced one period at a time."""

    def __init__(self, array: TransducerArray, poses: np.ndarray, config: TrianglePlantConfig | None = None) -> None:
        from ..control.triangles import Triangle

        self.array = array
        self.config = cfg = config or TrianglePlantConfig()
        self.tri = Triangle(cfg.base, cfg.height)
        self.q = np.array(poses, float).reshape(-1, 3)
        self.v = np.zeros_like(self.q)
        self.n = self.q.shape[0]
        self.commanded = np.zeros((self.n, 3))
        kt = kr = 0.0
        if cfg.actuator == "field" and (cfg.force_gain is None or cfg.torque_gain is None):
            kt, kr = calibrate_triangle_gains(array, self.tri, cfg.z, cfg.edge_points)
        self.kt = cfg.force_gain if cfg.force_gain is not None else kt
        self.kr = cfg.torque_gain if cfg.torque_gain is not None else kr
        self.contacts = TriangleContacts(self.tri.vertices, cfg.contact) if cfg.contact is not None else None
        self.max_penetration = 0.0

    def describe(self) -> dict:
        d = asdict(self.config)
        d.update({"force_gain": self.kt, "torque_gain": self.kr, "n_objects": self.n})
        return d

    @property
    def pose(self) -> np.ndarray:
        """What the camera sees: the poses ``[x, y, theta]`` (n, 3)."""
        return self.q

    def command(self, u: np.ndarray) -> None:
        """The inputs the controller commanded this period (n, 3); only the ``model`` actuator uses them."""
        self.commanded = np.nan_to_num(np.asarray(u, float).reshape(self.n, 3))

    def acceleration(self, phases: np.ndarray, poses: np.ndarray) -> np.ndarray:
        if self.config.actuator == "model":
            gt, gr = self.config.model_gains
            return self.commanded * np.array([gt, gt, gr])
        grad, curl = triangle_wrench(self.array, phases, poses, self.tri, self.config.z, self.config.edge_points)
        return np.column_stack([-self.kt * grad, -self.kr * curl])

    def step(self, phases: np.ndarray | None, Ts: float = CONTROL_PERIOD) -> None:
        cfg = self.config
        d = np.array([cfg.drag, cfg.drag, cfg.rotational_drag])
        if phases is None:
            a = np.zeros_like(self.q)
        else:  # once, at the midpoint of the drift under drag (as for the balls)
            e = np.exp(-d * Ts / 2)
            a = self.acceleration(phases, self.q + self.v * (1 - e) / d)
        L = cfg.pool_half_width
        if self.contacts is not None and self.n > 1:
            self.contacts.update_bonds(self.q)
        if self.contacts is not None and self.n > 1 and (len(self.contacts.pairs(self.q)) or self.contacts.bonds):
            steps = max(cfg.substeps, int(math.ceil(Ts / self.contacts.config.step - 1e-9)))
            h = Ts / steps
            eh = np.exp(-d * h)
            for _ in range(steps):  # semi-implicit: velocity under drag, field and contacts, then position
                ac = self.contacts.accelerations(self.q, self.v)
                self.max_penetration = max(self.max_penetration, self.contacts.last_penetration)
                self.v = self.v * eh + (a + ac) * (1 - eh) / d
                self.q = self.q + self.v * h
                self.contacts.project(self.q, self.v)
                self._walls(L)
            self.contacts.separate(self.q, self.v)
            return
        h = Ts / cfg.substeps
        eh = np.exp(-d * h)
        for _ in range(cfg.substeps):
            dq = self.v * (1 - eh) / d + a * (h - (1 - eh) / d) / d
            self.v = self.v * eh + a * (1 - eh) / d
            self.q = self.q + dq
            self._walls(L)

    def _walls(self, L: float) -> None:
        if not np.abs(self.q[:, :2]).max(initial=0.0) > L:
            return
        for k in range(2):  # centroids stay in the pool
            out = np.abs(self.q[:, k]) > L
            self.q[out, k] = np.sign(self.q[out, k]) * L
            self.v[out, k] = 0.0


    def _walls_reference(self, L: float) -> None:
        """:meth:`_walls` as first written (the tests' reference)."""
        for k in range(2):  # centroids stay in the pool
            out = np.abs(self.q[:, k]) > L
            self.q[out, k] = np.sign(self.q[out, k]) * L
            self.v[out, k] = 0.0

@lru_cache(maxsize=8)
def _triangle_gains(array_key: tuple, base: float, height: float, z: float, edge_points: int) -> tuple[float, float]:
    from ..control.triangles import LookupTable, Triangle
    from ..problems import FieldProblem
    from ..problems.mpc import TRIANGLE_ROTATION, TRIANGLE_TRANSLATION
    from ..solvers import solve_lm

    array = _ARRAYS[array_key]
    tri = Triangle(base, height)
    table = LookupTable(tri)
    rng = np.random.default_rng(777)
    num_t = den_t = num_r = den_r = 0.0
    for _ in range(30):
        x, y = rng.uniform(-0.03, 0.03, 2)
        th = rng.uniform(0, 2 * np.pi)
        i = int(rng.integers(0, table.m))
        P = rng.uniform(1200, 2500)
        pts, vals = table.world(x, y, th)
        sol = solve_lm(FieldProblem("local_max", array, [[*pts[i], z]], [P], start="detune"), backend="numpy")
        grad, curl = triangle_wrench(array, sol.phases, [[x, y, th]], tri, z, edge_points)
        want_t = TRIANGLE_TRANSLATION.g * vals[i, :2] * (P - 800.0)
        want_r = TRIANGLE_ROTATION.g * vals[i, 2] * (P - 800.0)
        num_t += float(-grad[0] @ want_t)
        den_t += float(grad[0] @ grad[0])
        num_r += float(-curl[0] * want_r)
        den_r += float(curl[0] ** 2)
    return num_t / den_t, num_r / den_r


def formation_turns(array: TransducerArray, formation, table, z: float = DEFAULT_OBJECT_PLANE_Z,
                    amplitude: float = 2500.0, edge_points: int = 12) -> np.ndarray:
    """(goals, table points): the angular acceleration (rad/s^2) of a formation bonded at its
    goals under one focus of ``amplitude`` at each of ``table``'s points of each goal's
    triangle (:func:`~acouman.field.focus_phases`, scaled to the amplitude at the point).

    The pressure's wrench on every piece's outline (:func:`triangle_wrench`) with the gains
    calibrated for the table (:func:`calibrate_triangle_gains`) gives each piece's force and
    torque; the formation turns with the pieces' torques and the moments of their forces
    about its centroid, over its inertia (uniform triangles, the pieces' spread). This is the
    field's own account of what a focus does to a bonded formation, where the table's
    pseudo-force (5.5) pushes away from the focus.
    """
    from ..field import focus_phases
    from ..geometry import gyration2
    from .surface import surface_abs2

    tri = formation.triangle
    kt, kr = calibrate_triangle_gains(array, tri, z, edge_points)
    k2 = gyration2(tri.vertices)
    goals = np.asarray(formation.goals, float)
    r = goals[:, :2] - goals[:, :2].mean(axis=0)
    inertia = k2 * len(goals) + float((r ** 2).sum())
    out = np.zeros((len(goals), table.m))
    for gi in range(len(goals)):
        pts, _ = table.world(*goals[gi])
        for k, p in enumerate(pts):
            p3 = np.array([[p[0], p[1], z]])
            ph = focus_phases(array, p3)
            scale = amplitude ** 2 / float(surface_abs2(array, ph, p3)[0])
            grad, curl = triangle_wrench(array, ph, goals, tri, z, edge_points)
            a = -kt * scale * grad
            out[gi, k] = (float((-k2 * kr * scale * curl).sum())
                          + float((r[:, 0] * a[:, 1] - r[:, 1] * a[:, 0]).sum())) / inertia
    return out


def calibrate_triangle_gains(array: TransducerArray, tri, z: float = DEFAULT_OBJECT_PLANE_Z,
                             edge_points: int = 12) -> tuple[float, float]:
    """Force and torque gains that make table points act as the identified models (5.36) on
    average (least squares over 30 seeded table points and amplitudes; cached)."""
    key = _array_key(array)
    return _triangle_gains(key, float(tri.base), float(tri.height), float(z), int(edge_points))


