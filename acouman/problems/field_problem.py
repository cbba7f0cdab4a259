"""A field-shaping problem instance: criterion, array, points and targets, ready to evaluate."""

from __future__ import annotations

import importlib.util
import math
import sys
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.optimize import brentq

from ..array import AMPLITUDE_CAP, GRADIENT_CAP, TransducerArray
from ..errors import AmplitudeCapError, CriterionDefinitionError, InputError, UnreachableTargetError
from ..field import _FEATURE_ORDER, DirectivityModel, as_points, focus_phases, propagators
from .registry import Criterion, get_criterion

__all__ = ["FieldProblem", "MIN_POINT_SPACING", "load_criteria_file"]

#: Two control points closer than this are refused, m.
MIN_POINT_SPACING = 1.0e-3


def _fmt_point(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:g}" for v in p) + ") m"


class FieldProblem:
    """One instance of a field-shaping problem.

    Parameters
    ----------
    criterion : str or Criterion
        A registered criterion.
    array : TransducerArray
        The transducers.
    points : array_like, shape (K, 3)
        Control points, m.
    targets : array_like, shape (K, n_targets), or mapping of target name to (K,)
        Per-point targets in the criterion's declared order and SI units.
    options : mapping, optional
        Overrides of the criterion's options.
    model : {"exact", "table"}
        Directivity model for the propagators.
    validate : bool
        Check the amplitude cap, the gradient bound, the spacing of the points and whether the
        array can produce the targets at all. Leave on except in tests of the solvers.
    start : {"blur", "detune"}
        Cold start when no warm start is given. ``blur``: superposed foci blurred by a fixed
        pseudo-random pattern down to the targets (a sharp focus in speckle; the best push
        on a 10 mm ball, measured); ``detune``: superposed foci weakened by detuning the
        weakest transducers in cancelling pairs (a sharp focus in a quiet plane; the force on
        a 20 x 25 mm triangle then follows the pseudo-force model, measured). See
        docs/simulation.md.
    backend : {"python", "casadi"}
        How the criterion is evaluated: straight-line Python generated from its SX algorithm
        (default, no per-call conversion cost) or a call of the CasADi function itself.

    Raises
    ------
    InputError, AmplitudeCapError, UnreachableTargetError
        With a one-line message naming the offending point.
    """

    def __init__(
        self,
        criterion: str | Criterion,
        array: TransducerArray,
        points: Any,
        targets: Any,
        options: Mapping[str, float] | None = None,
        model: DirectivityModel = "exact",
        validate: bool = True,
        backend: str = "python",
        start: str = "blur",
    ) -> None:
        t0 = time.perf_counter()
        if start not in ("blur", "detune"):
            raise InputError(f"unknown cold start {start!r}; use 'blur' or 'detune'")
        self.start = start
        self.criterion = get_criterion(criterion)
        self.array = array
        self.points = as_points(points)
        self.targets = self._targets(targets)
        self.options = self.criterion.option_values(dict(options or {}))
        self.model = model
        K, nf = self.n_points, self.criterion.n_features
        order = max(1, max(_FEATURE_ORDER[f] for f in self.criterion.features))
        # once: validation, features, results (P, dP/dx, dP/dy); only the derivatives used
        prop = propagators(array, self.points, order, model, features=(*self.criterion.features, "px", "py"))
        if validate:
            self._validate(prop)
        self.rows = np.stack([prop.feature(f) for f in self.criterion.features], axis=1)  # (K, nf, N)
        #: Propagator rows of P, dP/dx, dP/dy (K, 3, N), to report the achieved field.
        self.field_rows = np.stack([prop.m, prop.dm[:, 0], prop.dm[:, 1]], axis=1)
        self._nr = self.criterion.n_residuals
        self._split = 2 * nf
        if backend == "python":
            self._point = self.criterion.python_point_function()
            self._t_lists = [row.tolist() for row in self.targets]
            self._o_list = self.options.tolist()
            self._k_list = [array.constants.wavenumber]
        elif backend == "casadi":
            self._batch = self.criterion.batch_function(K)
            self._tail = np.concatenate(
                [self.targets.reshape(-1), self.options, [array.constants.wavenumber]]
            )
        else:
            raise InputError(f"unknown evaluation backend {backend!r}; use 'python' or 'casadi'")
        self.backend = backend
        self.n_evaluations = 0
        self._initial: np.ndarray | None = None  # the cold start, computed when first asked for
        #: Time to build the instance (propagators, validation), s.
        self.setup_time_s = time.perf_counter() - t0

    # ---------------------------------------------------------------- set-up
    def _targets(self, targets: Any) -> np.ndarray:
        c = self.criterion
        K = self.points.shape[0]
        if isinstance(targets, Mapping):
            missing = [n for n in c.target_names if n not in targets]
            extra = [n for n in targets if n not in c.target_names]
            if missing or extra:
                raise InputError(
                    f"criterion {c.name!r} takes targets {list(c.target_names)}; "
                    f"missing {missing}, unknown {extra}"
                )
            cols = [np.broadcast_to(np.asarray(targets[n], dtype=float), (K,)) for n in c.target_names]
            arr = np.column_stack(cols) if cols else np.zeros((K, 0))
        else:
            arr = np.asarray(targets, dtype=float)
            if arr.ndim == 1 and c.n_targets == 1 and arr.shape[0] == K:
                arr = arr[:, None]
            elif arr.ndim == 1 and arr.shape[0] == c.n_targets and K == 1:
                arr = arr[None, :]
            if arr.size == 0 and c.n_targets == 0:
                arr = np.zeros((K, 0))
            if arr.shape != (K, c.n_targets):
                raise InputError(
                    f"criterion {c.name!r} needs {c.n_targets} target(s) per point "
                    f"({', '.join(c.target_names) or 'none'}) for {K} point(s); got shape {arr.shape}"
                )
        if not np.all(np.isfinite(arr)):
            raise InputError("a target value is NaN or infinite")
        return np.array(arr, dtype=float)

    def _validate(self, prop) -> None:
        c, pts, K = self.criterion, self.points, self.points.shape[0]
        for i in range(K):
            for j in range(i):
                if np.linalg.norm(pts[i] - pts[j]) < MIN_POINT_SPACING:
                    raise InputError(
                        f"points {j} and {i} are {1e3 * np.linalg.norm(pts[i] - pts[j]):.3g} mm apart; "
                        f"control points must be at least {1e3 * MIN_POINT_SPACING:g} mm apart"
                    )
        reach_amp = np.abs(prop.m).sum(axis=1)  # the best any phases can do: one focus
        reach_grad = 2.0 * reach_amp * np.abs(prop.dm[:, :2]).sum(axis=2).max(axis=1)
        kinds = [t.kind for t in c.targets]
        for i in range(K):
            where = _fmt_point(pts[i])
            if reach_amp[i] <= 0.0:
                raise UnreachableTargetError(
                    f"point {i} at {where} is behind or level with every enabled transducer"
                )
            for j, kind in enumerate(kinds):
                v = self.targets[i, j]
                if kind == "amplitude":
                    if v <= 0.0:
                        raise InputError(f"point {i}: amplitude must be positive, got {v:g} Pa")
                    if v > AMPLITUDE_CAP:
                        raise AmplitudeCapError(
                            f"point {i}: amplitude {v:g} Pa exceeds the {AMPLITUDE_CAP:g} Pa cap "
                            "(above it the water surface forms bubbles)"
                        )
                    if v > reach_amp[i]:
                        raise UnreachableTargetError(
                            f"point {i} at {where}: at most {reach_amp[i]:.4g} Pa is reachable there, "
                            f"{v:g} Pa requested (coordinates are in metres)"
                        )
            if "gradient_x" in kinds:
                gx = self.targets[i, kinds.index("gradient_x")]
                gy = self.targets[i, kinds.index("gradient_y")]
                g = math.hypot(gx, gy)
                if g > GRADIENT_CAP:
                    raise AmplitudeCapError(
                        f"point {i}: required gradient {g:.4g} Pa^2/m exceeds the bound "
                        f"{GRADIENT_CAP:.3g} Pa^2/m (thesis 3.19)"
                    )
                if g > reach_grad[i]:
                    raise UnreachableTargetError(
                        f"point {i} at {where}: at most {reach_grad[i]:.4g} Pa^2/m is reachable there, "
                        f"{g:.4g} Pa^2/m requested (coordinates are in metres)"
                    )

    # ------------------------------------------------------------- properties
    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_phases(self) -> int:
        return self.array.n

    @property
    def n_residuals(self) -> int:
        """Total residuals, point-major."""
        return self.n_points * self._nr

    def target_dict(self) -> dict[str, np.ndarray]:
        """Targets by name, each (K,)."""
        return {n: self.targets[:, i].copy() for i, n in enumerate(self.criterion.target_names)}

    def initial_phases(self) -> np.ndarray:
        """The cold start, computed once per instance (see :meth:`_cold_start`)."""
        if self._initial is None:
            self._initial = self._cold_start()
        return self._initial.copy()

    def _cold_start(self) -> np.ndarray:
        """The cold start of :attr:`start` (``blur``, default, or ``detune``)."""
        return self._cold_start_detune() if self.start == "detune" else self._cold_start_blur()

    def _cold_start_blur(self) -> np.ndarray:
        """A cold start: superposed foci on the control points.

        For a criterion with a gradient target the focus of each point is moved 2 mm along
        the required gradient, towards the high-pressure side. Foci much stronger than the
        required amplitudes are blurred by a fixed pseudo-random phase pattern (deterministic).
        """
        pts = self.points.copy()
        kinds = [t.kind for t in self.criterion.targets]
        if "gradient_x" in kinds:
            g = self.targets[:, [kinds.index("gradient_x"), kinds.index("gradient_y")]]
            norm = np.linalg.norm(g, axis=1, keepdims=True)
            direction = np.where(norm > 0, g / np.where(norm > 0, norm, 1.0), 0.0)
            pts[:, :2] += 2.0e-3 * direction
            phi = focus_phases(self.array, pts)
        else:
            phi = focus_phases(self.array, pts, rows=self.rows[:, self.criterion.features.index("p")])
        if "amplitude" in kinds:
            # A focus far stronger than asked for is a maximum of |P|^2, where the amplitude
            # residual has zero gradient: blur it with a fixed pseudo-random phase pattern
            # whose mean attenuation sin(a pi)/(a pi) brings it down to the target.
            A = self.targets[:, kinds.index("amplitude")]
            got = np.abs(self.rows[:, self.criterion.features.index("p")] @ np.exp(1j * phi))
            ratio = float(np.median(A / np.maximum(got, 1e-300)))
            if ratio < 0.8:
                ratio = max(ratio, 0.05)
                alpha = brentq(lambda a: np.sinc(a) - ratio, 1e-9, 1.0)
                xi = np.random.default_rng(20200601).uniform(-1.0, 1.0, self.n_phases)
                phi = phi + alpha * np.pi * xi
        return phi

    def _cold_start_detune(self) -> np.ndarray:
        """A cold start: superposed foci on the control points, weakened to the targets.

        For a criterion with a gradient target the focus of each point is moved 2 mm along
        the required gradient, towards the high-pressure side. A focus much stronger than
        the required amplitude is weakened by detuning the transducers that contribute least,
        in pairs by +pi/2 and -pi/2 (so that each pair nearly cancels at the focus), as many
        as bring the median ratio of amplitude to target to one. The focus stays sharp and
        the rest of the plane quiet; blurring all phases instead scatters speckle of up to
        1.5 kPa over the plane, and moving the focus out of the plane widens it past a ball's
        footprint (both measured in docs/simulation.md). Deterministic.
        """
        pts = self.points.copy()
        kinds = [t.kind for t in self.criterion.targets]
        want = None
        if "amplitude" in kinds:
            want = self.targets[:, kinds.index("amplitude")]
        if "gradient_x" in kinds:
            g = self.targets[:, [kinds.index("gradient_x"), kinds.index("gradient_y")]]
            norm = np.linalg.norm(g, axis=1, keepdims=True)
            direction = np.where(norm > 0, g / np.where(norm > 0, norm, 1.0), 0.0)
            pts[:, :2] += 2.0e-3 * direction
            if want is None:  # |grad |P|^2| ~ k |P|^2 near a focus
                want = np.clip(np.sqrt(norm[:, 0] / self.array.constants.wavenumber), 300.0, 2000.0)
        if "gradient_x" in kinds:
            phi = focus_phases(self.array, pts)
        else:
            phi = focus_phases(self.array, pts, rows=self.rows[:, self.criterion.features.index("p")])
        if want is None:
            return phi
        m = self.rows[:, self.criterion.features.index("p")]
        order = np.argsort(np.abs(m).sum(axis=0), kind="stable")
        order = order[np.abs(m).sum(axis=0)[order] > 0]  # disabled transducers do not count

        def detuned(count: int) -> np.ndarray:
            ph = phi.copy()
            sel = order[:count]
            ph[sel[0::2]] += np.pi / 2
            ph[sel[1::2]] -= np.pi / 2
            return ph

        def ratio(count: int) -> float:
            return float(np.median(np.abs(m @ np.exp(1j * detuned(count))) / want))

        if ratio(0) <= 1.0:
            return phi
        lo, hi = 0, order.size
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if ratio(mid) > 1.0:
                lo = mid
            else:
                hi = mid
        return detuned(hi)

    def packed(self, dtype: np.dtype | type = np.float64):
        """Contiguous real arrays for compiled code: rows re, rows im (K, nf, N), targets, options."""
        key = np.dtype(dtype).str
        cache = self.__dict__.setdefault("_packed", {})
        if key not in cache:
            cache[key] = (
                np.ascontiguousarray(self.rows.real, dtype=dtype),
                np.ascontiguousarray(self.rows.imag, dtype=dtype),
                np.ascontiguousarray(self.targets if self.targets.size else np.zeros(1), dtype=dtype),
                np.ascontiguousarray(self.options if self.options.size else np.zeros(1), dtype=dtype),
            )
        return cache[key]

    # ------------------------------------------------------------- evaluation
    def features(self, phases: np.ndarray) -> np.ndarray:
        """Complex features at every point, (K, nf)."""
        return self.rows @ np.exp(1j * np.asarray(phases, dtype=float))

    def _call(self, F: np.ndarray) -> np.ndarray:
        """Residuals (K*nr) then per-point feature Jacobians (K x 2nf x nr), one flat array."""
        self.n_evaluations += 1
        z = np.concatenate([F.real, F.imag], axis=1)  # per point: re..., im...
        if self.backend == "casadi":
            return np.asarray(self._batch(np.concatenate([z.reshape(-1), self._tail]))).reshape(-1)
        rs: list[float] = []
        js: list[float] = []
        point, o, k = self._point, self._o_list, self._k_list
        for zi, ti in zip(z.tolist(), self._t_lists):
            try:
                r, j = point(zi, ti, o, k)
            except (ValueError, ZeroDivisionError, OverflowError):  # a domain error: NaN, as CasADi and C give
                r, j = [math.nan] * self._nr, [math.nan] * (self._nr * self._split)
            rs += r
            js += j
        return np.array(rs + js)

    def residual(self, phases: np.ndarray) -> np.ndarray:
        """The residual vector, (K * nr,), point-major."""
        out = self._call(self.features(phases))
        return out[: self.n_residuals]

    def residual_and_jacobian(self, phases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (K*nr,) and their Jacobian with respect to the phases (K*nr, N).

        ``J = dr/dF_re * (-Im W) + dr/dF_im * Re W`` with ``W = rows * exp(j phi)``:
        the derivative of ``F = sum_i rows_i exp(j phi_i)`` is ``j W``.
        """
        u = np.exp(1j * np.asarray(phases, dtype=float))
        W = self.rows * u  # (K, nf, N)
        out = self._call(W.sum(axis=2))
        K, nr, nf2 = self.n_points, self._nr, self._split
        r = out[: K * nr]
        jf = out[K * nr :].reshape(K, nf2, nr).transpose(0, 2, 1)  # (K, nr, 2nf)
        dF = np.concatenate([-W.imag, W.real], axis=1)  # (K, 2nf, N)
        J = np.matmul(jf, dF).reshape(K * nr, self.n_phases)
        return r, J

    def cost(self, phases: np.ndarray) -> float:
        """0.5 * ||r||^2."""
        r = self.residual(phases)
        return 0.5 * float(r @ r)


def load_criteria_file(path: str | Path) -> list[str]:
    """Import a Python file that declares criteria; return the names it registered.

    Raises
    ------
    CriterionDefinitionError
        If the file does not exist, fails to import, or registers nothing.
    """
    from .registry import criteria

    p = Path(path)
    if not p.is_file():
        raise CriterionDefinitionError(f"criteria file {str(p)!r} does not exist")
    before = set(criteria())
    name = f"acouman_user_criteria_{abs(hash(str(p.resolve())))}"
    spec = importlib.util.spec_from_file_location(name, p)
    if spec is None or spec.loader is None:
        raise CriterionDefinitionError(f"cannot import {str(p)!r} as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except CriterionDefinitionError:
        raise
    except Exception as exc:
        raise CriterionDefinitionError(f"importing {str(p)!r} failed: {type(exc).__name__}: {exc}") from exc
    added = sorted(set(criteria()) - before)
    if not added:
        raise CriterionDefinitionError(f"{str(p)!r} registered no new criterion")
    return added
