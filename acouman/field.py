"""The piston model of the acoustic field (thesis 3.1-3.5 and appendix B).

Convention: the pressure at a point is ``P = sum_i M_i exp(j phi_i)`` with the propagator
``M_i = P0 * D(sin theta_i) * exp(j k d_i) / d_i`` (3.2-3.3), ``D`` the piston directivity
``2 J1(k a sin theta) / (k a sin theta)`` (3.4). Points are rows of an ``(K, 3)`` array in
metres; phases are ``(N,)`` in radians.

Derivatives are taken with respect to the point's coordinates. The directivity is written as
a function of ``sigma = sin^2 theta``, which keeps every derivative finite on the axis.
A baffled piston radiates into its front half-space only: a point behind a transducer's face
gets no contribution from it, and disabled transducers contribute nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Literal, Sequence

import numpy as np
from scipy import special

from .array import TransducerArray
from .errors import InputError

__all__ = [
    "FEATURES",
    "DirectivityModel",
    "directivity",
    "DirectivityTable",
    "Propagators",
    "propagators",
    "feature_rows",
    "FieldValues",
    "field_values",
    "pressure",
    "focus_phases",
    "abs2_appendix_b",
    "grad_phase_abs2_appendix_b",
    "dabs2_appendix_b",
    "grad_phase_dabs2_appendix_b",
    "as_points",
    "local_maximum",
]

DirectivityModel = Literal["exact", "table"]

#: Field features a criterion may ask for: the pressure and its spatial derivatives.
FEATURES: tuple[str, ...] = ("p", "px", "py", "pz", "pxx", "pyy", "pzz", "pxy", "pxz", "pyz")
_SECOND_PAIRS: tuple[tuple[int, int], ...] = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
_FEATURE_ORDER = {name: (0 if i == 0 else 1 if i < 4 else 2) for i, name in enumerate(FEATURES)}

# Below this value of s = k a sin(theta) the Bessel ratios use their Taylor series; above it
# J2 and J3 come from J0 and J1 by the recurrence J_{n+1} = (2n/s) J_n - J_{n-1} (scipy's
# general-order jv costs ten times more), whose cancellation error at s = 0.05 is about 1e-12.
_SMALL_S = 0.05


def as_points(points: Iterable[Sequence[float]] | np.ndarray) -> np.ndarray:
    """Points as a finite float array of shape (K, 3)."""
    pts = np.array(points, dtype=float)
    if pts.ndim == 1 and pts.shape[0] == 3:
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points must have shape (K, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("a point coordinate is NaN or infinite")
    return pts


def _bessel_ratios(s: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """J1(s)/s, J2(s)/s^2, J3(s)/s^3, each finite at s = 0 (unused orders are zeros)."""
    s = np.asarray(s, dtype=float)
    small = s < _SMALL_S
    ss = np.where(small, 1.0, s)
    s2 = s * s
    j1 = special.j1(ss)
    r1 = np.where(small, 0.5 - s2 / 16.0 + s2 * s2 / 384.0 - s2**3 / 18432.0, j1 / ss)
    if order < 1:
        return r1, np.zeros_like(s), np.zeros_like(s)
    j2 = 2.0 * j1 / ss - special.j0(ss)
    r2 = np.where(small, 1.0 / 8.0 - s2 / 96.0 + s2 * s2 / 3072.0 - s2**3 / 184320.0, j2 / ss**2)
    if order < 2:
        return r1, r2, np.zeros_like(s)
    # J3 loses more to cancellation: its series holds up to s = 0.5 (error below 1e-16 there)
    small3 = s < 0.5
    s3 = np.where(small3, 1.0, s)
    j3 = 4.0 * (2.0 * special.j1(s3) / s3 - special.j0(s3)) / s3 - special.j1(s3)
    series3 = 1.0 / 48.0 - s2 / 768.0 + s2**2 / 30720.0 - s2**3 / 2211840.0 + s2**4 / 247726080.0 \
        - s2**5 / 39636172800.0
    r3 = np.where(small3, series3, j3 / s3**3)
    return r1, r2, r3


def directivity(
    sin_theta: np.ndarray, ka: float, order: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact piston directivity and its derivatives with respect to sigma = sin^2 theta.

    Parameters
    ----------
    sin_theta : ndarray
        Sine of the angle between the transducer axis and the direction to the point.
    ka : float
        Wavenumber times piston radius.
    order : int
        Highest derivative needed (0, 1 or 2); higher ones are returned as zeros.

    Returns
    -------
    D, dD/dsigma, d2D/dsigma2 : ndarray
        ``D = 2 J1(s)/s`` with ``s = ka sin theta``; ``dD/dsigma = -(ka)^2 J2(s)/s^2``;
        ``d2D/dsigma2 = (ka)^4 J3(s) / (2 s^3)``.
    """
    s = ka * np.asarray(sin_theta, dtype=float)
    r1, r2, r3 = _bessel_ratios(s, order)
    return 2.0 * r1, -(ka**2) * r2, 0.5 * ka**4 * r3


