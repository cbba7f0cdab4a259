"""The configuration loader: TOML tables into validated dataclasses, one exception family."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import acouman.errors as errors
from acouman.config import (
    CONTROLLERS,
    GENERATOR_KINDS,
    MODES,
    PARAMETER_SETS,
    SHAPING,
    TASKS,
    Controller,
    GeneratorKind,
    Mode,
    ParameterSet,
    Shaping,
    Task,
    choice,
    from_table,
    read_toml,
    setting,
    to_table,
)
from acouman.control.assembly import Formation, PlannerConfig, load_formation
from acouman.errors import AcoumanError, ConfigError
from acouman.simrig.contact import ContactConfig

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ------------------------------------------------------------------------------ dataclasses under test
@dataclass
class Plant:
    drag: float = setting(1.0, gt=0, unit="1/s")
    gains: tuple[float, float] = (1.0, 2.0)


@dataclass
class Run:
    ports: list[str] = field(default_factory=list)
    mode: Mode = "amplitude"
    objects: int = setting(1, ge=1, le=8)
    period: float | None = setting(None, gt=0, unit="s")
    offset: float = setting(0.0, finite=False)
    weights: list[float] = field(default_factory=list)
    verbose: bool = False
    controller: str = setting("lqr", choices=CONTROLLERS)
    plant: Plant = field(default_factory=Plant)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode == "gradient" and self.controller == "mpc":
            raise ConfigError("mode gradient needs controller lqr")


@dataclass(frozen=True)
class Point:
    x: float = setting(unit="m")
    y: float = setting(unit="m")
    label: str | None = None


@dataclass
class Path2:
    points: list[Point] = field(default_factory=list)
    closed: bool = False


@dataclass
class Fragile:
    n: int = 1

    def __post_init__(self) -> None:
        if self.n < 0:
            raise ValueError("n must be\nnon-negative")
        if self.n > 100:
            raise TypeError("n too large")


@dataclass
class Tagged:
    n: int = 1

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ConfigError("[tagged] n must be positive")


def _message(cls, table, where="rig.toml: [run]") -> str:
    with pytest.raises(ConfigError) as e:
        from_table(cls, table, where)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


# ------------------------------------------------------------------------------ ordinary error paths
def test_defaults_and_conversions():
    table = {"ports": ["/dev/ttyUSB0"], "period": 20, "weights": [1, 2.5], "plant": {"gains": [3, 4]}}
    r = from_table(Run, table, "rig.toml: [run]")
    assert r.ports == ["/dev/ttyUSB0"] and r.period == 20.0 and isinstance(r.period, float)
    assert r.weights == [1.0, 2.5] and all(isinstance(w, float) for w in r.weights)
    assert r.plant == Plant(1.0, (3.0, 4.0)) and isinstance(r.plant.gains, tuple)
    assert from_table(Run, {}) == Run()


def test_unknown_keys_are_listed_with_the_known_ones():
    msg = _message(Plant, {"drag": 1.0, "colour": "red", "baud": 9600}, "rig.toml: [plant]")
    assert msg == "rig.toml: [plant] unknown key(s) baud, colour; known: drag, gains"
    assert _message(Plant, {"x": 1}, "rig.toml").startswith("rig.toml: unknown key(s) x;")


def test_missing_keys_are_named_with_their_units():
    assert _message(Point, {"y": 0.0}, "f.toml: [point]") == "f.toml: [point] missing x (m)"
    assert _message(Point, {}, "f.toml: [point]") == "f.toml: [point] missing x (m), y (m)"


@pytest.mark.parametrize("key, value, expected", [
    ("objects", True, "objects must be an integer, got True (bool)"),
    ("objects", 2.0, "objects must be an integer, got 2.0 (float)"),
    ("objects", "3", "objects must be an integer, got '3' (str)"),
    ("period", "abc", "period must be a finite number, got 'abc' (str)"),
    ("period", True, "period must be a finite number, got True (bool)"),
    ("period", math.nan, "period must be a finite number, got nan (float)"),
    ("period", -math.inf, "period must be a finite number, got -inf (float)"),
    ("verbose", 1, "verbose must be true or false, got 1 (int)"),
    ("mode", "phase", "mode must be one of amplitude, gradient, got 'phase' (str)"),
    ("mode", 1, "mode must be one of amplitude, gradient, got 1 (int)"),
    ("controller", "pid", "controller must be one of lqr, mpc, got 'pid' (str)"),
    ("controller", 3, "controller must be a string, got 3 (int)"),
    ("ports", "/dev/x", "ports must be an array of strings, got '/dev/x' (str)"),
    ("ports", ["/dev/x", 3], "ports item 2 must be a string, got 3 (int)"),
    ("weights", [1.0, "w"], "weights item 2 must be a finite number, got 'w' (str)"),
    ("weights", "1, 2", "weights must be an array of finite numbers, got '1, 2' (str)"),
    ("plant", 3, "plant must be a table, got 3 (int)"),
    ("plant", "fast", "plant must be a table, got 'fast' (str)"),
    ("extra", [1], "extra must be a table, got [1] (list)"),
])
def test_wrong_types_give_one_line_naming_the_key(key, value, expected):
    assert _message(Run, {key: value}) == f"rig.toml: [run] {expected}"


def test_bounds_from_field_metadata():
    assert _message(Run, {"objects": 0}) == "rig.toml: [run] objects must be >= 1, got 0"
    assert _message(Run, {"objects": 9}) == "rig.toml: [run] objects must be <= 8, got 9"
    assert _message(Run, {"period": 0}) == "rig.toml: [run] period must be > 0 s, got 0"
    assert _message(Plant, {"drag": -1.0}, "rig.toml: [plant]") == (
        "rig.toml: [plant] drag must be > 0 1/s, got -1.0")


def test_nan_only_where_the_field_allows_it():
    assert math.isnan(from_table(Run, {"offset": math.nan}).offset)
    assert from_table(Run, {"offset": math.inf}).offset == math.inf
    assert "finite" in _message(Plant, {"gains": [1.0, math.nan]})


def test_optional_values():
    assert from_table(Run, {"period": None}).period is None
    assert from_table(Point, {"x": 1, "y": 2, "label": None}).label is None
    assert from_table(Point, {"x": 1, "y": 2, "label": "a"}).label == "a"
    assert _message(Point, {"x": 1, "y": 2, "label": 5}, "f.toml") == (
        "f.toml: label must be a string, got 5 (int)")


def test_tuples_need_their_length():
    assert _message(Plant, {"gains": [1.0]}, "rig.toml: [plant]") == (
        "rig.toml: [plant] gains must be an array of 2 finite numbers, got [1.0] (list)")
    assert _message(Plant, {"gains": [1, 2, 3]}, "rig.toml: [plant]").endswith("got [1, 2, 3] (list)")


def test_nested_tables_extend_where():
    assert _message(Run, {"plant": {"drag": "x"}}, "run.toml: [run]") == (
        "run.toml: [run.plant] drag must be a finite number, got 'x' (str)")
    assert _message(Run, {"plant": {"spin": 1}}, "run.toml").startswith(
        "run.toml: [plant] unknown key(s) spin;")
    assert _message(Run, {"plant": {"drag": 0}}, "").startswith("[plant] drag must be > 0")
    inst = Plant(2.0)
    assert from_table(Run, {"plant": inst}).plant is inst


def test_arrays_of_tables_name_the_item():
    p = from_table(Path2, {"points": [{"x": 0, "y": 1}, {"x": 2, "y": 3, "label": "b"}]}, "p.toml")
    assert p.points == [Point(0.0, 1.0), Point(2.0, 3.0, "b")]
    one = {"x": 0, "y": 1}
    assert _message(Path2, {"points": [one, {"x": 0}]}, "p.toml") == "p.toml: points 2: missing y (m)"
    assert _message(Path2, {"points": [one, 7]}, "p.toml") == "p.toml: points 2 must be a table, got 7 (int)"
    assert _message(Path2, {"points": {"x": 0}}, "p.toml") == (
        "p.toml: points must be an array of tables, got {'x': 0} (dict)")


def test_post_init_errors_are_prefixed_and_never_escape_as_other_types():
    assert _message(Run, {"mode": "gradient", "controller": "mpc"}) == (
        "rig.toml: [run] mode gradient needs controller lqr")
    assert _message(Fragile, {"n": -1}, "f.toml") == "f.toml: n must be non-negative"
    assert _message(Tagged, {"n": 0}, "rig.toml: [tagged]") == "rig.toml: [tagged] n must be positive"
    assert _message(Fragile, {"n": 101}, "f.toml") == "f.toml: n too large"


def test_table_must_be_a_mapping_and_cls_a_dataclass():
    assert _message(Plant, [1, 2], "rig.toml: [plant]") == (
        "rig.toml: [plant] must be a table, got [1, 2] (list)")
    with pytest.raises(TypeError, match="needs a dataclass"):
        from_table(dict, {})


def test_choice_helper_and_the_choice_sets():
    assert choice("mode", "gradient", MODES) == "gradient"
    assert choice("controller", "lqr", Controller) == "lqr"
    with pytest.raises(ConfigError, match=r"^\[run\] mode must be one of amplitude, gradient, got 'x'"):
        choice("[run] mode", "x", Mode)
    with pytest.raises(ConfigError, match="got 1 \\(int\\)"):
        choice("flag", 1, (True, False))
    for alias, values in ((Mode, MODES), (Controller, CONTROLLERS), (GeneratorKind, GENERATOR_KINDS),
                          (Task, TASKS), (Shaping, SHAPING), (ParameterSet, PARAMETER_SETS)):
        assert get_args(alias) == values and len(set(values)) == len(values)
    from acouman.models import SPHERE_PARAMETERS

    assert tuple(SPHERE_PARAMETERS) == PARAMETER_SETS


def test_to_table_round_trip():
    r = Run(ports=["a"], period=2.0, plant=Plant(3.0, (1.0, 5.0)), extra={"k": [1, 2]})
    t = to_table(r)
    assert t["plant"] == {"drag": 3.0, "gains": [1.0, 5.0]} and "period" in t
    assert "period" not in to_table(Run())
    assert from_table(Run, t) == r


def test_read_toml_errors(tmp_path):
    with pytest.raises(ConfigError, match="rig config '.*nope.toml' does not exist"):
        read_toml(tmp_path / "nope.toml", "rig config")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [1,\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        read_toml(bad)
    bad.write_bytes(b"a = '\xff\xfe'\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        read_toml(bad)


def test_planner_and_contact_configs_from_tables():
    assert from_table(PlannerConfig, {"cv": 0.5, "dwell": 4}, "[planner]") == PlannerConfig(cv=0.5, dwell=4)
    assert _message(PlannerConfig, {"cvv": 0.5}, "run.toml: [planner]").startswith(
        "run.toml: [planner] unknown key(s) cvv; known: assignment, ca, clearance_pairs, cr, cv,")
    assert _message(PlannerConfig, {"wait_for": "some"}, "[planner]") == (
        "[planner] wait_for must be one of neighbours, all, first, got 'some' (str)")
    assert _message(PlannerConfig, {"cv": 2}, "[planner]") == "[planner] cv must be in (0, 1), got 2.0"
    assert _message(ContactConfig, {"samples": 2.5}, "[contact]") == (
        "[contact] samples must be an integer, got 2.5 (float)")
    assert from_table(ContactConfig, {"adhesion": 0}, "[contact]").adhesion == 0.0


def test_the_exception_family_lives_in_errors():
    from acouman.codegen import CodegenError
    from acouman.codegen.pipeline import CodegenError as pipeline_error
    from acouman.control.identify import IdentificationError
    from acouman.runtime.generators import GeneratorError
    from acouman.runtime.positions import PositionSourceError
    from acouman.runtime.vision import VisionError

    for cls in (GeneratorError, VisionError, PositionSourceError, IdentificationError, CodegenError):
        assert getattr(errors, cls.__name__) is cls and cls.__name__ in errors.__all__
        assert issubclass(cls, AcoumanError) and cls.__module__ == "acouman.errors" and cls.__doc__
    assert pipeline_error is CodegenError
    for name in errors.__all__:
        assert issubclass(getattr(errors, name), AcoumanError)


# ------------------------------------------------------------------------------ formation files
GOOD = """name = "t"
[[goal]]
x = 0.0116667
y = 0.0
theta_deg = 0
[[goal]]
x = -0.0116667
y = 0.0
theta = 3.141592653589793
"""


def _formation_error(tmp_path: Path, text: str) -> str:
    p = tmp_path / "f.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_formation(p)
    msg = str(e.value)
    assert msg.startswith(str(p)) and "\n" not in msg
    return msg.removeprefix(str(p))


@pytest.mark.parametrize("text, message", [
    (GOOD.replace("x = 0.0116667\n", ""), ": goal 1: missing x (m)"),
    (GOOD.replace("theta_deg = 0\n", ""), ": goal 1: give exactly one of theta (rad) and theta_deg"),
    (GOOD.replace('name = "t"', 'name = 3'), ": name must be a string, got 3 (int)"),
    (GOOD.replace('name = "t"', 'tolerance = nan'), ": tolerance must be a finite number, got nan (float)"),
    (GOOD.replace('name = "t"', 'name = "t"\ntolerance = 0.01'), "formation 't': tolerance must be in"),
    (GOOD.replace('name = "t"', 'name = "t"\ngoal = 3'), "not valid TOML"),
    ('goal = 3\n', ": goal must be an array of tables, got 3 (int)"),
    ('goal = [3]\n', ": goal 1 must be a table, got 3 (int)"),
    ('goal = []\n', ": no [[goal]] tables (one per object)"),
    (GOOD.replace("theta_deg = 0", 'theta_deg = 0\nname = "a"').replace("theta = 3", 'name = "a"\ntheta = 3'),
     ": goal names must be unique"),
    (GOOD + "[triangle]\nbase = true\n", ": [triangle] base must be a finite number, got True (bool)"),
    (GOOD + "[triangle]\nwidth = 0.02\n", ": [triangle] unknown key(s) width; known: base, height"),
    (GOOD + "[triangle]\nbase = 0.2\n", ": [triangle] triangle base and height must be in (0, 100 mm)"),
    ('triangle = 5\n' + GOOD, ": triangle must be a table, got 5 (int)"),
    (GOOD.replace("y = 0.0\ntheta_deg", "y = [0.0]\ntheta_deg"),
     ": goal 1: y must be a finite number, got [0.0] (list)"),
])
def test_formation_file_errors(tmp_path, text, message):
    assert message in _formation_error(tmp_path, text)


def test_formation_values_and_override(tmp_path):
    p = tmp_path / "f.toml"
    p.write_text(GOOD.replace('name = "t"\n', "waiting_distance = 0.010\n") + "[triangle]\nbase = 0.030\n")
    f = load_formation(p)
    assert f.name == "f" and f.names == ["T1", "T2"] and f.waiting_distance == 0.010
    assert f.goals[1, 2] == pytest.approx(math.pi) and f.goals[0, 2] == 0.0
    assert load_formation(p, waiting_distance=0.011).waiting_distance == 0.011
    with pytest.raises(ConfigError, match="waiting_distance must be in"):
        load_formation(p, waiting_distance=math.nan)


# ------------------------------------------------------------------------------ property-based
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        items = (f"{json.dumps(k, ensure_ascii=False)} = {_toml_value(x)}" for k, x in v.items())
        return "{" + ", ".join(items) + "}"
    raise TypeError(type(v))


def _toml_text(table: dict[str, Any]) -> str:
    return "".join(f"{json.dumps(k, ensure_ascii=False)} = {_toml_value(v)}\n" for k, v in table.items())


def _same(a: Any, b: Any) -> bool:
    """Equal, NaN equal to NaN, arrays and tuples alike."""
    if isinstance(a, float) or isinstance(b, float):
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b))
        return numbers and ((math.isnan(a) and math.isnan(b)) or a == b)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def _covers(full: Any, part: Any) -> bool:
    """``part`` is ``full`` with some keys of its tables left out."""
    if isinstance(full, dict) and isinstance(part, dict):
        return all(k in full and _covers(full[k], v) for k, v in part.items())
    return _same(full, part)


TEXT = st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), max_size=8)
SCALARS = st.integers(-2**63, 2**63 - 1) | st.floats() | TEXT | st.booleans()
ANY = st.recursive(SCALARS, lambda inner: (st.lists(inner, max_size=3)
                                          | st.dictionaries(TEXT, inner, max_size=3)), max_leaves=8)
FINITE = st.floats(-1e6, 1e6, allow_nan=False) | st.integers(-1000, 1000)

VALID_PLANT = st.fixed_dictionaries({}, optional={"drag": st.floats(1e-3, 1e3) | st.integers(1, 100),
                                                  "gains": st.tuples(FINITE, FINITE).map(list)})
VALID_RUN = st.fixed_dictionaries({}, optional={
    "ports": st.lists(TEXT, max_size=3),
    "mode": st.sampled_from(["amplitude"]),
    "objects": st.integers(1, 8),
    "period": st.floats(1e-3, 1e3),
    "offset": st.floats(allow_nan=True, allow_infinity=True),
    "weights": st.lists(FINITE, max_size=3),
    "verbose": st.booleans(),
    "controller": st.sampled_from(CONTROLLERS),
    "plant": VALID_PLANT,
    "extra": st.dictionaries(TEXT, SCALARS, max_size=3),
})


@st.composite
def _mutated(draw, valid: st.SearchStrategy, keys: list[str]) -> dict[str, Any]:
    """A valid table with some values replaced by anything and some unknown or known keys added."""
    table = dict(draw(valid))
    for k in list(table):
        if draw(st.integers(0, 7)) == 0:
            table[k] = draw(ANY)
    for _ in range(draw(st.sampled_from([0, 0, 0, 1, 2]))):
        table[draw(st.sampled_from(keys) | TEXT)] = draw(ANY)
    return table


RUN_KEYS = ["ports", "mode", "objects", "period", "offset", "weights", "verbose", "controller", "plant",
            "extra"]


@FAST
@given(_mutated(VALID_RUN, RUN_KEYS) | st.dictionaries(st.sampled_from(RUN_KEYS) | TEXT, ANY, max_size=4))
def test_any_table_gives_a_run_or_a_config_error(table):
    try:
        run = from_table(Run, table, "rig.toml: [run]")
    except ConfigError as exc:
        assert str(exc).startswith("rig.toml: [run") and "\n" not in str(exc)
        event("ConfigError")
        return
    event("loaded")
    assert isinstance(run, Run) and isinstance(run.plant, Plant)
    assert _same(to_table(from_table(Run, to_table(run))), to_table(run))


@FAST
@given(_mutated(VALID_PLANT, ["drag", "gains"]) | ANY)
def test_any_value_gives_a_plant_or_a_config_error(table):
    try:
        plant = from_table(Plant, table, "rig.toml: [plant]")
    except ConfigError:
        event("ConfigError")
        return
    event("loaded")
    assert plant.drag > 0 and len(plant.gains) == 2 and all(math.isfinite(g) for g in plant.gains)


@FAST
@given(VALID_RUN)
def test_valid_tables_round_trip_through_toml(tmp_path_factory, table):
    run = from_table(Run, table, "rig.toml: [run]")
    assert _covers(to_table(run), table)
    p = tmp_path_factory.getbasetemp() / "run.toml"
    p.write_text(_toml_text(to_table(run)), encoding="utf-8")
    again = from_table(Run, read_toml(p), "run.toml")
    assert _same(to_table(again), to_table(run))


@FAST
@given(_mutated(st.fixed_dictionaries({}, optional={"cv": st.floats(0.01, 0.99), "dwell": st.integers(1, 9),
                                                    "wait_for": st.sampled_from(["all", "neighbours"])}),
                ["cv", "ca", "cr", "dwell", "repulsion", "wait_for", "swirl", "turn_when_clear"]))
def test_any_planner_table_gives_a_planner_or_a_config_error(table):
    try:
        cfg = from_table(PlannerConfig, table, "[planner]")
    except ConfigError:
        event("ConfigError")
        return
    event("loaded")
    assert isinstance(cfg, PlannerConfig) and from_table(PlannerConfig, to_table(cfg)) == cfg


GOAL = st.fixed_dictionaries({"x": st.floats(-0.03, 0.03), "y": st.floats(-0.03, 0.03)},
                             optional={"name": TEXT}).flatmap(
    lambda g: st.just({**g, "theta": 0.0}) | st.floats(-360, 360).map(lambda d: {**g, "theta_deg": d}))
FORMATION = st.fixed_dictionaries(
    {"goal": st.lists(GOAL, min_size=1, max_size=3)},
    optional={"name": TEXT, "waiting_distance": st.floats(0.001, 0.03), "tolerance": st.floats(1e-4, 0.004),
              "half_width": st.floats(0.02, 0.1),
              "triangle": st.fixed_dictionaries({}, optional={"base": st.floats(0.005, 0.04),
                                                              "height": st.floats(0.005, 0.04)})})
FORMATION_KEYS = ["name", "waiting_distance", "tolerance", "half_width", "triangle", "goal"]


@st.composite
def _formation_table(draw) -> dict[str, Any]:
    table = draw(_mutated(FORMATION, FORMATION_KEYS))
    if isinstance(table.get("goal"), list):
        keys = ["x", "y", "theta", "theta_deg", "name"]
        mutate = [isinstance(g, dict) and draw(st.booleans()) for g in table["goal"]]
        table["goal"] = [draw(_mutated(st.just(g), keys)) if m else g for g, m in zip(table["goal"], mutate)]
    return table


@FAST
@given(_formation_table())
def test_any_formation_file_gives_a_formation_or_a_config_error(tmp_path_factory, table):
    p = tmp_path_factory.getbasetemp() / "formation.toml"
    p.write_text(_toml_text(table), encoding="utf-8")
    try:
        f = load_formation(p)
    except ConfigError as exc:
        assert str(exc).startswith(str(p)) and "\n" not in str(exc)
        event("ConfigError")
        return
    event("loaded")
    assert isinstance(f, Formation) and f.n == len(table["goal"])
    for g, pose, name in zip(table["goal"], f.goals, f.names):
        th = g["theta"] if "theta" in g else math.radians(g["theta_deg"])
        assert _same([float(g["x"]), float(g["y"]), float(th)], pose.tolist())
        assert name == g.get("name", name)


@FAST
@given(st.lists(TEXT, min_size=2, max_size=2, unique=True), st.booleans(), st.floats(-0.002, 0.002),
       st.floats(0.008, 0.014), st.floats(1e-4, 0.001))
def test_valid_formation_files_load(tmp_path_factory, names, degrees, dy, waiting, tolerance):
    goals = [{"name": names[0], "x": 0.0116667, "y": dy}, {"name": names[1], "x": -0.0116667, "y": dy}]
    for g, th in zip(goals, (0.0, math.pi)):
        g.update({"theta_deg": math.degrees(th)} if degrees else {"theta": th})
    p = tmp_path_factory.getbasetemp() / "valid.toml"
    text = _toml_text({"waiting_distance": waiting, "tolerance": tolerance, "goal": goals})
    p.write_text(text, encoding="utf-8")
    f = load_formation(p)
    assert f.names == names and f.waiting_distance == waiting and f.tolerance == tolerance
    assert f.goals[:, :2].tolist() == [[0.0116667, dy], [-0.0116667, dy]]
    assert f.goals[:, 2] == pytest.approx([0.0, math.pi]) and len(f.contacts) == 1
