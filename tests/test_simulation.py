"""The simulated rig and the sphere loop: physics, camera, logs, safety, interruption."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from acouman.errors import ConfigError
from acouman.experiments.runs import load_run_config, simulate
from acouman.runtime.log import RunLog, load_log
from acouman.simrig.cameras import CameraConfig, SimulatedCamera
from acouman.simrig.plants import PlantConfig, SpherePlant, footprint_gradient, waterline_radius

from .conftest import TOL_SIMULATION, colour_mask, crop, distance_to_curve, near, read_gif, read_png

#: the arrays every run log holds (README, "Simulated runs"); the configuration comes back separately
LOG_KEYS = {"t", "phases", "phases_deg", "duties", "points", "amplitudes", "gradients", "reference", "measured",
            "true", "estimate", "poses", "u", "compute_s", "stage_s", "solve_ok", "generator_ok", "late_s", "missed",
            "transducers", "outputs_off_at_exit"}


def test_waterline_radius():
    assert waterline_radius(0.005, 0.5) == pytest.approx(0.005)  # half submerged: the equator
    # polypropylene
    assert waterline_radius(0.005, 0.9) == pytest.approx(0.00397, abs=TOL_SIMULATION["waterline_m"])


@pytest.mark.slow
def test_footprint_mean_equals_the_area_average_of_the_gradient(array16, rng):
    """The rim formula (divergence theorem) against a direct average over the disc's area."""
    from acouman.field import field_values

    phases = rng.uniform(0, 2 * np.pi, 256)
    c, r = np.array([0.012, -0.007]), 0.004
    g = footprint_gradient(array16, phases, c[None, :], r, 0.075, 16)[0]
    n = 201
    xs = np.linspace(-r, r, n)
    X, Y = np.meshgrid(xs, xs)
    inside = X**2 + Y**2 <= r * r
    pts = np.column_stack([c[0] + X[inside], c[1] + Y[inside], np.full(inside.sum(), 0.075)])
    area = field_values(array16, pts, phases, order=1).grad_abs2[:, :2].mean(axis=0)
    tol = TOL_SIMULATION["footprint_vs_area"]
    assert np.allclose(g, area, rtol=tol, atol=tol * np.abs(area).max())


def test_free_drift_decays_with_the_drag(array16):
    plant = SpherePlant(array16, [[0.0, 0.0]], PlantConfig(force_gain=1e-10))
    plant.v[:] = [0.01, 0.0]
    plant.step_free(1.0)
    assert plant.v[0, 0] == pytest.approx(0.01 * np.exp(-2.2), rel=TOL_SIMULATION["free_drift"])
    assert plant.p[0, 0] == pytest.approx(0.01 * (1 - np.exp(-2.2)) / 2.2, rel=TOL_SIMULATION["free_drift"])


def test_contacts_and_walls(array16):
    plant = SpherePlant(array16, [[0.0, 0.0], [0.004, 0.0], [0.1, 0.0]], PlantConfig(force_gain=1e-10))
    d = np.linalg.norm(plant.p[0] - plant.p[1])
    assert d >= 0.010 - TOL_SIMULATION["ball_contact_m"]  # no overlap of two 10 mm balls
    assert plant.p[2, 0] <= 0.060 - 0.005 + TOL_SIMULATION["wall_m"]  # inside the pool


def test_field_pushes_the_ball_away_from_a_focus(array16):
    from acouman import shape_field

    plant = SpherePlant(array16, [[0.01, 0.0]])
    sol = shape_field([[0.006, 0.0, 0.075]], [2200.0], "local_max")  # focus 4 mm on the -x side
    acc = plant.acceleration(sol.phases, plant.p)
    assert acc[0, 0] > 0.05 and abs(acc[0, 1]) < 0.3 * acc[0, 0]


def test_camera_delay_noise_and_misses():
    cam = SimulatedCamera(1, CameraConfig(delay=2, noise_variance=1.17e-6, miss_probability=0.1),
                          np.random.default_rng(0))
    out = [cam.observe(np.array([[k * 1e-3, 0.0]])) for k in range(5000)]
    assert np.isnan(out[0]).all() and np.isnan(out[1]).all()
    y = np.array(out[2:])[:, 0]
    true = np.arange(5000 - 2) * 1e-3
    seen = np.isfinite(y[:, 0])
    assert abs((1 - seen.mean()) - 0.1) < TOL_SIMULATION["camera_miss_fraction"]
    resid = y[seen, 0] - true[seen]
    assert np.var(resid) == pytest.approx(1.17e-6, rel=TOL_SIMULATION["camera_variance"])
    assert abs(resid.mean()) < TOL_SIMULATION["camera_bias_m"]


def _short(tmp_path, **kw):
    args = dict(objects=2, trajectory="hold", duration=6.0, mode="amplitude", seed=1)
    args.update(kw)
    cfg = load_run_config(None, **args)
    return simulate(cfg, tmp_path)


