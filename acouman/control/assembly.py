"""Assembling triangles into a formation (thesis chapter 6).

A :class:`Formation` holds the goal pose of each triangle. Which edges touch which is derived
from the geometry, and from it the priorities (objects with every edge touching come first)
and the waiting positions (the goal moved away from its neighbours along the sum of the
normals of its touching edges). The :class:`AssemblySupervisor` applies the two switching
rules of 6.1 and the potential-field planners (6.1)-(6.3) once per control period and hands
the reference poses to the triangle controller.

Units: metres, radians; planner velocities are displacements per control period, as in (6.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..config import from_table, read_toml, setting
from ..errors import ConfigError, InputError
from ..geometry import outward_normals, separation, signed_distance, touching_edges
from ..models import CONTROL_PERIOD
from .triangles import Triangle

__all__ = ["Formation", "Contact", "load_formation", "formation_file", "default_formations", "DEFAULT_FORMATION",
           "PlannerConfig", "AssemblySupervisor", "PlannedReference",
           "MANIPULATION_HALF_WIDTH"]

#: Half the side of the manipulation area (the 100 x 100 mm of the thesis), m.
MANIPULATION_HALF_WIDTH = 0.050


@dataclass(frozen=True)
class Contact:
    """Edge ``edge_a`` of object ``a`` touches edge ``edge_b`` of object ``b`` along ``length`` m."""

    a: int
    edge_a: int
    b: int
    edge_b: int
    length: float


def _wrap(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def symmetry_period(triangle: Triangle) -> float:
    """The smallest turn (rad) that takes ``triangle``'s outline onto itself about its
    centroid: 120 degrees for an equilateral triangle (within 1e-4 of its base), else a full
    turn."""
    equilateral = abs(triangle.height - triangle.base * math.sqrt(3.0) / 2) <= 1e-4 * triangle.base
    return 2 * math.pi / 3 if equilateral else 2 * math.pi


def _wrap_period(a: np.ndarray | float, period: float) -> np.ndarray | float:
    """``a`` into [-period / 2, period / 2); :func:`_wrap` for a full turn."""
    if period == 2 * math.pi:
        return _wrap(a)
    return (np.asarray(a) + period / 2) % period - period / 2


def _relative(base: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``pose`` in the frame of ``base`` ([x, y, theta] each)."""
    c, s = math.cos(base[2]), math.sin(base[2])
    d = pose[:2] - base[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], float(_wrap(pose[2] - base[2]))])


@dataclass
class Formation:
    """Goal poses ``[x, y, theta]`` (n, 3) of identical triangles and what follows from them.

    Parameters
    ----------
    goals
        (n, 3) goal poses, m and rad.
    triangle
        The objects' shape.
    waiting_distance
        How far the waiting position lies from the goal, m.
    tolerance
        Edges closer than this (and anti-parallel within ``angle_tolerance``) touch; goals that
        overlap by more than this are an error. m.
    half_width
        Every goal and waiting triangle must lie inside the square ``|x|, |y| <= half_width``.
    name, names
        The formation's and the objects' names (for messages and figures).

    Raises
    ------
    ConfigError
        Overlapping goals, a goal or waiting position outside the manipulation area, a waiting
        position that overlaps another object's goal or waiting position.
    """

    goals: np.ndarray
    triangle: Triangle = field(default_factory=Triangle)
    waiting_distance: float = 0.012
    tolerance: float = 0.0005
    angle_tolerance: float = math.radians(3.0)
    half_width: float = MANIPULATION_HALF_WIDTH
    name: str = "formation"
    names: list[str] | None = None

    def __post_init__(self) -> None:
        g = np.asarray(self.goals, float)
        if g.ndim != 2 or g.shape[1] != 3 or g.shape[0] < 1:
            raise ConfigError(f"formation {self.name!r}: goals must be (n, 3) poses, got shape {g.shape}")
        if not np.isfinite(g).all():
            raise ConfigError(f"formation {self.name!r}: goal poses must be finite numbers")
        if not 0 < self.tolerance < 0.005:
            raise ConfigError(f"formation {self.name!r}: tolerance must be in (0, 5 mm), got {self.tolerance} m")
        if not 0 < self.waiting_distance < 0.05:
            raise ConfigError(f"formation {self.name!r}: waiting_distance must be in (0, 50 mm), "
                              f"got {self.waiting_distance} m")
        self.goals = g
        self.n = g.shape[0]
        self.names = list(self.names) if self.names else [f"T{i + 1}" for i in range(self.n)]
        if len(self.names) != self.n:
            raise ConfigError(f"formation {self.name!r}: {len(self.names)} names for {self.n} goals")
        self._check_inside(g, "goal")
        for i in range(self.n):
            for j in range(i + 1, self.n):
                s = separation(self.vertices(i), self.vertices(j))
                if s < -self.tolerance:
                    raise ConfigError(f"formation {self.name!r}: the goals of {self.names[i]} and {self.names[j]} "
                                      f"overlap by {-s * 1e3:.2f} mm")
        self.contacts = self._contacts()
        self.order = self._order()
        self.waiting = self._waiting()
        self._check_inside(self.waiting[self.order[1:]], "waiting position", self.order[1:])
        for i in self.order[1:]:  # the first object goes straight to its goal
            Wi = self.triangle.world_vertices(*self.waiting[i])
            for j in range(self.n):
                if j == i:
                    continue
                for what, pose in (("goal", self.goals[j]), ("waiting position", self.waiting[j])):
                    if what == "waiting position" and (j == self.order[0] or j < i):
                        continue
                    if separation(Wi, self.triangle.world_vertices(*pose)) < 0.001:
                        raise ConfigError(
                            f"formation {self.name!r}: the waiting position of {self.names[i]} comes within 1 mm "
                            f"of the {what} of {self.names[j]}; change waiting_distance "
                            f"({self.waiting_distance * 1e3:.1f} mm)")

    # ------------------------------------------------------------------ derived geometry
    def vertices(self, i: int, pose: np.ndarray | None = None) -> np.ndarray:
        """World vertices (3, 2) of object i at its goal (or at ``pose``)."""
        return self.triangle.world_vertices(*(self.goals[i] if pose is None else pose))

    def _check_inside(self, poses: np.ndarray, what: str, which: list[int] | None = None) -> None:
        for k, p in enumerate(poses):
            i = k if which is None else which[k]
            V = self.triangle.world_vertices(*p)
            far = np.abs(V).max()
            if far > self.half_width:
                k = int(np.argmax(np.abs(V).max(axis=1)))
                raise ConfigError(
                    f"formation {self.name!r}: the {what} of {self.names[i]} is unreachable: its vertex at "
                    f"({V[k, 0] * 1e3:.1f}, {V[k, 1] * 1e3:.1f}) mm lies outside the "
                    f"{2 * self.half_width * 1e3:.0f} x {2 * self.half_width * 1e3:.0f} mm manipulation area")

    def _contacts(self) -> list[Contact]:
        out = []
        for i in range(self.n):
            for j in range(i + 1, self.n):
                for ea, eb, L in touching_edges(self.vertices(i), self.vertices(j), self.tolerance,
                                                self.angle_tolerance):
                    out.append(Contact(i, ea, j, eb, L))
        return out

    def touching(self, i: int) -> list[tuple[int, int]]:
        """(own edge, other object) of every edge of object i that touches another object."""
        r = []
        for c in self.contacts:
            if c.a == i:
                r.append((c.edge_a, c.b))
            elif c.b == i:
                r.append((c.edge_b, c.a))
        return r

    def inside(self, i: int) -> bool:
        """Every edge of object i touches another object."""
        return len({e for e, _ in self.touching(i)}) == 3

    def _order(self) -> list[int]:
        """Inside objects first, then outside ones; within each group the next object is the one
        touching most of the objects already placed (so that the assembly grows connected),
        then the one with most touching edges, then the first in the file."""
        placed: list[int] = []
        for group in ([i for i in range(self.n) if self.inside(i)], [i for i in range(self.n) if not self.inside(i)]):
            left = list(group)
            while left:
                def key(i: int) -> tuple:
                    nb = [o for _, o in self.touching(i)]
                    return (-sum(o in placed for o in nb), -len(nb), i)

                k = min(left, key=key)
                placed.append(k)
                left.remove(k)
        return placed

    def priority(self, i: int) -> int:
        """0 for the first object to assemble."""
        return self.order.index(i)

    def waiting_direction(self, i: int) -> np.ndarray:
        """Unit vector from the goal of object i to its waiting position: the sum of the
        normals of its touching edges pointing away from the neighbours (the opposite of the
        edges' outward normals); from the formation's centre when that sum vanishes (an object
        surrounded on every side) or when nothing touches it."""
        n = outward_normals(self.vertices(i))
        d = -sum((n[e] for e, _ in self.touching(i)), np.zeros(2))
        if np.linalg.norm(d) < 1e-6:
            d = self.goals[i, :2] - self.goals[:, :2].mean(axis=0)
        if np.linalg.norm(d) < 1e-6:
            d = np.array([1.0, 0.0])
        return d / np.linalg.norm(d)

    def _waiting(self) -> np.ndarray:
        W = self.goals.copy()
        for i in range(self.n):
            W[i, :2] += self.waiting_distance * self.waiting_direction(i)
        return W

    def staging(self, distance: float) -> np.ndarray:
        """Poses (n, 3) like the waiting positions but ``distance`` from the goals, each brought
        back (in 0.5 mm steps, not below ``waiting_distance``) until it lies inside the
        manipulation area."""
        S = self.waiting.copy()
        for i in range(self.n):
            d = max(distance, self.waiting_distance)
            while d > self.waiting_distance:
                p = self.goals[i].copy()
                p[:2] += d * self.waiting_direction(i)
                if np.abs(self.triangle.world_vertices(*p)).max() <= self.half_width:
                    S[i] = p
                    break
                d -= 0.0005
        return S

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "names": self.names, "goals": self.goals.tolist(),
                "triangle": {"base": self.triangle.base, "height": self.triangle.height},
                "waiting_distance": self.waiting_distance, "tolerance": self.tolerance,
                "order": [self.names[i] for i in self.order], "waiting": self.waiting.tolist(),
                "contacts": [[self.names[c.a], c.edge_a, self.names[c.b], c.edge_b, c.length] for c in self.contacts],
                "inside": [self.names[i] for i in range(self.n) if self.inside(i)]}


