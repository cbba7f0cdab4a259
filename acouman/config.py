"""Reading TOML configuration files into validated dataclasses, with one-line errors."""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import tomllib
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

from .errors import ConfigError

__all__ = [
    "read_toml",
    "from_table",
    "to_table",
    "setting",
    "choice",
    "Mode",
    "MODES",
    "Controller",
    "CONTROLLERS",
    "GeneratorKind",
    "GENERATOR_KINDS",
    "Task",
    "TASKS",
    "Shaping",
    "SHAPING",
    "ParameterSet",
    "PARAMETER_SETS",
    "Backend",
    "BACKENDS",
    "MAX_DURATION",
    "SphereTrajectory",
    "SPHERE_TRAJECTORIES",
    "TriangleTrajectory",
    "TRIANGLE_TRAJECTORIES",
]

T = TypeVar("T")

# ------------------------------------------------------------------------------ choice sets
#: Field-shaping modes: a high-pressure point (amplitude) or a push along the gradient of |P|^2.
Mode = Literal["amplitude", "gradient"]
MODES: tuple[str, ...] = get_args(Mode)
#: Feedback controllers.
Controller = Literal["lqr", "mpc"]
CONTROLLERS: tuple[str, ...] = get_args(Controller)
#: Where the phases go: emulated boards over pseudo-terminals, straight to the plant, real ports.
GeneratorKind = Literal["emulated", "direct", "ports"]
GENERATOR_KINDS: tuple[str, ...] = get_args(GeneratorKind)
#: References of the sphere task (thesis 4.4) and of the triangle task (5.41; steps identify).
SphereTrajectory = Literal["infinity", "double-link", "hold", "switch"]
SPHERE_TRAJECTORIES: tuple[str, ...] = get_args(SphereTrajectory)
TriangleTrajectory = Literal["orbit", "hold", "steps"]
TRIANGLE_TRAJECTORIES: tuple[str, ...] = get_args(TriangleTrajectory)
#: Manipulation tasks (thesis chapters 4, 5 and 6).
Task = Literal["spheres", "triangles", "assembly"]
TASKS: tuple[str, ...] = get_args(Task)
#: Field-shaping strategies: ``lm`` solves one field-shaping problem for every point with every
#: enabled transducer on; ``subaperture`` gives each point its own transducers, focused on it, and
#: switches the rest off (:func:`acouman.shaping.subaperture_foci`).
Shaping = Literal["lm", "subaperture"]
SHAPING: tuple[str, ...] = get_args(Shaping)
#: Parameter sets of the plant models: the thesis's identified rig or the simulated rig.
ParameterSet = Literal["thesis", "simulated-rig"]
PARAMETER_SETS: tuple[str, ...] = get_args(ParameterSet)

#: Implementations of the field-shaping solve: the compiled build when current, numpy, or the
#: compiled build in double or single precision.
Backend = Literal["auto", "numpy", "c", "c-float"]
BACKENDS: tuple[str, ...] = get_args(Backend)
#: The longest run a configuration may ask for, s (a week): longer is a typing mistake.
MAX_DURATION = 7 * 24 * 3600.0

_MISSING = dataclasses.MISSING


