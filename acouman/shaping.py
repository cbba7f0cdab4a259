"""One call from targets to phases: build the problem, solve it, return the result."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .array import AMPLITUDE_CAP, TransducerArray
from .errors import AmplitudeCapError, InputError
from .field import DirectivityModel, as_points, propagators
from .problems import FieldProblem
from .solvers import FieldSolution, solve

__all__ = ["shape_field", "FieldShaper", "subaperture_foci"]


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


class FieldShaper:
    """Per-period field shaping for a controller: one warm-started solve of all objects' targets.

    Keeps the last good phases: a solve that fails (bad input, non-convergence) leaves them in
    place for the period, and the outcome says so.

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
    start : {"blur", "detune"}
        Cold start of the first solve (see :class:`acouman.problems.FieldProblem`).
    """

    def __init__(self, array: TransducerArray, criteria: Mapping[str, str] | None = None,
                 backend: str = "auto", tolerance: float = 1e-4, max_iterations: int = 30,
                 accept_residual: float = 1e-2, start: str = "blur") -> None:
        from .problems import get_criterion

        self.array = array
        self.criteria = dict(criteria or {"amplitude": "local_max", "gradient": "gradient"})
        for name in self.criteria.values():
            get_criterion(name)
        self.backend = backend
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.accept_residual = accept_residual
        self.start = start
        self.phases = np.zeros(array.n)
        self.has_solution = False

    def solve(self, mode: str, points: np.ndarray, targets: np.ndarray) -> dict[str, Any]:
        """Solve for this period; returns ``phases`` (rad) and ``ok``, ``status``, ``iterations``,
        ``backend``, ``message``. With no points the last phases are kept (``ok`` True)."""
        from .errors import AcoumanError

        if len(points) == 0:
            return {"phases": self.phases.copy(), "ok": True, "status": "idle", "iterations": 0,
                    "backend": "none", "message": "", "solution": None}
        try:
            problem = FieldProblem(self.criteria[mode], self.array, points, targets, start=self.start)
            sol = solve(problem, "lm", self.phases if self.has_solution else None,
                        tolerance=self.tolerance, max_iterations=self.max_iterations, backend=self.backend)
        except AcoumanError as exc:
            return {"phases": self.phases.copy(), "ok": False, "status": "failed", "iterations": 0,
                    "backend": "none", "message": str(exc), "solution": None}
        ok = bool(np.all(np.isfinite(sol.phases))) and (sol.success or sol.max_residual <= self.accept_residual)
        if ok:
            self.phases = sol.phases.copy()
            self.has_solution = True
        msg = "" if ok else f"solve {sol.status}, max residual {sol.max_residual:.2g}: kept the last phases"
        return {"phases": self.phases.copy(), "ok": ok, "status": sol.status, "iterations": sol.iterations,
                "backend": sol.backend, "message": msg, "solution": sol}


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
    amplitude cap, its weakest transducers are switched off until it is below.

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
    pts = as_points(points)
    amps = np.asarray(amplitudes, dtype=float).reshape(-1)
    if amps.shape[0] != pts.shape[0]:
        raise InputError(f"{pts.shape[0]} points but {amps.shape[0]} amplitudes")
    if not np.all(np.isfinite(amps)) or np.any(amps <= 0):
        raise InputError("amplitudes must be positive and finite")
    if np.any(amps > AMPLITUDE_CAP):
        raise AmplitudeCapError(f"amplitude {amps.max():g} Pa exceeds the {AMPLITUDE_CAP:g} Pa cap")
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
    def field() -> np.ndarray:
        return np.abs(m[:, on] @ np.exp(1j * phases[on])) if on.any() else np.zeros(pts.shape[0])

    achieved = field()
    while np.any(achieved > AMPLITUDE_CAP):  # the other sub-apertures' share pushed a point over the cap
        k = int(np.argmax(achieved))
        mine = np.flatnonzero(on & (owner == k))
        on[mine[np.argmin(a[k, mine])]] = False  # drop its weakest transducer
        achieved = field()
    return np.mod(phases, 2 * np.pi), on, achieved