@dataclass
class _GoalTable:
    """One ``[[goal]]`` of a formation file."""

    x: float = setting(unit="m")
    y: float = setting(unit="m")
    theta: float | None = setting(None, unit="rad")
    theta_deg: float | None = setting(None, unit="degrees")
    name: str | None = None

    def __post_init__(self) -> None:
        if (self.theta is None) == (self.theta_deg is None):
            raise ConfigError("give exactly one of theta (rad) and theta_deg")

    def pose(self) -> list[float]:
        """``[x, y, theta]``, m and rad."""
        return [self.x, self.y, self.theta if self.theta is not None else math.radians(self.theta_deg)]


@dataclass
class _FormationFile:
    """The top level of a formation file."""

    goal: list[_GoalTable] = field(default_factory=list)
    triangle: Triangle = field(default_factory=Triangle)
    name: str | None = None
    waiting_distance: float | None = setting(None, unit="m")
    tolerance: float | None = setting(None, unit="m")
    half_width: float | None = setting(None, unit="m")

    def __post_init__(self) -> None:
        if not self.goal:
            raise ConfigError("no [[goal]] tables (one per object)")
        names = self.names()
        if len(set(names)) != len(names):
            raise ConfigError("goal names must be unique")

    def names(self) -> list[str]:
        return [g.name if g.name is not None else f"T{k}" for k, g in enumerate(self.goal, 1)]


#: the formation of the thesis's figure 6.1, the assembly's default
DEFAULT_FORMATION = "examples/formations/four-triangles.toml"


def default_formations() -> Path:
    """The formation files shipped with the source (``examples/formations``)."""
    return Path(__file__).resolve().parents[2] / "examples" / "formations"


def formation_file(path: str | Path | None = None) -> str:
    """``path``, or without one the default formation: in the working directory, else among
    the shipped ones (so that the default holds wherever the command runs).

    Raises
    ------
    InputError
        Without ``path``, if neither exists.
    """
    if path:
        return str(path)
    if Path(DEFAULT_FORMATION).exists():
        return DEFAULT_FORMATION
    shipped = default_formations() / Path(DEFAULT_FORMATION).name
    if shipped.exists():
        return str(shipped)
    raise InputError(f"the default formation {DEFAULT_FORMATION} is neither here nor beside the package: "
                     "give --formation FILE")


def load_formation(path: str | Path, waiting_distance: float | None = None) -> Formation:
    """Read a formation file (TOML).

    Layout::

        name = "four-triangles"
        waiting_distance = 0.012     # m, optional
        tolerance = 0.0005           # m, optional
        half_width = 0.050           # m, optional
        [triangle]                   # optional: base and height, m
        base = 0.030
        height = 0.035
        [[goal]]                     # one per object
        name = "centre"              # optional
        x = -0.011667                # m
        y = 0.0
        theta = 3.141593             # rad (or theta_deg = 180)

    Parameters
    ----------
    path
        The file.
    waiting_distance
        Overrides the file's ``waiting_distance``, m.

    Raises
    ------
    ConfigError
        Naming the file and the problem: unknown keys, missing or non-numeric values,
        overlapping goals, unreachable goals.
    """
    p = Path(path)
    where = str(p)
    spec = from_table(_FormationFile, read_toml(p, "formation file"), where)
    kw: dict[str, Any] = {key: getattr(spec, key) for key in ("waiting_distance", "tolerance", "half_width")
                          if getattr(spec, key) is not None}
    if waiting_distance is not None:
        kw["waiting_distance"] = waiting_distance
    try:
        return Formation(np.array([g.pose() for g in spec.goal]), spec.triangle,
                         name=spec.name if spec.name is not None else p.stem, names=spec.names(), **kw)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


