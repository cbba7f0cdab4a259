"""LM with the kernel trick and the BFGS baseline, cross-validated against reference solvers."""

import numpy as np
import pytest

from acouman.array import GRADIENT_CAP
from acouman.errors import InputError
from acouman.field import field_values, local_maximum
from acouman.phases import degrees_to_phases, quantise_phases
from acouman.problems import BUILTIN_CRITERIA, FieldProblem
from acouman.solvers import (
    damped_step,
    lm_step,
    solve,
    solve_bfgs,
    solve_least_squares,
    solve_lm,
)

from .conftest import TOL_SOLVERS, random_plane_points
from .test_problems import targets_for


def achieved_matches_targets(sol, tol=TOL_SOLVERS["achieved"]):
    """Check the achieved field against the targets in physical units."""
    for name, vals in sol.targets.items():
        if name == "amplitude":
            assert np.allclose(sol.amplitudes, vals, rtol=tol)
        if name == "gx":
            assert np.allclose(sol.gradients[:, 0], vals, atol=tol * GRADIENT_CAP)
        if name == "gy":
            assert np.allclose(sol.gradients[:, 1], vals, atol=tol * GRADIENT_CAP)


@pytest.fixture
def real_step_inputs(array16, rng):
    pb = FieldProblem("local_max", array16, random_plane_points(rng, 4), targets_for("local_max", rng, 4))
    r, J = pb.residual_and_jacobian(rng.uniform(0, 2 * np.pi, array16.n))
    return J, r


@pytest.mark.parametrize("mu", [1e-6, 1e-3, 1.0])
def test_lm_step_equals_dense_normal_equations(real_step_inputs, mu):
    J, r = real_step_inputs
    mu = mu * np.abs(J).max() ** 2
    a, b = lm_step(J, r, mu), damped_step(J, r, mu, "dense")
    assert np.linalg.norm(a - b) <= TOL_SOLVERS["lm_step"] * np.linalg.norm(b)


@pytest.mark.parametrize("method", ["cvxpy", "osqp"])
def test_lm_step_equals_qp_solutions_of_the_subproblem(real_step_inputs, method):
    J, r = real_step_inputs
    mu = 1e-2 * np.abs(J).max() ** 2
    a, b = lm_step(J, r, mu), damped_step(J, r, mu, method)
    assert np.linalg.norm(a - b) <= TOL_SOLVERS["lm_step_qp"] * np.linalg.norm(a)


@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
@pytest.mark.parametrize("n", [1, 2, 4])
def test_lm_converges_and_meets_the_targets(name, n, array16, rng):
    pb = FieldProblem(name, array16, random_plane_points(rng, n), targets_for(name, rng, n))
    sol = solve_lm(pb)
    assert sol.status == "converged", sol.warnings
    assert sol.max_residual <= TOL_SOLVERS["solve_residual"]
    achieved_matches_targets(sol)
    assert sol.iterations < 30


@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
def test_lm_agrees_with_scipy_least_squares(name, array16, rng):
    """Compare residual norms and achieved field values; phases differ (underdetermined)."""
    pb = FieldProblem(name, array16, random_plane_points(rng, 3), targets_for(name, rng, 3))
    a = solve_lm(pb, tolerance=TOL_SOLVERS["tight_stop"])
    b = solve_least_squares(pb, tolerance=TOL_SOLVERS["tight_stop"])
    assert a.success and b.success
    assert np.linalg.norm(pb.residual(a.phases)) <= TOL_SOLVERS["tight_residual_norm"]
    assert np.linalg.norm(pb.residual(b.phases)) <= TOL_SOLVERS["tight_residual_norm"]
    if name != "gradient":  # the criteria that fix the amplitude
        assert np.allclose(a.amplitudes, b.amplitudes, rtol=TOL_SOLVERS["solvers_agree"])
    if name != "amplitude":  # the criteria that fix the gradient
        assert np.allclose(a.gradients, b.gradients, atol=TOL_SOLVERS["solvers_agree"] * GRADIENT_CAP)
    assert not np.allclose(a.phases, b.phases)  # different solutions of the same equations


@pytest.mark.parametrize("name", ["amplitude", "local_max", "gradient"])
def test_bfgs_baseline_reaches_the_same_accuracy(name, array16, rng):
    pb = FieldProblem(name, array16, random_plane_points(rng, 2), targets_for(name, rng, 2))
    sol = solve_bfgs(pb)
    assert sol.success and sol.solver == "bfgs"
    achieved_matches_targets(sol)


