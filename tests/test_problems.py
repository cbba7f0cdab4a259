"""Criteria: registration, symbolic derivatives, generated Python, problem validation."""

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from acouman.array import GRADIENT_CAP
from acouman.errors import (
    AmplitudeCapError,
    CriterionDefinitionError,
    InputError,
    UnknownCriterionError,
    UnreachableTargetError,
)
from acouman.problems import (
    BUILTIN_CRITERIA,
    FieldProblem,
    TargetSpec,
    criteria,
    criterion,
    get_criterion,
    load_criteria_file,
    unregister,
)
from acouman.problems.pyfunc import python_function

from .conftest import GRADIENT_CEILING_PA, TOL_PROBLEMS, TOL_SOLVERS, random_plane_points

ROOT = Path(__file__).resolve().parents[1]


def targets_for(name, rng, n):
    c = get_criterion(name)
    T = np.zeros((n, c.n_targets))
    for j, t in enumerate(c.targets):
        if t.kind == "amplitude":
            T[:, j] = rng.uniform(1200, 2400, n)
        elif t.kind in ("gradient_x", "gradient_y"):
            T[:, j] = rng.uniform(-5e8, 5e8, n)
        else:
            T[:, j] = rng.uniform(*(t.bench_range or (0.5, 1.5)), n)
    return T


def test_builtin_criteria_are_registered():
    assert set(BUILTIN_CRITERIA) <= set(criteria())
    assert get_criterion("local_max").n_residuals == 3
    assert get_criterion("true_max").n_residuals == 4
    assert get_criterion("gradient").target_names == ("gx", "gy")
    assert get_criterion("gradient").n_residuals == 3


@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
def test_phase_jacobian_matches_finite_differences(name, array16, rng):
    pts = random_plane_points(rng, 3)
    pb = FieldProblem(name, array16, pts, targets_for(name, rng, 3))
    phi = rng.uniform(0, 2 * np.pi, array16.n)
    r, J = pb.residual_and_jacobian(phi)
    h = 1e-6
    for i in rng.choice(array16.n, 6, replace=False):
        e = np.zeros(array16.n)
        e[i] = h
        fd = (pb.residual(phi + e) - pb.residual(phi - e)) / (2 * h)
        scale = max(np.abs(J).max(), TOL_PROBLEMS["scale_floor"])
        assert np.abs(fd - J[:, i]).max() <= TOL_PROBLEMS["jacobian_fd"] * scale


@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
def test_feature_jacobian_of_casadi_matches_finite_differences(name, rng):
    c = get_criterion(name)
    f = c.point_function()
    feats = rng.normal(size=2 * c.n_features) * 1000
    tg = targets_for(name, rng, 1)[0]
    opts = c.option_values()
    k = 732.7
    r0, J = (np.asarray(v) for v in f(feats, tg, opts, k))
    h = 1e-3
    for i in range(2 * c.n_features):
        e = np.zeros_like(feats)
        e[i] = h
        fd = (np.asarray(f(feats + e, tg, opts, k)[0]) - np.asarray(f(feats - e, tg, opts, k)[0])) / (2 * h)
        scale = max(np.abs(J).max(), TOL_PROBLEMS["scale_floor"])
        assert np.abs(fd[:, 0] - J[:, i]).max() <= TOL_PROBLEMS["feature_jacobian_fd"] * scale


@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
def test_python_and_casadi_backends_agree(name, array16, rng):
    pts = random_plane_points(rng, 4)
    T = targets_for(name, rng, 4)
    a = FieldProblem(name, array16, pts, T, backend="python")
    b = FieldProblem(name, array16, pts, T, backend="casadi")
    phi = rng.uniform(0, 2 * np.pi, array16.n)
    ra, Ja = a.residual_and_jacobian(phi)
    rb, Jb = b.residual_and_jacobian(phi)
    assert np.allclose(ra, rb, rtol=TOL_PROBLEMS["backend_equal"], atol=TOL_PROBLEMS["backend_equal_abs"])
    assert np.allclose(Ja, Jb, rtol=TOL_PROBLEMS["backend_equal"],
                       atol=TOL_PROBLEMS["backend_equal_abs"] * np.abs(Ja).max())


