"""The assembly task's controller (thesis 6.1): each period the supervisor turns the estimated
poses into references, and the triangle controller turns those into field targets."""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Callable

import numpy as np

from ..errors import ConfigError
from ..models import CONTROL_PERIOD
from ..shaping import FieldTargets
from .assembly import AssemblySupervisor, Formation, PlannerConfig, _wrap_period
from .planar import TriangleController, TriangleControllerConfig
from .triangles import LookupTable

__all__ = ["AssemblyController", "check_rigid_correction", "check_turn_veto", "rigid_residuals", "window_fit"]

#: rad: the largest turn from its goal of a triangle counted in a rigid group
GROUP_ANGLE = math.radians(10.0)


def check_rigid_correction(rigid_correction: bool, blend: float, window: int, rigid_groups: bool) -> None:
    """``rigid_correction`` is true or false (and needs ``rigid_groups``), ``blend`` lies in
    [0, 1], ``window`` is a whole number of periods in [4, 500].

    Raises
    ------
    ConfigError
        Otherwise.
    """
    if not isinstance(rigid_correction, bool):
        raise ConfigError(f"rigid_correction must be true or false, got {rigid_correction!r}")
    if not (isinstance(blend, (int, float)) and not isinstance(blend, bool) and 0 <= blend <= 1):
        raise ConfigError(f"rigid_blend must be in [0, 1], got {blend!r}")
    if isinstance(window, bool) or not isinstance(window, int) or not 4 <= window <= 500:
        raise ConfigError(f"rigid_window must be a whole number of periods in [4, 500], got {window!r}")
    if rigid_correction and not rigid_groups:
        raise ConfigError("rigid_correction acts on a formation in one rigid group: it needs rigid_groups = true")