def test_true_max_makes_a_negative_definite_hessian(array16, rng):
    """The criterion's own guarantee, checked on the achieved field."""
    pts = random_plane_points(rng, 4)
    pb = FieldProblem("true_max", array16, pts, targets_for("true_max", rng, 4))
    sol = solve_lm(pb)
    assert sol.success
    fv = field_values(array16, pts, sol.phases, order=2)
    k = array16.constants.wavenumber
    for i in range(4):
        lam = np.linalg.eigvalsh(fv.hess_abs2[i, :2, :2]).max()
        assert lam <= -0.05 * k**2 * sol.amplitudes[i] ** 2 * (1 - TOL_SOLVERS["true_max_curvature"])
        offset = np.linalg.norm(local_maximum(array16, sol.phases, pts[i]) - pts[i])
        assert offset < TOL_SOLVERS["local_max_on_target_m"]


def test_local_max_fixes_the_offset_of_amplitude_fitting(array16):
    """Thesis figure 3.2: at (45, 45, 75) mm amplitude fitting leaves the maximum off target."""
    pt = np.array([0.045, 0.045, 0.075])
    amp = solve_lm(FieldProblem("amplitude", array16, [pt], [2500.0]))
    lmx = solve_lm(FieldProblem("local_max", array16, [pt], [2500.0]))
    off_amp = np.linalg.norm(local_maximum(array16, amp.phases, pt) - pt)
    off_lmx = np.linalg.norm(local_maximum(array16, lmx.phases, pt) - pt)
    assert off_amp > 0.5e-3 and off_lmx < TOL_SOLVERS["local_max_on_target_m"]


def test_warm_start_from_a_solution_needs_no_iteration(array16, rng):
    pb = FieldProblem("local_max", array16, random_plane_points(rng, 3), targets_for("local_max", rng, 3))
    first = solve_lm(pb)
    again = solve_lm(pb, first.phases)
    assert again.success and again.iterations == 0
    # a nearby problem (targets moved 0.5 mm) warm-started converges faster than cold
    moved = FieldProblem("local_max", array16, pb.points + [0.0005, 0, 0], pb.targets)
    assert solve_lm(moved, first.phases).iterations <= solve_lm(moved).iterations


def test_budget_exhaustion_is_reported_not_hidden(array16, rng):
    pb = FieldProblem("local_max", array16, random_plane_points(rng, 4), targets_for("local_max", rng, 4))
    sol = solve_lm(pb, max_iterations=1)
    assert sol.status == "max_iterations" and not sol.success
    assert any("max_iterations" in w for w in sol.warnings)
    # the budget was kept and the result says honestly that the targets are not met
    assert sol.iterations == 1 and sol.max_residual > TOL_SOLVERS["solve_residual"]


def test_quantisation_to_whole_degrees(array16, rng):
    pb = FieldProblem("local_max", array16, random_plane_points(rng, 2), targets_for("local_max", rng, 2))
    sol = solve_lm(pb)
    assert sol.phases_deg.dtype.kind == "i"
    assert sol.phases_deg.min() >= 0 and sol.phases_deg.max() <= 359
    err = np.angle(np.exp(1j * (degrees_to_phases(sol.phases_deg) - sol.phases)))
    assert np.abs(err).max() <= np.radians(0.5) + TOL_SOLVERS["quantisation_roundoff"]
    fq = field_values(array16, pb.points, degrees_to_phases(sol.phases_deg), order=0)
    assert np.allclose(sol.amplitudes_quantised, fq.amplitude)
    assert np.abs(sol.quantisation_amplitude_change).max() < TOL_SOLVERS["quantisation_amplitude"]
    assert (sol.duties == 180).all()
    with pytest.raises(InputError, match="NaN"):
        quantise_phases(np.array([0.0, np.nan]))


def test_disabled_transducers_keep_duty_zero_and_do_not_move(array16, rng):
    mask = np.ones(256, bool)
    mask[rng.choice(256, 40, replace=False)] = False
    arr = array16.with_enabled(mask)
    pb = FieldProblem("local_max", arr, random_plane_points(rng, 2), [2000, 2000])
    phi0 = pb.initial_phases()
    sol = solve_lm(pb)
    assert sol.success
    assert (sol.duties[~mask] == 0).all() and (sol.duties[mask] == 180).all()
    moved = np.angle(np.exp(1j * (sol.phases - phi0)))
    assert np.abs(moved[~mask]).max() < TOL_SOLVERS["disabled_unchanged"]


def test_solver_dispatch_and_bad_warm_start(array16):
    pb = FieldProblem("amplitude", array16, [[0, 0, 0.075]], [2000.0])
    assert solve(pb, "least_squares").solver == "least_squares"
    with pytest.raises(InputError, match="unknown solver"):
        solve(pb, "newton")
    with pytest.raises(InputError, match="warm start has 3"):
        solve_lm(pb, np.zeros(3))
    with pytest.raises(InputError, match="NaN"):
        solve_lm(pb, np.full(256, np.nan))


def test_the_8x8_array_works_too():
    from acouman.array import TransducerArray

    a = TransducerArray.aa4cc2019()
    sol = solve_lm(FieldProblem("local_max", a, [[0.01, 0.0, 0.065]], [1500.0]))
    assert sol.success and sol.phases.shape == (64,)