# ------------------------------------------------------------------------------ planners
@dataclass
class PlannerConfig:
    """Coefficients of the potential-field planners (6.1)-(6.3) and the switching rules.

    ``cv`` (retained velocity, in (0, 1)) and ``ca`` (attraction, per period) are
    dimensionless; ``cr`` (repulsion) is in m^3. With ``repulsion="centroids"`` the term is
    the thesis's ``cr (x_i - x_j) / d_ij^3`` with the centroids' distance d_ij. With
    ``"outlines"`` (the default) d_ij is the gap between the two outlines and the term
    ``cr u_ij (1 / d_ij^2 - 1 / d_max^2)``, at most ``max_speed`` per pair, acts only below
    ``repulsion_range`` = d_max (u_ij the unit vector between the centroids): for objects as large as their spacing the
    centroid distance says little about how close two edges are. With ``ca = 1 - cv`` (the
    default) the reference settles on the target itself. ``goal_repulsion`` (m; 0 disables;
    outlines only) adds to (6.3) the outline repulsion from objects still waiting, acting below this gap
    only (never from those heading for or at their goals, which the object must touch):
    without it an object on its way to the goal runs into waiting ones that are in its way,
    and sticks to them; with the full range it could not pass between the waiting objects
    round its goal, which are ``waiting_distance`` from it. An object more than
    ``turning_angle`` from its target orientation is turning: for the outline repulsion it
    counts as the disc its vertices sweep. With ``turn_when_clear`` a turning object keeps its
    present orientation as its reference while another object's outline lies inside that
    disc, and turns once it is clear (a triangle turning beside another sweeps into it). ``max_speed`` (m/s) caps the attraction's planned velocity, twice it the velocity with
    repulsion (not in the thesis; without a cap a far target would give references far beyond
    what the field can follow).
    An object has reached its goal when its estimate stays within ``reach_position`` (m)
    and ``reach_orientation`` (rad) for ``dwell`` periods, its waiting position likewise
    within ``reach_waiting`` (m).

    ``wait_for`` decides whom rule 2 waits for. ``"all"`` is the thesis's rule: an object
    leaves its waiting position once every object before it in the order is at its goal.
    ``"neighbours"`` (the default) waits only for the objects before it that it touches in
    the formation (all before it if it touches none of them). Objects that do not touch
    each other then dock at the same time, each from its own side. In the four-triangle
    formation the three outer triangles touch only the centre, so they no longer queue
    behind the slowest to turn.

    ``"first"`` waits only for the first object in the order, whatever an object touches:
    every other object docks as soon as it is at its waiting position and the first is at
    its goal. In a ring (the square, the hexagon) each object touches only the one before it,
    so ``"neighbours"`` docks them one at a time round the ring; the wedge an object slides
    into opens outwards, so it can dock beside a neighbour that is still on its way.

    ``staging_distance`` (m; 0 disables): until every object that an object waits for has
    reached its goal, the object waits this far from its goal instead of ``waiting_distance``
    (less where the manipulation area ends, :meth:`Formation.staging`), then moves in. The
    waiting positions round the first object's goal leave gaps narrower than a triangle: a
    first object arriving after the others are in place has to push between them, and sticks
    to one.

    ``swirl`` (0 disables) turns the potential field's local minima into ways round: where
    the repulsion from an object points against the way to the target, a component across it
    (``swirl`` times as large, to the side of the target) is added, so that an object whose
    target lies behind others goes round them instead of stopping where the attraction and
    the repulsion cancel.

    ``turn_first`` (rad; 0, the default, disables; 45 degrees was tried, docs/assembly.md)
    gives turning a phase of its own: an object more than
    this far from its target orientation, and clear to turn (no other outline inside the disc
    it sweeps), is attracted to where its turn began instead of to its target, so that its
    position reference stays there (the repulsion still acts) and the MPC spends its one
    focus on torque; the controller may also give it a larger orientation weight
    (:class:`~acouman.control.assembler.AssemblyController`, ``qr_scale_turning``). It moves
    on once within ``turn_first`` of the target orientation, turning the rest of the way as it
    goes. The MPC shares one focus between moving and turning: a triangle that moves while it
    turns turns at about a third of the rate the model allows.

    ``turn_priority`` (with ``turn_when_clear``) breaks the deadlock of two turning objects
    each inside the other's swept disc, neither clear, both holding their orientation: an
    outline inside the disc of a turning object does not hold it back when its object
    gives way to it, i.e. when it is waiting and the turning object heads for its goal, or
    when both wait and it comes later in the order, or when it sits where the formation puts
    it relative to the turning object (bonded to it in place: the two turn as one body). The
    object that gives way keeps holding its orientation, and the repulsion from the turning
    object's disc pushes it off. Without it, a placed group that the camera's noise has
    turned beyond ``turning_angle`` holds whatever orientation it has and is never turned
    back.

    ``rotational_symmetry`` (on by default since 2026-12-15; it changes nothing for a
    triangle without the symmetry): goal orientations count up to the triangle's rotational
    symmetry (:func:`symmetry_period`; an equilateral triangle, as in the hexagon, is the
    same outline every 120 degrees). The target orientation is then the goal's turned by the
    multiple of that period nearest the estimate, the reach and attachment tests and the
    assignment's rotation cost take the turn modulo the period, so no object turns more
    than half of it (60 degrees) instead of up to 180. No effect on triangles without
    rotational symmetry.

    ``assignment`` (with the supervisor's ``assign="nearest"``): ``"sum"`` gives the goals
    the assignment of least summed cost (distance plus ``rotation_cost`` times the turn);
    ``"bottleneck"`` the one whose largest cost is least (then of least summed cost among
    those). In the square every goal has its own orientation, 90 degrees apart, and the
    least sum often leaves one triangle a turn of 90-160 degrees, which at 3-4 degrees per
    second alone takes most of the 40 s deadline (it did not help, docs/assembly.md).

    ``release_position`` (m; 0, the default, disables) and ``release_orientation`` (rad):
    while every object's estimate lies within these of its goal, the supervisor gives no
    reference (NaN) and sets ``let_go``; the assembly controller then switches every output
    off (duty 0) and the bonded formation is left alone; control resumes once an estimate is
    1.5 times as far off. (Before 2026-12-15 no reference only meant no focus: the last
    field stayed on and pushed the formation.) The camera's noise keeps every MPC of a closed
    formation at full amplitude. (The closed hexagon that turned as one body by 2.5-10
    degrees per second, docs/assembly.md, was turned by a fault of the simulated rig's bonds,
    fixed on 2026-12-15.) With
    ``release_by="each"`` every object's errors must lie within the thresholds; with
    ``"mean"`` the errors averaged over the objects (the camera's noise, 1-3 mm and 2-3
    degrees on one estimate of a closed hexagon, averages down).

    ``reassign``: once every object heads for (or is at) its goal, the goals are given anew
    each period by the nearest assignment (as at the start, with the turn modulo the symmetry
    under ``rotational_symmetry``) whenever that costs over 1 mm less than the present one.
    The triangles are identical: a closed hexagon turned 60 degrees (a square 90) as one body
    covers its goals again with the pieces permuted, and was driven back (or counted as not
    assembled) piece by piece.

    ``clearance_pairs`` says between which objects the triangle controller's ``clearance``
    applies (no focus within it of another object's outline): ``"goal"`` (the default: only
    between two objects heading for or at their goals, which must dock) or ``"all"`` (every
    pair, as before 2026-12-15). With ``"all"`` a pair kept apart by the planner (one of them
    waiting) cannot be pushed apart, since the focus that does it lies between them: two
    triangles that touch where the formation does not put them stay together, and an object
    at its goal, pressed by a waiting one, cannot be pushed back to it.

    ``yield_margin`` (m; 5 mm by default since 2026-12-24, 0 disables): a waiting object gets
    out of the way of an object on a long way to its goal. The way is the convex hull of the
    mover's outline where it is, halfway and at its goal; while a waiting object's outline
    lies within ``yield_margin`` of it, the waiting object's target becomes a point off the
    way, across it on the object's own side, ``yield_margin`` plus 3 mm less the separation
    beyond where the object is (the attraction, not only the capped repulsion, then takes it
    out of the way). Only movers farther from their goals than ``waiting_distance +
    reach_waiting`` count (an object docking from its waiting position passes its
    neighbours' waiting positions closely, by design). Against the centre's wrong contacts on
    its way: on tuning seeds 0-299 of four triangles they fell from 26 to 10 (docs/assembly.md,
    ninth pass). With ``yield_slow`` the mover's step is also cut (to the gap less 1 mm over
    the margin, of ``max_speed``, at least a tenth) while a waiting object lies within the
    margin of its way (measured, not kept).
    """

    cv: float = 0.8
    ca: float = 0.2
    cr: float = 4.0e-8
    repulsion: Literal["outlines", "centroids"] = "outlines"
    repulsion_range: float = 0.015
    goal_repulsion: float = 0.004
    turning_angle: float = math.radians(15.0)
    turn_when_clear: bool = True
    max_speed: float = 0.030
    reach_position: float = 0.002
    reach_waiting: float = 0.003
    reach_orientation: float = math.radians(6.0)
    dwell: int = 3
    wait_for: Literal["neighbours", "all", "first"] = "neighbours"
    staging_distance: float = 0.020
    swirl: float = 1.0
    turn_first: float = 0.0
    clearance_pairs: Literal["all", "goal"] = "goal"
    turn_priority: bool = False
    rotational_symmetry: bool = True
    assignment: Literal["sum", "bottleneck"] = "sum"
    release_position: float = 0.0
    release_orientation: float = math.radians(3.0)
    release_by: Literal["each", "mean"] = "each"
    reassign: bool = False
    yield_margin: float = 0.005
    yield_slow: bool = False

    def __post_init__(self) -> None:
        if not 0 < self.cv < 1:
            raise ConfigError(f"cv must be in (0, 1), got {self.cv}")
        if not self.ca > 0 or not self.cr >= 0:
            raise ConfigError("ca must be positive and cr non-negative")
        if not self.max_speed > 0 or not min(self.reach_position, self.reach_waiting, self.reach_orientation) > 0:
            raise ConfigError("max_speed, reach_position and reach_orientation must be positive")
        if self.dwell < 1:
            raise ConfigError("dwell must be at least one period")
        if not self.swirl >= 0:
            raise ConfigError(f"swirl must be non-negative, got {self.swirl}")
        if not 0 <= self.staging_distance < 0.05:
            raise ConfigError(f"staging_distance must be in [0, 50 mm), got {self.staging_distance} m")
        if self.wait_for not in ("neighbours", "all", "first"):
            raise ConfigError(f"wait_for must be neighbours, all or first, got {self.wait_for!r}")
        if not (math.isfinite(self.release_position) and 0 <= self.release_position < self.reach_position):
            raise ConfigError(f"release_position must be in [0, reach_position), got {self.release_position} m")
        if not (math.isfinite(self.release_orientation) and 0 < self.release_orientation < self.reach_orientation):
            raise ConfigError(f"release_orientation must be in (0, reach_orientation), got {self.release_orientation}")
        if not isinstance(self.reassign, bool):
            raise ConfigError(f"reassign must be true or false, got {self.reassign!r}")
        if self.release_by not in ("each", "mean"):
            raise ConfigError(f"release_by must be each or mean, got {self.release_by!r}")
        if self.assignment not in ("sum", "bottleneck"):
            raise ConfigError(f"assignment must be sum or bottleneck, got {self.assignment!r}")
        if not isinstance(self.rotational_symmetry, bool):
            raise ConfigError(f"rotational_symmetry must be true or false, got {self.rotational_symmetry!r}")
        if not isinstance(self.turn_priority, bool):
            raise ConfigError(f"turn_priority must be true or false, got {self.turn_priority!r}")
        if self.repulsion not in ("outlines", "centroids"):
            raise ConfigError(f"repulsion must be outlines or centroids, got {self.repulsion!r}")
        if not self.repulsion_range > 0 or not self.goal_repulsion >= 0:
            raise ConfigError("repulsion_range must be positive and goal_repulsion non-negative")
        if self.clearance_pairs not in ("all", "goal"):
            raise ConfigError(f"clearance_pairs must be all or goal, got {self.clearance_pairs!r}")
        if not isinstance(self.yield_slow, bool):
            raise ConfigError(f"yield_slow must be true or false, got {self.yield_slow!r}")
        if not (math.isfinite(self.yield_margin) and 0 <= self.yield_margin < 0.03):
            raise ConfigError(f"yield_margin must be in [0, 30 mm), got {self.yield_margin} m")
        if not (math.isfinite(self.turn_first) and 0 <= self.turn_first < math.pi):
            raise ConfigError(f"turn_first must be in [0, pi) rad, got {self.turn_first}")


