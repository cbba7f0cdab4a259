"""acouman codegen: stages, hashes, staleness, equality with the symbolic source, the Pi build."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from acouman import codegen as cg
from acouman.array import GRADIENT_CAP
from acouman.codegen.driver import parse_driver_output, write_driver_input
from acouman.problems import BUILTIN_CRITERIA, Criterion, FieldProblem, TargetSpec, criterion, unregister
from acouman.problems.mpc import DP_MAX
from acouman.solvers import solve_lm

from .conftest import TOL_CODEGEN, TOL_SOLVERS, random_plane_points
from .test_problems import targets_for

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("generated")
    cg.codegen(list(BUILTIN_CRITERIA), out=out, precision="double", driver=True)
    cg.codegen(list(BUILTIN_CRITERIA), out=out, precision="float")
    from acouman.codegen.mpc import build_mpc

    build_mpc(out)
    return out


@pytest.fixture
def use_build(built, monkeypatch):
    monkeypatch.setenv("ACOUMAN_GENERATED", str(built))
    return built


def test_committed_sources_are_current(tmp_path):
    """Regenerate the built-in problems and compare with generated/double byte for byte."""
    committed = ROOT / "generated" / "double"
    cg.generate(list(BUILTIN_CRITERIA), out=tmp_path, precision="double")
    fresh = json.loads((tmp_path / "double" / "manifest.json").read_text())
    old = json.loads((committed / "manifest.json").read_text())
    for name in BUILTIN_CRITERIA:
        assert old["problems"][name]["hash"] == fresh["problems"][name]["hash"], f"{name}: rerun acouman codegen"
        for f in fresh["problems"][name]["files"]:
            assert (committed / f).read_bytes() == (tmp_path / "double" / f).read_bytes(), f
    for f in ("acouman_common.h",):
        assert (committed / f).read_bytes() == (tmp_path / "double" / f).read_bytes()


def test_no_binaries_are_committed():
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    assert not [f for f in files if f.endswith((".so", ".o", ".a", ".dylib"))]


def test_manifest_records_what_the_issue_asks_for(built):
    m = cg.read_manifest(built, "double")
    assert m["casadi_version"] and m["options"]["casadi_real"] == "double"
    assert "-O3" in m["compile"]["native"]["flags"] and "-std=c99" in m["compile"]["native"]["flags"]
    assert "-mcpu=cortex-a72" in m["compile"]["aarch64"]["flags"] and "-fno-math-errno" in m["compile"]["aarch64"]["flags"]
    for name in BUILTIN_CRITERIA:
        assert len(m["problems"][name]["hash"]) == 64
    rec = json.loads((cg.build_dir(built, "double", "native") / "build.json").read_text())
    assert rec["compiler_version"] and rec["flags"] and rec["sources_hash"]


def test_unchanged_problems_are_neither_regenerated_nor_rebuilt(built):
    lib = next(cg.build_dir(built, "double", "native").glob("libacouman-*.so"))
    src = built / "double" / "local_max_lm.c"
    t_lib, t_src = lib.stat().st_mtime_ns, src.stat().st_mtime_ns
    rep = cg.codegen(list(BUILTIN_CRITERIA), out=built, precision="double", driver=True)
    assert rep.generated == [] and sorted(rep.unchanged) == sorted(BUILTIN_CRITERIA) and not rep.built
    assert lib.stat().st_mtime_ns == t_lib and src.stat().st_mtime_ns == t_src


@pytest.mark.parametrize("precision, tol", [("double", TOL_CODEGEN["double"]), ("float", TOL_CODEGEN["float"])])
@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
def test_generated_point_functions_equal_casadi_and_python(built, precision, tol, name, rng):
    lib = cg.load(built, precision)
    res = cg.compare(lib, name, samples=40)
    assert res["residual_rel_diff"] <= tol and res["jacobian_rel_diff"] <= tol
    if precision == "double":
        from acouman.problems import get_criterion

        c = get_criterion(name)
        py = c.python_point_function()
        for _ in range(10):
            z = rng.normal(size=2 * c.n_features) * 1000
            t = targets_for(name, rng, 1)[0]
            o = c.option_values()
            r, j = lib.get(name).point(z, t, o, 732.7)
            rp, jp = py(z.tolist(), t.tolist(), o.tolist(), [732.7])
            assert np.allclose(r, rp, rtol=TOL_CODEGEN["double"], atol=TOL_CODEGEN["no_abs"])
            assert np.allclose(j, np.array(jp).reshape(2 * c.n_features, -1).T, rtol=TOL_CODEGEN["double"],
                               atol=TOL_CODEGEN["no_abs"])


@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
def test_compiled_lm_equals_numpy_lm(use_build, name, array16, rng):
    pb = FieldProblem(name, array16, random_plane_points(rng, 4), targets_for(name, rng, 4))
    a = solve_lm(pb, backend="numpy")
    b = solve_lm(pb, backend="c")
    assert b.backend == "c" and a.backend == "numpy"
    assert a.status == b.status == "converged" and a.iterations == b.iterations
    assert np.abs(np.angle(np.exp(1j * (a.phases - b.phases)))).max() <= TOL_CODEGEN["double"]
    assert np.allclose(a.amplitudes, b.amplitudes, rtol=TOL_CODEGEN["double"])


@pytest.mark.parametrize("name", ["amplitude", "local_max", "gradient"])
def test_float_lm_meets_the_targets(use_build, name, array16, rng):
    pb = FieldProblem(name, array16, random_plane_points(rng, 3), targets_for(name, rng, 3))
    ref = solve_lm(pb, backend="numpy")
    sol = solve_lm(pb, backend="c-float", tolerance=TOL_CODEGEN["float_stop"])
    assert sol.backend == "c-float" and sol.status == "converged"
    if name != "gradient":
        assert np.allclose(sol.amplitudes, ref.amplitudes, rtol=TOL_CODEGEN["float_vs_double_lm"])
    else:
        assert np.allclose(sol.gradients, ref.gradients, atol=TOL_CODEGEN["float_vs_double_lm"] * GRADIENT_CAP)


def test_auto_uses_the_build_and_reports_it(use_build, array16):
    pb = FieldProblem("local_max", array16, [[0.01, 0.0, 0.075]], [2000.0])
    sol = solve_lm(pb)
    assert sol.backend == "c" and not sol.warnings


def test_missing_build_is_a_clear_message_never_a_silent_switch(tmp_path, monkeypatch, array16):
    monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
    pb = FieldProblem("local_max", array16, [[0.01, 0.0, 0.075]], [2000.0])
    with pytest.raises(cg.CodegenError, match="run `acouman codegen`"):
        solve_lm(pb, backend="c")
    sol = solve_lm(pb)  # auto: the numpy path, and the result says why
    assert sol.backend == "numpy"
    assert any("acouman codegen" in w for w in sol.warnings)


def test_stale_build_is_detected(tmp_path, monkeypatch, array16):
    spec = [TargetSpec("amplitude", "Pa", "amplitude")]
    try:
        criterion("t_stale", features=("p",), targets=spec)(lambda f, t, o: (f.abs2 - t.amplitude**2) / t.amplitude**2)
        cg.codegen(["t_stale"], out=tmp_path)
        monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
        pb = FieldProblem("t_stale", array16, [[0, 0, 0.075]], [1000.0])
        assert solve_lm(pb, backend="c").backend == "c"
        # the user edits the criterion: now half the amplitude
        criterion("t_stale", features=("p",), targets=spec, replace=True)(
            lambda f, t, o: (4 * f.abs2 - t.amplitude**2) / t.amplitude**2)
        pb = FieldProblem("t_stale", array16, [[0, 0, 0.075]], [1000.0])
        with pytest.raises(cg.CodegenError, match="stale"):
            solve_lm(pb, backend="c")
        sol = solve_lm(pb)
        assert sol.backend == "numpy" and any("stale" in w for w in sol.warnings)
        assert sol.amplitudes[0] == pytest.approx(500.0, rel=TOL_SOLVERS["target_met"])
    finally:
        unregister("t_stale")


def test_validate_refuses_inconsistent_sizes():
    import casadi as ca

    x = ca.SX.sym("x", 2)
    bad = Criterion("t_sizes", ("p",), (), (), residual=lambda f, t, o: f.abs2)
    bad._cache["point"] = ca.Function("acouman_t_sizes", [x, ca.SX.sym("t", 0), ca.SX.sym("o", 0), ca.SX.sym("k")],
                                      [x[0], ca.SX.zeros(1, 3)])
    with pytest.raises(cg.CodegenError, match="jacobian must be dense 1x2"):
        cg.validate(bad)


def test_missing_compiler_is_a_clear_error(tmp_path, monkeypatch):
    cg.generate(["amplitude"], out=tmp_path)
    monkeypatch.setitem(cg.TARGETS, "native", cg.pipeline.TargetSpec("no-such-cc", ("-O3",)))
    with pytest.raises(cg.CodegenError, match="no-such-cc.*not found"):
        cg.build(tmp_path)


def test_cli_codegen_with_user_criteria(tmp_path, capsys, monkeypatch):
    from acouman.cli import main

    try:
        code = main(["codegen", "--out", str(tmp_path), "--criteria", str(ROOT / "examples" / "custom_criterion.py")])
        out = capsys.readouterr().out
        assert code == 0 and "level_and_slope" in out and "compare" in out
        monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
        code = main(["field", "solve", "--criterion", "level_and_slope", "--point", "0.01,0,0.075:1500,3e8,0",
                     "--backend", "c", "--json"])
        d = json.loads(capsys.readouterr().out)
        assert code == 0 and d["backend"] == "c"
        assert d["amplitudes"][0] == pytest.approx(1500, rel=TOL_SOLVERS["target_met"])
    finally:
        unregister("level_and_slope")


def test_cli_backend_c_without_build_fails_in_one_line(tmp_path, capsys, monkeypatch):
    from acouman.cli import main

    monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
    code = main(["field", "solve", "--point", "0,0,0.075:2000", "--backend", "c"])
    err = capsys.readouterr().err
    assert code == 2 and "acouman codegen" in err and len(err.strip().splitlines()) == 1


needs_cross = pytest.mark.skipif(
    shutil.which("aarch64-linux-gnu-gcc") is None or shutil.which("qemu-aarch64") is None,
    reason="needs Debian's gcc-aarch64-linux-gnu and qemu-user (.ci/run installs them)",
)


@needs_cross
@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
def test_aarch64_build_under_qemu_matches_native(built, name, array16, rng):
    cg.build(built, "double", "aarch64", driver=True)
    pb = FieldProblem(name, array16, random_plane_points(rng, 3), targets_for(name, rng, 3))
    from acouman.problems import get_criterion

    c = get_criterion(name)
    inp = built / f"driver-{name}.bin"
    write_driver_input(inp, pb, pb.initial_phases(), rng.normal(size=2 * c.n_features) * 1000,
                       targets_for(name, rng, 1)[0])
    nat = subprocess.run([str(cg.build_dir(built, "double", "native") / "driver"), str(inp)],
                         capture_output=True, text=True, timeout=60)
    arm = subprocess.run(["qemu-aarch64", str(cg.build_dir(built, "double", "aarch64") / "driver"), str(inp)],
                         capture_output=True, text=True, timeout=120)
    assert nat.returncode == 0 and arm.returncode == 0, arm.stderr
    a, b = parse_driver_output(nat.stdout), parse_driver_output(arm.stdout)
    assert a["status"] == b["status"] == 0 and a["iterations"] == b["iterations"]
    assert a["shape_status"] == b["shape_status"] == 0 and a["shape_iterations"] == b["shape_iterations"]
    for key in ("point_r", "point_j", "lm_r", "lm_phi", "shape_phi", "shape_ach"):
        tol = TOL_CODEGEN["cross_build"]
        assert np.allclose(a[key], b[key], rtol=tol, atol=tol * np.abs(a[key]).max()), key
    assert (a["shape_deg"] == b["shape_deg"]).all()
    identical = {k: bool(np.array_equal(a[k], b[k])) for k in ("lm_phi", "shape_phi", "shape_ach", "shape_deg")}
    assert all(identical.values()), f"not bit-identical under qemu-aarch64: {identical}"
    # and the native driver computes what the Python-loaded library computes
    sol = solve_lm(pb, backend="numpy")
    assert np.abs(np.angle(np.exp(1j * (a["lm_phi"] - sol.phases)))).max() < TOL_CODEGEN["driver_vs_python_rad"]


def _random_models(rng):
    """Models and weights around the thesis's and the identified ones: drag, gain, period, Q_r."""
    from acouman.models import AxisModel
    from acouman.problems.mpc import MPC_WEIGHTS, MPCWeights

    tr = AxisModel(rng.uniform(0.5, 1.5), rng.uniform(2e-6, 8e-6), rng.choice([0.04, 0.05]))
    ro = AxisModel(rng.uniform(0.8, 1.6), rng.uniform(0.01, 0.03), tr.Ts)
    w = MPC_WEIGHTS
    return tr, ro, MPCWeights(w.Qt * rng.uniform(0.5, 2), w.Qr * rng.uniform(1, 40), w.R * rng.uniform(0.5, 2))