def test_a_short_run_holds_and_logs_everything(tmp_path, array16):
    s = _short(tmp_path)
    a, cfg = load_log(tmp_path / "log.npz")
    assert LOG_KEYS <= set(a), f"missing from the log: {LOG_KEYS - set(a)}"
    T = len(a["t"])
    assert T == 150 and a["phases"].shape == (T, 256) and a["points"].shape == (T, 2, 3)
    assert a["amplitudes"].shape == (T, 2) and a["true"].shape == (T, 2, 2) and a["transducers"].shape == (256, 3)
    # phases as sent: whole degrees
    deg = np.degrees(a["phases"])
    assert np.allclose(deg, np.round(deg), atol=TOL_SIMULATION["whole_degrees_deg"])
    assert np.nanmax(a["amplitudes"]) <= 2500.0
    assert bool(a["complete"]) and bool(a["outputs_off_at_exit"])
    assert cfg["run"]["objects"] == 2 and "plant" in cfg
    assert max(s["rms_error_mm"]) < 2.5 and s["field_match_fraction"] >= 0.95
    assert s["realtime_factor"] > 1
    # the summary's compute times and overruns are those of the logged periods (unpaced: an
    # overrun is a period whose compute took longer than the 40 ms period)
    compute_ms = a["compute_s"] * 1e3
    assert [s["compute_ms_p50"], s["compute_ms_p99"]] == pytest.approx(np.percentile(compute_ms, [50, 99]))
    assert s["overruns"] == int(np.sum(a["compute_s"] > 0.040))
    # the RMS error the summary reports is that of the logged true positions against the logged
    # reference after the first 5 s (README), recomputed here
    late = a["t"] >= 5.0
    rms = np.sqrt(np.mean(np.sum((a["true"][late] - a["reference"][late]) ** 2, axis=2), axis=0)) * 1e3
    assert s["error_source"] == "true" and s["rms_error_mm"] == pytest.approx(rms.tolist())


def test_gradient_mode_logs_nan_amplitudes(tmp_path):
    s = _short(tmp_path, mode="gradient", duration=3.0)
    a, _ = load_log(tmp_path / "log.npz")
    assert np.isnan(a["amplitudes"]).all() and np.isfinite(a["gradients"][10:]).all()
    assert s["mode"] == "gradient"


def test_an_interrupted_run_leaves_a_complete_log(tmp_path):
    cfg = load_run_config(None, objects=2, trajectory="hold", duration=20.0, seed=2)
    count = [0]

    def progress(n):
        count[0] += n
        if count[0] == 40:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        simulate(cfg, tmp_path, progress=progress)
    a, _ = load_log(tmp_path / "log.npz")
    assert len(a["t"]) == 40 and not bool(a["complete"]) and bool(a["outputs_off_at_exit"])