class DirectivityTable:
    """The thesis's interpolated directivity: exact values tabulated in sin(theta), linear in between.

    The derivatives are tabulated and interpolated the same way (the derivative of a
    piecewise-linear function would be a staircase).

    Parameters
    ----------
    ka : float
        Wavenumber times piston radius.
    size : int
        Number of samples on 0 <= sin(theta) <= 1. Default 32.
    """

    def __init__(self, ka: float, size: int = 32) -> None:
        if size < 2:
            raise InputError("a directivity table needs at least 2 samples")
        self.ka = float(ka)
        self.size = int(size)
        self.grid = np.linspace(0.0, 1.0, self.size)
        self.values = directivity(self.grid, self.ka, order=2)

    def __call__(self, sin_theta: np.ndarray, order: int = 0):
        x = np.clip(np.asarray(sin_theta, dtype=float), 0.0, 1.0)
        out = [np.interp(x, self.grid, v) for v in self.values[: order + 1]]
        while len(out) < 3:
            out.append(np.zeros_like(x))
        return tuple(out)


_TABLES: dict[tuple[float, int], DirectivityTable] = {}


def _table(ka: float, size: int) -> DirectivityTable:
    key = (round(ka, 12), size)
    if key not in _TABLES:
        _TABLES[key] = DirectivityTable(ka, size)
    return _TABLES[key]


@dataclass(frozen=True)
class Propagators:
    """Propagators of every transducer to every point, and their spatial derivatives.

    Attributes
    ----------
    m : ndarray, complex, shape (K, N)
        ``M_i(x_k)`` (3.3).
    dm : ndarray, complex, shape (K, 3, N) or None
        ``dM/dx, dM/dy, dM/dz`` (B.10-B.12).
    d2m : ndarray, complex, shape (K, 6, N) or None
        Second derivatives in the order xx, yy, zz, xy, xz, yz.
    """

    m: np.ndarray
    dm: np.ndarray | None = None
    d2m: np.ndarray | None = None
    computed: frozenset[str] | None = None  # None: every feature of the order

    def feature(self, name: str) -> np.ndarray:
        """Rows for one feature name of :data:`FEATURES`, shape (K, N)."""
        if name not in FEATURES:
            raise InputError(f"unknown field feature {name!r}; known: {list(FEATURES)}")
        if self.computed is not None and name not in self.computed and _FEATURE_ORDER[name] <= (
                2 if self.d2m is not None else 1 if self.dm is not None else 0):
            raise InputError(f"feature {name!r} was not computed (propagators(..., features=...))")
        i = FEATURES.index(name)
        if i == 0:
            return self.m
        if i < 4:
            if self.dm is None:
                raise InputError(f"feature {name!r} needs first derivatives (order >= 1)")
            return self.dm[:, i - 1]
        if self.d2m is None:
            raise InputError(f"feature {name!r} needs second derivatives (order 2)")
        return self.d2m[:, i - 4]