def _random_state(rng, spread=1.0):
    """A state near the orbit (errors up to about ``spread`` x 4 mm and 0.2 rad) and its references."""
    from acouman.control.planar import orbit

    traj = orbit(1)
    t = rng.uniform(0, 30)
    ref = traj(t)[0]
    e = spread * np.array([0.005, 0.004, 0.005, 0.004, 0.1, 0.2])
    v = traj.velocity(t)[0]
    x0 = np.array([v[0], ref[0], v[1], ref[1], v[2], ref[2]]) + rng.normal(0, e)
    Xr = np.array([[*traj.velocity(t + 0.04 * k)[0][:1], traj(t + 0.04 * k)[0][0],
                    traj.velocity(t + 0.04 * k)[0][1], traj(t + 0.04 * k)[0][1],
                    traj.velocity(t + 0.04 * k)[0][2], traj(t + 0.04 * k)[0][2]] for k in range(1, 11)])
    return x0, Xr


def test_compiled_mpc_qp_equals_the_numpy_qp_and_agp(use_build, rng):
    """One sequence's amplitudes and cost with models, weights and Q_r's factor given at run
    time equal the numpy condensed QP (5.31) solved by AGP with the power-iteration step."""
    from acouman.codegen.mpc import load_mpc
    from acouman.control.triangles import LookupTable
    from acouman.problems.mpc import MPCWeights, condensed_qp, mpc_parameters, prediction_matrices
    from acouman.solvers.agp import agp

    c = load_mpc()
    tol, floor = TOL_CODEGEN["mpc"], TOL_CODEGEN["cost_floor"]
    tab = LookupTable()
    active = 0
    for _ in range(40):
        tr, ro, w = _random_models(rng)
        scale = rng.uniform(0.2, 5)
        _, vals = tab.world(0.0, 0.0, rng.uniform(0, 2 * np.pi))
        nu = vals[rng.integers(0, 300, w.hc)]
        x0, Xr = _random_state(rng, rng.choice([0.03, 0.3]))
        ws = MPCWeights(w.Qt, w.Qr * scale, w.R, w.hp, w.hc)
        H, F = condensed_qp(prediction_matrices(tr, w.hp), prediction_matrices(ro, w.hp), nu, x0, Xr, ws)
        r = agp(H, F, iterations=35, step="power")
        P, J = c.qp(mpc_parameters(tr, ro, w, scale), nu, x0, Xr)
        J_np = 0.5 * r.x @ H @ r.x + F @ r.x
        assert abs(J - J_np) <= tol * max(abs(J_np), floor) and np.abs(P - r.x).max() <= tol * DP_MAX
        assert np.all(P >= 0) and np.all(P <= DP_MAX)
        active += bool(np.any((P > 0) & (P < DP_MAX)))
    assert active >= 10  # the comparison saw interior amplitudes, not only the box's corners


