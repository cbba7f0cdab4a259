"""The squared pressure |P|^2 at many points for one set of phases, vectorised for the plant.

The simulated rig needs |P|^2 at a few dozen to a few hundred quadrature points (the balls'
footprint rims, the triangles' edges) every period, for one set of phases, and none of its
derivatives. :func:`acouman.field.propagators` builds the full complex propagator matrix for
that, with fresh temporaries for every operation, a double-precision cosine and sine of ``k d``
(10-20 ns an element here) and a Bessel call. :func:`surface_abs2` computes the same sum in
preallocated buffers, with cheaper elementary functions:

* ``exp(j k d)`` by :func:`cis`: a table of 4096 angles and a short Taylor series of the
  remainder (``|delta| <= pi / 4096``: truncation below 1e-18), the argument reduced with
  ``2 pi`` in two parts, so the result is within a few 1e-16 of ``cos`` and ``sin``;
* the directivity ``D = 2 J1(s)/s`` (3.4) by its power series in ``sigma = sin^2 theta``
  (``s^2 = (ka)^2 sigma``), with as many terms as the largest sigma needs for a truncation
  below 1e-17 (at most 18, for ``ka`` up to 4): no square root and no small-argument
  branch; its alternating terms cost at most a few 1e-15 relative at grazing incidence;
* the sum ``P = sum_i M_i exp(j phi_i)`` as four real matrix-vector products.

The model is that of :mod:`acouman.field` (the piston directivity, the front half-space,
disabled transducers silent); only the floating-point arithmetic differs, which moves |P|^2
by about 1e-14 relative (the tests compare the two). ``phase_precision="single"`` reproduces
the reference's single-precision phase factors exactly (the same reduction, the same float32
cosine and sine).
"""

from __future__ import annotations

import ctypes
import math
import threading
from functools import lru_cache

import numpy as np

from ..array import TransducerArray
from ..errors import InputError
from ..field import as_points

__all__ = ["cis", "compiled_surface", "surface_abs2", "surface_backend"]

_BITS = 12
_NT = 1 << _BITS
# 2 pi = _TWO_PI + _TWO_PI_LO to about 1e-32; the table step h = 2 pi / 4096 in two parts,
# the high one with 24 significant bits so that q * _H_HI is exact for |q| < 2**29
_TWO_PI = 2.0 * math.pi
_TWO_PI_LO = 2.4492935982947064e-16
_H_HI = float(np.float32(_TWO_PI / _NT))
_H_LO = (_TWO_PI / _NT - _H_HI) + _TWO_PI_LO / _NT
_INV_H = _NT / _TWO_PI
_MAX_ARG = 2.0**28 * _H_HI
_ANGLES = np.arange(_NT) * _H_HI + np.arange(_NT) * _H_LO
_COS = np.cos(_ANGLES)
_SIN = np.sin(_ANGLES)

_MAX_KA = 4.0
_MAX_TERMS = 18
_TRUNCATION = 1e-17


