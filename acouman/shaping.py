"""One call from targets to phases: build the problem, solve it, return the result."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Literal, Mapping

import numpy as np

from .array import AMPLITUDE_CAP, GRADIENT_CAP, TransducerArray
from .config import MODES, SHAPING
from .errors import AcoumanError, AmplitudeCapError, ConfigError, InputError
from .field import DirectivityModel, as_points, propagators
from .phases import DUTY_OFF, DUTY_ON, quantise_phases
from .phases import duties as duty_values
from .problems import FieldProblem
from .problems.field_problem import MIN_POINT_SPACING
from .solvers import FieldSolution, solve

__all__ = ["shape_field", "FieldShaper", "FieldTargets", "ShapingResult", "subaperture_foci"]

_log = logging.getLogger("acouman.shaping")
_MIN_SPACING2 = MIN_POINT_SPACING**2




@dataclass
class FieldTargets:
    """What the controller asks of the field this period.

    Attributes
    ----------
    mode : {"amplitude", "gradient"}
        High-pressure points of given amplitudes, or required gradients of |P|^2.
    objects : (k,) int
        The object each point belongs to.
    points : (k, 3)
        Control points, m.
    amplitudes : (k,) or None
        Pa, in amplitude mode.
    gradients : (k, 2) or None
        Pa^2/m, in gradient mode.
    u : (n, m)
        The controller's inputs of every object this period (0 for inactive objects): the
        simulated rig's idealised actuator takes them, and the log keeps them.
    strategy : {"lm", "subaperture"}
        How the field is to be made; the sub-aperture strategy takes amplitude targets only.
    off : bool
        Every output off this period (duty 0), with no points: the controller leaves the
        objects alone. Without points and without ``off`` the LM strategy keeps the last
        phases on, every enabled output on.
    """

    mode: Literal["amplitude", "gradient"]
    objects: np.ndarray
    points: np.ndarray
    amplitudes: np.ndarray | None
    gradients: np.ndarray | None
    u: np.ndarray
    strategy: str = "lm"
    off: bool = False

    def __post_init__(self) -> None:
        if self.mode not in ("amplitude", "gradient"):
            raise ConfigError(f"field targets: mode must be amplitude or gradient, got {self.mode!r}")
        if self.strategy not in SHAPING:
            raise ConfigError(f"field targets: strategy must be one of {', '.join(SHAPING)}, got {self.strategy!r}")
        if self.strategy == "subaperture" and self.mode != "amplitude":
            raise ConfigError("field targets: sub-aperture foci take amplitude targets only")
        if self.off and len(self.points):
            raise ConfigError("field targets: every output off, yet points to make")

    @property
    def values(self) -> np.ndarray:
        """The targets of the mode: amplitudes (k,) or gradients (k, 2)."""
        v = self.amplitudes if self.mode == "amplitude" else self.gradients
        return np.zeros((0,) if self.mode == "amplitude" else (0, 2)) if v is None else v

    def per_object(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points (n, 3), amplitudes (n,) and gradients (n, 2) by object, NaN where an object
        has no point or the mode has no such target: the rows of the run log. An object with
        several points (a triangle's second focus) gives its first."""
        points = np.full((n, 3), np.nan)
        amps = np.full(n, np.nan)
        grads = np.full((n, 2), np.nan)
        if len(self.objects):
            obj, first = self.objects, slice(None)
            if len(obj) > 1:
                once = np.unique(obj, return_index=True)[1]
                if len(once) < len(obj):
                    obj, first = obj[once], once
            points[obj] = self.points[first]
            if self.mode == "amplitude":
                amps[obj] = self.values[first]
            else:
                grads[obj] = self.values[first]
        return points, amps, grads