def test_compiled_mpc_step_makes_the_numpy_steps_choices(use_build):
    """The compiled step (one C call: the swarm, its QPs, AGP) and the numpy planner (pso_indices,
    condensed_qp, agp) with the same seed choose the same index sequences step after step (warm
    starts carried, restricted tables on some steps) with the same amplitudes, and leave their
    generators in the same state; with the simulated rig's identified models and Q_r x 10, which
    the compiled code takes at run time."""
    from acouman.control.planar import TRIANGLE_PARAMETERS, MPCPlanner
    from acouman.problems.mpc import MPC_WEIGHTS, MPCWeights

    tr, ro = TRIANGLE_PARAMETERS["simulated-rig"]
    w = MPCWeights(MPC_WEIGHTS.Qt, 10 * MPC_WEIGHTS.Qr, MPC_WEIGHTS.R)
    a = MPCPlanner(weights=w, seed=7, backend="c", translation=tr, rotation=ro)
    b = MPCPlanner(weights=w, seed=7, backend="numpy", translation=tr, rotation=ro)
    rng = np.random.default_rng(11)
    seen, interior = set(), 0
    for step in range(40):
        if step == 20:
            a.scale_orientation_weight(3.0)
            b.scale_orientation_weight(3.0)
        x0, Xr = _random_state(rng, 0.03 if step % 2 else 0.5)
        allowed = None
        if step % 5 == 4:
            allowed = np.ones(300, bool)
            allowed[rng.integers(0, 250):][:rng.integers(30, 150)] = False
        pa, Pa, ka = a.plan(x0, Xr, allowed)
        pb, Pb, kb = b.plan(x0, Xr, allowed)
        assert np.array_equal(a.previous, b.previous) and ka == kb, step
        assert abs(Pa - Pb) <= TOL_CODEGEN["mpc"] * DP_MAX and np.allclose(pa, pb, rtol=0, atol=1e-15)
        if allowed is not None:
            assert allowed[a.previous].all()
        seen.add(ka)
        interior += 800 < Pa < 800 + DP_MAX
    assert a.rng.bit_generator.state == b.rng.bit_generator.state and a.qps == b.qps == 40 * 35
    assert len(seen) > 10 and interior > 5  # many different choices, not one answer repeated