class _Work:
    """Float buffers of one shape (K, N), and an integer one, reused from call to call."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.f = [np.empty(shape) for _ in range(10)]
        self.i = np.empty(shape, np.int64)
        self.live = np.empty(shape, bool)
        self.c32 = np.empty(shape, np.float32)
        self.s32 = np.empty(shape, np.float32)


_LOCAL = threading.local()  # each thread its own buffers


def _work(shape: tuple[int, int]) -> _Work:
    cache = getattr(_LOCAL, "work", None)
    if cache is None:
        cache = _LOCAL.work = {}
    w = cache.get(shape)
    if w is None:
        if len(cache) >= 8:
            cache.clear()
        w = cache[shape] = _Work(shape)
    return w


def _cis_into(x: np.ndarray, cs: np.ndarray, sn: np.ndarray, q: np.ndarray, dl: np.ndarray, t: np.ndarray,
              u: np.ndarray, idx: np.ndarray) -> None:
    """cos(x) into ``cs`` and sin(x) into ``sn``; ``q, dl, t, u, idx`` are scratch."""
    np.multiply(x, _INV_H, out=q)
    np.rint(q, out=q)  # x = q h + delta, |delta| <= h / 2 (a little more from rounding)
    np.multiply(q, _H_HI, out=dl)
    np.subtract(x, dl, out=dl)  # exact (Sterbenz)
    np.multiply(q, _H_LO, out=t)
    dl -= t
    np.copyto(idx, q, casting="unsafe")
    idx &= _NT - 1  # q mod 4096, negative q included (two's complement)
    np.take(_COS, idx, out=cs)
    np.take(_SIN, idx, out=sn)
    np.multiply(dl, dl, out=q)  # delta^2
    np.multiply(q, 1.0 / 24.0, out=t)
    t -= 0.5
    t *= q
    t += 1.0  # cos delta = 1 - d^2/2 + d^4/24
    np.multiply(q, 1.0 / 120.0, out=u)
    u -= 1.0 / 6.0
    u *= q
    u += 1.0
    u *= dl  # sin delta = d - d^3/6 + d^5/120
    np.multiply(cs, u, out=q)  # cos(qh) sin(delta)
    np.multiply(sn, u, out=dl)  # sin(qh) sin(delta)
    cs *= t
    cs -= dl
    sn *= t
    sn += q


def cis(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``cos(x)`` and ``sin(x)`` of a float64 array, within a few 1e-16, for ``|x| < 4e5``.

    ``x = q h + delta`` with ``h = 2 pi / 4096``: a table gives cos and sin of ``q h``, a
    Taylor series (to delta^4 and delta^5) those of ``delta``, and the angle sum the rest.
    """
    x = np.ascontiguousarray(x, dtype=float)
    if x.size and not np.abs(x).max() < _MAX_ARG:
        raise InputError(f"cis: arguments must be finite and below {_MAX_ARG:.3g} rad in magnitude")
    f = [np.empty_like(x) for _ in range(6)]
    _cis_into(x, f[0], f[1], f[2], f[3], f[4], f[5], np.empty(x.shape, np.int64))
    return f[0], f[1]


@lru_cache(maxsize=8)
def _series(ka: float) -> np.ndarray:
    u = 0.25 * ka * ka
    return np.array([(-u) ** m / (math.factorial(m) * math.factorial(m + 1)) for m in range(_MAX_TERMS + 1)])


def directivity_series(ka: float, sigma_max: float = 1.0) -> np.ndarray:
    """Coefficients, highest power first, of ``2 J1(s)/s`` as a polynomial in ``sigma``
    (``s = ka sqrt(sigma)``), enough of them for a truncation error below 1e-17 up to
    ``sigma_max``: ``sum_m (-u)^m / (m! (m+1)!)`` with ``u = (ka)^2 sigma / 4``."""
    a = _series(float(ka))
    # for ka <= 4 the terms alternate and their moduli decrease from m = 1 on: the first one below
    # the bound bounds the rest of the series
    small = np.abs(a) * float(sigma_max) ** np.arange(a.size) < _TRUNCATION
    small[:2] = False
    m = int(np.argmax(small)) if small.any() else a.size
    return a[:m][::-1].copy()


def _directivity_into(sigma: np.ndarray, ka: float, out: np.ndarray) -> None:
    """``2 J1(s)/s`` at ``s = ka sqrt(sigma)`` into ``out`` by Horner's rule (sigma in [0, 1])."""
    c = directivity_series(ka, float(sigma.max()) if sigma.size else 0.0)
    if c.size == 1:
        out.fill(c[0])
        return
    np.multiply(sigma, c[0], out=out)
    for a in c[1:-1]:
        out += a
        out *= sigma
    out += c[-1]


class _Compiled:
    """The generated library's ``acouman_surface_abs2``, loaded once per process (building the
    committed sources on first use); None with a note, logged once, where it cannot be had."""

    fn = None
    tried = False
    note = ""
    geometry: dict = {}


