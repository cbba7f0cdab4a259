"""Planar objects: force models, lookup table, LQR selection, the condensed MPC QP, and the
cross-validation of accelerated gradient projection against OSQP, CVXPY and qpsolvers."""

import numpy as np
import pytest

from acouman.control.planar import MPCPlanner, orbit, qp_instances, select_lqr, select_lqr_reference
from acouman.control.triangles import LookupTable, Triangle, pseudo_force
from acouman.problems.mpc import (
    DP_MAX,
    MPC_WEIGHTS,
    TRIANGLE_ROTATION,
    TRIANGLE_TRANSLATION,
    condensed_qp,
    condensed_qp_dense,
    prediction_matrices,
)
from acouman.solvers.agp import agp
from acouman.solvers.pso import pso_indices

from .conftest import TOL_PLANAR

N_INSTANCES = 200


def test_triangle_geometry():
    t = Triangle(0.020, 0.025)
    V = t.vertices
    assert np.allclose(V.mean(axis=0), 0.0)  # centroid at the origin
    assert V[2, 1] == 0 and V[2, 0] > 0  # apex on +x: orientation = angle of H -> G
    assert np.linalg.norm(V[1] - V[0]) == pytest.approx(0.020)
    assert t.contains(np.array([[0.0, 0.0], [0.05, 0.0]])).tolist() == [True, False]


def test_volume_quadrature_converges_and_has_the_right_symmetry():
    t = Triangle(0.020, 0.025)
    p = np.array([[0.025, 0.0], [-0.015, 0.004], [0.003, 0.016]])
    a, b = pseudo_force(t, p, "volume", 24), pseudo_force(t, p, "volume", 96)
    assert np.allclose(a, b, rtol=TOL_PLANAR["quadrature"], atol=TOL_PLANAR["quadrature_abs"])
    # a point on the axis beyond the apex pushes straight back, without torque
    on_axis = pseudo_force(t, [[0.03, 0.0]], "volume")[0]
    assert on_axis[0] < 0 and abs(on_axis[1]) < TOL_PLANAR["symmetric_force"]
    assert abs(on_axis[2]) < TOL_PLANAR["symmetric_torque"]
    # mirror symmetry: y -> -y flips fy and tau
    m1, m2 = pseudo_force(t, [[0.0, 0.012], [0.0, -0.012]], "volume")
    assert np.allclose(m1 * [1, -1, -1], m2)


def test_far_field_limit_is_a_point_charge():
    t = Triangle()
    d = 1.0
    f = pseudo_force(t, [[-d, 0.0]], "volume")[0]
    assert f[0] == pytest.approx(t.area / d**2, rel=TOL_PLANAR["far_field"])


def test_edge_and_closest_models():
    t = Triangle(0.020, 0.025)
    e = pseudo_force(t, [[-0.015, 0.0]], "edges")[0]
    c = pseudo_force(t, [[-0.015, 0.0]], "closest")[0]
    assert e[0] > 0 and c[0] > 0  # behind the base: pushed towards +x
    assert c[0] == pytest.approx(1 / (0.015 - 0.025 / 3) ** 2)


def test_lookup_table_points_surround_the_triangle():
    tab = LookupTable()
    assert tab.points.shape == (300, 2) and tab.values.shape == (300, 3)
    assert not tab.triangle.contains(tab.points).any()
    steps = np.linalg.norm(np.diff(np.vstack([tab.points, tab.points[:1]]), axis=0), axis=1)
    assert steps.max() / steps.min() < 1.05  # evenly spaced
    # every pseudo-force points away from its high-pressure point into the triangle's side
    assert np.all(np.einsum("ij,ij->i", tab.values[:, :2], -tab.points) > 0)


def test_lqr_selection_equals_an_exhaustive_reference(rng):
    tab = LookupTable(m=60)
    for _ in range(25):
        u = rng.normal(0, 2000, 2)
        ut = rng.normal(0, 10)
        a = select_lqr(tab.values, u, ut, 1e4)
        b = select_lqr_reference(tab.values, u, ut, 1e4)
        slack, equal = TOL_PLANAR["selection_no_worse"], TOL_PLANAR["selection_equal"]
        assert a[2] <= b[2] * (1 + slack) + slack
        assert a[2] == pytest.approx(b[2], rel=equal, abs=equal)


