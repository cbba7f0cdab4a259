"""The per-period numeric code without per-object Python loops, against the references it
replaced: the sphere controller (predictor, LQR, repulsion, saturation, point placement) and
the trajectory's states, at random seeded inputs and in seeded closed-loop runs; the
sub-aperture foci, at random seeded inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from acouman.array import AMPLITUDE_CAP
from acouman.control.kalman import THESIS_V, THESIS_W_AMPLITUDE, DelayedKalmanPredictor
from acouman.control.spheres import SphereController, SphereControllerConfig, SphereControllerReference
from acouman.control.trajectories import double_link, hold, infinity, switching
from acouman.experiments.runs import load_run_config, run_task
from acouman.experiments.tasks import build_task
from acouman.field import propagators
from acouman.models import SPHERE_AMPLITUDE, SPHERE_GRADIENT
from acouman.runtime.log import load_log
from acouman.shaping import _subaperture_foci_reference, subaperture_foci
from acouman.simrig.edges import simulated_edges

from .conftest import TOL_CONTROL

TOL = TOL_CONTROL["vectorised_vs_reference"]


def assert_same(new: np.ndarray, ref: np.ndarray, what: str) -> None:
    """``new`` equals ``ref`` to TOL (relative, and times max |ref| absolute), NaN where it is NaN."""
    new, ref = np.asarray(new, float), np.asarray(ref, float)
    assert new.shape == ref.shape, what
    assert np.array_equal(np.isnan(new), np.isnan(ref)), f"{what}: NaN in other places"
    finite = np.isfinite(ref)
    scale = np.abs(ref[finite]).max() if finite.any() else 0.0
    np.testing.assert_allclose(new[finite], ref[finite], rtol=TOL, atol=TOL * scale, err_msg=what)


def _walk(rng: np.random.Generator, n: int, periods: int, miss: float = 0.2) -> np.ndarray:
    """Measured positions (periods, n, 2) of balls wandering about the pool, NaN where missed;
    some balls are not seen at first, and ball 0 is lost for 6 periods from period 60."""
    p = rng.uniform(-0.05, 0.05, (n, 2)) + np.cumsum(rng.normal(0, 0.001, (periods, n, 2)), axis=0)
    p[rng.random((periods, n)) < miss] = np.nan
    p[: rng.integers(0, 5), rng.random(n) < 0.5] = np.nan
    p[60:66, 0] = np.nan
    return p


@pytest.mark.parametrize("case", range(12))
def test_predictor_update_equals_its_reference(case):
    rng = np.random.default_rng(100 + case)
    axes, delay = int(rng.integers(1, 3)), int(rng.integers(0, 4))
    model = [SPHERE_AMPLITUDE, SPHERE_GRADIENT][case % 2]
    n = int(rng.integers(1, 6))
    dist = [None, 1e-8][case // 2 % 2]
    a, b = (DelayedKalmanPredictor(model, THESIS_W_AMPLITUDE, THESIS_V, n, delay, dist, axes) for _ in range(2))
    y = _walk(rng, n, 120)[:, :, :axes]
    for k in range(len(y)):
        ea, eb = a.update(y[k]), b.update_reference(y[k])
        assert_same(ea, eb, f"estimate at period {k}")
        assert_same(a.xd, b.xd, f"delayed estimate at period {k}")
        assert_same(a.innovation, b.innovation, f"innovation at period {k}")
        assert np.array_equal(a.missed, b.missed)
        u = rng.normal(0, 500.0, (n, axes))
        a.push_input(u)
        b.push_input(u)
        assert np.array_equal(a.u_hist, b.u_hist)
    assert np.isfinite(a.xd).all()  # every ball was seen and is being estimated


@pytest.mark.parametrize("case", range(16))
def test_sphere_controller_equals_its_reference(case):
    """Random settings (mode, disturbance state, repulsion, feedforward, delay, lost_after)
    and random measurements and references: every output of every period agrees."""
    rng = np.random.default_rng(200 + case)
    n = int(rng.integers(1, 7))
    cfg = dict(mode=["amplitude", "gradient"][case % 2], disturbance=[None, 1e-8][case // 2 % 2],
               repulsion=float(rng.choice([0.0, 2e-6, 2e-5])), feedforward=bool(case // 4 % 2),
               lost_after=int(rng.integers(1, 5)), delay=int(rng.integers(0, 4)))
    fast = SphereController(n, SphereControllerConfig(**cfg))
    ref = SphereControllerReference(n, SphereControllerConfig(**cfg))
    y = _walk(rng, n, 150)
    saturated = inactive = 0
    for k in range(len(y)):
        goal = np.where(np.isnan(y[k]), 0.0, y[k]) + rng.uniform(-0.015, 0.015, (n, 2))
        vel, acc = rng.normal(0, 0.02, (n, 2)), rng.normal(0, 0.01, (n, 2))
        ta = fast.control(y[k], goal, vel, None if k % 7 == 0 else acc)
        tb = ref.control(y[k], goal, vel, None if k % 7 == 0 else acc)
        where = f"period {k}"
        assert ta.mode == tb.mode and np.array_equal(ta.objects, tb.objects), where
        for name in ("points", "values", "u"):
            assert_same(getattr(ta, name), getattr(tb, name), f"{name}, {where}")
        assert_same(fast.estimate, ref.estimate, f"estimate, {where}")
        assert_same(fast.state, ref.state, f"state, {where}")
        assert_same(fast.reference, ref.reference, f"reference, {where}")
        assert_same(fast._direction, ref._direction, f"direction, {where}")
        assert_same(fast.predictor.u_hist, ref.predictor.u_hist, f"inputs, {where}")
        saturated += int(np.any(np.linalg.norm(tb.u, axis=1) >= ref.config.u_max * (1 - 1e-9)))
        inactive += int(len(tb.objects) < n)
    # the inputs exercised the saturation and the release of balls not seen
    assert saturated > 0 and inactive > 0


def test_coasting_equals_the_reference():
    a, b = SphereController(3, trajectory=infinity(3)), SphereControllerReference(3, trajectory=infinity(3))
    y = infinity(3)(0.0)
    for k in range(5):
        a.step(y, k * 0.04)
        b.step(y, k * 0.04)
    a.coast(3)
    b.coast(3)
    assert_same(a.predictor.xd, b.predictor.xd, "delayed estimate after coasting")
    assert np.array_equal(a.predictor.missed, b.predictor.missed)
    assert_same(a.step(y, 0.32).points, b.step(y, 0.32).points, "points after coasting")


@pytest.mark.parametrize("traj", [infinity(3), double_link(4), hold(2), infinity(1, period=7.0),
                                  switching([(0.0, hold(3)), (10.0, infinity(3))], blend=4.0)],
                         ids=["infinity", "double-link", "hold", "infinity-1", "switching"])
def test_trajectory_states_equal_the_separate_evaluations(traj, rng):
    for t in np.concatenate([[0.0, 10.0, 12.0], rng.uniform(0, 100, 20)]):
        p, v, a = traj.states(t)
        assert_same(p, traj(t), f"position at {t}")
        assert_same(v, traj.velocity(t), f"velocity at {t}")
        assert_same(a, traj.acceleration(t), f"acceleration at {t}")
    if traj.name == "infinity":  # and the velocity is that of the curve (4.22)
        th = 2 * np.pi / traj.params["period"] * (3.0 + np.arange(traj.n) * traj.params["period"] / traj.n)
        w = 2 * np.pi / traj.params["period"]
        exact = np.column_stack([-0.04 * w * np.sin(th), 0.08 * w * np.cos(2 * th)])
        assert np.allclose(traj.states(3.0)[1], exact, atol=TOL_CONTROL["velocity_fd_m_s"])


@pytest.mark.parametrize("mode, duration", [("amplitude", 8.0), ("gradient", 4.0)])
def test_a_seeded_closed_loop_run_is_the_reference_run(tmp_path, array16, mode, duration):
    """Three balls on Infinity through the loop, the field made by the solver and the plant
    pushed by it, the camera's misses included: the logged phases are the same, and so are the
    balls' positions and the controller's inputs."""
    cfg = load_run_config(None, "spheres", objects=3, duration=duration, seed=2, mode=mode, generators="direct")
    logs = []
    for reference in (False, True):
        task = build_task(cfg, array16)
        if reference:
            c = task.controller
            task = replace(task, controller=SphereControllerReference(c.n, c.config, c.trajectory))
        assert isinstance(task.controller, SphereControllerReference) == reference
        plant, camera = task.simulated_rig(np.random.default_rng(cfg.seed))
        out = tmp_path / ("reference" if reference else "fast")
        run_task(task, simulated_edges("direct", plant, camera), out, where="simulated rig", array=array16)
        logs.append(load_log(out / "log.npz")[0])
    a, b = logs
    assert len(a["t"]) == len(b["t"]) == round(duration / 0.04)
    assert np.isnan(a["measured"]).any()  # missed detections happened
    assert np.array_equal(a["phases_deg"], b["phases_deg"])
    np.testing.assert_allclose(a["true"], b["true"], rtol=0, atol=1e-9)
    for key in ("u", "estimate", "points"):
        assert_same(a[key], b[key], key)


def _foci_cases(rng: np.random.Generator, array, count: int):
    """Random sub-aperture inputs: 1-6 points 2 to 15 mm apart (now and then two at one place,
    or on the 5 mm grid where transducers tie in strength), amplitudes up to the cap (every
    point at the cap in half), every third array with a fifth of its transducers disabled."""
    for j in range(count):
        arr = array.with_enabled(rng.random(array.n) > 0.2) if j % 3 == 0 else array
        K = int(rng.integers(1, 7))
        pts = np.column_stack([rng.uniform(-0.05, 0.05, 2) + rng.normal(0, [0.002, 0.006, 0.015][j % 3], (K, 2)),
                               rng.uniform(0.06, 0.09, K)])
        if j % 7 == 0 and K > 1:
            pts[1] = pts[0]
        if j % 5 == 0:  # on the array's axes of symmetry: many transducers equally strong
            pts[:, :2] = np.round(pts[:, :2] / 0.005) * 0.005
        amps = np.full(K, AMPLITUDE_CAP) if j % 2 else rng.uniform(300.0, AMPLITUDE_CAP, K)
        yield arr, pts, amps


def test_subaperture_foci_equal_the_point_by_point_reference(array16, rng):
    """Phases, transducers on and achieved amplitudes, bit for bit, over inputs where the
    cap trims sub-apertures (often, many transducers), where points own no transducer and
    where transducers tie in strength."""
    trimmed = ownerless = 0
    for arr, pts, amps in _foci_cases(rng, array16, 240):
        new, ref = subaperture_foci(arr, pts, amps), _subaperture_foci_reference(arr, pts, amps)
        for name, x, y in zip(("phases", "on", "achieved"), new, ref):
            assert np.array_equal(x, y), f"{name} differ for points {pts.tolist()}, amplitudes {amps.tolist()}"
        m = propagators(arr, pts).m
        assert np.all(new[2] <= AMPLITUDE_CAP)
        owner = np.argmax(np.abs(m), axis=0)
        trimmed += int(np.abs(m[:, new[1]] @ np.exp(1j * new[0][new[1]])).max() < 0.98 * amps.max())
        ownerless += int(len(set(owner[np.abs(m).max(axis=0) > 0])) < len(pts))
    assert trimmed > 20 and ownerless > 5


@pytest.mark.parametrize("points, amplitudes", [
    ([[-0.0031, -0.0367, 0.075], [-0.0019, -0.0489, 0.075], [-0.0042, -0.0374, 0.075], [-0.0015, -0.0357, 0.075]],
     [2400.0, 1740.0, 2370.0, 1370.0]),  # point 0, among three others 1.2-1.6 mm away, owns no transducer
    ([[0.0178, -0.0098, 0.075], [0.0202, -0.007, 0.075], [0.023, 0.0031, 0.075]],
     [2410.0, 1450.0, 1780.0]),  # point 1 is over the cap with all its 15 own transducers off
], ids=["owns-none", "owns-none-left"])
def test_a_point_with_no_transducer_of_its_own_on_is_capped_too(array16, points, amplitudes):
    """Points a few millimetres apart: one of them, pushed over the cap by its neighbours'
    sub-apertures, has no transducer of its own left to switch off (the point-by-point code
    stopped with an error on these inputs). The transducers on that add most to it are
    switched off until it is below the cap, and the field is the one reported."""
    pts = np.array(points)
    m = propagators(array16, pts).m
    owner = np.argmax(np.abs(m), axis=0)
    phases, on, achieved = subaperture_foci(array16, pts, amplitudes)
    k = 0 if len(pts) == 4 else 1
    assert not np.any(on & (owner == k)) and np.all(achieved <= AMPLITUDE_CAP)
    np.testing.assert_allclose(achieved, np.abs(m[:, on] @ np.exp(1j * phases[on])), rtol=TOL)
    assert all(np.array_equal(x, y) for x, y in
               zip((phases, on, achieved), _subaperture_foci_reference(array16, pts, amplitudes)))