def shape_field(
    points: Any,
    targets: Any,
    criterion: str = "local_max",
    *,
    array: TransducerArray | None = None,
    solver: str = "lm",
    phases0: np.ndarray | None = None,
    options: Mapping[str, float] | None = None,
    model: DirectivityModel = "exact",
    **solver_options: Any,
) -> FieldSolution:
    """Find phases that make the field ``criterion`` asks for at ``points``.

    Parameters
    ----------
    points : array_like (K, 3)
        Control points, m.
    targets : array_like (K, n_targets) or mapping
        Per-point targets in SI units (amplitudes in Pa, gradients of |P|^2 in Pa^2/m).
    criterion : str
        A registered criterion: ``amplitude``, ``local_max`` (default), ``gradient``,
        ``true_max`` or one of your own.
    array : TransducerArray, optional
        Default: the 16 x 16 AcouMan array.
    solver : str
        ``lm`` (default), ``bfgs`` or ``least_squares``.
    phases0 : ndarray (N,), optional
        Warm start, rad.
    options : mapping, optional
        Criterion options (for example ``{"wp": 2.0}``).
    model : {"exact", "table"}
        Directivity model.

    Returns
    -------
    FieldSolution

    Examples
    --------
    >>> sol = shape_field([[0.0, 0.0, 0.075]], [2000.0])
    >>> round(float(sol.amplitudes[0]))
    2000
    """
    array = array or TransducerArray.acouman16()
    problem = FieldProblem(criterion, array, points, targets, options=options, model=model)
    return solve(problem, solver, phases0, **solver_options)


@dataclass
class ShapingResult:
    """One period's field, whichever strategy made it.

    Attributes
    ----------
    strategy : str
        ``lm``, ``subaperture``, ``idle`` (no points: the last phases kept) or ``off`` (every
        output off, as the targets asked).
    phases : (N,) rad
        The phases as found (before rounding).
    phases_deg : (N,) int
        Whole degrees of delay, as sent to the generators.
    duties : (N,) int
        Duty registers to send (180 on, 0 off).
    ok : bool
        Whether the field was made as asked; on a failed solve the last good phases are kept.
    status, message : str
        The solver's outcome, and a one-line note when the period kept its last phases.
    iterations : int
    time_s : float
        Wall time of the shaping, s, quantisation included.
    quantise_s : float
        Of which the rounding to whole degrees, s.
    backend : str
        ``c``, ``numpy``... for LM; ``numpy`` for sub-apertures; ``none`` when idle or failed.
    achieved : (k,) or None
        |P| at the points with the phases and duties, Pa, where the strategy computes it.
    solution : FieldSolution or None
        The LM solution, where there is one.
    """

    strategy: str
    phases: np.ndarray
    phases_deg: np.ndarray
    duties: np.ndarray
    ok: bool
    status: str
    iterations: int
    message: str
    time_s: float
    backend: str = "none"
    achieved: np.ndarray | None = None
    solution: FieldSolution | None = None
    quantise_s: float = 0.0