@pytest.mark.slow
def test_sigterm_during_a_cli_run(tmp_path):
    env = dict(os.environ, ACOUMAN_GENERATED=str(tmp_path / "nobuild"))
    p = subprocess.Popen([sys.executable, "-m", "acouman.cli", "simulate", "spheres", "--duration", "600",
                          "--trajectory", "hold", "--objects", "2", "--out", str(tmp_path / "run"), "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    log = tmp_path / "run" / "log.npz"
    deadline = time.time() + 60
    while not (log.exists() or log.with_name("log.npz.d").exists()) and time.time() < deadline:  # chunks on disk
        time.sleep(0.2)
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode != 0 and "interrupted" in err and "Traceback" not in err
    a, _ = load_log(log)
    assert not bool(a["complete"]) and bool(a["outputs_off_at_exit"]) and 0 < len(a["t"]) < 15000


def test_run_log_refuses_changing_keys(tmp_path):
    log = RunLog(tmp_path / "x.npz", {}, {})
    log.record(a=1, b=2)
    with pytest.raises(ValueError, match="differ"):
        log.record(a=1)


@pytest.mark.parametrize("text, message", [
    ("[plant]\nradius = -1\n", "radius"),
    ("[plant]\nwhatever = 1\n", "unknown key"),
    ("[bogus]\n", "unknown table"),
    ("[run]\nobjects = 99\n", "objects"),
    ("[controller]\noffset = 0.5\n", "offset"),
    ("not toml", "not valid TOML"),
])
def test_bad_config_files(tmp_path, text, message):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message):
        cfg = load_run_config(f)
        cfg.controller.config(cfg.mode, "simulated")  # [controller] values are checked where the controller is built


def test_cli_simulate_json_and_bad_config(tmp_path, capsys):
    from acouman.cli import main

    code = main(["simulate", "spheres", "--objects", "2", "--trajectory", "hold", "--duration", "3",
                 "--out", str(tmp_path / "r"), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code == 0
    for key in ("rms_error_mm", "max_error_mm", "min_distance_mm", "compute_ms_p50", "compute_ms_p99",
                "overruns", "realtime_factor", "plant", "log"):
        assert key in d
    assert len(d["rms_error_mm"]) == 2 and Path(d["log"]).is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nmiss_probability = 2\n")
    code = main(["simulate", "spheres", "--config", str(bad), "--duration", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "miss_probability" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_cli_demo_writes_its_files(tmp_path, capsys, saved_figures):
    """The demo's files, and figures that show the run its log holds."""
    from acouman.cli import main
    from acouman.figures.runs import _COLORS

    run = tmp_path / "demo"
    code = main(["demo", "--duration", "6", "--out", str(run)])
    out = capsys.readouterr().out
    assert code == 0 and "RMS error" in out
    s = json.loads((run / "summary.json").read_text())
    assert s["objects"] == 3
    a, cfg = load_log(run / "log.npz")
    mm = 1e3
    # tracking.png: in the plane and in x(t), every ball's colour lies on its logged path or its
    # reference (and nowhere else), and its true path is drawn where the log says
    fig = saved_figures.to(run / "tracking.png")
    img = read_png(run / "tracking.png")
    plane, x_of_t = fig.axes[0], fig.axes[1]
    for i in range(3):
        for ax, x, y, ref_x, ref_y in (
                (plane, a["true"][:, i, 0] * mm, a["true"][:, i, 1] * mm, a["reference"][:, i, 0] * mm,
                 a["reference"][:, i, 1] * mm),
                (x_of_t, a["t"], a["true"][:, i, 0] * mm, a["t"], a["reference"][:, i, 0] * mm)):
            ink = crop(colour_mask(img, _COLORS[i]), fig.box(ax), fig.legend_box(ax))
            path = fig.to_pixels(ax, x, y)
            d = np.minimum(distance_to_curve(ink.shape, *path),
                           distance_to_curve(ink.shape, *fig.to_pixels(ax, ref_x, ref_y)))
            assert ink.sum() > 300 and (d[ink] <= 2).mean() > 0.95, f"ball {i + 1}, {ax.get_ylabel()}"
            assert near(ink, *path, 2).mean() > 0.9, f"ball {i + 1}, {ax.get_ylabel()}"
    # animation.gif: one frame per 10 periods; in every frame each ball's white outline (its
    # radius) is where the log has the ball, and the red crosses are on the references
    frames = read_gif(run / "animation.gif")
    assert len(frames) == s["figures"]["animation_frames"] == len(range(0, len(a["t"]), 10)) == 15
    anim, = saved_figures.animations()
    ax = anim.axes[0]
    assert frames[0].shape[:2] == (anim.height, anim.width)
    radius = cfg["plant"]["radius"] * mm
    around = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    for k, frame in zip(range(0, len(a["t"]), 10), frames):
        white = colour_mask(frame, "#ffffff", 0.15)
        for i in range(3):
            x, y = a["true"][k, i] * mm
            outline = anim.to_pixels(ax, x + radius * np.cos(around), y + radius * np.sin(around))
            assert near(white, *outline, 1.5).mean() > 0.8, f"frame at period {k}, ball {i + 1}"
        refs = anim.to_pixels(ax, a["reference"][k, :, 0] * mm, a["reference"][k, :, 1] * mm)
        assert near(colour_mask(frame, "#ff4136", 0.2), *refs, 2).all(), f"frame at period {k}"
    assert not np.array_equal(frames[0], frames[-1])


def test_achieved_amplitudes_are_made_period_by_period(array16):
    """The field the logged phases and duties make at the logged points: the same values as
    the transducers' amplitudes made for the whole log at once, without holding them (for
    2,000 periods of 256 transducers, 8.2 MB of complex amplitudes and as much again for
    their temporaries; the bound is an eighth of one of them)."""
    import tracemalloc

    from acouman.experiments.summaries import achieved_amplitudes
    from acouman.field import propagators

    rng = np.random.default_rng(5)
    T, N = 2000, array16.n
    pts = np.column_stack([rng.uniform(-0.02, 0.02, (T * 2, 2)), np.full(T * 2, 0.03)]).reshape(T, 2, 3)
    pts[::3, 1] = np.nan  # one point commanded in every third period
    pts[::7] = np.nan  # none in every seventh
    arrays = {"points": pts, "phases": np.radians(rng.integers(0, 360, (T, N))).astype(float),
              "duties": np.where(rng.random((T, N)) < 0.9, 180, 0).astype(np.int16)}
    u = np.exp(1j * arrays["phases"]) * (arrays["duties"] > 0)  # the whole log's amplitudes, (T, N) complex
    want = np.full((T, 2), np.nan)
    for k in range(T):
        ok = np.all(np.isfinite(pts[k]), axis=1)
        if ok.any():
            want[k, ok] = np.abs(propagators(array16, pts[k, ok]).m @ u[k])
    whole = u.nbytes
    del u
    tracemalloc.start()
    try:
        got = achieved_amplitudes(arrays, array16)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert np.array_equal(got, want, equal_nan=True) and np.isfinite(got).sum() == np.isfinite(want).sum() > T
    assert whole == T * N * 16 and peak < whole / 8, f"peak {peak:,} bytes, the whole log's amplitudes {whole:,}"
