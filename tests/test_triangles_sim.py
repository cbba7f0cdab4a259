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

from .conftest import TOL_PLANAR, TOL_SIMULATION, colour_mask, crop, distance_to_curve, near, read_png


@pytest.mark.slow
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
    tol = TOL_SIMULATION["wrench_vs_area"]
    assert np.allclose(grad[0], g.mean(axis=0) * area, rtol=tol, atol=tol * np.abs(g.mean(0) * area).max())
    torque = (r[:, 0] * g[:, 1] - r[:, 1] * g[:, 0]).mean() * area
    assert curl[0] == pytest.approx(torque, rel=TOL_SIMULATION["torque_vs_area"])


def test_triangle_camera_wraps_angles_and_delays():
    cam = TriangleCamera(1, delay=2, Vt=0.0, Vr=0.0, miss_probability=0.0, rng=np.random.default_rng(0))
    out = [cam.observe([[0.0, 0.0, 7.0 + k]]) for k in range(4)]
    assert np.isnan(out[1]).all() and out[2][0, 2] == pytest.approx(7.0 % (2 * np.pi))


@pytest.mark.parametrize("controller", ["lqr", pytest.param("mpc", marks=pytest.mark.slow)])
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
    assert d["plant_field"] == "c"  # the simulated rig's |P|^2 ran compiled, and the summary says so
    assert d["geometry_backend"] == "c"  # so did the controller's clearance test
    code = main(["simulate", "triangles", "--controller", "lqr", "--trajectory", "hold", "--duration", "1",
                 "--out", str(tmp_path / "numpy"), "--json", "--backend", "numpy"])
    d = json.loads(capsys.readouterr().out)
    assert code == 0 and d["geometry_backend"] == "numpy"  # the reference path, forced and said


def test_figure_5_2_and_bench_mpc(tmp_path, capsys, saved_figures):
    from matplotlib.quiver import Quiver

    from acouman.cli import main
    from acouman.control.triangles import LookupTable, pseudo_force

    out = tmp_path / "pf.png"
    assert main(["figure", "pseudo-forces", "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    # figure 5.2, one panel per model: the triangle filled grey at its centroid; from every sixth
    # table point an arrow along that model's pseudo-force (blue 60 % of the way along it, none
    # the other way); torque markers on the points: a red cross where it is negative, a red ring
    # (empty in the middle) where it is positive
    fig = saved_figures.to(out)
    img = read_png(out)
    tab = LookupTable()
    pts = tab.points[::6]
    grey, red = colour_mask(img, "#dddddd", 0.03), colour_mask(img, "#d62728", 0.2)
    assert len(fig.axes) == 3
    for ax, model in zip(fig.axes, ("volume", "edges", "closest")):
        assert near(grey, *fig.to_pixels(ax, [0.0], [0.0]), 0).all(), model
        vals = pseudo_force(tab.triangle, pts, model)
        f = vals[:, :2] / np.abs(vals[:, :2]).max()
        tau = vals[:, 2] / np.abs(vals[:, 2]).max()
        cols, rows = fig.to_pixels(ax, pts[:, 0] * 1e3, pts[:, 1] * 1e3)
        quiver, = [c for c in ax.collections if isinstance(c, Quiver)]
        length = ax.get_window_extent().width / quiver.scale  # px per unit of the normalised force
        blue = crop(colour_mask(img, "#1f77b4", 0.15), fig.box(ax))
        along = near(blue, cols + 0.6 * f[:, 0] * length, rows - 0.6 * f[:, 1] * length, 1.5)
        back = near(blue, cols - 0.6 * f[:, 0] * length, rows + 0.6 * f[:, 1] * length, 1.5)
        assert along.mean() > 0.9 and back.mean() < 0.1, model
        ring = np.sqrt(200 * np.abs(tau) + 4) / 2 * fig.fig.dpi / 72  # marker radius, px
        neg, pos = tau < 0, (tau > 0) & (ring > 5)
        assert neg.sum() > 5 and pos.sum() > 5
        assert near(red, cols[neg], rows[neg], 1.5).mean() > 0.75, model
        assert not near(red, cols[pos], rows[pos], 1.5).any(), model
        around = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        for c, r, rad in zip(cols[pos], rows[pos], ring[pos]):
            assert near(red, c + rad * np.cos(around), r + rad * np.sin(around), 1.5).mean() > 0.75, model
    js = tmp_path / "mpc.json"
    assert main(["bench", "mpc", "--instances", "5", "--steps", "2", "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert d["instances"] == 5 and d["qps_per_step"] == 35
    times = d["step_time_s"]
    if times["c"] is None:  # no build: the benchmark says so instead of a time
        assert any("compiled MPC not measured" in n for n in d["notes"])
    else:
        assert times["c"] < times["numpy"]  # the point of compiling it (measured 0.4 against 40 ms)
    assert d["agp_rel_suboptimality_max"] <= TOL_PLANAR["agp_suboptimality"]


@pytest.mark.slow
def test_cli_triangles_plot_writes_figure_5_6(tmp_path, capsys, saved_figures):
    from acouman.cli import main
    from acouman.figures.runs import _COLORS

    code = main(["simulate", "triangles", "--controller", "mpc", "--duration", "6", "--plot", "--out", str(tmp_path)])
    assert code == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert "lqr" in s["comparison"] and s["controller"] == "mpc"
    # figure 5.6: x, y and orientation against time and the path in the plane, LQR in the first
    # colour and MPC in the second, each where its own log has it
    fig = saved_figures.to(tmp_path / "comparison.png")
    img = read_png(tmp_path / "comparison.png")
    assert len(fig.axes) == 4
    for m, log in enumerate((tmp_path / "lqr" / "log.npz", tmp_path / "log.npz")):
        a, _ = load_log(log)
        t, q = a["t"], a["true"][:, 0]
        series = [(t, q[:, 0] * 1e3), (t, q[:, 1] * 1e3), (t, np.degrees(np.unwrap(q[:, 2]))),
                  (q[:, 0] * 1e3, q[:, 1] * 1e3)]
        for ax, (x, y) in zip(fig.axes, series):
            ink = crop(colour_mask(img, _COLORS[m]), fig.box(ax), fig.legend_box(ax))
            path = fig.to_pixels(ax, x, y)
            on_path = distance_to_curve(ink.shape, *path)[ink] <= 2
            assert ink.sum() > 200 and on_path.mean() > 0.95, (m, ax.get_ylabel())
            assert near(ink, *path, 2).mean() > 0.7, (m, ax.get_ylabel())  # MPC, drawn second, hides some of LQR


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
    reach, roundoff = TOL_SIMULATION["subaperture_reach"], TOL_SIMULATION["subaperture_roundoff_pa"]
    assert reach * 1700 <= ach[0] <= 1700.0 + roundoff
    assert 20 < on.sum() < 128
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

    for how, bound in (("subaperture", TOL_SIMULATION["subaperture_invariance"]), ("lm", None)):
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
        assert np.all(ach <= AMPLITUDE_CAP) and on.sum() < arr.n
        assert np.all(ach > TOL_SIMULATION["subaperture_pair_reach"] * AMPLITUDE_CAP)