class FieldShaper:
    """Per-period field shaping for a controller: the targets of every object in one field.

    The ``lm`` strategy makes one warm-started solve of all the targets with every enabled
    transducer on; it keeps the last good phases when a solve fails (bad input,
    non-convergence), and the result says so; a solve that fails before any has succeeded
    switches every output off. A period without points keeps the last phases with every
    enabled output on (phases 0 before the first solve: an unfocused field of at most about
    815 Pa in the object plane of the 16 x 16 array). The ``subaperture`` strategy gives each point its own transducers
    (:func:`subaperture_foci`). Amplitude targets above the cap are clipped to it on every
    path, whatever happens upstream.

    Parameters
    ----------
    array : TransducerArray
    criteria : mapping of mode to criterion name
        Default ``{"amplitude": "local_max", "gradient": "gradient"}``.
    backend : str
        LM backend (``auto`` uses the compiled build when it is current).
    tolerance : float
        LM stopping tolerance.
    max_iterations : int
        LM iteration budget per period.
    accept_residual : float
        A solve that stops short of the tolerance is still used below this residual.
    start : {"blur", "detune"}
        Cold start of the first solve (see :class:`acouman.problems.FieldProblem`).
    keep_last : int
        Periods in a row a failed solve may keep the last good phases on; from the next one
        every output is off until a solve succeeds again.
    """

    def __init__(self, array: TransducerArray, criteria: Mapping[str, str] | None = None,
                 backend: str = "auto", tolerance: float = 1e-4, max_iterations: int = 30,
                 accept_residual: float = 1e-2, start: str = "blur", keep_last: int = 25) -> None:
        from .problems import get_criterion

        self.array = array
        self.criteria = dict(criteria or {"amplitude": "local_max", "gradient": "gradient"})
        for mode, name in self.criteria.items():
            if mode not in MODES:
                raise ConfigError(f"field shaping: unknown mode {mode!r}; use {' or '.join(MODES)}")
            get_criterion(name)
        self.backend = backend
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.accept_residual = accept_residual
        self.start = start
        self.phases = np.zeros(array.n)
        self.has_solution = False
        self.keep_last = int(keep_last)
        self._failed_in_a_row = 0
        self._on = duty_values(array.enabled)
        self._off = np.zeros(array.n, dtype=np.int64)
        #: periods shaped by each backend (``c``, ``c-float``, ``numpy``; ``subaperture``)
        self.backends: dict[str, int] = {}
        #: one line per fallback from the compiled path (also logged as a warning)
        self.notes: list[str] = []
        #: periods shaped end to end by one compiled call (the rest: problem built in numpy)
        self.compiled_calls = 0
        #: the compiled library the periods were shaped with (None when none was loaded)
        self.library: str | None = None
        self._compiled: dict[str, Any] = {}
        self._options: dict[str, np.ndarray] = {}

    def report(self) -> dict[str, Any]:
        """Which backends shaped the periods, and why any fell back, and the compiled library's
        path (its name carries the hash of the sources it was built from): for a run's summary."""
        return {"backends": dict(self.backends), "compiled_calls": self.compiled_calls, "notes": list(self.notes),
                "library": self.library}

    def prepare(self) -> None:
        """Load (and on a machine's first use, build) the compiled shaping of every mode now,
        before the first period, so that no period waits for it."""
        for mode in self.criteria:
            self.compiled(mode)

    def _count(self, backend: str) -> None:
        self.backends[backend] = self.backends.get(backend, 0) + 1

    def compiled(self, mode: str):
        """The compiled criterion of ``mode`` for the end-to-end shaping call, or None when the
        backend is ``numpy``, or the build is missing or stale (a note then says why, once)."""
        if mode in self._compiled:
            return self._compiled[mode]
        cc = None
        if self.backend != "numpy":
            from .codegen import CodegenError, load

            try:
                lib = load(precision="float" if self.backend == "c-float" else "double")
                cc = lib.get(self.criteria[mode])
                if cc._shape is None:
                    raise CodegenError(f"the build of {self.criteria[mode]!r} has no end-to-end shaping call; "
                                       "run `acouman codegen`")
                self.library = str(lib.path)
            except CodegenError as exc:
                if self.backend != "auto":
                    raise
                note = f"field shaping ({mode}) on the numpy path: {exc}"
                self.notes.append(note)
                _log.warning(note)
                cc = None
        self._compiled[mode] = cc
        return cc

    def shape(self, targets: FieldTargets) -> ShapingResult:
        """The field for a controller's targets, by the strategy they ask for; every output
        off when they ask for that (the last phases are kept as the next solve's warm start)."""
        if targets.off:
            return self._result("off", self.phases.copy(), self._off, time.perf_counter(), ok=True, status="off",
                                iterations=0, message="")
        if targets.strategy == "subaperture":
            return self.subaperture(targets.points, targets.values)
        return self.solve(targets.mode, targets.points, targets.values)

    def _result(self, strategy: str, phases: np.ndarray, duties: np.ndarray, t0: float, **kw: Any) -> ShapingResult:
        tq = time.perf_counter()
        deg = quantise_phases(phases)
        t1 = time.perf_counter()
        return ShapingResult(strategy, phases, deg, duties, time_s=t1 - t0, quantise_s=t1 - tq, **kw)

    def solve(self, mode: str, points: np.ndarray, targets: np.ndarray) -> ShapingResult:
        """One warm-started LM solve of every point. With no points the last phases are kept
        (``ok`` True, strategy ``idle``)."""
        t0 = time.perf_counter()
        if mode not in self.criteria:
            raise ConfigError(f"field shaping: no criterion for mode {mode!r}; this shaper has "
                              f"{', '.join(self.criteria)}")
        if len(points) == 0:  # the last phases stay, every enabled output on (phases 0 before any solve)
            return self._result("idle", self.phases.copy(), self._on, t0, ok=True, status="idle", iterations=0, message="")
        self._failed_in_a_row += 1  # until this solve succeeds
        stale = self._failed_in_a_row > self.keep_last
        on = self._on if self.has_solution and not stale else self._off
        if mode == "amplitude":
            targets = np.minimum(targets, AMPLITUDE_CAP)
        cc = self.compiled(mode) if self.has_solution else None  # the cold start is the numpy path's
        if cc is not None:
            done = self._solve_compiled(cc, mode, points, targets, on, stale, t0)
            if done is not None:
                return done
        try:
            problem = FieldProblem(self.criteria[mode], self.array, points, targets, start=self.start)
            sol = solve(problem, "lm", self.phases if self.has_solution else None,
                        tolerance=self.tolerance, max_iterations=self.max_iterations, backend=self.backend)
        except AcoumanError as exc:
            return self._result("lm", self.phases.copy(), on, t0, ok=False, status="failed", iterations=0,
                                message=str(exc) + (f"; {self._failed_in_a_row} failed solves in a row: outputs off"
                                                    if stale else ""))
        ok = bool(np.all(np.isfinite(sol.phases))) and (sol.success or sol.max_residual <= self.accept_residual)
        if ok:
            self.phases = sol.phases.copy()
            self.has_solution = True
            self._failed_in_a_row = 0
            on = self._on
        msg = "" if ok else (f"solve {sol.status}, max residual {sol.max_residual:.2g}: " + (
            f"{self._failed_in_a_row} failed solves in a row, outputs off" if stale else "kept the last phases"))
        self._count(sol.backend)
        return self._result("lm", self.phases.copy(), on, t0, ok=ok,
                            status=sol.status, iterations=sol.iterations, message=msg, backend=sol.backend,
                            achieved=sol.amplitudes if ok else None, solution=sol)

    def _solve_compiled(self, cc, mode: str, points: np.ndarray, targets: np.ndarray, on: np.ndarray,
                        stale: bool, t0: float) -> ShapingResult | None:
        """One period in one compiled call (propagators, LM, achieved field, whole degrees).

        Returns None when the numpy path must take the period: input that
        :class:`~acouman.problems.FieldProblem` refuses (it then raises the one-line reason),
        or a point the compiled reach check finds unreachable or coincident with a transducer.
        """
        pts = np.asarray(points, dtype=float)
        tg = np.asarray(targets, dtype=float)
        crit = cc.n_targets
        if tg.ndim == 1:
            tg = tg[:, None] if crit == 1 else tg[None, :]
        K = pts.shape[0] if pts.ndim == 2 else -1
        if (pts.ndim != 2 or pts.shape[1] != 3 or tg.shape != (K, crit) or not np.isfinite(pts).all()
                or not np.isfinite(tg).all() or not _checked_targets(mode, tg) or _too_close(pts)):
            return None  # FieldProblem gives the reason
        options = self._options.get(mode)
        if options is None:
            from .problems import get_criterion

            options = get_criterion(self.criteria[mode]).option_values({})
            self._options[mode] = options
        out = cc.shape(self.array, pts, tg, options, self.phases, max_iterations=self.max_iterations,
                       tolerance=self.tolerance)
        if out.code in (-3, -5, -6):  # unreachable, coincident, out of range: the numpy path says why
            return None
        status = _LM_STATUS.get(out.code, "failed")
        finite = out.code != -4
        max_r = float(np.abs(out.residual).max()) if finite and out.residual.size else float("nan")
        ok = finite and out.code >= 0 and (out.code == 0 or max_r <= self.accept_residual)
        backend = "c-float" if cc.dtype == np.float32 else "c"
        self._count(backend)
        self.compiled_calls += 1
        if ok:
            self.phases = out.phases.astype(float)
            self.has_solution = True
            self._failed_in_a_row = 0
            on = self._on
            deg = out.degrees.astype(np.int64)
        else:
            deg = quantise_phases(self.phases)
        msg = "" if ok else (f"solve {status}, max residual {max_r:.2g}: " + (
            f"{self._failed_in_a_row} failed solves in a row, outputs off" if stale else "kept the last phases"))
        t1 = time.perf_counter()
        return ShapingResult("lm", self.phases.copy(), deg, on, ok=ok, status=status, iterations=out.iterations,
                             message=msg, time_s=t1 - t0, backend=backend,
                             achieved=out.achieved[:, 0].astype(float) if ok else None, quantise_s=0.0)

    def subaperture(self, points: np.ndarray, amplitudes: np.ndarray) -> ShapingResult:
        """High-pressure points from sub-apertures (:func:`subaperture_foci`); with no points
        every output is off."""
        t0 = time.perf_counter()
        if len(points) == 0:
            return self._result("subaperture", np.zeros(self.array.n), self._off, t0, ok=True, status="idle",
                                iterations=0, message="", backend="numpy", achieved=np.zeros(0))
        ph, on, achieved = subaperture_foci(self.array, points, np.minimum(amplitudes, AMPLITUDE_CAP))
        self._count("subaperture")
        return self._result("subaperture", ph, np.where(on, DUTY_ON, DUTY_OFF).astype(np.int64), t0, ok=True,
                            status="subaperture", iterations=0, message="", backend="numpy", achieved=achieved)