def least_squares_turn(A: np.ndarray, B: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The turn (rad) about their means that carries the points ``A[:, :2]`` best onto
    ``B[:, :2]`` in least squares, with ``A``'s points about their mean (n, 2) and ``B``'s
    mean (2,)."""
    ca, cb = A[:, :2].mean(axis=0), B[:, :2].mean(axis=0)
    a, b = A[:, :2] - ca, B[:, :2] - cb
    return math.atan2(float((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum()), float((a * b).sum())), a, cb


def rigid_residuals(poses: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """How far each piece lies from its goal once the one rigid motion that best carries the
    formation onto its goals (least squares: :func:`least_squares_turn`) is taken out: the
    pieces' offsets against each other, such as a bonded edge slid at docking.

    Parameters
    ----------
    poses : ndarray (..., n, 3)
        Poses of the pieces (any leading axes: frames of a log), in the order of ``goals``.
    goals : ndarray (n, 3)

    Returns
    -------
    ndarray (..., n)
        m, every frame at once (the arithmetic of :func:`least_squares_turn` frame by frame).
    """
    P = np.asarray(poses, float)[..., :2]
    G = np.asarray(goals, float)[:, :2]
    a = P - P.mean(axis=-2, keepdims=True)
    cb = G.mean(axis=0)
    b = G - cb
    phi = np.arctan2((a[..., 0] * b[:, 1] - a[..., 1] * b[:, 0]).sum(axis=-1), (a * b).sum(axis=(-1, -2)))
    c, s = np.cos(phi)[..., None], np.sin(phi)[..., None]
    dx = cb[0] + c * a[..., 0] - s * a[..., 1] - G[:, 0]
    dy = cb[1] + s * a[..., 0] + c * a[..., 1] - G[:, 1]
    return np.sqrt(dx * dx + dy * dy)


def window_fit(window: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares line through each object's measured poses of the last periods.

    Parameters
    ----------
    window : ndarray (periods, n, 3)
        Measured poses, oldest first (NaN where an object was missed).
    period : float
        s between two rows.

    Returns
    -------
    pose, velocity : ndarray (n, 3)
        The line's value at the last row and its slope (per second), every object and
        coordinate at once; NaN for one seen in fewer than two rows.
    """
    w = np.asarray(window, float)
    t = (np.arange(len(w)) - (len(w) - 1)) * period  # 0 at the last row
    ok = np.isfinite(w)
    n = ok.sum(axis=0)
    T = np.where(ok, t[:, None, None], 0.0)
    Y = np.where(ok, w, 0.0)
    st, sy = T.sum(axis=0), Y.sum(axis=0)
    stt, sty = (T * T).sum(axis=0), (T * Y).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(n >= 2, (n * sty - st * sy) / (n * stt - st * st), np.nan)
        value = np.where(n >= 2, (sy - slope * st) / n, np.nan)  # the line at t = 0
    return value, slope


def check_turn_veto(turn_veto: float | None, rigid_groups: bool) -> None:
    """``turn_veto`` (rad) is None or an angle in [0, pi), and needs ``rigid_groups``.

    Raises
    ------
    ConfigError
        Otherwise.
    """
    if turn_veto is None:
        return
    if not (isinstance(turn_veto, (int, float)) and math.isfinite(turn_veto) and 0 <= turn_veto < math.pi):
        raise ConfigError(f"turn_veto must be an angle in [0, pi) rad, got {turn_veto!r}")
    if not rigid_groups:
        raise ConfigError("turn_veto acts on a formation in one rigid group: it needs rigid_groups = true")


class AssemblyController:
    """The triangle controller steered by an :class:`~acouman.control.assembly.AssemblySupervisor`.

    Parameters
    ----------
    formation : Formation
    config : TriangleControllerConfig
        The controller of every triangle (its ``qr_scale`` is the MPC's orientation-weight
        factor while the formation is open).
    planner : PlannerConfig
    assign, rotation_cost
        How the supervisor assigns goals to objects (see the supervisor).
    qr_scale_assembled : float or None
        The MPC's orientation-weight factor while every triangle is at its goal (None: keep
        ``config.qr_scale``); the weights change only when the formation closes or opens.
    table : LookupTable, optional
        Default: the table of the formation's triangle.
    qr_scale_turning : float or None
        The MPC's orientation-weight factor for an object that the supervisor has turning in
        place (``PlannerConfig.turn_first``) while the formation is open (None: keep
        ``config.qr_scale``). With its position held, the larger weight costs no tracking,
        and the MPC turns it faster.
    second_focus_placed : float or None
        rad: the threshold of the triangle controller's second focus
        (``TriangleControllerConfig.second_focus``) for a triangle heading for its goal and
        within 3 mm of it, instead of ``config.second_focus`` (None: the same for all). A
        placed triangle turned with its bonded neighbours needs torque that its one focus,
        busy holding the position, does not give.
    rigid_groups : bool
        Give the estimators of triangles that lie in formation the inputs of one rigid body
        (:func:`~acouman.control.planar.group_inputs`): the triangles heading for their goals
        and within ``group_radius`` of them, connected through the formation's contacts. A
        triangle bonded to others does not move as its own input alone would move it, and an
        estimator told that it does believes its pushes worked: in closed formations the
        estimates sat up to 0.7 mm off the true poses, on the side the pushes went.
    group_radius : float
        m, see ``rigid_groups``.
    turn_veto : float or None
        rad (None: off). While every triangle lies in one rigid group (``rigid_groups``) and
        the formation is turned more than this from its goals (the least-squares turn of the
        estimated centroids), a triangle's focus is withdrawn when the array's field says it
        turns the formation further. The controller's table credits a focus beyond one end
        of an outer edge with a push along the formation, where the pressure on that edge
        pushes the formation inwards and turns it: the closed hexagon drifted 7-10 degrees
        from its goals, turned by its own foci (docs/assembly.md, seventh pass). The field's
        turn of each table point of each goal, on the pieces at their goals, is computed once
        (:meth:`field_turns`, 0.6-1.1 s: the task builder asks for it before the loop starts);
        each period the check is a table look-up.
    turn_model : callable, optional
        ``() -> (goals, table points)`` array: how much one focus at each table point turns
        the formation bonded at its goals (rad/s^2); required with ``turn_veto``. The task
        builder passes :func:`acouman.simrig.plants.formation_turns` for its array.
    rigid_correction : bool
        While every triangle lies in one rigid group (``rigid_groups``), send each one not to
        its own goal but to where the rigid motion that best carries the whole formation onto
        its goals takes it (:meth:`rigid_targets`, from the line fitted through the last
        ``rigid_window`` periods of measured poses, :func:`window_fit`), moved ``rigid_blend``
        of the way on to its goal. Each triangle's controller corrects its own error, and in a
        closed formation those corrections fight: a piece near its goal pushed the bonded body
        one way at full amplitude while the pieces 1 mm off pushed it the other, and the
        formation sat 1-1.3 mm off for tens of seconds (docs/assembly.md, tenth pass). With
        the same rigid motion asked of all, their pushes agree.
    rigid_blend : float
        In [0, 1]: 0 asks only the rigid motion, 1 the goals (as without the correction).
    rigid_window : int
        Periods of measured poses whose least-squares line gives the poses the rigid motion
        is fitted to (from half of them on; the line's value carried on over the camera's
        delay). The estimators let every frame of the camera's 0.9 mm noise through, and a
        bonded formation moves slowly.
    """

    pose_dims = 3

    def __init__(self, formation: Formation, config: TriangleControllerConfig, planner: PlannerConfig,
                 assign: str = "nearest", rotation_cost: float = 0.03, qr_scale_assembled: float | None = None,
                 table: LookupTable | None = None, qr_scale_turning: float | None = None,
                 second_focus_placed: float | None = None, rigid_groups: bool = False,
                 group_radius: float = 0.003, turn_veto: float | None = None,
                 turn_model: Callable[[], np.ndarray] | None = None, rigid_correction: bool = False,
                 rigid_blend: float = 0.25, rigid_window: int = 25) -> None:
        for name, value in (("qr_scale_assembled", qr_scale_assembled), ("qr_scale_turning", qr_scale_turning)):
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be positive, got {value}")
        if second_focus_placed is not None and not (math.isfinite(second_focus_placed)
                                                    and 0 < second_focus_placed < math.pi):
            raise ConfigError(f"second_focus_placed must be in (0, pi) rad, got {second_focus_placed}")
        if not (math.isfinite(group_radius) and group_radius > 0):
            raise ConfigError(f"group_radius must be positive, got {group_radius} m")
        check_turn_veto(turn_veto, rigid_groups)
        check_rigid_correction(rigid_correction, rigid_blend, rigid_window, rigid_groups)
        self.rigid_correction = rigid_correction
        self.rigid_blend = float(rigid_blend)
        self.rigid_window = int(rigid_window)
        self._window: deque = deque(maxlen=self.rigid_window)  # measured poses while in one group
        #: periods whose references came from the rigid correction
        self.corrected = 0
        if turn_veto is not None and turn_model is None:
            raise ConfigError("turn_veto needs a turn_model: how each table point's focus turns the formation")
        self.turn_veto = turn_veto
        self._turn_model = turn_model
        self._turns: np.ndarray | None = None  # (goals, table points): the field's turn (field_turns)
        #: foci withdrawn by ``turn_veto`` so far
        self.vetoed = 0
        self.formation = formation
        self.rigid_groups = bool(rigid_groups)
        self.group_radius = float(group_radius)
        self._touch = np.eye(formation.n, dtype=bool)  # goals that touch in the formation (and each itself)
        for c in formation.contacts:
            self._touch[c.a, c.b] = self._touch[c.b, c.a] = True
        self.supervisor = AssemblySupervisor(formation, planner, assign=assign, rotation_cost=rotation_cost,
                                             geometry_backend=config.geometry_backend)
        self.triangles = TriangleController(formation.n, table=table or LookupTable(formation.triangle),
                                            config=config, trajectory=self.supervisor.reference)
        self.n = formation.n
        self.qr_scale_assembled = qr_scale_assembled
        self.qr_scale_turning = qr_scale_turning
        self.second_focus_placed = second_focus_placed

    @property
    def estimate(self) -> np.ndarray:
        return self.triangles.estimate

    @property
    def reference(self) -> np.ndarray:
        return self.triangles.reference

    @property
    def estimate_s(self) -> float:
        return self.triangles.estimate_s

    def step(self, measured: np.ndarray, t: float) -> FieldTargets:
        """Estimate, plan the references, then control every triangle towards them."""
        tri = self.triangles
        est = tri.update(measured)
        self.supervisor.plan(t, est)
        if self.supervisor.let_go:  # the closed formation is left alone: every output off
            return tri.rest(t)
        if self.supervisor.config.clearance_pairs == "goal":  # only docking partners keep the clearance
            heading = self.supervisor.stage_of_objects() == self.supervisor.GOAL
            tri.clearance_pairs = heading[:, None] & heading[None, :]
        if self.second_focus_placed is not None and tri.config.second_focus > 0:
            goal = self.supervisor.goals_of_objects()
            with np.errstate(invalid="ignore"):
                near = np.hypot(*(est[:, :2] - goal[:, :2]).T) <= 0.003
            placed = (self.supervisor.stage_of_objects() == self.supervisor.GOAL) & near
            tri.second_thresholds = np.where(placed, self.second_focus_placed, tri.config.second_focus)
        if self.rigid_groups:
            tri.input_groups = self.groups(est)
        if self.rigid_correction:
            self._correct(est, measured)
        tri.veto = None
        if self.turn_veto is not None and self.one_group(est):
            tri.veto = lambda objs, ks, est=est: self._turn_drop(objs, ks, est)
        if tri.config.controller == "mpc":
            factor = self.orientation_factors()
            for planner, fi in zip(tri.planners, factor):
                if planner.qr_scale != fi:
                    planner.scale_orientation_weight(float(fi))
        return tri.targets(*tri.control(t))

    def one_group(self, est: np.ndarray) -> bool:
        """Every object, estimated, lies in one rigid group (this period's
        ``triangles.input_groups``, from :meth:`groups`)."""
        g = self.triangles.input_groups
        return bool(g is not None and len(g) > 1 and (g >= 0).all() and (g == g[0]).all()
                    and np.isfinite(est).all())

    def _correct(self, est: np.ndarray, measured: np.ndarray) -> None:
        """``rigid_correction``: the supervisor's targets for the next period (its
        ``goal_override``), or none while the formation is not one rigid group."""
        sup = self.supervisor
        if not self.one_group(est):
            self._window.clear()
            sup.goal_override = None
            return
        goal = sup.goals_of_objects()
        y = np.asarray(measured, float).reshape(self.n, 3).copy()
        y[:, 2] = goal[:, 2] + _wrap_period(y[:, 2] - goal[:, 2], sup.theta_period)  # the goals' turn
        self._window.append(y)
        if len(self._window) < self.rigid_window // 2:
            return
        pose, vel = window_fit(np.array(self._window), CONTROL_PERIOD)
        pose = pose + vel * (self.triangles.config.delay * CONTROL_PERIOD)  # the camera's delay, carried on
        if np.isfinite(pose).all():
            sup.goal_override = self.rigid_targets(pose)
            self.corrected += 1
        else:  # an object seen in fewer than two of the periods: its goal, as without the correction
            sup.goal_override = None

    def rigid_targets(self, poses: np.ndarray) -> np.ndarray:
        """(n, 3) by goal: where the rigid motion that carries the objects' ``poses`` best onto
        their goals (least squares: the turn about the centroids' mean, and the shift between
        the means) takes each object, moved ``rigid_blend`` of the way on to its own goal."""
        sup = self.supervisor
        goals = np.asarray(self.formation.goals, float)
        P = np.asarray(poses, float)[sup.obj]  # by goal
        phi, a, cg = least_squares_turn(P, goals)
        c, s = math.cos(phi), math.sin(phi)
        out = np.empty_like(P)
        out[:, 0] = cg[0] + c * a[:, 0] - s * a[:, 1]
        out[:, 1] = cg[1] + s * a[:, 0] + c * a[:, 1]
        out[:, 2] = P[:, 2] + phi
        lam = self.rigid_blend
        out[:, :2] += lam * (goals[:, :2] - out[:, :2])
        out[:, 2] += lam * _wrap_period(goals[:, 2] - out[:, 2], sup.theta_period)
        return out

    def field_turns(self) -> np.ndarray:
        """(goals, table points): the formation's angular acceleration (rad/s^2), bonded at its
        goals, under one focus of 2500 Pa at each table point of each goal's triangle, from
        ``turn_model`` (:func:`acouman.simrig.plants.formation_turns`: the array's field on
        every piece's outline); asked once."""
        if self._turns is None:
            turns = np.asarray(self._turn_model(), float)
            if turns.shape != (self.n, self.triangles.table.m) or not np.isfinite(turns).all():
                raise ConfigError(f"turn_model: expected finite ({self.n}, {self.triangles.table.m}) turns, "
                                  f"got shape {turns.shape}")
            self._turns = turns
        return self._turns

    def formation_turn(self, est: np.ndarray) -> float:
        """rad: the least-squares turn that carries the goals' centroids onto the estimated
        ones (about their means)."""
        return least_squares_turn(self.supervisor.goals_of_objects(), est)[0]

    def _turn_drop(self, objs: np.ndarray, ks: np.ndarray, est: np.ndarray) -> np.ndarray:
        """(n,) bool: of the objects ``objs`` with the MPC's table entries ``ks``, those whose
        point turns the formation further from its goals. (A formation in one rigid group has
        no second foci: its triangles lie within 10 degrees of their goals, the second focus
        starts at 20.)"""
        drop = np.zeros(self.n, bool)
        phi = self.formation_turn(est)
        if abs(phi) <= self.turn_veto:
            return drop
        objs = np.asarray(objs, int)
        turns = self.field_turns()[self.supervisor.slot[objs], np.asarray(ks, int)]
        drop[objs[turns * phi > 0]] = True
        self.vetoed += int(drop.sum())
        return drop

    def groups(self, est: np.ndarray) -> np.ndarray:
        """Per object (n,): the rigid group it lies in (the smallest object index of the
        group), -1 alone: objects heading for their goals and within ``group_radius`` of them,
        connected through the formation's contacts between their goals."""
        sup = self.supervisor
        n = self.n
        if sup.slot is None:
            return np.full(n, -1)
        goal = sup.goals_of_objects()
        with np.errstate(invalid="ignore"):
            near = ((np.hypot(*(est[:, :2] - goal[:, :2]).T) <= self.group_radius)
                    & (np.abs(_wrap_period(est[:, 2] - goal[:, 2], sup.theta_period)) <= GROUP_ANGLE)
                    & (sup.stage_of_objects() == sup.GOAL))
        slot = sup.slot
        reach = self._touch[np.ix_(slot, slot)] & near[:, None] & near[None, :]
        for _ in range(max(1, int(np.ceil(np.log2(max(n, 2)))))):  # the transitive closure
            reach = (reach.astype(np.int64) @ reach.astype(np.int64)) > 0
        first = np.argmax(reach, axis=1)
        size = reach.sum(axis=1)
        return np.where(near & (size >= 2), first, -1)

    def orientation_factors(self) -> np.ndarray:
        """Per object (n,): the factor on its MPC's orientation weight this period, relative
        to ``config.qr_scale``: ``qr_scale_assembled`` for all while the formation is closed,
        else ``qr_scale_turning`` for those turning in place, else 1."""
        q = self.triangles.config.qr_scale
        factor = np.ones(self.n)
        if self.qr_scale_assembled is not None and self.supervisor.closed():
            factor[:] = self.qr_scale_assembled / q
        elif self.qr_scale_turning is not None:
            factor[self.supervisor.spinning_objects()] = self.qr_scale_turning / q
        return factor

    def coast(self, periods: int) -> None:
        """The triangles' estimators predict across ``periods`` periods (the plan waits)."""
        self.triangles.coast(periods)

    def record(self) -> dict[str, np.ndarray]:
        """The goal (n, 3), goal index (n,; -1 before the assignment) and stage (n,) of each
        object, and the triangle controller's values (its second points, if it makes them)."""
        sup = self.supervisor
        slot = sup.slot if sup.slot is not None else np.full(self.n, -1)
        return {**self.triangles.record(), "goal": sup.goals_of_objects(), "slot": slot.copy(),
                "stage": sup.stage_of_objects()}

    def describe(self) -> dict[str, Any]:
        return {**self.triangles.describe(), "qr_scale_assembled": self.qr_scale_assembled,
                "qr_scale_turning": self.qr_scale_turning, "rigid_groups": self.rigid_groups,
                "group_radius": self.group_radius, "turn_veto": self.turn_veto,
                "rigid_correction": self.rigid_correction, "rigid_blend": self.rigid_blend,
                "rigid_window": self.rigid_window}