class PlannedReference:
    """Reference poses for the triangle controller, set by the supervisor every period: the
    pose (6.2) at the time of the update, moving on with the planned velocity (for the MPC's
    horizon) but not past the target; orientation held at the target's."""

    name = "assembly"

    def __init__(self, n: int, period: float = CONTROL_PERIOD) -> None:
        self.n, self.period = n, period
        self.t0 = 0.0
        self.pose = np.full((n, 3), np.nan)
        self.vel = np.zeros((n, 3))
        self.target = np.full((n, 3), np.nan)
        self.params: dict[str, Any] = {}

    def update(self, t: float, pose: np.ndarray, vel: np.ndarray, target: np.ndarray) -> None:
        self.t0 = float(t)
        self.pose, self.vel, self.target = pose.copy(), vel.copy(), target.copy()

    def __call__(self, t: float) -> np.ndarray:
        dt = max(float(t) - self.t0, 0.0)
        p = self.pose.copy()
        step = self.vel[:, :2] * dt
        room = np.linalg.norm(self.target[:, :2] - self.pose[:, :2], axis=1)
        L = np.linalg.norm(step, axis=1)
        scale = np.where(L > room, room / np.maximum(L, 1e-300), 1.0)
        p[:, :2] += step * scale[:, None]
        return p

    def velocity(self, t: float) -> np.ndarray:
        return self.vel.copy()

    def at(self, times: np.ndarray) -> np.ndarray:
        """The reference at each of ``times`` (k,): (k, n, 3), elementwise as :meth:`__call__`."""
        dt = np.maximum(np.asarray(times, float) - self.t0, 0.0)
        step = self.vel[None, :, :2] * dt[:, None, None]
        room = np.linalg.norm(self.target[:, :2] - self.pose[:, :2], axis=1)
        L = np.linalg.norm(step, axis=2)
        scale = np.where(L > room, room / np.maximum(L, 1e-300), 1.0)
        p = np.repeat(self.pose[None], len(dt), axis=0)
        p[:, :, :2] += step * scale[..., None]
        return p

    def velocity_at(self, times: np.ndarray) -> np.ndarray:
        """The planned velocity at each of ``times`` (k,): (k, n, 3)."""
        return np.repeat(self.vel[None], len(np.atleast_1d(times)), axis=0)