def test_compiled_mpc_steps_of_many_objects_in_one_call_equal_one_call_each(use_build, rng):
    from acouman.codegen.mpc import load_mpc, random_count
    from acouman.control.triangles import LookupTable
    from acouman.problems.mpc import mpc_parameters

    c = load_mpc()
    tab = LookupTable()
    n = 3
    params = np.stack([mpc_parameters(*_random_models(rng), rng.uniform(1, 10)) for _ in range(n)])
    states = [_random_state(rng) for _ in range(n)]
    x0, Xr = np.stack([s[0] for s in states]), np.stack([s[1] for s in states])
    u = rng.random((n, random_count(c.structure)))
    warm = np.array([[-1] * 5, [3, 4, 5, 6, 7], [-1] * 5])
    near = np.full((n, 300), -1)
    near[1] = np.minimum(np.arange(300), 150)
    best, P, J, ev = c.step_many(params, tab.values, x0, Xr, u, warm, near)
    for i in range(n):
        b1, p1, j1, e1 = c.step(params[i], tab.values, x0[i], Xr[i], u[i], None if warm[i, 0] < 0 else warm[i],
                                None if near[i, 0] < 0 else near[i])
        assert np.array_equal(b1, best[i]) and np.array_equal(p1, P[i]) and j1 == J[i] and e1 == ev[i] == 35
    assert best[1].max() <= 150


def test_compiled_mpc_float_build(built, rng):
    from acouman.codegen.mpc import CompiledMPC, build_mpc
    from acouman.control.triangles import LookupTable
    from acouman.problems.mpc import condensed_qp, mpc_parameters, prediction_matrices
    from acouman.solvers.agp import agp

    lib = build_mpc(built, "float")
    c = CompiledMPC(lib, json.loads((built / "float" / "mpc_manifest.json").read_text()))
    assert c.dtype == np.float32
    tab = LookupTable()
    for _ in range(5):
        tr, ro, w = _random_models(rng)
        _, vals = tab.world(0.0, 0.0, rng.uniform(0, 2 * np.pi))
        nu = vals[rng.integers(0, 300, 5)]
        x0, Xr = _random_state(rng)
        P, J = c.qp(mpc_parameters(tr, ro, w), nu, x0, Xr)
        H, F = condensed_qp(prediction_matrices(tr, w.hp), prediction_matrices(ro, w.hp), nu, x0, Xr, w)
        r = agp(H, F, iterations=35, step="power")
        J_np = 0.5 * r.x @ H @ r.x + F @ r.x
        tol = TOL_CODEGEN["mpc_float"]
        assert abs(J - J_np) <= tol * abs(J_np) + TOL_CODEGEN["cost_floor"]
        assert np.abs(P - r.x).max() <= tol * DP_MAX