#: Status codes of the compiled calls (acouman.codegen.LM_STATUS, kept here to keep the
#: period free of imports).
_LM_STATUS = {0: "converged", 1: "stationary", 2: "small_step", 3: "max_iterations", -2: "failed",
              -3: "unreachable", -4: "not_finite", -5: "coincident", -6: "out_of_range"}


def _checked_targets(mode: str, targets: np.ndarray) -> bool:
    """Whether the targets pass :class:`~acouman.problems.FieldProblem`'s value checks (the
    reach check is the compiled call's); a handful of values: plain Python is the fastest."""
    if mode == "amplitude":
        return all(0.0 < v <= AMPLITUDE_CAP for v in targets.ravel().tolist())
    if targets.shape[1] != 2:
        return False
    return all(gx * gx + gy * gy <= GRADIENT_CAP * GRADIENT_CAP for gx, gy in targets.tolist())


def _too_close(points: np.ndarray) -> bool:
    """Whether two points are closer than :data:`~acouman.problems.MIN_POINT_SPACING`."""
    p = points.tolist()
    lim = _MIN_SPACING2
    for i in range(1, len(p)):
        xi, yi, zi = p[i]
        for j in range(i):
            xj, yj, zj = p[j]
            if (xi - xj) ** 2 + (yi - yj) ** 2 + (zi - zj) ** 2 < lim:
                return True
    return False


