"""Load a compiled ``libacouman.so`` and call its functions with preallocated buffers."""

from __future__ import annotations

import ctypes
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..problems import get_criterion
from .pipeline import (CodegenError, Precision, Target, build_dir, default_out_dir, describe, ensure_built,
                       read_manifest)

__all__ = ["CompiledLibrary", "CompiledCriterion", "ShapeOutput", "load", "LM_STATUS"]

#: Status codes of the generated LM, mapped onto :data:`acouman.solvers.STATUSES`.
LM_STATUS = {0: "converged", 1: "stationary", 2: "small_step", 3: "max_iterations", -2: "failed",
             -3: "unreachable", -4: "not_finite", -5: "coincident", -6: "out_of_range"}


@dataclass
class ShapeOutput:
    """What one compiled end-to-end shaping call returns (arrays are reused by the next call).

    Attributes
    ----------
    code : int
        Status code (:data:`LM_STATUS`): negative when there is no solution.
    phases : (N,) rad, as solved (not wrapped)
    degrees : (N,) int, whole degrees of delay 0..359, as sent to the generators
    achieved : (K, 3)
        |P| (Pa) and d|P|^2/dx, d|P|^2/dy (Pa^2/m) at the points with the solved phases.
    reach : (K, 2)
        The most any phases can reach at each point: amplitude (Pa) and |grad |P|^2| (Pa^2/m).
    residual : (K * nr,)
    iterations, evaluations : int
    bad_point : int
        The point an ``unreachable`` or ``coincident`` code refers to, else -1.
    """

    code: int
    phases: np.ndarray
    degrees: np.ndarray
    achieved: np.ndarray
    reach: np.ndarray
    residual: np.ndarray
    iterations: int
    evaluations: int
    bad_point: int


class _Geometry:
    """An array's geometry as the compiled shaping call takes it (double in every build)."""

    def __init__(self, array) -> None:
        self.positions = np.ascontiguousarray(array.positions, dtype=np.float64)
        self.normals = np.ascontiguousarray(array.normals, dtype=np.float64)
        self.enabled = np.ascontiguousarray(array.enabled, dtype=np.int32)
        c = array.constants
        self.k, self.ka, self.P0 = float(c.wavenumber), float(c.wavenumber * c.radius), float(c.P0)
        self.pointers = (self.positions.ctypes.data, self.normals.ctypes.data, self.enabled.ctypes.data,
                         self.k, self.ka, self.P0)
        self.key = (self.positions.tobytes(), self.normals.tobytes(), self.enabled.tobytes(), self.k, self.ka,
                    self.P0)