def compiled_surface():
    """The compiled |P|^2 kernel, or None (then :data:`_Compiled.note` says why, and it was logged)."""
    if not _Compiled.tried:
        _Compiled.tried = True
        try:
            from ..codegen import CodegenError, load

            try:
                _Compiled.fn = load().surface
                if _Compiled.fn is None:
                    _Compiled.note = "the build has no plant kernel; run `acouman codegen`"
            except CodegenError as exc:
                _Compiled.note = str(exc)
        except ImportError as exc:  # pragma: no cover - casadi is a dependency
            _Compiled.note = str(exc)
        if _Compiled.fn is None:
            import logging

            logging.getLogger("acouman.simrig").warning(
                "simulated rig: |P|^2 on the numpy path (%s)", _Compiled.note)
    return _Compiled.fn


def surface_backend() -> str:
    """``c`` when the simulated rig's |P|^2 runs compiled (``phase_precision="double"``), else ``numpy``."""
    return "c" if compiled_surface() is not None else "numpy"


def _surface_compiled(fn, array: TransducerArray, phi: np.ndarray, pts: np.ndarray, ka: float) -> np.ndarray:
    g = _Compiled.geometry.get(id(array))
    if g is None or g[0] is not array:
        geo = np.ascontiguousarray(np.vstack([np.asarray(array.positions, float).T,
                                              np.asarray(array.normals, float).T]))  # (6, N) columns
        live = np.ascontiguousarray(array.enabled, dtype=np.float64)
        coef = np.ascontiguousarray(directivity_series(ka, 1.0))
        g = (array, geo, live, None, coef, (geo.ctypes.data, live.ctypes.data))
        if len(_Compiled.geometry) > 16:
            _Compiled.geometry.clear()
        _Compiled.geometry[id(array)] = g
    _, _, _, _, coef, ptrs = g
    K = pts.shape[0]
    x = np.ascontiguousarray(pts, dtype=np.float64)
    out = np.empty(K)
    bad = ctypes.c_int(-1)
    const = array.constants
    code = fn(K, array.n, *ptrs, float(const.wavenumber), float(const.P0), coef.shape[0], coef.ctypes.data,
              phi.ctypes.data, x.ctypes.data, out.ctypes.data, ctypes.byref(bad))
    if code != 0:
        raise InputError("a field point coincides with a transducer")
    return out