def propagators(
    array: TransducerArray,
    points: np.ndarray,
    order: int = 0,
    model: DirectivityModel = "exact",
    table_size: int = 32,
    phase_precision: str = "double",
    features: Sequence[str] | None = None,
) -> Propagators:
    """Propagators ``M_i(x_k)`` and, up to ``order``, their spatial derivatives.

    Parameters
    ----------
    array : TransducerArray
        Transducer geometry and constants.
    points : array_like, shape (K, 3)
        Field points, m.
    order : int
        0 for the pressure only, 1 adds the gradient, 2 adds the Hessian.
    model : {"exact", "table"}
        Directivity from Bessel functions, or from the interpolated table of the thesis.
    table_size : int
        Samples of the table when ``model="table"``.
    phase_precision : {"double", "single"}
        ``single`` reduces ``k d`` to [-pi, pi] in double precision and takes its cosine and
        sine in single precision (vectorised, about 15 times faster here): a relative error
        of about 2e-7 in the propagators. For simulation, where that is far below the
        physics' own uncertainty; field shaping uses ``double``.
    features : sequence of str, optional
        Only these derivatives (names of :data:`FEATURES`) are needed: the others of the
        requested order are not computed and :meth:`Propagators.feature` refuses them.

    Returns
    -------
    Propagators
    """
    if order not in (0, 1, 2):
        raise InputError(f"derivative order must be 0, 1 or 2, got {order}")
    pts = as_points(points)
    const = array.constants
    k = const.wavenumber
    ka = k * const.radius
    # per-component (K, N) arrays: no (K, N, 3) temporaries on the hot path
    r = [pts[:, i, None] - array.positions[None, :, i] for i in range(3)]
    nrm = [array.normals[None, :, i] for i in range(3)]
    d2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    if np.any(d2 < (1e-6) ** 2):
        raise InputError("a field point coincides with a transducer")
    d = np.sqrt(d2)
    c = r[0] * nrm[0] + r[1] * nrm[1] + r[2] * nrm[2]
    cos2 = np.minimum(c * c / d2, 1.0)
    sin_t = np.sqrt(1.0 - cos2)
    if model == "exact":
        D, Ds, Dss = directivity(sin_t, ka, order)
    elif model == "table":
        D, Ds, Dss = _table(ka, table_size)(sin_t, order)
    else:
        raise InputError(f"unknown directivity model {model!r}; use 'exact' or 'table'")
    live = (c > 0.0) & array.enabled[None, :]
    inv_d = np.where(live, 1.0 / d, 0.0)
    kd = k * d
    if phase_precision == "single":
        red = (kd - (2 * np.pi) * np.rint(kd * (0.5 / np.pi))).astype(np.float32)
        g = (np.cos(red) + 1j * np.sin(red)) * inv_d
    elif phase_precision == "double":
        g = (np.cos(kd) + 1j * np.sin(kd)) * inv_d  # exp(j k d) / d, zero where not live
    else:
        raise InputError(f"phase_precision must be 'double' or 'single', got {phase_precision!r}")
    P0 = const.P0
    pg = P0 * g
    m = pg * D
    if order == 0:
        return Propagators(m)

    # dM/da = P0 g [Ds dsigma/da + D (j k - 1/d) r_a / d]
    want = set(FEATURES) if features is None else {"p", *features}
    unknown = want - set(FEATURES)
    if unknown:
        raise InputError(f"unknown field features {sorted(unknown)}; known: {list(FEATURES)}")
    first = [i for i in range(3) if FEATURES[1 + i] in want]
    pairs = [j for j in range(6) if FEATURES[4 + j] in want] if order == 2 else []
    w = 2.0 * c / d2
    grad_sigma = [w * (c * r[i] / d2 - nrm[i]) for i in range(3)]
    rhat = [r[i] * inv_d for i in range(3)]
    dm = np.full((pts.shape[0], 3, array.n), np.nan, dtype=complex)
    for i in first:
        re = Ds * grad_sigma[i] - D * inv_d * rhat[i]
        im = k * D * rhat[i]
        dm[:, i] = pg * (re + 1j * im)
    computed = frozenset(["p"] + [FEATURES[1 + i] for i in first] + [FEATURES[4 + j] for j in pairs])
    if order == 1:
        return Propagators(m, dm, computed=computed)

    g1 = g * (1j * k - inv_d)  # dg/dd
    g2 = g * ((1j * k - inv_d) ** 2 + inv_d**2)  # d2g/dd2
    grad_g = [g1 * rhat[i] for i in range(3)]
    d4 = d2 * d2
    d6 = d4 * d2
    d2m = np.full((pts.shape[0], 6, array.n), np.nan, dtype=complex)
    for idx in pairs:
        a, b = _SECOND_PAIRS[idx]
        delta = 1.0 if a == b else 0.0
        ra, rb = r[a], r[b]
        na, nb = nrm[a], nrm[b]
        h_sigma = (
            -2.0 * na * nb / d2
            + 4.0 * c * (na * rb + ra * nb) / d4
            + 2.0 * c * c * delta / d4
            - 8.0 * c * c * ra * rb / d6
        )
        h_g = g2 * ra * rb / d2 + g1 * (delta - ra * rb / d2) * inv_d
        gs_a, gs_b = grad_sigma[a], grad_sigma[b]
        gg_a, gg_b = grad_g[a], grad_g[b]
        d2m[:, idx] = P0 * (
            Dss * g * gs_a * gs_b + Ds * g * h_sigma + Ds * (gs_a * gg_b + gg_a * gs_b) + D * h_g
        )
    return Propagators(m, dm, d2m, computed=computed)


