"""Simulated triangles: the boundary-integral wrench, the closed loop holding a pose, the CLI."""

import json

import numpy as np
import pytest

from acouman.control.triangles import Triangle
from acouman.experiments.runs import simulate
from acouman.experiments.tasks import TriangleRunConfig
from acouman.runtime.log import load_log
from acouman.simrig.cameras import TriangleCamera
from acouman.simrig.plants import triangle_wrench


def test_boundary_wrench_equals_the_area_integral(array16, rng):
    from acouman.field import field_values

    tri = Triangle()
    phases = rng.uniform(0, 2 * np.pi, 256)
    pose = (0.01, -0.004, 0.8)
    grad, curl = triangle_wrench(array16, phases, [pose], tri, 0.075, 16)
    V = tri.world_vertices(*pose)
    n = 200
    u = (np.arange(n) + 0.5) / n
    U, W = np.meshgrid(u, u)
    m = U + W < 1
    P = V[0] + U[m][:, None] * (V[1] - V[0]) + W[m][:, None] * (V[2] - V[0])
    g = field_values(array16, np.column_stack([P, np.full(len(P), 0.075)]), phases, order=1).grad_abs2[:, :2]
    r = P - np.array(pose[:2])
    area = tri.area
    assert np.allclose(grad[0], g.mean(axis=0) * area, rtol=0.03, atol=0.03 * np.abs(g.mean(0) * area).max())
    assert curl[0] == pytest.approx((r[:, 0] * g[:, 1] - r[:, 1] * g[:, 0]).mean() * area, rel=0.05)


def test_triangle_camera_wraps_angles_and_delays():
    cam = TriangleCamera(1, delay=2, Vt=0.0, Vr=0.0, miss_probability=0.0, rng=np.random.default_rng(0))
    out = [cam.observe([[0.0, 0.0, 7.0 + k]]) for k in range(4)]
    assert np.isnan(out[1]).all() and out[2][0, 2] == pytest.approx(7.0 % (2 * np.pi))


@pytest.mark.parametrize("controller", ["lqr", "mpc"])
def test_closed_loop_holds_a_triangle(tmp_path, controller):
    s = simulate(TriangleRunConfig(controller=controller, trajectory="hold", duration=12.0, seed=1),
                           tmp_path)
    assert s["rms_position_mm"][0] < 4.0 and s["rms_orientation_deg"][0] < 6.0
    assert s["max_commanded_amplitude_pa"] <= 2500.0
    a, _ = load_log(tmp_path / "log.npz")
    assert a["true"].shape == (300, 1, 3) and a["reference"].shape == (300, 1, 3) and bool(a["complete"])


def test_cli_simulate_triangles_json(tmp_path, capsys):
    from acouman.cli import main

    code = main(["simulate", "triangles", "--controller", "lqr", "--trajectory", "hold", "--duration", "3",
                 "--out", str(tmp_path), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code == 0
    for key in ("rms_position_mm", "rms_orientation_deg", "compute_ms_p50", "compute_ms_p99", "overruns", "log"):
        assert key in d


def test_figure_5_2_and_bench_mpc(tmp_path, capsys):
    from acouman.cli import main

    out = tmp_path / "pf.png"
    assert main(["figure", "pseudo-forces", "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG" and out.stat().st_size > 30000
    js = tmp_path / "mpc.json"
    assert main(["bench", "mpc", "--instances", "5", "--steps", "2", "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert d["instances"] == 5 and d["step_time_s"]["numpy"] > 0 and d["qps_per_step"] == 35
    assert d["agp_rel_suboptimality_max"] <= 1e-3


def test_cli_triangles_plot_writes_figure_5_6(tmp_path, capsys):
    from acouman.cli import main

    code = main(["simulate", "triangles", "--controller", "mpc", "--duration", "6", "--plot", "--out", str(tmp_path)])
    assert code == 0
    assert (tmp_path / "comparison.png").stat().st_size > 30000 and (tmp_path / "lqr" / "log.npz").is_file()
    s = json.loads((tmp_path / "summary.json").read_text())
    assert "lqr" in s["comparison"] and s["controller"] == "mpc"


def test_subaperture_foci_are_clean_and_capped():
    """Sub-aperture foci reach their amplitudes from below within 2 % (one point) and switch
    the unneeded transducers off; the cap is refused; and the wrench such a focus puts on a
    triangle is the same, in the triangle's frame, wherever the triangle sits (within 10 %),
    where the whole-array LM solve's differs by more than half."""
    from acouman.array import TransducerArray
    from acouman.control.triangles import LookupTable
    from acouman.errors import AmplitudeCapError
    from acouman.problems import FieldProblem
    from acouman.shaping import subaperture_foci
    from acouman.simrig.plants import triangle_wrench
    from acouman.solvers import solve_lm

    arr = TransducerArray.acouman16()
    ph, on, ach = subaperture_foci(arr, [[0.01, -0.02, 0.075]], [1700.0])
    assert 0.98 * 1700 <= ach[0] <= 1700.0 + 1e-9 and 20 < on.sum() < 128
    with pytest.raises(AmplitudeCapError):
        subaperture_foci(arr, [[0.0, 0.0, 0.075]], [2600.0])
    tab = LookupTable()

    def body_wrenches(pose, how):
        pts, _ = tab.world(*pose)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        out = []
        for i in range(0, tab.m, 30):
            p3 = [[*pts[i], 0.075]]
            if how == "subaperture":
                phases, on, _ = subaperture_foci(arr, p3, [1700.0])
                a = arr.with_enabled(on)
            else:
                phases = solve_lm(FieldProblem("local_max", arr, p3, [1700.0], start="detune"), backend="numpy").phases
                a = arr
            g, t = triangle_wrench(a, phases, [list(pose)], tab.triangle, 0.075)
            out.append([g[0, 0] * c + g[0, 1] * s, -g[0, 0] * s + g[0, 1] * c, t[0]])
        return np.array(out)

    for how, bound in (("subaperture", 0.10), ("lm", None)):
        a, b = body_wrenches((0.0, 0.0, 0.0), how), body_wrenches((0.02, -0.015, 1.0), how)
        diff = np.linalg.norm(b - a) / np.linalg.norm(a)
        if bound is not None:
            assert diff < bound
        else:
            assert diff > 0.5


def test_subaperture_foci_never_exceed_the_cap_together():
    """Two foci at the cap 12-30 mm apart: the other sub-aperture adds to or takes from each
    point (measured: up to 16 % below at 12 mm), and the sub-apertures are trimmed until no
    point is above 2500 Pa."""
    from acouman.array import AMPLITUDE_CAP, TransducerArray
    from acouman.shaping import subaperture_foci

    arr = TransducerArray.acouman16()
    for gap in (0.012, 0.02, 0.03):
        pts = [[0.0, 0.0, 0.075], [gap, 0.0, 0.075]]
        _, on, ach = subaperture_foci(arr, pts, [AMPLITUDE_CAP, AMPLITUDE_CAP])
        assert np.all(ach <= AMPLITUDE_CAP) and np.all(ach > 0.8 * AMPLITUDE_CAP) and on.sum() < arr.n