def test_generated_python_covers_the_sx_operations(rng):
    x = ca.SX.sym("x", 3)
    y = ca.SX.sym("y")
    exprs = [
        ca.sin(x[0]) * ca.cos(x[1]) + ca.tan(x[2] / 4), ca.exp(x[0] / 3) - ca.log(1 + x[1] ** 2),
        ca.fmin(x[0], x[1]) + ca.fmax(x[1], x[2]), ca.atan2(x[0], x[1]) + ca.fabs(x[2]),
        ca.sqrt(1 + x[0] ** 2) / y, x[0] ** y, ca.if_else(x[0] > x[1], x[2], 0),
        ca.tanh(x[0]) + ca.sinh(x[1] / 5) + ca.cosh(x[2] / 5), ca.sign(x[0]) * ca.erf(x[1]),
        ca.asin(ca.tanh(x[0])) + ca.acos(ca.tanh(x[1])) + ca.atan(x[2]),
        ca.floor(x[0]) + ca.ceil(x[1]) + 1 / x[2] - x[1] * 2, ca.constpow(x[0], 3) + x[1] ** 2,
    ]
    f = ca.Function("f", [x, y], [ca.vertcat(*exprs), ca.jacobian(ca.vertcat(*exprs), x)])
    pf = python_function(f)
    for _ in range(20):
        xv = rng.normal(size=3)
        yv = [float(rng.uniform(1.5, 2.5))]
        xv[0] = abs(xv[0]) + 0.1  # keep x**y real
        ref = [np.array(o.nonzeros()) for o in f(xv, yv)]
        got = pf(xv.tolist(), yv)
        for g, r in zip(got, ref):
            assert np.allclose(g, r, rtol=TOL_PROBLEMS["pyfunc_ops"], atol=TOL_PROBLEMS["pyfunc_ops"])


class TestRegistration:
    def teardown_method(self):
        for n in ("t_ok", "t_bad"):
            unregister(n)

    def test_a_new_criterion_in_a_few_lines(self, array16):
        @criterion("t_ok", features=("p",), targets=[TargetSpec("amplitude", "Pa", "amplitude")],
                   options={"scale": 2.0})
        def t_ok(f, t, o):
            """Half the amplitude."""
            return (o.scale**2 * f.abs2 - t.amplitude**2) / t.amplitude**2

        c = get_criterion("t_ok")
        assert c.doc == "Half the amplitude." and c.option_names == ("scale",)
        pb = FieldProblem("t_ok", array16, [[0, 0, 0.075]], [1000.0])
        from acouman.solvers import solve_lm

        sol = solve_lm(pb)
        assert sol.success and sol.amplitudes[0] == pytest.approx(500.0, rel=TOL_SOLVERS["target_met"])

    @pytest.mark.parametrize(
        "kwargs, body, message",
        [
            ({"features": ("p", "pq")}, lambda f, t, o: f.abs2, "unknown features"),
            ({"features": ("px",)}, lambda f, t, o: f.px.abs2, "must include feature 'p'"),
            ({"features": ("p",)}, lambda f, t, o: f.dabs2("x"), "declares only"),
            ({"features": ("p",)}, lambda f, t, o: f.abs2 * ca.SX.sym("free"), "not a function"),
            ({"features": ("p",)}, lambda f, t, o: [], "no residual"),
            ({"features": ("p",)}, lambda f, t, o: 1 / 0, "failed on symbolic input"),
            ({"features": ("p",), "options": {"w": float("nan")}}, lambda f, t, o: f.abs2, "not finite"),
            ({"features": ("p",), "targets": ["a", "a"]}, lambda f, t, o: f.abs2, "repeats"),
            ({"features": ("p",), "targets": [TargetSpec("gx", kind="gradient_x")]},
             lambda f, t, o: f.abs2, "pair"),
        ],
    )
    def test_bad_declarations_are_refused(self, kwargs, body, message):
        kwargs = {"targets": [], **kwargs}
        with pytest.raises(CriterionDefinitionError, match=message):
            criterion("t_bad", **kwargs)(body)
        assert "t_bad" not in criteria()

    def test_duplicate_name_is_refused(self):
        with pytest.raises(CriterionDefinitionError, match="already registered"):
            criterion("amplitude", features=("p",), targets=[])(lambda f, t, o: f.abs2)

    def test_unknown_criterion_and_option(self, array16):
        with pytest.raises(UnknownCriterionError, match="registered: "):
            get_criterion("nope")
        with pytest.raises(CriterionDefinitionError, match="no option 'zz'"):
            FieldProblem("local_max", array16, [[0, 0, 0.075]], [2000], options={"zz": 1})