def test_compiled_mpc_missing_is_a_clear_error(tmp_path, monkeypatch):
    from acouman.codegen.mpc import load_mpc
    from acouman.control.planar import TriangleController

    monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
    with pytest.raises(cg.CodegenError, match="acouman codegen"):
        load_mpc()
    c = TriangleController(1)  # auto: the numpy MPC, and the controller says why
    assert c.mpc_backend == "numpy" and "acouman codegen" in c.describe()["mpc"]["backend_note"]


def test_compiled_mpc_refuses_bad_inputs(use_build):
    from acouman.codegen.mpc import load_mpc, random_count
    from acouman.control.triangles import LookupTable
    from acouman.problems.mpc import MPC_WEIGHTS, TRIANGLE_ROTATION, TRIANGLE_TRANSLATION, mpc_parameters

    c = load_mpc()
    p = mpc_parameters(TRIANGLE_TRANSLATION, TRIANGLE_ROTATION, MPC_WEIGHTS)
    x0, Xr = np.zeros(6), np.zeros((10, 6))
    u = np.random.default_rng(0).random(random_count(c.structure))
    with pytest.raises(cg.CodegenError, match="table of shape"):
        c.step(p, LookupTable(m=120).values, x0, Xr, u)
    with pytest.raises(cg.CodegenError, match="350 random numbers"):
        c.step(p, LookupTable().values, x0, Xr, u[:100])


def test_compiled_mpc_serves_any_model_but_only_its_structure(use_build):
    """Compatibility is the manifest's structure hash: identified models, other weights and
    Q_r scaled run compiled with no rebuild; another horizon, table size, swarm or AGP budget
    does not, and the controller says why it runs numpy."""
    from acouman.codegen.mpc import load_mpc
    from acouman.control.planar import MPCPlanner, TriangleController, TriangleControllerConfig
    from acouman.control.triangles import LookupTable
    from acouman.problems.mpc import (
        MPC_WEIGHTS,
        TRIANGLE_SIM_RIG_ROTATION,
        TRIANGLE_SIM_RIG_TRANSLATION,
        MPCWeights,
        mpc_structure,
    )

    w = MPC_WEIGHTS
    p = MPCPlanner(weights=MPCWeights(w.Qt * 2, 33 * w.Qr, w.R * 3), backend="c",
                   translation=TRIANGLE_SIM_RIG_TRANSLATION, rotation=TRIANGLE_SIM_RIG_ROTATION)
    assert p.compiled is not None and p.params[0] == TRIANGLE_SIM_RIG_TRANSLATION.d
    for args in [(MPCWeights(w.Qt, w.Qr, w.R, 12, w.hc), 300, 5, 7, 35), (w, 120, 5, 7, 35), (w, 300, 8, 7, 35),
                 (w, 300, 5, 7, 20)]:
        with pytest.raises(cg.CodegenError, match="another structure"):
            load_mpc(structure=mpc_structure(*args))
    c = TriangleController(1, config=TriangleControllerConfig(translation=TRIANGLE_SIM_RIG_TRANSLATION,
                                                              rotation=TRIANGLE_SIM_RIG_ROTATION, qr_scale=10))
    assert c.mpc_backend == "c" and c.describe()["mpc"]["backend_note"] == ""
    c = TriangleController(1, config=TriangleControllerConfig(particles=8))
    assert c.mpc_backend == "numpy" and "particles 8 (built: 5)" in c.describe()["mpc"]["backend_note"]
    with pytest.raises(cg.CodegenError, match="m 120"):
        MPCPlanner(table=LookupTable(m=120), backend="c")


def test_triangle_controller_compiled_equals_numpy(use_build):
    """Two triangles on the orbit with the identified models: the controller with the
    compiled MPC (every object's step in one call) gives the numpy controller's points,
    amplitudes and inputs period after period, from the same measurements."""
    from acouman.control.planar import TRIANGLE_PARAMETERS, TriangleController, TriangleControllerConfig, orbit

    tr, ro = TRIANGLE_PARAMETERS["simulated-rig"]
    traj = orbit(2, 0.012, centres=np.array([[-0.03, 0.0], [0.03, 0.0]]))
    ctl = {b: TriangleController(2, config=TriangleControllerConfig(translation=tr, rotation=ro, qr_scale=10,
                                                                     mpc_backend=b, clearance=0.01), trajectory=traj)
           for b in ("c", "numpy")}
    assert ctl["c"].mpc_backend == "c"
    rng = np.random.default_rng(5)
    restricted = 0
    for k in range(15):
        t = 0.04 * k
        meas = traj(t) + np.column_stack([rng.normal(0, 0.002, (2, 2)), rng.normal(0, 0.05, 2)])
        out = {}
        for name, c in ctl.items():
            c.update(meas)
            out[name] = c.control(t)
        (oa, pa, aa, ua), (ob, pb, ab, ub) = out["c"], out["numpy"]
        assert np.array_equal(oa, ob) and len(oa) == 2
        assert np.allclose(pa, pb, rtol=0, atol=1e-15)
        assert np.allclose(aa, ab, rtol=0, atol=TOL_CODEGEN["mpc"] * DP_MAX)
        assert np.allclose(ua, ub, rtol=TOL_CODEGEN["mpc"], atol=0)
        est = ctl["c"].estimate
        restricted += not ctl["c"]._allowed(0, est, ctl["c"].table.world(*est[0])[0]).all()
    assert [p.qps for p in ctl["c"].planners] == [p.qps for p in ctl["numpy"].planners] == [15 * 35] * 2
    assert restricted > 5  # the neighbour's clearance restricted the table on most periods