def feature_rows(
    array: TransducerArray,
    points: np.ndarray,
    features: Sequence[str],
    model: DirectivityModel = "exact",
    table_size: int = 32,
) -> np.ndarray:
    """Propagator rows for the named features, shape (K, len(features), N), complex.

    The field feature ``f`` at point ``k`` for phases ``phi`` is ``rows[k, f] @ exp(j phi)``.
    """
    unknown = [f for f in features if f not in _FEATURE_ORDER]
    if unknown:
        raise InputError(f"unknown field features {unknown}; known: {list(FEATURES)}")
    order = max(_FEATURE_ORDER[f] for f in features)
    prop = propagators(array, points, order, model, table_size, features=features)
    return np.stack([prop.feature(f) for f in features], axis=1)


def _phases(array: TransducerArray, phases: np.ndarray) -> np.ndarray:
    phi = np.asarray(phases, dtype=float).reshape(-1)
    if phi.shape[0] != array.n:
        raise InputError(f"expected {array.n} phases, got {phi.shape[0]}")
    if not np.all(np.isfinite(phi)):
        raise InputError("a phase is NaN or infinite")
    return phi


@dataclass(frozen=True)
class FieldValues:
    """The field at a set of points for given phases.

    Attributes
    ----------
    p : ndarray, complex, (K,)
        Pressure phasor, Pa.
    dp : ndarray, complex, (K, 3) or None
        Spatial gradient of the phasor, Pa/m.
    d2p : ndarray, complex, (K, 3, 3) or None
        Spatial Hessian of the phasor, Pa/m^2.
    """

    p: np.ndarray
    dp: np.ndarray | None = None
    d2p: np.ndarray | None = None

    @property
    def amplitude(self) -> np.ndarray:
        """|P|, Pa."""
        return np.abs(self.p)

    @property
    def abs2(self) -> np.ndarray:
        """|P|^2, Pa^2."""
        return self.p.real**2 + self.p.imag**2

    @property
    def grad_abs2(self) -> np.ndarray:
        """Spatial gradient of |P|^2, (K, 3), Pa^2/m: 2 Re(conj(P) dP) (B.9)."""
        if self.dp is None:
            raise InputError("the gradient needs field values of order >= 1")
        return 2.0 * np.real(np.conj(self.p)[:, None] * self.dp)

    @property
    def hess_abs2(self) -> np.ndarray:
        """Spatial Hessian of |P|^2, (K, 3, 3), Pa^2/m^2."""
        if self.d2p is None:
            raise InputError("the Hessian needs field values of order 2")
        a = np.conj(self.dp)[:, :, None] * self.dp[:, None, :]
        b = np.conj(self.p)[:, None, None] * self.d2p
        return 2.0 * np.real(a + b)


def field_values(
    array: TransducerArray,
    points: np.ndarray,
    phases: np.ndarray,
    order: int = 1,
    model: DirectivityModel = "exact",
) -> FieldValues:
    """The pressure (and its derivatives up to ``order``) at ``points`` for ``phases``."""
    phi = _phases(array, phases)
    u = np.exp(1j * phi)
    prop = propagators(array, points, order, model)
    p = prop.m @ u
    dp = None if prop.dm is None else prop.dm @ u
    d2p = None
    if prop.d2m is not None:
        flat = prop.d2m @ u
        d2p = np.empty((flat.shape[0], 3, 3), dtype=complex)
        for idx, (a, b) in enumerate(_SECOND_PAIRS):
            d2p[:, a, b] = flat[:, idx]
            d2p[:, b, a] = flat[:, idx]
    return FieldValues(p, dp, d2p)