@dataclass
class CompiledCriterion:
    """The generated functions of one criterion in a loaded library."""

    name: str
    dtype: np.dtype
    n_features: int
    n_targets: int
    n_options: int
    n_residuals: int
    _point: Any = field(repr=False)
    _lm: Any = field(repr=False)
    _work_size: Any = field(repr=False)
    _work: np.ndarray | None = field(default=None, repr=False)
    _shape: Any = field(default=None, repr=False)
    _shape_work_size: Any = field(default=None, repr=False)
    _rows: Any = field(default=None, repr=False)
    _geometry: dict = field(default_factory=dict, repr=False)
    _buffers: dict = field(default_factory=dict, repr=False)

    def point(self, features: np.ndarray, targets: np.ndarray, options: np.ndarray, k: float):
        """Residuals (nr,) and feature Jacobian (nr, 2nf) at one point."""
        dt = self.dtype
        z = np.ascontiguousarray(features, dtype=dt)
        t = np.ascontiguousarray(targets, dtype=dt)
        o = np.ascontiguousarray(options, dtype=dt)
        if z.shape != (2 * self.n_features,) or t.shape != (self.n_targets,) or o.shape != (self.n_options,):
            raise CodegenError(f"{self.name}: point inputs of the wrong size")
        r = np.zeros(self.n_residuals, dt)
        jf = np.zeros(self.n_residuals * 2 * self.n_features, dt)
        self._point(z.ctypes.data, t.ctypes.data, o.ctypes.data, dt.type(k), r.ctypes.data, jf.ctypes.data)
        return r, jf.reshape(2 * self.n_features, self.n_residuals).T

    def workspace(self, K: int, N: int) -> np.ndarray:
        """A work buffer for :meth:`lm` with K points and N phases (kept for reuse)."""
        need = int(self._work_size(K, N))
        if self._work is None or self._work.shape[0] < need:
            self._work = np.empty(need, self.dtype)
        return self._work

    def lm(self, rows_re: np.ndarray, rows_im: np.ndarray, targets: np.ndarray, options: np.ndarray,
           k: float, phi0: np.ndarray, *, max_iterations: int, tolerance: float, mu0: float,
           gtol: float, xtol: float, out_phi: np.ndarray, out_r: np.ndarray) -> tuple[int, int, int]:
        """Run the generated LM; inputs must already be contiguous arrays of :attr:`dtype`.

        Returns (status code, iterations, evaluations).
        """
        K, nf, N = rows_re.shape
        work = self.workspace(K, N)
        it = ctypes.c_int(0)
        ev = ctypes.c_int(0)
        dt = self.dtype.type
        status = self._lm(
            K, N, rows_re.ctypes.data, rows_im.ctypes.data, targets.ctypes.data, options.ctypes.data,
            dt(k), phi0.ctypes.data, out_phi.ctypes.data, out_r.ctypes.data, int(max_iterations),
            dt(tolerance), dt(mu0), dt(gtol), dt(xtol), ctypes.byref(it), ctypes.byref(ev),
            work.ctypes.data, work.shape[0],
        )
        return int(status), it.value, ev.value

    def geometry(self, array) -> _Geometry:
        """The packed geometry of ``array``, kept per array object."""
        g = self._geometry.get(id(array))
        if g is None or g[0] is not array:
            g = (array, _Geometry(array))
            self._geometry[id(array)] = g
        return g[1]

    def _bufs(self, K: int, N: int) -> dict[str, Any]:
        """The shaping call's buffers for K points and N phases: inputs, outputs and work, kept
        for reuse with their addresses, so that a period copies its inputs in and calls."""
        b = self._buffers.get((K, N))
        if b is None:
            dt = self.dtype
            b = {"pts": np.empty((K, 3), np.float64), "t": np.empty(max(K * self.n_targets, 1), dt),
                 "o": np.empty(max(self.n_options, 1), dt), "p0": np.empty(N, dt),
                 "phi": np.empty(N, dt), "deg": np.empty(N, np.int32), "ach": np.empty((K, 3), dt),
                 "reach": np.empty((K, 2), dt), "r": np.empty(K * self.n_residuals, dt),
                 "work": np.empty(int(self._shape_work_size(K, N)), dt),
                 "it": ctypes.c_int(0), "ev": ctypes.c_int(0), "bad": ctypes.c_int(-1), "args": {}}
            b["t_in"] = b["t"][:K * self.n_targets]
            b["o_in"] = b["o"][:self.n_options]
            b["ptr"] = tuple(b[n].ctypes.data for n in ("pts", "t", "o", "p0"))
            b["refs"] = (ctypes.byref(b["it"]), ctypes.byref(b["ev"]), ctypes.byref(b["bad"]))
            b["out"] = (b["phi"].ctypes.data, b["deg"].ctypes.data, b["ach"].ctypes.data, b["reach"].ctypes.data,
                        b["r"].ctypes.data)
            b["w"] = (b["work"].ctypes.data, b["work"].shape[0])
            self._buffers[(K, N)] = b
        return b

    def shape(self, array, points: np.ndarray, targets: np.ndarray, options: np.ndarray, phi0: np.ndarray, *,
              max_iterations: int, tolerance: float, mu0: float = 0.0, gtol: float = 1e-12,
              xtol: float = 1e-10) -> ShapeOutput:
        """Field shaping end to end in one compiled call: propagators, reach check, LM, the
        achieved field and whole-degree phases.

        Parameters
        ----------
        array : TransducerArray
        points : (K, 3) m, finite, at least 1 mm apart (checked by the caller)
        targets : (K, n_targets) in the criterion's order and SI units
        options : (n_options,)
        phi0 : (N,) rad, the start (warm start, or the problem's cold start)

        Returns
        -------
        ShapeOutput
            Its arrays are buffers reused by the next call with the same sizes: copy what you keep.
        """
        if self._shape is None:
            raise CodegenError(f"{self.name}: the build has no end-to-end shaping call; run `acouman codegen`")
        g = self.geometry(array)
        N = g.positions.shape[0]
        K = points.shape[0] if getattr(points, "ndim", 0) == 2 else -1
        if K < 1:
            raise CodegenError(f"{self.name}: shaping inputs of the wrong size")
        b = self._bufs(K, N)
        try:  # the inputs are copied into the call's own buffers (converted to its precision)
            b["pts"][...] = points
            b["t_in"][...] = np.reshape(targets, -1)
            b["o_in"][...] = np.reshape(options, -1)
            b["p0"][...] = phi0
        except ValueError:
            raise CodegenError(f"{self.name}: shaping inputs of the wrong size") from None
        key = (id(g), max_iterations, tolerance, mu0, gtol, xtol)
        args = b["args"].get(key)
        if args is None:  # one tuple per geometry and settings: a period passes it as it is
            args = (K, N, *g.pointers, *b["ptr"], int(max_iterations), tolerance, mu0, gtol, xtol, *b["out"],
                    *b["refs"], *b["w"])
            b["args"][key] = args
        code = self._shape(*args)
        return ShapeOutput(int(code), b["phi"], b["deg"], b["ach"], b["reach"], b["r"], b["it"].value,
                           b["ev"].value, b["bad"].value)

    def rows(self, array, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The compiled propagator rows: the criterion's features (K, nf, N) and P, dP/dx,
        dP/dy (K, 3, N), complex; for comparison with :func:`acouman.field.propagators`."""
        g = self.geometry(array)
        pts = np.ascontiguousarray(points, dtype=np.float64)
        K, N = pts.shape[0], g.positions.shape[0]
        dt = self.dtype
        rre, rim = np.empty((K, self.n_features, N), dt), np.empty((K, self.n_features, N), dt)
        fre, fim = np.empty((K, 3, N), dt), np.empty((K, 3, N), dt)
        code = self._rows(K, N, g.positions.ctypes.data, g.normals.ctypes.data, g.enabled.ctypes.data, g.k, g.ka,
                          g.P0, pts.ctypes.data, rre.ctypes.data, rim.ctypes.data, fre.ctypes.data, fim.ctypes.data)
        if code != 0:
            raise CodegenError(f"{self.name}: " + ("a point coincides with a transducer" if code == -5 else
                                                   "the piston's ka is above 8, beyond the compiled Bessel series"))
        return rre + 1j * rim.astype(np.float64), fre + 1j * fim.astype(np.float64)


@dataclass
class CompiledLibrary:
    """A loaded build: its path, precision, target, and the criteria it holds (fresh or stale)."""

    path: Path
    precision: str
    target: str
    functions: dict[str, CompiledCriterion]
    stale: dict[str, str]

    built_hashes: dict[str, str] = field(default_factory=dict)
    _checked: dict[str, int] = field(default_factory=dict, repr=False)
    #: The simulated rig's |P|^2 kernel (``acouman_surface_abs2``), None in older builds.
    surface: Any = field(default=None, repr=False)
    #: The controllers' pairwise geometry (``acouman_clearance``, ``acouman_pair_terms``),
    #: None in older builds.
    clearance: Any = field(default=None, repr=False)
    pair_terms: Any = field(default=None, repr=False)

    def get(self, name: str) -> CompiledCriterion:
        """The compiled criterion ``name``; a clear error if it is missing or stale.

        A criterion re-registered since the library was loaded is checked again.
        """
        try:
            current = get_criterion(name)
        except Exception:
            current = None
        if current is not None and name in self.built_hashes and self._checked.get(name) != id(current):
            now = describe(current, self.precision)["hash"]
            if now != self.built_hashes[name]:
                self.stale[name] = _stale_message(name)
            self._checked[name] = id(current)
        if name in self.stale:
            raise CodegenError(self.stale[name])
        if name not in self.functions:
            raise CodegenError(
                f"criterion {name!r} is not in the compiled library {self.path}; run `acouman codegen`"
            )
        return self.functions[name]


def _stale_message(name: str) -> str:
    return (f"the compiled code of criterion {name!r} is stale (its CasADi description changed since "
            f"the build); run `acouman codegen`")


_CACHE: dict[tuple[str, str, str], tuple[int, CompiledLibrary]] = {}
_TRIED: set[tuple[str, str, str]] = set()


def _first_use(out: str, precision: str, target: str) -> None:
    """Once per process: build the committed sources when this machine has no build of them,
    or one made from older sources (the checkout was updated since), instead of leaving every
    criterion missing or stale."""
    key = (out, precision, target)
    if key not in _TRIED:
        _TRIED.add(key)
        ensure_built(Path(out), precision, target)  # type: ignore[arg-type]


def load(out: Path | None = None, precision: Precision = "double", target: Target = "native") -> CompiledLibrary:
    """Stage 5: load the compiled library and check it against the registered criteria.

    A criterion whose symbolic description changed since the build is marked stale (calling
    it raises with the reason); a missing build raises :class:`CodegenError`.
    """
    out_s = str(out if out is not None else default_out_dir())
    rec_s = str(build_dir(Path(out_s), precision, target) / "build.json")
    key = (rec_s, precision, target)
    _first_use(out_s, precision, target)
    try:
        mtime = os.stat(rec_s).st_mtime_ns
    except OSError:
        raise CodegenError(f"no {target}-{precision} build for this machine in {out_s}; run `acouman codegen`"
                           ) from None
    cached = _CACHE.get(key)
    if cached is not None and cached[0] == mtime:  # one stat per call on the real-time path
        return cached[1]
    out = Path(out_s)
    bdir = build_dir(out, precision, target)
    rec_path = bdir / "build.json"
    record = json.loads(rec_path.read_text())
    lib_path = bdir / record["library"]
    if not lib_path.is_file():
        raise CodegenError(f"{lib_path} is missing; run `acouman codegen`")
    manifest = read_manifest(out, precision)
    lib = ctypes.CDLL(str(lib_path.resolve()))
    real = ctypes.c_float if precision == "float" else ctypes.c_double
    dtype = np.dtype(np.float32 if precision == "float" else np.float64)
    p = ctypes.c_void_p
    functions: dict[str, CompiledCriterion] = {}
    stale: dict[str, str] = {}
    checked: dict[str, int] = {}
    for name, built_hash in record.get("problems", {}).items():
        try:
            c = get_criterion(name)
        except Exception:
            continue  # a user criterion not loaded in this process
        now = describe(c, precision)["hash"]
        checked[name] = id(c)
        if now != built_hash or manifest.get("problems", {}).get(name, {}).get("hash") != built_hash:
            stale[name] = _stale_message(name)
            continue
        point = getattr(lib, f"acouman_{name}_point")
        point.restype = ctypes.c_int
        point.argtypes = [p, p, p, real, p, p]
        lm = getattr(lib, f"acouman_{name}_lm")
        lm.restype = ctypes.c_int
        lm.argtypes = [ctypes.c_int, ctypes.c_int, p, p, p, p, real, p, p, p, ctypes.c_int, real, real,
                       real, real, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int), p,
                       ctypes.c_long]
        ws = getattr(lib, f"acouman_{name}_lm_work_size")
        ws.restype = ctypes.c_long
        ws.argtypes = [ctypes.c_int, ctypes.c_int]
        cc = CompiledCriterion(name, dtype, c.n_features, c.n_targets, len(c.options), c.n_residuals, point, lm, ws)
        if hasattr(lib, f"acouman_{name}_shape"):
            sh = getattr(lib, f"acouman_{name}_shape")
            sh.restype = ctypes.c_int
            d = ctypes.c_double
            pi = ctypes.POINTER(ctypes.c_int)
            sh.argtypes = [ctypes.c_int, ctypes.c_int, p, p, p, d, d, d, p, p, p, p, ctypes.c_int, real, real, real,
                           real, p, p, p, p, p, pi, pi, pi, p, ctypes.c_long]
            sws = getattr(lib, f"acouman_{name}_shape_work_size")
            sws.restype = ctypes.c_long
            sws.argtypes = [ctypes.c_int, ctypes.c_int]
            rows = getattr(lib, f"acouman_{name}_rows")
            rows.restype = ctypes.c_int
            rows.argtypes = [ctypes.c_int, ctypes.c_int, p, p, p, d, d, d, p, p, p, p, p]
            cc._shape, cc._shape_work_size, cc._rows = sh, sws, rows
        functions[name] = cc
    surface = None
    if hasattr(lib, "acouman_surface_abs2"):
        surface = lib.acouman_surface_abs2
        surface.restype = ctypes.c_int
        surface.argtypes = [ctypes.c_int, ctypes.c_int, p, p, ctypes.c_double, ctypes.c_double, ctypes.c_int, p, p,
                            p, p, ctypes.POINTER(ctypes.c_int)]
    clearance = pair_terms = None
    if hasattr(lib, "acouman_clearance") and hasattr(lib, "acouman_pair_terms"):
        i, d = ctypes.c_int, ctypes.c_double
        clearance = lib.acouman_clearance
        clearance.restype = None
        clearance.argtypes = [i, i, i, p, p, p, p, p, p, p, d, d, p]
        pair_terms = lib.acouman_pair_terms
        pair_terms.restype = None
        pair_terms.argtypes = [i, p, p, p, p, p, p, p, d, d, i, d, d, i, d, d, p, p]
    out_lib = CompiledLibrary(lib_path, precision, target, functions, stale,
                              dict(record.get("problems", {})), checked, surface=surface,
                              clearance=clearance, pair_terms=pair_terms)
    _CACHE[key] = (mtime, out_lib)
    return out_lib