@needs_cross
def test_aarch64_mpc_step_under_qemu_matches_native(built, rng):
    """The MPC step cross-built for the Pi and run under qemu-aarch64 makes the native build's
    choices with the same amplitudes and cost, bit for bit, and the native driver computes
    what the Python-loaded library computes; identified models, restricted table, warm start."""
    from acouman.codegen.mpc import (
        CompiledMPC,
        build_mpc,
        parse_mpc_driver_output,
        random_count,
        write_mpc_driver_input,
    )
    from acouman.control.planar import TRIANGLE_PARAMETERS
    from acouman.control.triangles import LookupTable
    from acouman.problems.mpc import MPC_WEIGHTS, mpc_parameters

    lib = build_mpc(built, "double", "native", driver=True)
    build_mpc(built, "double", "aarch64", driver=True)
    c = CompiledMPC(lib, json.loads((built / "double" / "mpc_manifest.json").read_text()))
    tab = LookupTable()
    for case in range(4):
        params = mpc_parameters(*TRIANGLE_PARAMETERS["simulated-rig"], MPC_WEIGHTS, 10.0) if case < 2 else \
            mpc_parameters(*_random_models(rng), rng.uniform(1, 30))
        x0, Xr = _random_state(rng, 0.05)
        u = rng.random(random_count(c.structure))
        near = np.minimum(np.arange(300), 200) if case % 2 else None
        warm = np.array([10, 11, 12, 13, 13]) if case == 3 else None
        inp = built / f"mpc-driver-{case}.bin"
        write_mpc_driver_input(inp, params, tab.values, x0, Xr, u, near, warm)
        nat = subprocess.run([str(cg.build_dir(built, "double", "native") / "mpc_driver"), str(inp)],
                             capture_output=True, text=True, timeout=60)
        arm = subprocess.run(["qemu-aarch64", str(cg.build_dir(built, "double", "aarch64") / "mpc_driver"), str(inp)],
                             capture_output=True, text=True, timeout=120)
        assert nat.returncode == 0 and arm.returncode == 0, arm.stderr
        assert nat.stdout == arm.stdout  # printed with 17 significant digits: bit for bit
        (a,) = parse_mpc_driver_output(nat.stdout)
        best, P, J, evals = c.step(params, tab.values, x0, Xr, u, warm, near)
        assert np.array_equal(a["best"], best) and np.array_equal(a["P"], P) and a["J"] == J and a["evals"] == 35


def test_a_runs_backend_chooses_the_mpcs(use_build, tmp_path, monkeypatch):
    """``--backend numpy`` forces the numpy MPC (the reference path), ``auto`` takes the
    compiled step with the identified models, ``c`` insists and fails in one line without a build."""
    from acouman.experiments.tasks import TriangleRunConfig, build_task

    assert build_task(TriangleRunConfig(backend="numpy")).controller.mpc_backend == "numpy"
    task = build_task(TriangleRunConfig())
    assert task.controller.mpc_backend == "c" and task.config["controller"]["mpc"]["backend"] == "c"
    monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
    with pytest.raises(cg.CodegenError, match="run `acouman codegen`"):
        build_task(TriangleRunConfig(backend="c"))
    task = build_task(TriangleRunConfig())
    assert task.config["controller"]["mpc"]["backend"] == "numpy"
    assert "acouman codegen" in task.config["controller"]["mpc"]["backend_note"]


# ------------------------------------------------------------------ field shaping end to end
def _wrapped(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a, float) - np.asarray(b, float))))).max()


@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
def test_compiled_propagator_rows_equal_numpy(use_build, precision, name, array16, rng):
    """The propagators inside the compiled shaping call, at random points over and beside the
    array (some behind no transducer's axis), against acouman.field.propagators."""
    cc = cg.load(precision=precision).get(name)
    tol = TOL_CODEGEN["rows_double" if precision == "double" else "rows_float"]
    for _ in range(5):
        pts = np.column_stack([rng.uniform(-0.12, 0.12, (4, 2)), rng.uniform(0.005, 0.25, 4)])
        rows, frows = cc.rows(array16, pts)
        pb = FieldProblem(name, array16, pts, np.ones((4, cc.n_targets)), validate=False)
        for got, want in ((rows, pb.rows), (frows, pb.field_rows)):
            scale = np.abs(want).max(axis=2, keepdims=True)
            assert (np.abs(got - want) / scale).max() < tol
    # a disabled transducer contributes nothing; a point on a transducer is refused
    enabled = np.ones(array16.n, bool)
    enabled[[0, 17]] = False
    rows, _ = cc.rows(array16.with_enabled(enabled), pts)
    assert not rows[:, :, [0, 17]].any() and rows[:, :, 1].any()
    with pytest.raises(cg.CodegenError, match="coincides"):
        cc.rows(array16, array16.positions[:1])