def test_example_criterion_file_registers_and_solves(array16):
    names = load_criteria_file(ROOT / "examples" / "custom_criterion.py")
    assert names == ["level_and_slope"]
    try:
        from acouman.solvers import solve_lm

        pb = FieldProblem("level_and_slope", array16, [[0.01, 0, 0.075]], [[1500.0, 3e8, 0.0]])
        sol = solve_lm(pb)
        assert sol.success
        assert sol.amplitudes[0] == pytest.approx(1500.0, rel=TOL_SOLVERS["target_met"])
        assert np.allclose(sol.gradients[0], [3e8, 0.0], atol=TOL_SOLVERS["target_met"] * GRADIENT_CAP)
    finally:
        unregister("level_and_slope")


def test_gradient_criterion_keeps_the_amplitude_under_the_ceiling(array16):
    """Bare (3.8) reaches about 3.7 kPa on the case of figure 3.3; the ceiling keeps it safe."""
    from acouman.field import focus_phases
    from acouman.solvers import solve_lm

    pt, g = [[0, 0, 0.075]], [[-7e8, -7e8]]
    start = focus_phases(array16, [[-0.0014, -0.0014, 0.075]])  # a full-power focus beside the point
    bare = solve_lm(FieldProblem("gradient", array16, pt, g, options={"ceiling": 1e9}), start)
    safe = solve_lm(FieldProblem("gradient", array16, pt, g), start)
    assert bare.success and safe.success
    assert bare.amplitudes[0] > 2500 and any("exceeds the 2500 Pa cap" in w for w in bare.warnings)
    assert safe.amplitudes[0] <= GRADIENT_CEILING_PA * (1 + TOL_SOLVERS["solve_residual"])
    assert not any("cap" in w for w in safe.warnings)
    assert np.allclose(safe.gradients[0], [-7e8, -7e8], rtol=TOL_SOLVERS["target_met"])


def test_bad_criteria_files(tmp_path):
    with pytest.raises(CriterionDefinitionError, match="does not exist"):
        load_criteria_file(tmp_path / "none.py")
    broken = tmp_path / "broken.py"
    broken.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(CriterionDefinitionError, match="boom"):
        load_criteria_file(broken)
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    with pytest.raises(CriterionDefinitionError, match="registered no new criterion"):
        load_criteria_file(empty)


class TestValidation:
    def test_amplitude_cap(self, array16):
        with pytest.raises(AmplitudeCapError, match="2500 Pa cap"):
            FieldProblem("local_max", array16, [[0, 0, 0.075]], [2500.5])
        FieldProblem("local_max", array16, [[0, 0, 0.075]], [2500.0])  # the cap itself is allowed

    def test_gradient_bound(self, array16):
        with pytest.raises(AmplitudeCapError, match="3.19"):
            FieldProblem("gradient", array16, [[0, 0, 0.075]], [[8e8, 8e8]])

    def test_unreachable_points(self, array16):
        with pytest.raises(UnreachableTargetError, match="metres"):
            FieldProblem("amplitude", array16, [[0, 0, 75.0]], [2000])
        with pytest.raises(UnreachableTargetError, match="behind"):
            FieldProblem("amplitude", array16, [[0, 0, -0.05]], [2000])
        with pytest.raises(UnreachableTargetError, match="reachable"):
            FieldProblem("amplitude", array16, [[0.5, 0, 0.075]], [2000])

    def test_spacing_nan_and_shapes(self, array16):
        with pytest.raises(InputError, match="1 mm apart"):
            FieldProblem("amplitude", array16, [[0, 0, 0.075], [0.0005, 0, 0.075]], [2000, 2000])
        with pytest.raises(InputError, match="NaN"):
            FieldProblem("amplitude", array16, [[0, np.nan, 0.075]], [2000])
        with pytest.raises(InputError, match="NaN"):
            FieldProblem("amplitude", array16, [[0, 0, 0.075]], [math.nan])
        with pytest.raises(InputError, match="2 target"):
            FieldProblem("gradient", array16, [[0, 0, 0.075]], [1e8])
        with pytest.raises(InputError, match="positive"):
            FieldProblem("amplitude", array16, [[0, 0, 0.075]], [-5])

    def test_targets_by_name(self, array16):
        pb = FieldProblem("gradient", array16, [[0, 0, 0.075]], {"gx": 1e8, "gy": -2e8})
        assert pb.targets.tolist() == [[1e8, -2e8]]
        with pytest.raises(InputError, match="missing"):
            FieldProblem("gradient", array16, [[0, 0, 0.075]], {"gx": 1e8})