def surface_abs2(array: TransducerArray, phases: np.ndarray, points: np.ndarray,
                 phase_precision: str = "double", backend: str = "auto") -> np.ndarray:
    """|P|^2 (Pa^2) at ``points`` (K, 3), m, for ``phases`` (N,), rad, as applied.

    Equal, to about 1e-14 relative, to
    ``abs(propagators(array, points, phase_precision=...).m @ exp(1j * phases)) ** 2``.
    With ``phase_precision="double"`` the generated library's kernel computes it where it is
    built (``backend="auto"``, the default; ``"c"`` requires it, ``"numpy"`` takes the
    reference below); the two agree to about 1e-14 relative (tested).

    Parameters
    ----------
    array : TransducerArray
        Geometry, constants and enable mask (disabled transducers radiate nothing).
    phases : ndarray, shape (N,)
        Phases, rad.
    points : array_like, shape (K, 3)
        Field points, m.
    phase_precision : {"double", "single"}
        As in :func:`acouman.field.propagators`: ``single`` takes the phase factors' cosine
        and sine in float32 after reducing ``k d`` in double (the reference's own arithmetic,
        reproduced exactly); ``double`` uses :func:`cis`.

    backend : {"auto", "c", "numpy"}

    Returns
    -------
    ndarray, shape (K,)
    """
    if phase_precision not in ("double", "single"):
        raise InputError(f"phase_precision must be 'double' or 'single', got {phase_precision!r}")
    if backend not in ("auto", "c", "numpy"):
        raise InputError(f"backend must be 'auto', 'c' or 'numpy', got {backend!r}")
    pts = as_points(points)
    phi = np.asarray(phases, dtype=float).reshape(-1)
    if phi.shape[0] != array.n:
        raise InputError(f"expected {array.n} phases, got {phi.shape[0]}")
    const = array.constants
    k = const.wavenumber
    ka = k * const.radius
    if not ka <= _MAX_KA:
        raise InputError(f"surface_abs2: k a = {ka:.3g} is above {_MAX_KA}, the directivity series' range")
    K, N = pts.shape[0], array.n
    if phase_precision == "double" and backend != "numpy" and K:
        fn = compiled_surface()
        if fn is not None:
            if not np.isfinite(pts).all() or not np.isfinite(phi).all():
                raise InputError("surface_abs2: points and phases must be finite")
            return _surface_compiled(fn, array, np.ascontiguousarray(phi), pts, ka)
        if backend == "c":
            raise InputError(f"surface_abs2: no compiled kernel: {_Compiled.note}")
    w = _work((K, N))
    rx, ry, rz, d2, sigma, D, cs, sn, t, u = w.f
    pos, nrm = array.positions, array.normals
    # the rig's array: every transducer in one plane z = z0, facing +z; then r . n = z - z0 for
    # every transducer, one value a point (the same numbers as the general case, fewer passes)
    flat = bool(np.all(nrm[:, :2] == 0.0) and np.all(nrm[:, 2] == 1.0) and np.all(pos[:, 2] == pos[0, 2]))
    np.subtract(pts[:, 0, None], pos[None, :, 0], out=rx)
    np.subtract(pts[:, 1, None], pos[None, :, 1], out=ry)
    np.multiply(rx, rx, out=d2)
    np.multiply(ry, ry, out=t)
    d2 += t
    if flat:
        cz = pts[:, 2] - pos[0, 2]  # (K,)
        d2 += (cz * cz)[:, None]
    else:
        np.subtract(pts[:, 2, None], pos[None, :, 2], out=rz)
        np.multiply(rz, rz, out=t)
        d2 += t
    if K and d2.min() < (1e-6) ** 2:
        raise InputError("a field point coincides with a transducer")
    if flat:
        np.divide((cz * cz)[:, None], d2, out=sigma)
    else:
        c = rx
        c *= nrm[None, :, 0]
        ry *= nrm[None, :, 1]
        c += ry
        np.multiply(rz, nrm[None, :, 2], out=t)
        c += t
        np.multiply(c, c, out=sigma)
        sigma /= d2
    np.minimum(sigma, 1.0, out=sigma)
    np.subtract(1.0, sigma, out=sigma)  # sin^2 theta
    _directivity_into(sigma, ka, D)
    d = np.sqrt(d2, out=d2)
    amp = D
    amp *= const.P0
    amp /= d
    # the front half-space, and disabled transducers silent
    if flat:
        front = cz > 0.0
        if not (front.all() and array.enabled.all()):
            np.logical_and(front[:, None], array.enabled[None, :], out=w.live)
            amp *= w.live
    else:
        np.greater(c, 0.0, out=w.live)
        w.live &= array.enabled[None, :]
        amp *= w.live
    kd = np.multiply(d, k, out=d)
    if phase_precision == "double":
        if K and not kd.max() < _MAX_ARG:
            raise InputError("surface_abs2: a point is too far from the array")
        _cis_into(kd, cs, sn, sigma, rx, t, u, w.i)
    else:  # the reference's single-precision phase factors, exactly
        np.multiply(kd, 0.5 / np.pi, out=t)
        np.rint(t, out=t)
        t *= 2 * np.pi
        np.subtract(kd, t, out=t)
        np.copyto(w.c32, t, casting="same_kind")
        np.cos(w.c32, out=w.s32)
        np.copyto(cs, w.s32)
        np.sin(w.c32, out=w.s32)
        np.copyto(sn, w.s32)
    cs *= amp
    sn *= amp
    e_re, e_im = np.cos(phi), np.sin(phi)
    p_re = cs @ e_re - sn @ e_im
    p_im = cs @ e_im + sn @ e_re
    return p_re * p_re + p_im * p_im