def pressure(array: TransducerArray, points: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """Complex pressure at ``points`` (K, 3) for ``phases`` (N,), Pa."""
    return field_values(array, points, phases, order=0).p


def focus_phases(
    array: TransducerArray,
    points: np.ndarray,
    weights: np.ndarray | None = None,
    rows: np.ndarray | None = None,
) -> np.ndarray:
    """Phases that superpose one focus per point: ``phi = -angle(sum_k w_k M(x_k) / sum_i |M_i(x_k)|)``.

    For a single point this is the exact maximiser of |P| there, reaching ``sum_i |M_i|``.
    ``rows`` may pass the propagators ``M`` (K, N) when they are already computed.
    """
    m = propagators(array, points, 0).m if rows is None else np.asarray(rows)
    w = np.ones(m.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    z = (w[:, None] * np.conj(m) / np.maximum(np.abs(m).sum(1, keepdims=True), 1e-300)).sum(0)
    return np.angle(z)


# ---------------------------------------------------------------------------------------------
# Appendix B: real-arithmetic formulas for |P|^2, d|P|^2/dx and their phase gradients.
# ``m`` and ``mx`` are one point's propagator vectors (N,), complex; the formulas use
# p = [Re m, Im m] (N, 2) and S = [[0, -1], [1, 0]].
_S = np.array([[0.0, -1.0], [1.0, 0.0]])


def _p(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m)
    return np.stack([m.real, m.imag], axis=-1)


def abs2_appendix_b(m: np.ndarray, phases: np.ndarray) -> float:
    """|P|^2 by (B.5): c'pp'c + s'pp's + c'p[0 -2; 2 0]p's."""
    p = _p(m)
    c, s = np.cos(phases), np.sin(phases)
    a, b = p.T @ c, p.T @ s
    return float(a @ a + b @ b + a @ (2.0 * _S) @ b)


def grad_phase_abs2_appendix_b(m: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """Gradient of |P|^2 with respect to the phases by (B.7)."""
    p = _p(m)
    c, s = np.cos(phases), np.sin(phases)
    pS = p @ _S
    a, b = p.T @ c, p.T @ s
    # (B.7) as printed has +diag(c) p S in the first term; differentiating (B.5) gives the
    # minus sign used here (checked against the complex derivative in the test suite).
    return 2.0 * ((-c[:, None] * pS - s[:, None] * p) @ a) + 2.0 * (
        (c[:, None] * p - s[:, None] * pS) @ b
    )


def dabs2_appendix_b(m: np.ndarray, mx: np.ndarray, phases: np.ndarray) -> float:
    """Spatial derivative of |P|^2 along the direction of ``mx`` by (B.14)."""
    p, px = _p(m), _p(mx)
    c, s = np.cos(phases), np.sin(phases)
    return float(
        2.0
        * (
            c @ px @ p.T @ c
            + s @ px @ p.T @ s
            + c @ px @ _S @ p.T @ s
            - s @ px @ _S @ p.T @ c
        )
    )


def grad_phase_dabs2_appendix_b(m: np.ndarray, mx: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """Gradient of d|P|^2/dx with respect to the phases by (B.15)."""
    p, px = _p(m), _p(mx)
    c, s = np.cos(phases), np.sin(phases)
    sym = px @ p.T + p @ px.T  # (N, N), formed explicitly as in the thesis
    St = _S.T
    return 2.0 * (
        -s * (sym @ c)
        + c * (sym @ s)
        - s * (px @ _S @ p.T @ s)
        + c * (p @ St @ px.T @ c)
        - c * (px @ _S @ p.T @ c)
        + s * (p @ St @ px.T @ s)
    )


def local_maximum(
    array: TransducerArray,
    phases: np.ndarray,
    start: Sequence[float],
    radius: float = 5.0e-3,
    model: DirectivityModel = "exact",
) -> np.ndarray:
    """The local maximum of |P| in the horizontal plane through ``start``, nearest to it.

    Found by bounded quasi-Newton ascent of |P|^2 in a square of half-width ``radius``
    around ``start``. Returns (x, y, z) in m, or NaNs when the ascent ends on the square's
    edge (no maximum within ``radius``).
    """
    from scipy.optimize import minimize

    phi = _phases(array, phases)
    x0 = np.asarray(start, dtype=float).reshape(3)
    scale = 1e-3  # optimise in mm for good conditioning

    def fobj(v: np.ndarray) -> tuple[float, np.ndarray]:
        pt = np.array([[x0[0] + v[0] * scale, x0[1] + v[1] * scale, x0[2]]])
        fv = field_values(array, pt, phi, order=1, model=model)
        ref = ref_abs2
        return -float(fv.abs2[0]) / ref, -fv.grad_abs2[0, :2] * scale / ref

    ref_abs2 = max(float(field_values(array, x0[None, :], phi, order=0, model=model).abs2[0]), 1e-30)
    r = radius / scale
    res = minimize(fobj, np.zeros(2), jac=True, method="L-BFGS-B", bounds=[(-r, r), (-r, r)],
                   options={"gtol": 1e-12, "ftol": 1e-15, "maxiter": 200})
    v = res.x
    if np.any(np.abs(np.abs(v) - r) < 1e-6 * r):
        return np.full(3, np.nan)
    return np.array([x0[0] + v[0] * scale, x0[1] + v[1] * scale, x0[2]])