def subaperture_foci(array: TransducerArray, points: np.ndarray, amplitudes: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """High-pressure points of given amplitudes from sub-apertures switched on and off.

    Each enabled transducer is given to the point it reaches most strongly; each point then
    takes its own transducers in order of decreasing |M_i(x_k)|, focused on it (phase
    ``-angle M_i(x_k)``), until their coherent sum reaches its amplitude, and the rest are
    switched off (duty 0). A focus so made is clean: the transducers not needed are silent,
    where weakening a full-aperture focus by detuning or by a least-squares solve spreads
    the surplus as speckle over the plane (3.7-scale side lobes of up to a kilopascal).
    A lone point's amplitude is met from below to within one transducer's contribution
    (about 1 %). The other points' sub-apertures add to or take from it (up to 16 % less for
    two points 12 mm apart; a few percent at 30 mm). Should that push a point above the
    amplitude cap, its weakest transducers are switched off until it is below; a point with
    none of its own left on (one a few mm from another) loses, one at a time, the transducer
    on that adds most to its amplitude.

    Every point at once: one sort of the transducers by strength orders every point's own
    set; above the cap, the field is updated by the share of each transducer switched off,
    and summed again only where a decision is within 1e-9 of a tie, and at the end. The same
    outputs as :func:`_subaperture_foci_reference`, which does it point by point and sums the
    field again after every transducer switched off.

    Parameters
    ----------
    array : TransducerArray
    points : (K, 3) array, m
    amplitudes : (K,) array, Pa (at most the amplitude cap)

    Returns
    -------
    phases : (N,) rad
    on : (N,) bool, the transducers to switch on
    achieved : (K,) |P| at the points with these phases and duties, Pa
    """
    pts, amps = _subaperture_inputs(points, amplitudes)
    m = propagators(array, pts).m  # (K, N), zero for disabled transducers
    a = np.abs(m)
    K, N = a.shape
    owner = np.argmax(a, axis=0)
    strength = a[owner, np.arange(N)]  # |M| of each transducer at its own point; 0 where disabled
    # one stable sort of every transducer by strength: each point's own ones, taken in this
    # order, are in the reference's order (strongest first, ties by index). Row k of ``mine``
    # marks point k's own transducers in it; the running sums along the rows add 0 elsewhere,
    # so at a point's own transducers they are the reference's sums exactly
    order = np.argsort(-strength, kind="stable")
    mine = (owner[order] == np.arange(K)[:, None]) & (strength[order] > 0)
    cum = np.cumsum(np.where(mine, strength[order], 0.0), axis=1)
    # the largest set whose coherent sum stays within the amplitude (searchsorted, side left)
    rows, cols = np.nonzero(mine & (cum < amps[:, None]))
    sel = order[cols]
    phases = np.zeros(array.n)
    on = np.zeros(array.n, dtype=bool)
    on[sel] = True
    phases[sel] = -np.angle(m[rows, sel])
    field = _subaperture_field(m, phases, on)
    achieved = np.abs(field)
    if np.any(achieved > AMPLITUDE_CAP):  # the other sub-apertures' share pushed a point over the cap
        # as the reference, one transducer at a time, but the field is updated by the share of
        # the one switched off rather than summed again; it is summed again wherever a
        # decision (the highest point, above the cap or not) is within 1e-9 of a tie, and at
        # the end, so the decisions and the outputs are the reference's
        share = m * np.exp(1j * phases)  # (K, N): each transducer's share of the field at each point
        weakest = np.argsort(strength, kind="stable")  # weakest first, ties by index (argmin's)
        queue = weakest[on[weakest]]
        queue_owner = owner[queue]
        margin = 1e-9 * AMPLITUDE_CAP
        exact = True
        while True:
            k = int(np.argmax(achieved))
            high = achieved[k]
            if not exact:
                second = np.partition(achieved, K - 2)[K - 2] if K > 1 else -np.inf
                if abs(high - AMPLITUDE_CAP) <= margin or high - second <= margin:
                    field = _subaperture_field(m, phases, on)
                    achieved, exact = np.abs(field), True
                    continue
            if high <= AMPLITUDE_CAP:
                break
            left = queue[(queue_owner == k) & on[queue]]  # k's own transducers still on, weakest first
            if left.size:
                i = int(left[0])
            elif exact:  # none of its own left: the rule weighs the field itself
                i = _subaperture_drop(m, a, owner, phases, on, field, k)
            else:
                field = _subaperture_field(m, phases, on)
                achieved, exact = np.abs(field), True
                continue
            on[i] = False
            field = field - share[:, i]
            achieved, exact = np.abs(field), False
        if not exact:
            achieved = np.abs(_subaperture_field(m, phases, on))
    return np.mod(phases, 2 * np.pi), on, achieved


def _subaperture_foci_reference(array: TransducerArray, points: np.ndarray, amplitudes: np.ndarray
                                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The numpy reference of :func:`subaperture_foci`, point by point: each point's own
    transducers sorted on their own, and the field summed again after each transducer the cap
    switches off. Same parameters and returns; the tests hold the two to the same outputs."""
    pts, amps = _subaperture_inputs(points, amplitudes)
    m = propagators(array, pts).m  # (K, N), zero for disabled transducers
    a = np.abs(m)
    owner = np.argmax(a, axis=0)
    live = a.max(axis=0) > 0
    phases = np.zeros(array.n)
    on = np.zeros(array.n, dtype=bool)
    for k in range(pts.shape[0]):
        mine = np.flatnonzero(live & (owner == k))
        order = mine[np.argsort(-a[k, mine], kind="stable")]
        cum = np.cumsum(a[k, order])
        count = int(np.searchsorted(cum, amps[k], side="left"))
        sel = order[:count]  # the largest set whose coherent sum stays within the amplitude
        on[sel] = True
        phases[sel] = -np.angle(m[k, sel])
    field = _subaperture_field(m, phases, on)
    achieved = np.abs(field)
    while np.any(achieved > AMPLITUDE_CAP):  # the other sub-apertures' share pushed a point over the cap
        k = int(np.argmax(achieved))
        on[_subaperture_drop(m, a, owner, phases, on, field, k)] = False
        field = _subaperture_field(m, phases, on)
        achieved = np.abs(field)
    return np.mod(phases, 2 * np.pi), on, achieved


def _subaperture_inputs(points: np.ndarray, amplitudes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points (K, 3) and amplitudes (K,) of :func:`subaperture_foci`, checked."""
    pts = as_points(points)
    amps = np.asarray(amplitudes, dtype=float).reshape(-1)
    if amps.shape[0] != pts.shape[0]:
        raise InputError(f"{pts.shape[0]} points but {amps.shape[0]} amplitudes")
    if not np.all(np.isfinite(amps)) or np.any(amps <= 0):
        raise InputError("amplitudes must be positive and finite")
    if np.any(amps > AMPLITUDE_CAP):
        raise AmplitudeCapError(f"amplitude {amps.max():g} Pa exceeds the {AMPLITUDE_CAP:g} Pa cap")
    return pts, amps


def _subaperture_field(m: np.ndarray, phases: np.ndarray, on: np.ndarray) -> np.ndarray:
    """The complex pressure (K,) at the points of the transducers ``on`` with ``phases``."""
    return m[:, on] @ np.exp(1j * phases[on]) if on.any() else np.zeros(m.shape[0], dtype=complex)


def _subaperture_drop(m: np.ndarray, a: np.ndarray, owner: np.ndarray, phases: np.ndarray, on: np.ndarray,
                      field: np.ndarray, k: int) -> int:
    """The transducer to switch off for point ``k``, above the cap: its own weakest one on;
    with none of its own left on (a point a few mm from another), the one on that adds most to
    its amplitude, the largest ``Re(c_i conj(P_k))`` of the contributions ``c_i``."""
    mine = np.flatnonzero(on & (owner == k))
    if mine.size:
        return int(mine[np.argmin(a[k, mine])])
    lit = np.flatnonzero(on)
    c = m[k, lit] * np.exp(1j * phases[lit])
    return int(lit[np.argmax((c * np.conj(field[k])).real)])