@pytest.mark.parametrize("K", [1, 2, 4])
@pytest.mark.parametrize("name", BUILTIN_CRITERIA)
def test_compiled_shaping_call_equals_the_numpy_path(use_build, name, K, array16, rng):
    """Points, targets and a start in; phases, whole degrees, achieved field out, in one call,
    against FieldProblem + the numpy LM + quantise_phases."""
    from acouman.phases import quantise_phases

    cc = cg.load().get(name)
    pts = random_plane_points(rng, K)
    tg = targets_for(name, rng, K)
    pb = FieldProblem(name, array16, pts, tg)
    phi0 = pb.initial_phases()
    ref = solve_lm(pb, phi0, backend="numpy", tolerance=1e-6, max_iterations=60)
    out = cc.shape(array16, pts, tg, pb.options, phi0, max_iterations=60, tolerance=1e-6)
    assert cg.LM_STATUS[out.code] == ref.status and out.iterations == ref.iterations
    assert _wrapped(out.phases, ref.phases) < TOL_CODEGEN["shape_rad"]
    assert (out.degrees == quantise_phases(ref.phases)).all()
    tol = TOL_CODEGEN["shape_field"]
    assert np.allclose(out.achieved[:, 0], ref.amplitudes, rtol=tol, atol=0)
    # grad |P|^2 cancels near a maximum: compared on the scale of the gradient bound
    assert np.allclose(out.achieved[:, 1:], ref.gradients[:, :2], rtol=0, atol=tol * GRADIENT_CAP)
    assert abs(np.abs(out.residual).max() - ref.max_residual) < 1e-9


def test_compiled_shaping_reports_unreachable_and_nan(use_build, array16):
    cc = cg.load().get("local_max")
    pts = np.array([[0.0, 0.0, 0.075]])
    opts = FieldProblem("local_max", array16, pts, [2000.0]).options
    out = cc.shape(array16, pts, np.array([[2400.0]]), opts, np.zeros(array16.n), max_iterations=20, tolerance=1e-4)
    assert out.code >= 0
    far = np.array([[0.0, 0.0, 3.0]])  # 3 m up: at most a few hundred Pa reachable
    out = cc.shape(array16, far, np.array([[2400.0]]), opts, np.zeros(array16.n), max_iterations=20, tolerance=1e-4)
    assert cg.LM_STATUS[out.code] == "unreachable" and out.bad_point == 0 and out.reach[0, 0] < 2400


def _moving(k, n=3):
    ang = 0.05 * k + np.arange(n) * 2 * np.pi / n
    return np.column_stack([0.03 * np.cos(ang), 0.03 * np.sin(ang), np.full(n, 0.075)])


@pytest.mark.parametrize("mode", ["amplitude", "gradient"])
def test_shaper_runs_each_period_in_one_compiled_call_as_the_numpy_path_does(use_build, array16, mode):
    """Thirty periods of three moving points: the compiled shaper (after the cold start) sends
    what the numpy shaper sends, degree for degree, and says which path ran."""
    from acouman.shaping import FieldShaper

    c, n = FieldShaper(array16), FieldShaper(array16, backend="numpy")
    targets = (np.array([1500.0, 1800.0, 2100.0]) if mode == "amplitude"
               else np.array([[-4e8, 2e8], [3e8, 3e8], [1e8, -5e8]]))
    for k in range(30):
        a, b = c.solve(mode, _moving(k), targets), n.solve(mode, _moving(k), targets)
        assert a.ok and b.ok and a.status == b.status and a.iterations == b.iterations
        assert (a.phases_deg == b.phases_deg).all() and (a.duties == b.duties).all()
        assert _wrapped(a.phases, b.phases) < TOL_CODEGEN["shape_rad"]
        assert np.allclose(a.achieved, b.achieved, rtol=TOL_CODEGEN["shape_field"], atol=0)
    lib = cg.load().path
    assert c.report() == {"backends": {"c": 30}, "compiled_calls": 29, "notes": [], "library": str(lib)}
    assert n.report() == {"backends": {"numpy": 30}, "compiled_calls": 0, "notes": [], "library": None}
    assert lib.parent == cg.build_dir(use_build, "double", "native")


def test_compiled_shaper_refuses_what_the_numpy_shaper_refuses(use_build, array16):
    from acouman.shaping import FieldShaper

    c, n = FieldShaper(array16, keep_last=2), FieldShaper(array16, backend="numpy", keep_last=2)
    for sh in (c, n):
        assert sh.solve("amplitude", _moving(0), np.full(3, 1500.0)).ok
    bad = [
        (np.array([[0.0, 0.0, 3.0]]), np.array([2400.0])),  # unreachable 3 m up
        (np.array([[0.0, 0.0, 0.075], [0.0005, 0.0, 0.075]]), np.array([1000.0, 1000.0])),  # 0.5 mm apart
        (np.array([[0.0, 0.0, 0.075]]), np.array([np.nan])),
        (np.array([[np.nan, 0.0, 0.075]]), np.array([1000.0])),
    ]
    for pts, tg in bad:
        a, b = c.solve("amplitude", pts, tg), n.solve("amplitude", pts, tg)
        assert not a.ok and not b.ok and a.message == b.message and a.message
        assert (a.phases_deg == b.phases_deg).all() and (a.duties == b.duties).all()
    assert not a.duties.any()  # keep_last = 2 failed periods, then every output off