class AssemblySupervisor:
    """The two rules of 6.1 and the planners (6.1)-(6.3) for the objects of a formation.

    Each period, :meth:`plan` takes the estimated poses (n, 3; NaN rows unknown) and returns
    the reference poses. Every object except the first in priority starts towards its
    staging position, then (once the objects it waits for are at their goals) its waiting
    position, with repulsion from every other object (6.1); it switches, for good, to its
    goal (6.3) once it has reached the waiting position and the objects it waits for
    (:meth:`predecessors`, ``PlannerConfig.wait_for``) have reached their goals.

    With ``assign="nearest"`` (the default) the objects, being identical, are given the goals
    once all are first seen, by the assignment that minimises the summed distance to where
    each heads first (the first object's goal, the others' staging positions) plus
    ``rotation_cost`` (m/rad) times the turn (straight paths of a distance-minimising
    assignment do not cross); with ``"file"`` object i gets goal i. Internally everything is
    indexed by goal; :attr:`slot` maps object to goal.
    """

    WAITING, GOAL = 0, 1

    def __init__(self, formation: Formation, config: PlannerConfig | None = None,
                 period: float = CONTROL_PERIOD, assign: str = "nearest", rotation_cost: float = 0.03,
                 geometry_backend: str = "auto") -> None:
        from .kernels import geometry_kernels

        if assign not in ("nearest", "file"):
            raise ConfigError(f"assign must be nearest or file, got {assign!r}")
        self._kernels, self.geometry_note = geometry_kernels(geometry_backend)
        #: ``c`` when the pairs' repulsion and clearance run in the generated kernel, else ``numpy``
        self.geometry_backend = "c" if self._kernels is not None else "numpy"
        self.assign, self.rotation_cost = assign, rotation_cost
        self.obj: np.ndarray | None = None  # object of each goal
        self.slot: np.ndarray | None = None  # goal of each object
        self.f = formation
        self.radius = float(np.linalg.norm(formation.triangle.vertices, axis=1).max())  # circumradius
        self.config = config or PlannerConfig()
        self.period = period
        n = formation.n
        self.phase = np.full(n, self.WAITING)
        self.phase[formation.order[0]] = self.GOAL
        self.v = np.zeros((n, 2))
        self.count_w = np.zeros(n, int)
        self.count_g = np.zeros(n, int)
        self.reference = PlannedReference(n, period)
        self.switched_at: dict[int, float] = {formation.order[0]: 0.0}
        self.attached: list[int] = []
        self.staging = formation.staging(self.config.staging_distance)
        #: the turn (rad) after which a goal orientation repeats (PlannerConfig.rotational_symmetry)
        self.theta_period = symmetry_period(formation.triangle) if self.config.rotational_symmetry else 2 * math.pi
        self._waits_for = [self._predecessors(i) for i in range(n)]  # static: from the formation
        self.released = np.zeros(n, bool)  # past staging: heading for the waiting position
        self.spinning = np.zeros(n, bool)  # turning in place this period (PlannerConfig.turn_first), by goal
        self.anchor = np.full((n, 2), np.nan)  # where each object's turn in place began, by goal
        self.let_go = False  # the closed formation is left alone (PlannerConfig.release_position)
        #: None, or (n, 3) targets by goal (NaN rows: none) that replace the goals of the objects
        #: heading for them; a controller may set it every period
        self.goal_override: np.ndarray | None = None
        self.reassigned = 0  # how often the goals were given anew (PlannerConfig.reassign)
        self.yielding = np.zeros(n, bool)  # out of a mover's way this period (PlannerConfig.yield_margin), by goal
        self.yields = 0  # object-periods spent getting out of a mover's way
        self.slowed = 0  # mover-periods slowed for one in its way (PlannerConfig.yield_slow)
        self._rel_goal: np.ndarray | None = None  # each goal in the frame of each other (_attached_all)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_kernels"] = None  # a loaded library does not pickle: loaded again on unpickling
        return state

    def __setstate__(self, state: dict) -> None:
        from .kernels import geometry_kernels

        self.__dict__.update(state)
        if self.geometry_backend == "c":
            self._kernels = geometry_kernels("c")[0]

    def target(self, i: int) -> np.ndarray:
        if self.phase[i] == self.GOAL:
            return self.f.goals[i]
        return self.f.waiting[i] if self.released[i] else self.staging[i]

    def _near(self, est: np.ndarray, pose: np.ndarray, radius: float) -> bool:
        c = self.config
        return bool(np.isfinite(est).all() and np.linalg.norm(est[:2] - pose[:2]) <= radius
                    and abs(_wrap_period(est[2] - pose[2], self.theta_period)) <= c.reach_orientation)

    def _repulsion(self, pi: np.ndarray, pj: np.ndarray, rng: float, turning_i: bool = False,
                   turning_j: bool = False) -> np.ndarray:
        """Repulsion of object i (pose pi) from object j; a turning object counts as the disc
        its vertices sweep."""
        c = self.config
        dvec = pi[:2] - pj[:2]
        D = math.sqrt(dvec[0] * dvec[0] + dvec[1] * dvec[1])  # elementwise as in _pair_terms (no dot's fused sums)
        if c.repulsion == "centroids":
            d = max(D, 1e-3)
            return c.cr * dvec / d**3  # (6.1)
        R = self.radius
        if D > 2 * R + rng:
            return np.zeros(2)
        tri = self.f.triangle
        if turning_i and turning_j:
            gap = D - 2 * R
        elif turning_i or turning_j:
            V = tri.world_vertices(*(pj if turning_i else pi))
            centre = (pi if turning_i else pj)[:2]
            gap = float(signed_distance(centre, V)[0]) - R
        else:
            gap = separation(tri.world_vertices(*pi), tri.world_vertices(*pj))
        if gap >= rng:
            return np.zeros(2)
        gap = max(gap, 0.5e-3)
        mag = min(c.cr * (1 / gap**2 - 1 / rng**2), c.max_speed * self.period)  # no pair drowns the attraction
        return mag * dvec / max(D, 1e-6)

    def _pair_terms(self, est: np.ndarray, known: np.ndarray, turning: np.ndarray, targets: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Every pair at once: the repulsion ``R[i, j]`` (n, n, 2) of object i from object j
        (:meth:`_repulsion` with i's range, and the ``swirl`` about i's way to its target),
        zero for the pairs the planner does not repel, and whether each object is clear to
        turn (n,; :meth:`_clear_to_turn`). The generated kernel (``acouman_pair_terms``) where
        it is built, else :meth:`_pair_terms_numpy`; the two agree bit for bit."""
        lib = self._kernels
        if lib is None:
            return self._pair_terms_numpy(est, known, turning, targets)
        c = self.config
        n = self.f.n
        e = np.where(known[:, None], est, 0.0)
        V, N = self.f.triangle.outlines_many(e)
        tg = np.ascontiguousarray(targets, dtype=float)
        flags = np.empty((3, n), np.uint8)
        flags[0], flags[1], flags[2] = known, turning, self.phase == self.WAITING
        rep = np.empty((n, n, 2))
        clear = np.empty(n, np.uint8)
        goal_rep = c.goal_repulsion > 0 and c.repulsion == "outlines"
        lib.pair_terms(n, e.ctypes.data, flags[0].ctypes.data, flags[1].ctypes.data, flags[2].ctypes.data,
                       tg.ctypes.data, V.ctypes.data, N.ctypes.data, self.radius, c.cr,
                       int(c.repulsion == "centroids"), c.repulsion_range, c.goal_repulsion, int(goal_rep),
                       c.max_speed * self.period, c.swirl, rep.ctypes.data, clear.ctypes.data)
        return rep, clear.view(bool)

    def _pair_terms_numpy(self, est: np.ndarray, known: np.ndarray, turning: np.ndarray, targets: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
        """The reference of :meth:`_pair_terms`: the arithmetic of the per-pair methods,
        elementwise over every pair."""
        c = self.config
        n = self.f.n
        R = self.radius
        e = np.where(known[:, None], est, 0.0)
        dvec = e[:, None, :2] - e[None, :, :2]  # (i, j, 2): p_i - p_j
        D = np.sqrt(dvec[..., 0] ** 2 + dvec[..., 1] ** 2)
        pair = known[:, None] & known[None, :] & ~np.eye(n, dtype=bool)
        tri = self.f.triangle
        V, N = tri.outlines_many(e)  # (n, 3, 2) each, as world_vertices and outward_normals
        # sd[i, j]: signed distance of centre i to outline j (signed_distance)
        cv = e[:, None, None, :2] - V[None, :, :, :]  # (i, j, edge, 2)
        sd = np.max(cv[..., 0] * N[None, :, :, 0] + cv[..., 1] * N[None, :, :, 1], axis=2)
        clear = ~(pair & (D <= 2 * R) & (sd < R)).any(axis=1)
        rep = np.zeros((n, n, 2))
        waiting = self.phase == self.WAITING
        goal_rep = c.goal_repulsion > 0 and c.repulsion == "outlines"
        if not c.cr > 0:
            return rep, clear
        rows = waiting | goal_rep
        pair &= rows[:, None] & (waiting[:, None] | waiting[None, :])
        if c.repulsion == "centroids":
            dd = np.maximum(D, 1e-3)
            rep = c.cr * dvec / (dd ** 3)[..., None]  # (6.1)
        else:
            rng = np.where(waiting, c.repulsion_range, c.goal_repulsion)[:, None]  # (i, 1)
            # sep[i, j]: the outlines' separation (separation): each edge of one against the other's vertices
            q = V[None, :, None, :, :] - V[:, None, :, None, :]  # (i, j, edge of i, vertex of j, 2)
            s1 = np.max(np.min(q[..., 0] * N[:, None, :, None, 0] + q[..., 1] * N[:, None, :, None, 1], axis=3),
                        axis=2)
            sep = np.maximum(s1, s1.T)
            ti, tj = turning[:, None], turning[None, :]
            gap = np.where(ti & tj, D - 2 * R, np.where(ti, sd - R, np.where(tj, sd.T - R, sep)))
            pair &= (D <= 2 * R + rng) & (gap < rng)
            g = np.maximum(gap, 0.5e-3)
            with np.errstate(divide="ignore", invalid="ignore"):  # a zero range: rows not repelled
                mag = np.minimum(c.cr * (1 / g**2 - 1 / rng**2), c.max_speed * self.period)
                rep = mag[..., None] * dvec / np.maximum(D, 1e-6)[..., None]  # as in _repulsion
        rep[~pair] = 0.0
        if c.swirl > 0:
            way = targets[:, None, :2] - e[:, None, :2]  # (i, 1, 2)
            against = pair & ((rep[..., 0] * way[..., 0] + rep[..., 1] * way[..., 1]) < 0)
            if against.any():
                across = np.stack([-rep[..., 1], rep[..., 0]], axis=-1)
                side = np.where((across[..., 0] * way[..., 0] + across[..., 1] * way[..., 1]) >= 0, 1.0, -1.0)
                rep = np.where(against[..., None], rep + c.swirl * (side[..., None] * across), rep)
        return rep, clear

    def _clear_to_turn(self, i: int, est: np.ndarray, known: np.ndarray, ignore: np.ndarray | None = None) -> bool:
        """No other known object's outline (but those in ``ignore``) lies inside the disc that
        object i's vertices sweep."""
        R = self.radius
        for j in np.flatnonzero(known):
            dx, dy = est[i, 0] - est[j, 0], est[i, 1] - est[j, 1]
            if j == i or math.sqrt(dx * dx + dy * dy) > 2 * R or (ignore is not None and ignore[j]):
                continue
            V = self.f.triangle.world_vertices(*est[j])
            if float(signed_distance(est[i, :2], V)[0]) < R:
                return False
        return True

    def _reduced(self, est: np.ndarray) -> np.ndarray:
        """``est`` (by goal) with each orientation taken to the one equivalent under the
        triangle's symmetry nearest its goal's (``rotational_symmetry``; else ``est``), so that
        poses relative to one another compare with the goals'."""
        if self.theta_period == 2 * math.pi:
            return est
        r = est.copy()
        g = self.f.goals[:, 2]
        r[:, 2] = g + _wrap_period(est[:, 2] - g, self.theta_period)
        return r

    def _gives_way(self, i: int, placed: np.ndarray) -> np.ndarray:
        """(n,) by goal: the objects that give way to object i's turn (``turn_priority``):
        if i heads for its goal, the waiting ones and those placed as the formation puts them
        relative to i (``placed``, :meth:`_attached_all`: they turn with it as one body);
        if i waits too, the waiting ones later in the order."""
        waiting = self.phase == self.WAITING
        if self.phase[i] == self.GOAL:
            return waiting | placed[:, i] | placed[i, :]
        rank = np.empty(self.f.n, int)
        rank[self.f.order] = np.arange(self.f.n)
        return waiting & (rank > rank[i])

    def _attached(self, i: int, est: np.ndarray) -> bool:
        """Object i sits where the formation puts it relative to an object already heading for
        (or at) its goal: it travels with that one, so it may head for its goal too."""
        c = self.config
        for j in range(self.f.n):
            if j == i or self.phase[j] != self.GOAL or not np.isfinite(est[j]).all():
                continue
            rel_goal = _relative(self.f.goals[j], self.f.goals[i])
            rel = _relative(est[j], est[i])
            if np.linalg.norm(rel[:2] - rel_goal[:2]) <= c.reach_position and abs(
                    _wrap_period(rel[2] - rel_goal[2], self.theta_period)) <= c.reach_orientation:
                return True
        return False

    def _near_all(self, est: np.ndarray, poses: np.ndarray, radius: float) -> np.ndarray:
        """:meth:`_near` of every object at once (n,)."""
        d = est[:, :2] - poses[:, :2]
        with np.errstate(invalid="ignore"):
            return (np.isfinite(est).all(axis=1) & (np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2) <= radius)
                    & (np.abs(_wrap_period(est[:, 2] - poses[:, 2], self.theta_period))
                       <= self.config.reach_orientation))

    def _attached_all(self, est: np.ndarray) -> np.ndarray:
        """``stuck[i, j]`` (n, n): object i sits where the formation puts it relative to object
        j (known, j != i), whatever j's phase; :meth:`_attached` of i is ``stuck[i]`` among
        those heading for their goals."""
        c = self.config
        if self._rel_goal is None:
            g = self.f.goals
            self._rel_goal = np.array([[_relative(g[j], g[i]) for j in range(self.f.n)] for i in range(self.f.n)])
        fin = np.isfinite(est).all(axis=1)
        e = np.where(fin[:, None], est, 0.0)
        cj, sj = np.cos(e[:, 2]), np.sin(e[:, 2])  # (j,)
        d = e[:, None, :2] - e[None, :, :2]  # (i, j, 2): p_i - p_j
        rx = cj[None, :] * d[..., 0] + sj[None, :] * d[..., 1]
        ry = -sj[None, :] * d[..., 0] + cj[None, :] * d[..., 1]
        rt = _wrap(e[:, None, 2] - e[None, :, 2])
        G = self._rel_goal
        ex, ey = rx - G[..., 0], ry - G[..., 1]
        ok = (np.sqrt(ex**2 + ey**2) <= c.reach_position) & (
            np.abs(_wrap_period(rt - G[..., 2], self.theta_period)) <= c.reach_orientation)
        return ok & fin[:, None] & fin[None, :] & ~np.eye(self.f.n, dtype=bool)

    def predecessors(self, i: int) -> list[int]:
        """The objects that object i waits for (rule 2, ``PlannerConfig.wait_for``)."""
        return list(self._waits_for[i])

    def _predecessors(self, i: int) -> list[int]:
        before = self.f.order[:self.f.order.index(i)]
        if self.config.wait_for == "all":
            return list(before)
        if self.config.wait_for == "first":
            return list(before[:1])
        touching = {j for _, j in self.f.touching(i)}
        near = [j for j in before if j in touching]
        return near if near else list(before)

    def reached_goal(self, i: int) -> bool:
        return self.count_g[i] >= self.config.dwell

    def closed(self) -> bool:
        """Every object has reached its goal: the formation is complete."""
        return bool((self.count_g >= self.config.dwell).all())

    def _assign(self, est: np.ndarray) -> None:
        n = self.f.n
        if self.assign == "file":
            self.obj = np.arange(n)
        else:
            from scipy.optimize import linear_sum_assignment

            g = self.staging.copy()  # where each will head first: its staging (or waiting) position,
            g[self.f.order[0]] = self.f.goals[self.f.order[0]]  # or, for the first, its goal
            cost = np.linalg.norm(est[:, None, :2] - g[None, :, :2], axis=2) + self.rotation_cost * np.abs(
                _wrap_period(est[:, None, 2] - g[None, :, 2], self.theta_period))
            if self.config.assignment == "bottleneck":  # the largest cost as small as it can be
                cost = self._bottleneck(cost)
            rows, cols = linear_sum_assignment(cost)
            self.obj = np.empty(n, int)
            self.obj[cols] = rows
        self.slot = np.argsort(self.obj)

    def _reassign(self, est_objects: np.ndarray) -> None:
        """``PlannerConfig.reassign``: the goals go to the objects by the least summed cost
        (distance plus ``rotation_cost`` times the turn, modulo the symmetry) when that is
        cheaper than the present assignment by more than 1 mm; the planner's state follows
        the objects."""
        from scipy.optimize import linear_sum_assignment

        g = self.f.goals
        cost = np.linalg.norm(est_objects[:, None, :2] - g[None, :, :2], axis=2) + self.rotation_cost * np.abs(
            _wrap_period(est_objects[:, None, 2] - g[None, :, 2], self.theta_period))
        rows, cols = linear_sum_assignment(cost)
        now = cost[self.obj, np.arange(self.f.n)].sum()
        if cost[rows, cols].sum() < now - 0.001:
            obj = np.empty(self.f.n, int)
            obj[cols] = rows
            moved = obj != self.obj
            v_of = np.empty((self.f.n, 2))
            v_of[self.obj] = self.v  # by object
            self.obj = obj
            self.slot = np.argsort(obj)
            self.v = v_of[obj]
            self.count_g[moved] = 0
            self.count_w[moved] = 0
            self.reassigned += 1

    @staticmethod
    def _bottleneck(cost: np.ndarray) -> np.ndarray:
        """``cost`` with every entry above the smallest threshold that still admits a full
        assignment made prohibitive, so that the summed cost is minimised among the
        assignments whose largest cost is least."""
        from scipy.optimize import linear_sum_assignment

        levels = np.unique(cost)
        big = 1e6 * (1.0 + float(levels[-1]))
        lo, hi = 0, len(levels) - 1
        while lo < hi:  # the smallest level that admits an assignment within it
            mid = (lo + hi) // 2
            r, k = linear_sum_assignment(np.where(cost <= levels[mid], 0.0, 1.0))
            if np.where(cost <= levels[mid], 0.0, 1.0)[r, k].sum() == 0:
                hi = mid
            else:
                lo = mid + 1
        return np.where(cost <= levels[lo], cost, big)

    def plan(self, t: float, est_objects: np.ndarray) -> np.ndarray:
        """Reference poses (n, 3), per object, for the estimated poses (per object) at time ``t``.

        Every pair's repulsion and clearance is taken at once (:meth:`_pair_terms`);
        :meth:`plan_reference` takes them pair by pair (the tests compare the two)."""
        return self._plan(t, est_objects, fast=True)

    def plan_reference(self, t: float, est_objects: np.ndarray) -> np.ndarray:
        """:meth:`plan` through the per-pair methods (:meth:`_repulsion`, :meth:`_clear_to_turn`)."""
        return self._plan(t, est_objects, fast=False)

    def _plan(self, t: float, est_objects: np.ndarray, fast: bool) -> np.ndarray:
        c = self.config
        est_objects = np.asarray(est_objects, float).reshape(self.f.n, 3)
        n = self.f.n
        if self.obj is None:
            if not np.isfinite(est_objects).all():
                nan = np.full((n, 3), np.nan)
                self.reference.update(t, nan, np.zeros((n, 3)), nan)
                return nan
            self._assign(est_objects)
        elif c.reassign and (self.phase == self.GOAL).all() and np.isfinite(est_objects).all():
            self._reassign(est_objects)
        est = est_objects[self.obj]  # by goal from here on
        if fast:
            at_w, at_g = self._near_all(est, self.f.waiting, c.reach_waiting), self._near_all(
                est, self.f.goals, c.reach_position)
            self.count_w = np.where(at_w, self.count_w + 1, 0)
            self.count_g = np.where(at_g, self.count_g + 1, 0)
            stuck = self._attached_all(self._reduced(est)) if (self.phase == self.WAITING).any() else None
        else:
            for i in range(n):
                self.count_w[i] = self.count_w[i] + 1 if self._near(est[i], self.f.waiting[i], c.reach_waiting) else 0
                self.count_g[i] = self.count_g[i] + 1 if self._near(est[i], self.f.goals[i], c.reach_position) else 0
        for i in range(n):
            if not self.released[i] and all(self.reached_goal(j) for j in self._waits_for[i]):
                self.released[i] = True
        # rule 2, in priority order: switch when waiting is reached and those it waits for are at their goals
        for i in self.f.order:
            if self.phase[i] == self.WAITING and self.count_w[i] >= c.dwell and all(
                    self.reached_goal(j) for j in self._waits_for[i]):
                self.phase[i] = self.GOAL
                self.switched_at[i] = float(t)
            elif self.phase[i] == self.WAITING and np.isfinite(est[i]).all() and (
                    (stuck[i] & (self.phase == self.GOAL)).any() if fast else self._attached(i, self._reduced(est))):
                self.phase[i] = self.GOAL  # stuck to its neighbour in the right place (an extension of rule 2)
                self.switched_at[i] = float(t)
                self.attached.append(i)
        pose = np.full((n, 3), np.nan)
        vel = np.zeros((n, 3))
        targets = np.array([self.target(i) for i in range(n)])
        if self.goal_override is not None:  # by goal: where objects at their goals are sent instead
            over = (self.phase == self.GOAL) & np.isfinite(self.goal_override).all(axis=1)
            targets[over] = self.goal_override[over]
        vmax = c.max_speed * self.period
        known = np.isfinite(est).all(axis=1)
        if self.theta_period != 2 * math.pi:  # the equivalent goal orientation nearest the estimate
            targets[known, 2] = est[known, 2] - _wrap_period(est[known, 2] - targets[known, 2], self.theta_period)
        self.yielding[:] = False
        if c.yield_margin > 0:
            self._yield_to_movers(est, known, targets)
        err_th = np.abs(_wrap(est[:, 2] - targets[:, 2]))
        turning = err_th > c.turning_angle
        spin = known & (err_th > c.turn_first) if c.turn_first > 0 else np.zeros(n, bool)
        self.spinning[:] = False
        self.anchor[~spin] = np.nan
        if fast:
            rep, clear_all = self._pair_terms(est, known, turning, targets)
        vectorised = fast and not c.turn_priority  # turn_priority decides object by object
        if vectorised:
            self._move_all(est, known, targets, spin, turning, clear_all, rep, pose, vel)
        placed = None  # _attached_all, when turn_priority needs it
        for i in np.flatnonzero(known) if not vectorised else ():
            x = est[i, :2]
            if spin[i] or (c.turn_when_clear and turning[i]):
                clear = bool(clear_all[i]) if fast else self._clear_to_turn(i, est, known)
                if not clear and c.turn_priority:  # those that give way to i do not hold it back
                    if placed is None:
                        placed = self._attached_all(self._reduced(est))
                    clear = self._clear_to_turn(i, est, known, self._gives_way(i, placed))
            else:
                clear = True
            self.spinning[i] = spin[i] and clear
            if self.spinning[i]:  # turning in place: attracted to where the turn began
                if not np.isfinite(self.anchor[i]).all():
                    self.anchor[i] = x
                v = c.cv * self.v[i] + c.ca * (self.anchor[i] - x)
            else:
                self.anchor[i] = np.nan
                v = c.cv * self.v[i] + c.ca * (targets[i, :2] - x)  # (6.1) / (6.3), attraction
            s = math.sqrt(v[0] * v[0] + v[1] * v[1])  # elementwise, as in _move_all
            if s > vmax:  # the cap acts on the attraction, so that repulsion still tells
                v = v * (vmax / s)
            goal_rep = c.goal_repulsion > 0 and c.repulsion == "outlines"
            if fast:  # turn_priority's loop: the pair terms made above, in the same order
                for j in range(n):
                    v = v + rep[i, j]
            elif c.cr > 0 and (self.phase[i] == self.WAITING or goal_rep):
                rng = c.repulsion_range if self.phase[i] == self.WAITING else c.goal_repulsion
                way = targets[i, :2] - x
                for j in np.flatnonzero(known):
                    if j != i and (self.phase[i] == self.WAITING or self.phase[j] == self.WAITING):
                        r = self._repulsion(est[i], est[j], rng, bool(turning[i]), bool(turning[j]))
                        if c.swirl > 0 and float(r @ way) < 0:
                            across = np.array([-r[1], r[0]])
                            r = r + c.swirl * (across if float(across @ way) >= 0 else -across)
                        v = v + r
            s = math.sqrt(v[0] * v[0] + v[1] * v[1])
            if s > 2 * vmax:
                v = v * (2 * vmax / s)
            self.v[i] = v
            pose[i, :2] = x + v  # (6.2)
            pose[i, 2] = targets[i, 2]
            if c.turn_when_clear and turning[i] and not clear:
                pose[i, 2] = est[i, 2]
            vel[i, :2] = v / self.period
        if c.release_position > 0:
            d = est[:, :2] - self.f.goals[:, :2]
            with np.errstate(invalid="ignore"):
                off = np.maximum(np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2) / c.release_position, np.abs(
                    _wrap_period(est[:, 2] - self.f.goals[:, 2], self.theta_period)) / c.release_orientation)
            if not known.all():
                worst = math.inf
            elif c.release_by == "mean":
                worst = max(float(np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2).mean()) / c.release_position, float(np.abs(
                    _wrap_period(est[:, 2] - self.f.goals[:, 2], self.theta_period)).mean()) / c.release_orientation)
            else:
                worst = float(off.max())
            self.let_go = worst <= (1.5 if self.let_go else 1.0)
            if self.let_go:
                pose[:] = np.nan
                vel[:] = 0.0
        s = self.slot
        self.reference.update(t, pose[s], vel[s], targets[s])
        return pose[s]

    def _yield_to_movers(self, est: np.ndarray, known: np.ndarray, targets: np.ndarray) -> None:
        """``PlannerConfig.yield_margin``: the targets (in place, by goal) of waiting objects
        within the margin of a mover's way, moved off it; :attr:`yielding` says which."""
        from ..geometry import convex_hull, separations

        c = self.config
        f = self.f
        tri = f.triangle
        waiting = known & (self.phase == self.WAITING)
        if not waiting.any():
            return
        far = np.linalg.norm(est[:, :2] - f.goals[:, :2], axis=1) > f.waiting_distance + c.reach_waiting
        movers = np.flatnonzero(known & (self.phase == self.GOAL) & far)
        if not len(movers):
            return
        w = np.flatnonzero(waiting)
        V, N = tri.outlines_many(est[w])
        best = np.full(len(w), np.inf)
        push = np.zeros((len(w), 2))
        for j in movers:
            a, b = est[j], targets[j]
            mid = np.r_[0.5 * (a[:2] + b[:2]), a[2] + 0.5 * float(_wrap(b[2] - a[2]))]
            way = convex_hull(tri.world_vertices_many(np.vstack([a, mid, b])).reshape(-1, 2))
            sep = separations(way, V, N)
            u = b[:2] - a[:2]
            u = u / max(float(np.hypot(u[0], u[1])), 1e-9)
            across = np.array([-u[1], u[0]])
            r = est[w, :2] - a[:2]
            side = np.sign(r[:, 0] * across[0] + r[:, 1] * across[1])
            own = targets[w, :2] - a[:2]  # on the line: the side of the object's own target
            side = np.where(side == 0, np.sign(own[:, 0] * across[0] + own[:, 1] * across[1]), side)
            side = np.where(side == 0, 1.0, side)
            hit = (sep < c.yield_margin) & (sep < best)
            best = np.where(hit, sep, best)
            push[hit] = (side[hit] * (c.yield_margin - sep[hit] + 0.003))[:, None] * across
            if c.yield_slow and (sep < c.yield_margin).any():  # the mover slows while one is in its way
                slow = min(max((float(sep.min()) - 0.001) / c.yield_margin, 0.1), 1.0)
                d = float(np.hypot(*(b[:2] - a[:2])))
                targets[j, :2] = a[:2] + u * min(d, slow * c.max_speed * self.period)
                self.slowed += 1
        hit = np.isfinite(best)
        if not hit.any():
            return
        k = w[hit]
        lim = f.half_width - tri.height / 3  # the centroid where an apex-in triangle touches the area's edge
        targets[k, :2] = np.clip(est[k, :2] + push[hit], -lim, lim)
        self.yielding[k] = True
        self.yields += int(hit.sum())

    def _move_all(self, est: np.ndarray, known: np.ndarray, targets: np.ndarray, spin: np.ndarray,
                  turning: np.ndarray, clear_all: np.ndarray, rep: np.ndarray, pose: np.ndarray,
                  vel: np.ndarray) -> None:
        """(6.1)-(6.3) for every known object at once, from :meth:`_pair_terms`: the
        attraction (to the target, or to where a turn in place began) capped at ``max_speed``,
        the repulsions added in the order of the objects, the sum capped at twice it; into
        ``pose`` and ``vel`` (and the planner's velocities, turns and anchors), the arithmetic
        of :meth:`plan_reference`'s loop elementwise."""
        c = self.config
        vmax = c.max_speed * self.period
        need = spin | (turning & c.turn_when_clear)
        clear = np.where(need, clear_all, True)
        self.spinning[:] = spin & clear
        sp = self.spinning
        fresh = sp & ~np.isfinite(self.anchor).all(axis=1)
        self.anchor[fresh] = est[fresh, :2]
        self.anchor[known & ~sp] = np.nan
        aim = np.where(sp[:, None], self.anchor, targets[:, :2])
        with np.errstate(invalid="ignore"):  # the rows of objects not seen are not used
            v = c.cv * self.v + c.ca * (aim - est[:, :2])
            s = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
            cap = s > vmax
            v[cap] = v[cap] * (vmax / s[cap])[:, None]
            for j in range(self.f.n):  # in the order of the objects: the loop's sums (adding zeros changes nothing)
                v = v + rep[:, j]
            s = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
            cap = s > 2 * vmax
            v[cap] = v[cap] * (2 * vmax / s[cap])[:, None]
        k = known
        self.v[k] = v[k]
        pose[k, :2] = est[k, :2] + v[k]  # (6.2)
        pose[k, 2] = targets[k, 2]
        hold = k & turning & ~clear & c.turn_when_clear
        pose[hold, 2] = est[hold, 2]
        vel[k, :2] = v[k] / self.period

    def spinning_objects(self) -> np.ndarray:
        """Per object (n,) bool: turning in place this period (``PlannerConfig.turn_first``);
        all False before the assignment."""
        if self.slot is None:
            return np.zeros(self.f.n, bool)
        return self.spinning[self.slot]

    def stage_of_objects(self) -> np.ndarray:
        """0 (waiting) or 1 (heading for or at its goal) per object; 0 before the assignment."""
        if self.slot is None:
            return np.zeros(self.f.n, int)
        return self.phase[self.slot]

    def goals_of_objects(self) -> np.ndarray:
        """The goal pose of each object (n, 3); NaN before the assignment."""
        if self.slot is None:
            return np.full((self.f.n, 3), np.nan)
        return self.f.goals[self.slot]