def test_block_structured_qp_equals_the_dense_construction(rng):
    tab = LookupTable()
    w = MPC_WEIGHTS
    tr, ro = prediction_matrices(TRIANGLE_TRANSLATION, w.hp), prediction_matrices(TRIANGLE_ROTATION, w.hp)
    for _ in range(10):
        th = rng.uniform(0, 2 * np.pi)
        _, vals = tab.world(0.0, 0.0, th)
        nu = vals[rng.integers(0, 300, w.hc)]
        x0 = rng.normal(0, 0.01, 6)
        Xr = rng.normal(0, 0.01, (w.hp, 6))
        H, F = condensed_qp(tr, ro, nu, x0, Xr, w)
        H2, F2 = condensed_qp_dense(TRIANGLE_TRANSLATION, TRIANGLE_ROTATION, nu, x0, Xr, w)
        tol = TOL_PLANAR["qp_construction"]
        assert np.allclose(H, H2, rtol=tol, atol=tol * np.abs(H).max())
        assert np.allclose(F, F2, rtol=tol, atol=tol * np.abs(F).max())


@pytest.fixture(scope="module")
def instances():
    return qp_instances(N_INSTANCES, seed=11)


def _references(H, F):
    import cvxpy as cp
    import osqp
    from qpsolvers import solve_qp
    from scipy import sparse

    n = H.shape[0]
    lb, ub = np.zeros(n), np.full(n, DP_MAX)
    refs = {}
    for name in ("daqp", "quadprog", "proxqp"):
        kw = {"eps_abs": 1e-12, "eps_rel": 0.0} if name == "proxqp" else {}
        refs[name] = solve_qp(H, F, lb=lb, ub=ub, solver=name, **kw)
    # OSQP on the unscaled problem (H of order 1e-5) stops 4e-7 away; on the unit box with the
    # objective normalised it agrees with the active-set solvers to 1e-14
    sc = np.abs(np.diag(H)).max()
    s = osqp.OSQP()
    s.setup(sparse.csc_matrix(H * DP_MAX**2 / sc), F * DP_MAX / sc, sparse.eye(n, format="csc"), lb / DP_MAX,
            ub / DP_MAX, eps_abs=1e-12, eps_rel=1e-12, polishing=True, polish_refine_iter=10, max_iter=200000,
            verbose=False)
    refs["osqp"] = s.solve(raise_error=True).x * DP_MAX
    x = cp.Variable(n)
    cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(H)) + F @ x), [x >= lb, x <= ub]).solve(
        solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    refs["cvxpy"] = x.value
    return refs


def objective_scale(H, F):
    """Size of the objective's variation over the box, for relative errors near J* = 0."""
    n = H.shape[0]
    return np.abs(F).sum() * DP_MAX + 0.5 * np.linalg.eigvalsh(H)[-1] * n * DP_MAX**2


def test_agp_against_osqp_cvxpy_and_qpsolvers(instances):
    """Every exact reference within 1e-8 of the others; AGP's relative suboptimality <= 1e-3."""
    conds, subopt = [], []
    for H, F in instances:
        refs = _references(H, F)
        xs = np.array([np.clip(r, 0, DP_MAX) for r in refs.values()])
        spread = np.abs(xs - xs[0]).max() / DP_MAX
        assert spread <= TOL_PLANAR["qp_references"], f"references disagree by {spread:.2e}: {list(refs)}"
        x_ref = xs[0]
        J = 0.5 * x_ref @ H @ x_ref + F @ x_ref
        x = agp(H, F, iterations=35).x
        Ja = 0.5 * x @ H @ x + F @ x
        subopt.append((Ja - J) / max(abs(J), TOL_PLANAR["suboptimality_floor"] * objective_scale(H, F)))
        conds.append(np.linalg.cond(H))
    assert max(subopt) <= TOL_PLANAR["agp_suboptimality"]
    assert min(subopt) >= -TOL_PLANAR["qp_references"]  # AGP never beats the exact optimum (feasible iterates)
    print(f"cond(H): min {min(conds):.3g}, median {np.median(conds):.3g}, max {max(conds):.3g}; "
          f"AGP 35 iterations, worst relative suboptimality {max(subopt):.2e}")


def test_agp_stays_in_the_box_and_reaches_a_known_optimum():
    H = np.diag([1.0, 2.0])
    F = np.array([-5000.0, 10.0])  # unconstrained optimum (5000, -5): both bounds active
    x = agp(H, F, lb=0.0, ub=1700.0, iterations=200).x
    assert np.allclose(x, [1700.0, 0.0])


def test_pso_finds_a_planted_sequence(rng):
    target = np.array([10, 200, 30, 77, 150])

    def cost(idx):
        d = (idx - target + 150) % 300 - 150
        return float(np.sum(d.astype(float) ** 2))

    best, c, evals = pso_indices(cost, 300, 5, rng, particles=30, iterations=60)
    assert evals == 30 * 60 and cost(best) == c
    assert c <= TOL_PLANAR["pso_planted_cost"]  # a random sequence costs about 3.8e4
    warm_best, warm_c, _ = pso_indices(cost, 300, 5, rng, particles=5, iterations=7, warm=target)
    assert warm_c == 0.0 and np.array_equal(warm_best, target)  # the warm start is kept


def test_mpc_planner_pushes_towards_the_reference():
    p = MPCPlanner(seed=3)
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    Xr = np.tile([0.0, 0.010, 0.0, 0.0, 0.0, 0.0], (MPC_WEIGHTS.hp, 1))  # move +x by 10 mm
    point, P, idx = p.plan(x0, Xr)
    assert 800 <= P <= 2500 and p.qps == 35
    assert point[0] < 0  # the high-pressure point sits behind the triangle


def test_orbit_trajectory():
    o = orbit(2, 0.025, 30.0, 30.0)
    q = o(0.0)
    assert q[0] == pytest.approx([0.025, 0.0, 0.0])
    assert q[1] == pytest.approx([-0.025, 0.0, np.pi], abs=TOL_PLANAR["orbit"])
    assert np.allclose(o(30.0)[:, :2], q[:, :2])


def test_horizon_references_at_once_equal_them_step_by_step():
    """The controller's MPC references over the horizon, from one vectorised evaluation of the
    orbit (or of the assembly's planned reference), equal the trajectory evaluated at each
    step, bit for bit."""
    from acouman.control.assembly import PlannedReference
    from acouman.control.planar import TriangleController
    from acouman.models import CONTROL_PERIOD

    rng = np.random.default_rng(3)
    planned = PlannedReference(3)
    pose = rng.normal(0, 0.02, (3, 3))
    pose[1] = np.nan
    planned.update(2.0, pose, rng.normal(0, 0.05, (3, 3)), rng.normal(0, 0.02, (3, 3)))
    for traj in (orbit(3, 0.012, centres=np.array([[0, 0], [0.03, 0], [-0.03, 0.01]])), planned):
        c = TriangleController(3, trajectory=traj)
        t = 2.0 + rng.uniform(0, 1)
        X = c.horizon(t)
        for h in range(1, MPC_WEIGHTS.hp + 1):
            th = t + CONTROL_PERIOD * h
            r, v = traj(th), traj.velocity(th)
            want = np.stack([v[:, 0], r[:, 0], v[:, 1], r[:, 1], v[:, 2], r[:, 2]], axis=1)
            assert np.array_equal(X[:, h - 1], want, equal_nan=True), (traj.name, h)
        assert np.isnan(X[1, :, 1]).all() == (traj is planned)


def test_vectorised_clearance_and_nearest_allowed_equal_their_references():
    """The triangle controller's clearance test with all neighbours at once equals the object-
    by-object signed distances, and the nearest allowed table index (two neighbours by
    bisection) equals the exhaustive search round the outline, ties to the lower index."""
    from acouman.control.planar import TriangleController

    rng = np.random.default_rng(8)
    c = TriangleController(4)
    for _ in range(30):
        est = np.column_stack([rng.uniform(-0.05, 0.05, (4, 2)), rng.uniform(-4, 4, 4)])
        est[rng.integers(0, 4)] = np.nan if rng.random() < 0.3 else est[0]
        V, N = c._outlines(est)
        for i in range(4):
            if not np.isfinite(est[i]).all():
                continue
            pts = c.table.world(*est[i])[0]
            assert np.array_equal(c._clear(i, est, pts, V, N), c._allowed(i, est, pts))
    p = MPCPlanner()
    m = p.table.m
    for _ in range(200):
        allowed = rng.random(m) < rng.choice([0.02, 0.3, 0.9])
        if not allowed.any():
            continue
        ok = np.flatnonzero(allowed)
        gap = np.abs(np.arange(m)[:, None] - ok[None, :])
        want = ok[np.argmin(np.minimum(gap, m - gap), axis=1)]
        got = p.near_allowed(allowed)
        assert got is None if allowed.all() else np.array_equal(got, want)
    ties = np.zeros(m, bool)
    ties[[10, 20]] = True  # index 15 is 5 from both: the lower one
    assert p.near_allowed(ties)[15] == 10 and p.near_allowed(ties)[165] == 10 and p.near_allowed(ties)[164] == 20


def test_the_clearance_of_every_object_at_once_is_each_objects_own():
    """``_clear_many`` (the generated kernel over objects, table points, neighbours and edges)
    and its numpy reference give ``_clear``'s masks object by object, and those agree with the
    outline distances of ``_allowed``: crowded, spread and partly unseen configurations."""
    from acouman.control.planar import TriangleController, TriangleControllerConfig

    rng = np.random.default_rng(12)
    ctl = TriangleController(5, config=TriangleControllerConfig(clearance=0.004, geometry_backend="c"))
    assert ctl.geometry_backend == "c"
    differs = 0
    for spread in (0.02, 0.04, 0.15):
        for _ in range(6):
            est = np.column_stack([rng.uniform(-spread, spread, (5, 2)), rng.uniform(0, 2 * np.pi, 5)])
            if spread == 0.04:
                est[rng.integers(5)] = np.nan  # an object not seen
            rows = np.flatnonzero(np.isfinite(est).all(axis=1))
            worlds = [ctl.table.world(*est[i]) for i in rows]
            V, N = ctl._outlines(est)
            many = ctl._clear_many(rows, est, worlds)
            for got, want in zip(many, ctl._clear_many_numpy(rows, est, worlds), strict=True):
                assert got.dtype == bool and np.array_equal(got, want)
            for i, w, ok in zip(rows, worlds, many):
                one = ctl._clear(i, est, w[0], V, N)
                assert np.array_equal(ok, one)
                assert np.array_equal(ok, ctl._allowed(i, est, w[0]))
                differs += not ok.all()
    assert differs > 10  # neighbours did restrict the tables
    # with the clearance kept only between some pairs (a supervisor's clearance_pairs)
    masked = 0
    for _ in range(12):
        est = np.column_stack([rng.uniform(-0.02, 0.02, (5, 2)), rng.uniform(0, 2 * np.pi, 5)])
        ctl.clearance_pairs = rng.random((5, 5)) < 0.5
        rows = np.arange(5)
        worlds = [ctl.table.world(*est[i]) for i in rows]
        V, N = ctl._outlines(est)
        many, ref = ctl._clear_many(rows, est, worlds), ctl._clear_many_numpy(rows, est, worlds)
        for i, w, ok, ok0 in zip(rows, worlds, many, ref):
            assert np.array_equal(ok, ok0) and np.array_equal(ok, ctl._clear(i, est, w[0], V, N))
            assert np.array_equal(ok, ctl._allowed(i, est, w[0]))
        ctl.clearance_pairs = None
        unmasked = ctl._clear_many(rows, est, worlds)
        masked += sum(int((b & ~a).sum()) for a, b in zip(unmasked, many))  # points freed by the mask
    assert masked > 0


def test_the_mpc_choices_become_points_amplitudes_and_inputs_for_every_object_at_once():
    """_inputs_mpc against the per-object formulas (5.17): the chosen entry's point in the
    world, amplitude capped at DP_MAX above the dead zone, input = the entry's pseudo-force
    rotated into the world times the amplitude above the dead zone."""
    from acouman.control.planar import DEAD_ZONE, DP_MAX, TriangleController
    from acouman.control.triangles import rotation

    rng = np.random.default_rng(3)
    c = TriangleController(5)
    poses = np.column_stack([rng.uniform(-0.04, 0.04, (5, 2)), rng.uniform(-4, 4, 5)])
    idx = np.array([0, 2, 3])
    wp, wf = c.table.world_many(poses[idx])
    worlds = [(wp[r], wf[r]) for r in range(len(idx))]
    ks = rng.integers(0, c.table.m, len(idx))
    Ps = np.array([900.0, 2400.0, DP_MAX + DEAD_ZONE + 50.0])
    u = np.zeros((5, 3))
    got_idx, pts, amps, u = c._inputs_mpc(idx, ks, Ps, worlds, u)
    assert np.array_equal(got_idx, idx) and np.all(u[[1, 4]] == 0)
    for r, i in enumerate(idx):
        th, k, dp = poses[i, 2], ks[r], Ps[r] - DEAD_ZONE
        assert np.allclose(pts[r], poses[i, :2] + rotation(th) @ c.table.points[k], rtol=0, atol=1e-15)
        f = c.table.values[k]
        want = np.r_[rotation(th) @ f[:2] * dp, f[2] * dp]
        assert np.allclose(u[i], want, rtol=1e-14, atol=0)
        assert amps[r] == min(Ps[r], DP_MAX + DEAD_ZONE)
    _, pts0, amps0, _ = c._inputs_mpc(np.zeros(0, int), None, None, [], np.zeros((5, 3)))
    assert pts0.shape == (0, 2) and amps0.shape == (0,)


def _second_case(rng, n=5, masked=True):
    """A controller with second foci, and random MPC choices, masks and references for it."""
    from acouman.control.planar import DEAD_ZONE, TriangleController, TriangleControllerConfig

    c = TriangleController(n, config=TriangleControllerConfig(second_focus=0.3, second_max=2))
    poses = np.column_stack([rng.uniform(-0.04, 0.04, (n, 2)), rng.uniform(-4, 4, n)])
    idx = np.sort(rng.choice(n, n - 1, replace=False))
    wp, wf = c.table.world_many(poses[idx])
    worlds = [(wp[r], wf[r]) for r in range(len(idx))]
    ks = rng.integers(0, c.table.m, len(idx))
    Ps = rng.choice([DEAD_ZONE, 1500.0, 2500.0], len(idx))
    allowed = [None if (not masked or r % 2) else rng.random(c.table.m) < 0.6 for r in range(len(idx))]
    x0 = np.zeros((len(idx), 6))
    x0[:, 1], x0[:, 3], x0[:, 5] = poses[idx, 0], poses[idx, 1], poses[idx, 2]
    ref = poses[idx] + np.column_stack([np.zeros((len(idx), 2)), rng.uniform(-3, 3, len(idx))])
    return c, idx, ks, Ps, worlds, allowed, x0, ref


def test_second_foci_for_every_object_at_once_equal_their_reference():
    """The vectorised choice of second points equals the object-by-object reference, for
    several settings, masks, per-object thresholds and MPC choices (including ones that do
    not push)."""
    rng = np.random.default_rng(11)
    chosen = 0
    for trial in range(40):
        c, *case = _second_case(rng, masked=trial % 3 > 0)
        c.config.second_max = 1 + trial % 4
        c.config.second_force_weight = (0.0, 0.5, 2.0)[trial % 3]
        if trial % 2:  # per-object thresholds, as a supervisor sets them
            c.second_thresholds = rng.uniform(0.0, 1.5, c.n)
        rows, j = c._second_foci(*case)
        rows_ref, j_ref = c._second_foci_reference(*case)
        assert np.array_equal(rows, rows_ref) and np.array_equal(j, j_ref)
        assert len(rows) <= c.config.second_max
        chosen += len(rows)
    assert chosen > 20


def test_second_foci_turn_the_right_way_away_from_the_first_and_where_allowed():
    """Each second point's pseudo-torque has the sign of the orientation error, lies at least
    second_spacing from the MPC's point, is allowed by the clearance mask, and is the table's
    best by the score; the objects chosen are those farthest from their reference orientation."""
    from acouman.control.planar import DEAD_ZONE

    rng = np.random.default_rng(12)
    for _ in range(20):
        c, idx, ks, Ps, worlds, allowed, x0, ref = _second_case(rng)
        cfg = c.config
        rows, j = c._second_foci(idx, ks, Ps, worlds, allowed, x0, ref)
        e = (ref[:, 2] - x0[:, 5] + np.pi) % (2 * np.pi) - np.pi
        far = np.flatnonzero(np.abs(e) > cfg.second_focus)
        assert set(rows) <= set(far[np.argsort(-np.abs(e[far]))[:cfg.second_max]])
        for r, jj in zip(rows, j):
            assert np.sign(c.table.values[jj, 2]) == np.sign(e[r])
            assert np.linalg.norm(c.table.points[jj] - c.table.points[ks[r]]) >= cfg.second_spacing
            assert allowed[r] is None or allowed[r][jj]
            F, P = c.table.values, c.table.points
            fk = F[ks[r], :2] * (Ps[r] > DEAD_ZONE) / np.linalg.norm(F[ks[r], :2])
            score = (np.sign(e[r]) * F[:, 2] / np.abs(F[:, 2]).max()
                     + cfg.second_force_weight * F[:, :2] @ fk / np.linalg.norm(F[:, :2], axis=1).max())
            cand = ((np.sign(e[r]) * F[:, 2] > 0) & (np.linalg.norm(P - P[ks[r]], axis=1) >= cfg.second_spacing)
                    & (True if allowed[r] is None else allowed[r]))
            assert score[jj] >= score[cand].max() - 1e-12
    c, idx, ks, Ps, worlds, allowed, x0, ref = _second_case(rng)
    ref[:, 2] = x0[:, 5] + 0.1  # every object within second_focus of its reference orientation
    assert len(c._second_foci(idx, ks, Ps, worlds, allowed, x0, ref)[0]) == 0


def test_second_foci_reach_the_field_targets_the_inputs_and_the_log():
    """Through TriangleController.control: an object far from its reference orientation has two
    points (the MPC's first), the second at second_amplitude; its input is the sum of the two
    entries' inputs; record() has the second points; per_object logs the first."""
    from acouman.control.planar import DEAD_ZONE, TriangleController, TriangleControllerConfig
    from acouman.control.trajectories import Trajectory

    ref = np.array([[0.0, 0.0, 2.0], [0.03, 0.0, 0.0], [-0.03, 0.02, 0.0]])
    traj = Trajectory("fixed", 3, lambda t: ref.copy())
    c = TriangleController(3, config=TriangleControllerConfig(second_focus=0.5, mpc_backend="numpy",
                                                              geometry_backend="numpy"), trajectory=traj)
    measured = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.1], [-0.03, 0.02, -1.5]])
    for k in range(4):
        targets = c.step(measured, 0.04 * k)
    objs = targets.objects
    assert sorted(objs.tolist()) == [0, 0, 1, 2, 2]  # objects 0 and 2 are > 0.5 rad off
    assert np.isfinite(c.record()["second_point"][[0, 2]]).all() and np.isnan(c.record()["second_point"][1]).all()
    first = {int(o): r for r, o in reversed(list(enumerate(objs)))}
    for i in (0, 2):
        r1, r2 = np.flatnonzero(objs == i)
        assert targets.amplitudes[r2] == c.config.second_amplitude
        assert np.allclose(targets.points[r2, :2], c.record()["second_point"][i], atol=0)
        assert np.linalg.norm(targets.points[r1, :2] - targets.points[r2, :2]) >= c.config.second_spacing - 1e-12
        pts, f = c.table.world(*c.estimate[i])
        k1 = int(np.argmin(np.linalg.norm(pts - targets.points[r1, :2], axis=1)))
        k2 = int(np.argmin(np.linalg.norm(pts - targets.points[r2, :2], axis=1)))
        want = f[k1] * (targets.amplitudes[r1] - DEAD_ZONE) + f[k2] * (targets.amplitudes[r2] - DEAD_ZONE)
        assert np.allclose(targets.u[i], want, rtol=1e-12, atol=1e-18)
        assert np.allclose(c.trans.u_hist[-1][i], targets.u[i][:2]) and c.rot.u_hist[-1][i, 0] == targets.u[i][2]
        assert first[i] == r1
    points, amps, _ = targets.per_object(3)
    for i in range(3):
        assert np.allclose(points[i], targets.points[first[i]]) and amps[i] == targets.amplitudes[first[i]]


