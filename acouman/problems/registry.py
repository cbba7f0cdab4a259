"""The one registration point for field-shaping criteria, and their symbolic form in CasADi.

A criterion maps the field *features* at one control point (the pressure phasor and, as it
asks, its spatial derivatives, split into real and imaginary parts) and that point's targets
to a small vector of dimensionless residuals. The chain rule through the propagation, which is
linear in ``exp(j phi)``, is applied once by :class:`acouman.problems.FieldProblem`, so the
256 phases never enter a criterion's expression graph and generated code stays small.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Callable, Iterable, Literal, Sequence

import casadi as ca
import numpy as np

from ..errors import CriterionDefinitionError, UnknownCriterionError
from ..field import FEATURES

__all__ = [
    "TargetSpec",
    "OptionSpec",
    "Complex",
    "PointFeatures",
    "Criterion",
    "criterion",
    "register",
    "get_criterion",
    "criteria",
    "unregister",
]

TargetKind = Literal["amplitude", "gradient_x", "gradient_y", "free"]


@dataclass(frozen=True)
class TargetSpec:
    """One per-point target of a criterion.

    Parameters
    ----------
    name : str
        Identifier, used as ``t.<name>`` inside the criterion.
    unit : str
        SI unit, for documentation and the CLI.
    kind : {"amplitude", "gradient_x", "gradient_y", "free"}
        How the value is validated: amplitudes must lie in (0, 2500] Pa; a gradient pair must
        satisfy gx^2 + gy^2 <= (1e9 Pa^2/m)^2; ``free`` values need only be finite.
    doc : str
        One line for ``acouman criteria``.
    bench_range : (float, float), optional
        Range the benchmark draws ``free`` targets from.
    """

    name: str
    unit: str = ""
    kind: TargetKind = "free"
    doc: str = ""
    bench_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class OptionSpec:
    """A scalar parameter of a criterion with a default (a CasADi input, not a constant).

    ``gt``, ``ge`` and ``le`` bound the values it may take (the default too): a weight is
    ``gt=0``; a value outside is refused in one line rather than solved with.
    """

    name: str
    default: float
    doc: str = ""
    gt: float | None = None
    ge: float | None = None
    le: float | None = None

    def check(self, value: float, criterion: str) -> float:
        """``value`` if it is finite and within the bounds, else a :class:`CriterionDefinitionError`."""
        v = float(value)
        bad = (not math.isfinite(v) or (self.gt is not None and not v > self.gt)
               or (self.ge is not None and not v >= self.ge) or (self.le is not None and not v <= self.le))
        if bad:
            bounds = [f"> {self.gt:g}" if self.gt is not None else "", f">= {self.ge:g}" if self.ge is not None else "",
                      f"<= {self.le:g}" if self.le is not None else ""]
            need = " and ".join(b for b in bounds if b) or "finite"
            raise CriterionDefinitionError(f"criterion {criterion!r}: option {self.name!r} must be {need}, got {v:g}")
        return v


class Complex:
    """A complex CasADi expression as a pair (re, im); CasADi has no complex type."""

    __slots__ = ("re", "im")

    def __init__(self, re: Any, im: Any) -> None:
        self.re = re
        self.im = im

    def conj(self) -> "Complex":
        return Complex(self.re, -self.im)

    def __add__(self, other: "Complex") -> "Complex":
        return Complex(self.re + other.re, self.im + other.im)

    def __sub__(self, other: "Complex") -> "Complex":
        return Complex(self.re - other.re, self.im - other.im)

    def __mul__(self, other: "Complex | Any") -> "Complex":
        if isinstance(other, Complex):
            return Complex(
                self.re * other.re - self.im * other.im, self.re * other.im + self.im * other.re
            )
        return Complex(self.re * other, self.im * other)

    __rmul__ = __mul__

    @property
    def abs2(self) -> Any:
        """|z|^2."""
        return self.re * self.re + self.im * self.im


_AXES = {"x": 0, "y": 1, "z": 2}


class PointFeatures:
    """The symbolic field features at one point, as a criterion sees them.

    Attributes ``p``, ``px``, ... (:data:`acouman.field.FEATURES`) are :class:`Complex`;
    ``k`` is the wavenumber (rad/m). Helpers give |P|^2 and its spatial derivatives:
    ``d/da |P|^2 = 2 Re(conj(P) P_a)`` and
    ``d2/dadb |P|^2 = 2 Re(conj(P_a) P_b + conj(P) P_ab)``.
    """

    def __init__(self, names: Sequence[str], values: dict[str, Complex], k: Any) -> None:
        self._names = tuple(names)
        self._values = values
        self.k = k

    def __getattr__(self, name: str) -> Complex:
        if name.startswith("_"):
            raise AttributeError(name)
        values = self.__dict__.get("_values", {})
        if name in values:
            return values[name]
        if name in FEATURES:
            raise CriterionDefinitionError(
                f"the criterion uses feature {name!r} but declares only {list(self._names)}"
            )
        raise AttributeError(name)

    @property
    def abs2(self) -> Any:
        """|P|^2, Pa^2."""
        return self.p.abs2

    def dabs2(self, axis: str) -> Any:
        """d|P|^2/d(axis), Pa^2/m, for axis in 'x', 'y', 'z' (B.9)."""
        pa = getattr(self, "p" + axis)
        return 2.0 * (self.p.conj() * pa).re

    def d2abs2(self, a: str, b: str) -> Any:
        """d2|P|^2/(da db), Pa^2/m^2."""
        if a not in _AXES or b not in _AXES:
            raise CriterionDefinitionError(f"axes must be among 'x', 'y', 'z', got {a!r}, {b!r}")
        a, b = sorted((a, b), key=_AXES.__getitem__)
        pab = getattr(self, "p" + a + b)
        pa, pb = getattr(self, "p" + a), getattr(self, "p" + b)
        return 2.0 * ((pa.conj() * pb).re + (self.p.conj() * pab).re)


ResidualFn = Callable[[PointFeatures, SimpleNamespace, SimpleNamespace], Any]


@dataclass(frozen=True, eq=False)
class Criterion:
    """A registered field-shaping criterion.

    Use :func:`criterion` to declare one; this class builds and caches its CasADi functions.
    """

    name: str
    features: tuple[str, ...]
    targets: tuple[TargetSpec, ...]
    options: tuple[OptionSpec, ...]
    residual: ResidualFn
    doc: str = ""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # -------------------------------------------------------------------- sizes
    @property
    def n_features(self) -> int:
        """Number of complex features per point."""
        return len(self.features)

    @property
    def n_targets(self) -> int:
        """Number of targets per point."""
        return len(self.targets)

    @property
    def target_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.targets)

    @property
    def option_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.options)

    @property
    def n_residuals(self) -> int:
        """Number of residuals per point."""
        return int(self.point_function().size1_out(0))

    def option_values(self, overrides: dict[str, float] | None = None) -> np.ndarray:
        """Option vector with ``overrides`` applied; unknown names are an error."""
        values = {o.name: float(o.default) for o in self.options}
        for key, val in (overrides or {}).items():
            if key not in values:
                raise CriterionDefinitionError(
                    f"criterion {self.name!r} has no option {key!r}; options: {list(values) or 'none'}"
                )
            values[key] = next(o for o in self.options if o.name == key).check(val, self.name)
        return np.array([values[o.name] for o in self.options], dtype=float)

    # ---------------------------------------------------------------- symbolic
    def symbols(self) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
        """Symbolic inputs and residual: (features, targets, options, k, residual).

        ``features`` holds the real parts of the declared features, then the imaginary parts.
        """
        if "symbols" not in self._cache:
            nf = self.n_features
            fs = ca.SX.sym("features", 2 * nf)
            ts = ca.SX.sym("targets", self.n_targets)
            os_ = ca.SX.sym("options", len(self.options))
            k = ca.SX.sym("k")
            values = {name: Complex(fs[i], fs[nf + i]) for i, name in enumerate(self.features)}
            feats = PointFeatures(self.features, values, k)
            t = SimpleNamespace(**{spec.name: ts[i] for i, spec in enumerate(self.targets)})
            o = SimpleNamespace(**{spec.name: os_[i] for i, spec in enumerate(self.options)})
            try:
                out = self.residual(feats, t, o)
            except CriterionDefinitionError:
                raise
            except Exception as exc:  # the user's code failed on symbolic input
                raise CriterionDefinitionError(
                    f"criterion {self.name!r} failed on symbolic input: {exc}"
                ) from exc
            if isinstance(out, (list, tuple)):
                out = ca.vertcat(*out)
            if not isinstance(out, ca.SX):
                out = ca.SX(out)
            if out.numel() == 0:
                raise CriterionDefinitionError(f"criterion {self.name!r} returned no residual")
            out = ca.reshape(out, out.numel(), 1)
            self._cache["symbols"] = (fs, ts, os_, k, out)
        return self._cache["symbols"]

    def point_function(self) -> ca.Function:
        """``name(features[2nf], targets[nt], options[no], k) -> (residual[nr], jac[nr x 2nf])``.

        The Jacobian is dense with respect to the features; this is the unit that
        ``acouman codegen`` turns into C.
        """
        if "point" not in self._cache:
            fs, ts, os_, k, r = self.symbols()
            jac = ca.densify(ca.jacobian(r, fs))
            try:
                fn = ca.Function(
                    f"acouman_{self.name}",
                    [fs, ts, os_, k],
                    [r, jac],
                    ["features", "targets", "options", "k"],
                    ["residual", "jacobian"],
                )
            except RuntimeError as exc:
                raise CriterionDefinitionError(
                    f"criterion {self.name!r} is not a function of its features, targets and "
                    f"options alone: {str(exc).splitlines()[0]}"
                ) from exc
            self._cache["point"] = fn
        return self._cache["point"]

    def python_point_function(self):
        """:meth:`point_function` as generated straight-line Python (see :mod:`.pyfunc`)."""
        if "python" not in self._cache:
            from .pyfunc import python_function

            self._cache["python"] = python_function(self.point_function())
        return self._cache["python"]

    def batch_function(self, n_points: int) -> ca.Function:
        """The residuals and feature Jacobians of ``n_points`` points in one call.

        Input: one vector ``[features (2nf x K, column-major), targets (nt x K), options, k]``.
        Output: one vector ``[residuals (nr x K), jacobians (nr x 2nf x K, column-major)]``.
        One packed input and output keep the Python call overhead to a single conversion.
        """
        key = ("batch", int(n_points))
        if key not in self._cache:
            K = int(n_points)
            nf2, nt, no = 2 * self.n_features, self.n_targets, len(self.options)
            z = ca.SX.sym("z", nf2 * K + nt * K + no + 1)
            F = ca.reshape(z[: nf2 * K], nf2, K)
            T = ca.reshape(z[nf2 * K : nf2 * K + nt * K], nt, K) if nt else ca.SX(0, K)
            O = z[nf2 * K + nt * K : nf2 * K + nt * K + no]
            k = z[-1]
            point = self.point_function()
            rs, js = [], []
            for i in range(K):
                r, j = point(F[:, i], T[:, i], O, k)
                rs.append(r)
                js.append(ca.reshape(j, -1, 1))
            self._cache[key] = ca.Function(
                f"acouman_{self.name}_batch{K}", [z], [ca.vertcat(*rs, *js)]
            )
        return self._cache[key]

    def describe(self) -> dict[str, Any]:
        """A JSON-friendly description, with a hash of the symbolic problem."""
        fn = self.point_function()
        return {
            "name": self.name,
            "doc": self.doc,
            "features": list(self.features),
            "targets": [
                {"name": t.name, "unit": t.unit, "kind": t.kind, "doc": t.doc} for t in self.targets
            ],
            "options": [{"name": o.name, "default": o.default, "doc": o.doc} for o in self.options],
            "residuals_per_point": self.n_residuals,
            "hash": hashlib.sha256(fn.serialize().encode()).hexdigest(),
        }


_REGISTRY: dict[str, Criterion] = {}


def _norm_targets(targets: Iterable[TargetSpec | str]) -> tuple[TargetSpec, ...]:
    out = []
    for t in targets:
        out.append(TargetSpec(t) if isinstance(t, str) else t)
    return tuple(out)


def _norm_options(options: dict[str, float] | Iterable[OptionSpec] | None) -> tuple[OptionSpec, ...]:
    if options is None:
        return ()
    if isinstance(options, dict):
        return tuple(OptionSpec(k, float(v)) for k, v in options.items())
    return tuple(options)


def register(c: Criterion, *, replace: bool = False) -> Criterion:
    """Validate a criterion and add it to the registry.

    Raises
    ------
    CriterionDefinitionError
        On an invalid name, unknown features, duplicate or non-identifier target and option
        names, non-finite defaults, a residual that fails on symbolic input or depends on
        anything but its declared inputs, or a name already taken (unless ``replace``).
    """
    if not c.name or not c.name.replace("_", "").replace("-", "").isalnum():
        raise CriterionDefinitionError(
            f"criterion name {c.name!r} must be letters, digits, '_' or '-'"
        )
    if c.name in _REGISTRY and not replace:
        raise CriterionDefinitionError(f"a criterion named {c.name!r} is already registered")
    if not c.features:
        raise CriterionDefinitionError(f"criterion {c.name!r} declares no field features")
    bad = [f for f in c.features if f not in FEATURES]
    if bad:
        raise CriterionDefinitionError(
            f"criterion {c.name!r}: unknown features {bad}; choose from {list(FEATURES)}"
        )
    if "p" not in c.features:
        raise CriterionDefinitionError(f"criterion {c.name!r} must include feature 'p'")
    names = [t.name for t in c.targets] + [o.name for o in c.options]
    if len(set(names)) != len(names) or len(set(c.features)) != len(c.features):
        raise CriterionDefinitionError(f"criterion {c.name!r} repeats a feature, target or option name")
    for nm in names:
        if not nm.isidentifier():
            raise CriterionDefinitionError(f"criterion {c.name!r}: {nm!r} is not an identifier")
    for o in c.options:
        if not math.isfinite(float(o.default)):
            raise CriterionDefinitionError(f"criterion {c.name!r}: option {o.name!r} default is not finite")
        o.check(o.default, c.name)
    kinds = [t.kind for t in c.targets]
    if kinds.count("gradient_x") != kinds.count("gradient_y") or kinds.count("gradient_x") > 1:
        raise CriterionDefinitionError(
            f"criterion {c.name!r}: gradient targets come as one gradient_x/gradient_y pair"
        )
    c.point_function()  # builds the symbolic form: errors surface at registration
    _REGISTRY[c.name] = c
    return c


def criterion(
    name: str,
    *,
    features: Sequence[str],
    targets: Sequence[TargetSpec | str],
    options: dict[str, float] | Sequence[OptionSpec] | None = None,
    doc: str | None = None,
    replace: bool = False,
) -> Callable[[ResidualFn], ResidualFn]:
    """Declare and register a field-shaping criterion.

    The decorated function receives ``(f, t, o)``: the symbolic :class:`PointFeatures` of one
    point, its targets and the options (attribute access by name), and returns the point's
    residuals (a CasADi expression or a list of them). Scale the residuals to be
    dimensionless and of order one near a useful solution.

    Examples
    --------
    >>> @criterion("half_amplitude", features=("p",), targets=[TargetSpec("amplitude", "Pa", "amplitude")])
    ... def half_amplitude(f, t, o):
    ...     return (4 * f.abs2 - t.amplitude**2) / t.amplitude**2
    """

    def deco(fn: ResidualFn) -> ResidualFn:
        c = Criterion(
            name=name,
            features=tuple(features),
            targets=_norm_targets(targets),
            options=_norm_options(options),
            residual=fn,
            doc=doc if doc is not None else ((fn.__doc__ or "").strip().splitlines() or [""])[0],
        )
        register(c, replace=replace)
        return fn

    return deco


def get_criterion(name: str | Criterion) -> Criterion:
    """The registered criterion called ``name``."""
    if isinstance(name, Criterion):
        return name
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UnknownCriterionError(
            f"unknown criterion {name!r}; registered: {', '.join(sorted(_REGISTRY))}"
        ) from None


def criteria() -> dict[str, Criterion]:
    """All registered criteria by name (a copy)."""
    return dict(_REGISTRY)


def unregister(name: str) -> None:
    """Remove a criterion (for tests and interactive work)."""
    _REGISTRY.pop(name, None)