def test_first_use_builds_the_committed_sources_for_this_machine(tmp_path, monkeypatch, caplog, array16):
    """A fresh checkout has sources but no build: the first call that needs the library builds
    it, with a one-line note, into a directory keyed by this machine; later calls reuse it."""
    import logging

    from acouman.codegen import library as lib_mod
    from acouman.shaping import FieldShaper

    shutil.copytree(ROOT / "generated" / "double", tmp_path / "double")
    monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
    monkeypatch.setattr(lib_mod, "_TRIED", set())
    with caplog.at_level(logging.WARNING, logger="acouman.codegen"):
        sh = FieldShaper(array16)
        for k in range(3):
            assert sh.solve("amplitude", _moving(k), np.full(3, 1500.0)).ok
    notes = [r.getMessage() for r in caplog.records if "compiling the generated kernels" in r.getMessage()]
    assert len(notes) == 1 and str(tmp_path) in notes[0]
    assert sh.report()["backends"] == {"c": 3} and sh.report()["compiled_calls"] == 2
    bdir = cg.build_dir(tmp_path, "double", "native")
    assert bdir.name == f"native-double-{cg.machine_key('native')}" and (bdir / "build.json").is_file()
    caplog.clear()
    assert not cg.ensure_built(tmp_path, "double", "native")  # cached: nothing to do
    assert not caplog.records
    from acouman.codegen.mpc import load_mpc  # the MPC's sources are rendered on the machine, then built

    with caplog.at_level(logging.WARNING, logger="acouman.codegen"):
        mpc = load_mpc(tmp_path)
    assert mpc is not None and (tmp_path / "double" / "mpc_manifest.json").is_file()
    assert any("MPC for this machine (first use)" in r.getMessage() for r in caplog.records)


def test_a_build_from_older_sources_is_rebuilt_on_first_use(tmp_path, monkeypatch, caplog, array16):
    """An updated checkout (its committed sources differ from what this machine built) is
    rebuilt by the first call that loads the library, instead of leaving the criteria stale."""
    import json
    import logging

    from acouman.codegen import library as lib_mod
    from acouman.shaping import FieldShaper

    shutil.copytree(ROOT / "generated" / "double", tmp_path / "double")
    monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
    assert cg.ensure_built(tmp_path, "double", "native")
    rec = cg.build_dir(tmp_path, "double", "native") / "build.json"
    record = json.loads(rec.read_text())
    record["sources_hash"] = "0" * 64  # as built from an earlier checkout
    record["problems"] = {n: "0" * 64 for n in record["problems"]}
    rec.write_text(json.dumps(record))
    monkeypatch.setattr(lib_mod, "_TRIED", set())
    monkeypatch.setattr(lib_mod, "_CACHE", {})
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="acouman.codegen"):
        sh = FieldShaper(array16)
        for k in range(2):
            assert sh.solve("amplitude", _moving(k), np.full(3, 1500.0)).ok
    notes = [r.getMessage() for r in caplog.records if "compiling the generated kernels" in r.getMessage()]
    assert len(notes) == 1 and "changed since its last build" in notes[0]
    assert sh.report()["backends"] == {"c": 2} and not sh.report()["notes"]
    assert json.loads(rec.read_text())["sources_hash"] != "0" * 64


def test_a_kernel_build_keeps_the_mpc_library(tmp_path):
    """The kernels' build removes its own earlier libraries, not the MPC's beside it (which the
    next run would otherwise build again, or, refused a build, run in numpy)."""
    from acouman.codegen.mpc import build_mpc

    shutil.copytree(ROOT / "generated" / "double", tmp_path / "double")
    mpc = build_mpc(tmp_path)  # a run's MPC is loaded, and built, before the shaper's kernels
    bdir = cg.build_dir(tmp_path, "double", "native")
    (bdir / "libacouman-000000000000.so").write_bytes(b"")  # a library of earlier sources
    record = cg.build(tmp_path, "double", "native")
    assert sorted(p.name for p in bdir.glob("*.so")) == sorted([record["library"], mpc.name])


def test_no_autobuild_refuses_and_the_shaper_says_it_fell_back(tmp_path, monkeypatch, array16):
    from acouman.codegen import library as lib_mod
    from acouman.shaping import FieldShaper

    shutil.copytree(ROOT / "generated" / "double", tmp_path / "double")
    monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
    monkeypatch.setenv("ACOUMAN_NO_AUTOBUILD", "1")
    monkeypatch.setattr(lib_mod, "_TRIED", set())
    sh = FieldShaper(array16)
    for k in range(2):
        assert sh.solve("amplitude", _moving(k), np.full(3, 1500.0)).ok
    rep = sh.report()
    assert rep["backends"] == {"numpy": 2} and len(rep["notes"]) == 1 and "acouman codegen" in rep["notes"][0]


def test_the_shapers_status_table_is_the_codegen_one():
    from acouman.shaping import _LM_STATUS

    assert _LM_STATUS == cg.LM_STATUS


def test_bench_shaping_runs_both_paths_in_turns_on_one_path_of_points():
    from acouman.experiments.bench import bench_shaping

    res = bench_shaping(periods=7, points=(2,), modes=("amplitude",), block=3)
    (case,) = res["cases"]
    assert res["settings"]["block"] == 3 and case["ok"]
    assert case["compiled_calls"] == 6 and case["backends"] == {"c": 7}  # the cold start: the LM alone compiled
    assert case["c"]["p50_us"] > 0 and case["ratio_p50"] == case["numpy"]["p50_us"] / case["c"]["p50_us"]