@pytest.mark.parametrize("bad, match", [
    ({"second_focus": -0.1}, "second_focus"), ({"second_focus": float("nan")}, "second_focus"),
    ({"second_amplitude": 2600.0}, "second_amplitude"), ({"second_amplitude": 700.0}, "second_amplitude"),
    ({"second_max": 0}, "second_max"), ({"second_spacing": 0.0}, "second_spacing"),
    ({"second_force_weight": -1.0}, "second_force_weight"),
])
def test_second_focus_settings_are_checked(bad, match):
    from acouman.control.planar import TriangleControllerConfig
    from acouman.errors import ConfigError
    from acouman.experiments.tasks import AssemblyRunConfig

    with pytest.raises(ConfigError, match=match):
        TriangleControllerConfig(**bad)
    if match in ("second_focus", "second_amplitude", "second_max"):
        with pytest.raises(ConfigError, match=match):
            AssemblyRunConfig(**bad)


def test_rigid_group_inputs_equal_their_reference_and_keep_the_groups_force_and_torque(rng):
    """group_inputs for every group at once equals the group-by-group reference; each group's
    members get inputs whose summed force is the members' summed force and whose torque
    about the group's centroid (own torques times I/m, moments of the forces) is theirs;
    members of groups of one, without a position or with -1 keep their inputs."""
    from acouman.control.planar import group_inputs, group_inputs_reference

    g_t, g_r, k2 = 5.99e-6, 0.0243, 6.8e-5
    for _ in range(40):
        n = 7
        u = rng.normal(size=(n, 3)) * [2000.0, 2000.0, 5.0]
        p = rng.normal(size=(n, 2)) * 0.01
        groups = rng.integers(-1, 3, n)
        p[rng.integers(n)] = np.nan
        got = group_inputs(u, p, groups, g_t, g_r, k2)
        assert np.allclose(got, group_inputs_reference(u, p, groups, g_t, g_r, k2), rtol=1e-12, atol=1e-12)
        finite = np.isfinite(p).all(axis=1)
        for label in set(groups[groups >= 0]):
            m = (groups == label) & finite
            if m.sum() < 2:
                assert np.array_equal(got[m], u[m])
                continue
            assert np.allclose(got[m, :2].sum(0), u[m, :2].sum(0))
            r = p[m] - p[m].mean(0)

            def torque(v):  # about the centroid, per unit mass: I/m times the own turn, and the moments
                return (k2 * g_r * v[:, 2] + g_t * (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0])).sum()

            assert np.isclose(torque(got[m]), torque(u[m]), rtol=1e-9, atol=1e-15)
            assert np.allclose(got[m, 2], got[m, 2][0])  # one body: one angular acceleration
        alone = (groups < 0) | ~finite
        assert np.array_equal(got[alone], u[alone])


def test_a_rigid_groups_members_pushed_alike_move_alike():
    """Equal forces and no torque on members placed symmetrically: the inputs are unchanged
    in force and the group does not turn; a force on one member of a pair is shared, half
    each, plus the turn its moment gives."""
    from acouman.control.planar import group_inputs

    g_t, g_r, k2 = 5.99e-6, 0.0243, 6.8e-5
    p = np.array([[-0.01, 0.0], [0.01, 0.0]])
    u = np.array([[100.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    got = group_inputs(u, p, np.array([0, 0]), g_t, g_r, k2)
    assert np.allclose(got, u)
    u = np.array([[0.0, 100.0, 0.0], [0.0, 0.0, 0.0]])  # +y on the left member: the pair turns clockwise
    got = group_inputs(u, p, np.array([0, 0]), g_t, g_r, k2)
    assert got[0, 2] < 0 and np.isclose(got[0, 2], got[1, 2])
    assert np.isclose(got[:, 1].sum(), 100.0) and got[0, 1] > 50.0 > got[1, 1]