def read_toml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """The parsed file; a :class:`ConfigError` naming ``what`` when it is missing or not TOML."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what} {str(p)!r} does not exist")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not valid TOML: not UTF-8 text") from None


def choice(name: str, value: Any, choices: Any) -> Any:
    """``value`` if it is one of ``choices``, else a :class:`ConfigError` that lists them.

    Parameters
    ----------
    name
        What the value is, for the message (``"mode"``, ``"[run] controller"``).
    value
        The value to check.
    choices
        A tuple of allowed values or a ``Literal[...]`` alias such as :data:`Mode`.

    Returns
    -------
    The value, unchanged.

    Raises
    ------
    ConfigError
        ``"<name> must be one of a, b, got 'x' (str)"``.
    """
    options = get_args(choices) if get_origin(choices) is Literal else tuple(choices)
    if not _among(value, options):
        raise ConfigError(_must(name, _one_of(options), value))
    return value


def setting(default: Any = _MISSING, *, default_factory: Any = _MISSING, unit: str | None = None,
            finite: bool = True, ge: float | None = None, gt: float | None = None, le: float | None = None,
            lt: float | None = None, choices: Any = None) -> Any:
    """A dataclass field with what :func:`from_table` checks beyond the type hint.

    Parameters
    ----------
    default, default_factory
        As for :func:`dataclasses.field`; with neither the key is required.
    unit
        The SI unit, named in messages (``"missing x (m)"``, ``"tolerance must be > 0 m"``).
    finite
        With False, NaN and infinities are accepted for the field's numbers.
    ge, gt, le, lt
        Bounds on every number of the field (its items too, for lists and tuples).
    choices
        Allowed values of a string field (a tuple or a ``Literal`` alias), for fields typed
        ``str`` rather than ``Literal[...]``.

    Returns
    -------
    A :func:`dataclasses.field` whose metadata carries these settings.
    """
    meta: dict[str, Any] = {"finite": finite}
    if unit is not None:
        meta["unit"] = unit
    for key, bound in (("ge", ge), ("gt", gt), ("le", le), ("lt", lt)):
        if bound is not None:
            meta[key] = float(bound)
    if choices is not None:
        meta["choices"] = get_args(choices) if get_origin(choices) is Literal else tuple(choices)
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


# ------------------------------------------------------------------------------ the loader
def from_table(cls: type[T], table: Mapping[str, Any], where: str = "") -> T:
    """An instance of the dataclass ``cls`` from a TOML table, every value checked against its type.

    The allowed keys are the dataclass's init fields; fields with a default may be left out.
    Each value is checked against the field's type hint and converted:

    ========================== ==================================================================
    ``int``                    an integer (not a boolean, not a float)
    ``float``                  an integer or a float (not a boolean); NaN and infinities only
                               with ``setting(finite=False)``
    ``str``, ``bool``          a string; a boolean
    ``Literal[a, b]``          one of the values (a string field can use ``setting(choices=...)``)
    ``list[X]``                an array, each item an X; a string is not an array of characters
    ``tuple[X, Y]``            an array of that length (``tuple[X, ...]`` any length)
    ``dict[str, X]``           a table, each value an X
    ``X | None``               an X, or None (which TOML cannot write: the default is meant)
    a dataclass                a sub-table, read by :func:`from_table` with ``where`` extended
                               (``"rig.toml: [run]"`` -> ``"rig.toml: [run.plant]"``); an instance
                               passes as it is
    ``list[dataclass]``        an array of tables (``[[goal]]``); item k is ``"<where> goal k"``
    ``Any``                    anything
    ========================== ==================================================================

    Numbers are then checked against the bounds of :func:`setting`. The dataclass is built
    from the converted values; a :class:`ConfigError` from its ``__post_init__`` comes out with
    ``where`` in front, and so does a ``TypeError`` or ``ValueError``, turned into a
    :class:`ConfigError`.

    Parameters
    ----------
    cls
        A dataclass whose module uses resolvable annotations (defined at module level).
    table
        The parsed table, from :func:`read_toml` or a sub-table of it.
    where
        What the table is, in front of every message: ``"rig.toml: [generators]"``, or
        ``"rig.toml"`` for the top level of the file.

    Returns
    -------
    The dataclass instance.

    Raises
    ------
    ConfigError
        One line that names the table and the key: ``"rig.toml: [generators] unknown key(s)
        baud; known: attempts, ports"``, ``"rig.toml: [generators] attempts must be an
        integer, got 'abc' (str)"``, ``"f.toml: goal 1: missing x (m)"``.
    TypeError
        ``cls`` is not a dataclass or its annotations cannot be resolved (a programming error,
        not a configuration one).
    """
    fields = _fields(cls)
    hints = _hints(cls)
    head = _prefix(where)
    if not isinstance(table, Mapping):
        raise ConfigError(f"{head}must be a table, got {_show(table)}")
    unknown = sorted(str(k) for k in table if k not in fields)
    if unknown:
        raise ConfigError(f"{head}unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(fields))}")
    missing = [f for name, f in fields.items() if name not in table
               and f.default is _MISSING and f.default_factory is _MISSING]
    if missing:
        raise ConfigError(f"{head}missing {', '.join(_with_unit(f) for f in missing)}")
    values = {name: _convert(hints[name], value, where, name, fields[name].metadata)
              for name, value in table.items()}
    try:
        return cls(**values)
    except ConfigError as exc:
        raise ConfigError(_prefixed(where, str(exc))) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{head}{' '.join(str(exc).split())}") from None


def to_table(obj: Any) -> Any:
    """The TOML-ready form of a dataclass instance (or of a value of one), inverse to :func:`from_table`.

    Nested dataclasses become tables, tuples arrays, paths strings; fields whose value is None
    are left out (TOML has no null, and :func:`from_table` then keeps the default).
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            if not f.init:
                continue
            v = getattr(obj, f.name)
            if v is not None:
                out[f.name] = to_table(v)
        return out
    if isinstance(obj, Mapping):
        return {str(k): to_table(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [to_table(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


# ------------------------------------------------------------------------------ helpers
@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    try:
        return get_type_hints(cls)
    except Exception as exc:
        raise TypeError(f"cannot resolve the annotations of {cls.__qualname__}: {exc}") from exc


def _fields(cls: type) -> dict[str, dataclasses.Field]:
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"from_table needs a dataclass, got {cls!r}")
    return {f.name: f for f in dataclasses.fields(cls) if f.init}


def _prefix(where: str) -> str:
    """``where`` ready to stand before a key or a message."""
    if not where:
        return ""
    return f"{where} " if where.endswith((":", "]")) else f"{where}: "


def _prefixed(where: str, message: str) -> str:
    """``message`` after ``where``, the table not named twice when the message starts with it."""
    at = where.find("[")
    if at >= 0 and message.startswith(where[at:]):
        return where[:at] + message
    return _prefix(where) + message


def _subtable(where: str, key: str) -> str:
    """``where`` of the sub-table ``key``: ``"f.toml: [run]"`` -> ``"f.toml: [run.key]"``."""
    if where.endswith("]") and not where.endswith("]]") and "[" in where:
        return f"{where[:-1]}.{key}]"
    return f"{_prefix(where)}[{key}]"


def _with_unit(f: dataclasses.Field) -> str:
    unit = f.metadata.get("unit")
    return f"{f.name} ({unit})" if unit else f.name


def _show(value: Any) -> str:
    r = repr(value)
    if len(r) > 60:
        r = r[:57] + "..."
    return f"{r} ({type(value).__name__})"


def _must(label: str, expected: str, value: Any) -> str:
    return f"{label} must be {expected}, got {_show(value)}"


def _one_of(options: tuple) -> str:
    return "one of " + ", ".join(str(o) for o in options)


def _among_text(options: tuple) -> str:
    return "values among " + ", ".join(str(o) for o in options)


def _among(value: Any, options: tuple) -> bool:
    try:
        return any(value == o and type(value) is type(o) for o in options)
    except Exception:
        return False


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _describe(tp: Any, meta: Mapping[str, Any], plural: bool = False) -> str:
    """What a value of type ``tp`` must be, for messages."""
    origin, args = get_origin(tp), get_args(tp)
    if tp is bool:
        return "booleans (true or false)" if plural else "true or false"
    if tp is int:
        return "integers" if plural else "an integer"
    if tp is float:
        word = "numbers" if plural else "a number"
        return (f"finite {word}" if plural else "a finite number") if meta.get("finite", True) else word
    if tp is str:
        if meta.get("choices"):
            return _among_text(meta["choices"]) if plural else _one_of(meta["choices"])
        return "strings" if plural else "a string"
    if origin is Literal:
        return _among_text(args) if plural else _one_of(args)
    if _is_dataclass_type(tp) or origin in (dict, Mapping) or tp in (dict, Mapping):
        return "tables" if plural else "a table"
    if origin in (list, tuple) or tp in (list, tuple):
        if plural:
            return "arrays"
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(set(args)) == 1:
                return f"an array of {len(args)} {_describe(args[0], meta, True)}"
            return f"an array of {len(args)} ({', '.join(_describe(a, meta) for a in args)})"
        if args:
            return f"an array of {_describe(args[0], meta, True)}"
        return "an array"
    if origin in (Union, types.UnionType):
        parts = [a for a in args if a is not type(None)]
        return " or ".join(_describe(a, meta, plural) for a in parts)
    if tp is Any or tp is object:
        return "anything"
    if tp is Path:
        return "paths" if plural else "a path"
    if tp is type(None):
        return "nothing"
    name = getattr(tp, "__name__", str(tp))
    return f"{name} values" if plural else f"a {name}"


def _check_number(x: float | int, label: str, meta: Mapping[str, Any], original: Any) -> float | int:
    if isinstance(x, float) and meta.get("finite", True) and not math.isfinite(x):
        raise ConfigError(_must(label, "a finite number", original))
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    for key, sign, ok in (("ge", ">=", lambda a, b: a >= b), ("gt", ">", lambda a, b: a > b),
                          ("le", "<=", lambda a, b: a <= b), ("lt", "<", lambda a, b: a < b)):
        if key in meta and not ok(x, meta[key]):
            raise ConfigError(f"{label} must be {sign} {meta[key]:g}{unit}, got {original!r}")
    return x


def _convert(tp: Any, value: Any, where: str, key: str, meta: Mapping[str, Any]) -> Any:
    """``value`` checked against and converted to ``tp``; ``key`` names it in ``where``."""
    label = f"{_prefix(where)}{key}"
    origin, args = get_origin(tp), get_args(tp)

    if tp is Any or tp is object:
        return value
    if tp is type(None):
        if value is None:
            return None
        raise ConfigError(_must(label, "nothing", value))
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return _convert(options[0], value, where, key, meta)
        for a in options:
            try:
                return _convert(a, value, where, key, meta)
            except ConfigError:
                pass
        raise ConfigError(_must(label, _describe(tp, meta), value))
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(_must(label, "true or false", value))
    if tp is int:
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return _check_number(int(value), label, meta, value)
        raise ConfigError(_must(label, "an integer", value))
    if tp is float:
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            try:
                x = float(value)
            except (OverflowError, ValueError):
                raise ConfigError(_must(label, _describe(float, meta), value)) from None
            return _check_number(x, label, meta, value)
        raise ConfigError(_must(label, _describe(float, meta), value))
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(_must(label, "a string", value))
        if meta.get("choices") and not _among(value, meta["choices"]):
            raise ConfigError(_must(label, _one_of(meta["choices"]), value))
        return value
    if origin is Literal:
        if _among(value, args):
            return value
        raise ConfigError(_must(label, _one_of(args), value))
    if _is_dataclass_type(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(_must(label, "a table", value))
        return from_table(tp, value, _subtable(where, key))
    if origin is list or tp is list:
        item = args[0] if args else Any
        if not isinstance(value, (list, tuple)):
            raise ConfigError(_must(label, _describe(tp, meta), value))
        if _is_dataclass_type(item):
            out = []
            for k, v in enumerate(value, 1):
                if isinstance(v, item):
                    out.append(v)
                elif isinstance(v, Mapping):
                    out.append(from_table(item, v, f"{label} {k}"))
                else:
                    raise ConfigError(_must(f"{label} {k}", "a table", v))
            return out
        return [_convert(item, v, where, f"{key} item {k}", meta) for k, v in enumerate(value, 1)]
    if origin is tuple or tp is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(_must(label, _describe(tp, meta), value))
        if not args:
            return tuple(value)
        if args[-1] is Ellipsis:
            return tuple(_convert(args[0], v, where, f"{key} item {k}", meta) for k, v in enumerate(value, 1))
        if len(value) != len(args):
            raise ConfigError(_must(label, _describe(tp, meta), value))
        return tuple(_convert(a, v, where, f"{key} item {k}", meta)
                     for k, (a, v) in enumerate(zip(args, value), 1))
    if origin in (dict, Mapping) or tp in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ConfigError(_must(label, "a table", value))
        kt, vt = args if len(args) == 2 else (str, Any)
        return {_convert(kt, k, where, f"{key} key", {}): _convert(vt, v, where, f"{key}.{k}", meta)
                for k, v in value.items()}
    if tp is Path:
        if isinstance(value, (str, Path)):
            return Path(value)
        raise ConfigError(_must(label, "a path", value))
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise ConfigError(_must(label, _describe(tp, meta), value))
    raise TypeError(f"{label}: from_table cannot check values of type {tp!r}")
