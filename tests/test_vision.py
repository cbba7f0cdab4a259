"""The OpenCV detector on rendered frames, and the dot-plate calibration."""

import math

import numpy as np
import pytest

from acouman.runtime.vision import (Calibration, VisionError, calibrate_from_plate, detect, detect_poses,
                                    plate_world_points)
from acouman.simrig.render import render_frame, render_plate

from .conftest import TOL_VISION

POSE_PIXEL_TOL = TOL_VISION["pose_px"]  # px; measured accuracy in conftest
POSE_ANGLE_TOL_DEG = TOL_VISION["pose_angle_deg"]  # degrees, modulo 2 pi


def stock_calibration(tilt=0.0):
    """A 480 x 480 camera over 120 mm, world = image rotated 180 degrees, with some perspective."""
    s = 0.12 / 480
    H = np.array([[-s, 0.0, 0.06], [0.0, -s, 0.06], [0.0, 0.0, 1.0]])
    R = np.array([[math.cos(tilt), -math.sin(tilt), 0], [math.sin(tilt), math.cos(tilt), 0], [0, 0, 1]])
    P = np.array([[1, 0, 0], [0, 1, 0], [1e-5, -2e-5, 1]])
    return Calibration(R @ H @ P)


def test_calibration_recovers_a_known_homography(tmp_path):
    truth = stock_calibration(0.03)
    img = render_plate(truth)
    cal = calibrate_from_plate(img)
    for u, v in [(50, 60), (240, 240), (400, 420), (100, 380)]:
        assert np.linalg.norm(cal.to_world(u, v) - truth.to_world(u, v)) < TOL_VISION["calibration_m"]  # 50 um
    cal.save(tmp_path / "cal.json")
    again = Calibration.load(tmp_path / "cal.json")
    assert np.allclose(again.H, cal.H)


def test_plate_order_matches_the_world_convention():
    w = plate_world_points()
    assert np.allclose(w[0], [0.035, 0.035]) and np.allclose(w[1], [0.025, 0.035]) and np.allclose(w[8], [0.035, 0.025])


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (0.02, -0.015, 1.0), (-0.03, 0.01, 2.5), (0.01, 0.025, 4.4),
                                  (-0.012, -0.03, 5.9)])
@pytest.mark.parametrize("size, window", [((0.020, 0.025), 112), ((0.030, 0.035), 200)])
def test_detector_on_rendered_triangles(pose, size, window):
    """A 20 x 25 mm triangle fits the service's 112-pixel window; the 30 x 35 mm default
    (140 pixels across here) needs a wider one."""
    from acouman.control.triangles import Triangle

    cal = stock_calibration(0.02)
    frame = render_frame(cal, triangles=np.array([pose]), triangle=Triangle(*size))
    d = detect(frame, window=window)
    assert d is not None
    xy = cal.to_world(d.x, d.y)
    theta = cal.angle_to_world(d.x, d.y, d.theta)
    assert np.linalg.norm(xy - pose[:2]) <= TOL_VISION["detect_m"]
    err = abs((theta - pose[2] + math.pi) % (2 * math.pi) - math.pi)
    assert math.degrees(err) <= POSE_ANGLE_TOL_DEG


def test_detector_on_a_ball_and_on_an_empty_frame():
    cal = stock_calibration()
    d = detect(render_frame(cal, balls=np.array([[0.013, -0.021]])), orientation=False)
    assert np.linalg.norm(cal.to_world(d.x, d.y) - [0.013, -0.021]) <= TOL_VISION["detect_m"]
    assert detect(render_frame(cal)) is None


def test_bad_calibration_file(tmp_path):
    from acouman.errors import ConfigError

    (tmp_path / "c.json").write_text('{"H": [[1, 2], [3, 4]]}')
    with pytest.raises(ConfigError, match="3x3"):
        Calibration.load(tmp_path / "c.json")


def test_cli_calibrate(tmp_path, capsys):
    import cv2

    from acouman.cli import main

    cv2.imwrite(str(tmp_path / "plate.png"), render_plate(stock_calibration(0.01)))
    code = main(["calibrate", str(tmp_path / "plate.png"), "--out", str(tmp_path / "cal.json"), "--gap-mm", "75"])
    out = capsys.readouterr().out
    assert code == 0 and "wrote" in out
    cal = Calibration.load(tmp_path / "cal.json")
    assert cal.correction == pytest.approx((75 - 2.44) / (75 - 2.44 + 64))
    assert main(["calibrate", str(tmp_path / "missing.png")]) == 2


def test_simulated_run_through_the_vision_path(tmp_path):
    from acouman.experiments.runs import load_run_config, simulate
    from acouman.runtime.log import load_log

    s = simulate(load_run_config(None, objects=2, trajectory="hold", duration=6.0, camera_kind="render"),
                         tmp_path)
    a, _ = load_log(tmp_path / "log.npz")
    seen = np.isfinite(a["measured"][:, :, 0])
    assert seen[2:].mean() > 0.95  # detected in (almost) every frame after the 2-period delay
    err = np.linalg.norm(a["measured"][2:] - a["true"][:-2], axis=2)[seen[2:]]
    assert np.percentile(err, 95) < TOL_VISION["detect_m"]  # the detector reads the rendered balls to 0.3 mm
    assert max(s["rms_error_mm"]) < 3.0


def angle_error(a: float, b: float) -> float:
    """|a - b| modulo 2 pi, in [0, pi]."""
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def random_poses(rng, n, triangle, half=0.06, gap=0.002):
    """``n`` poses of ``triangle`` wholly in the 120 mm view at any tilt (centroids in a disc) and
    ``gap`` apart at least (centroids further apart than two circumradii plus the gap)."""
    r = float(np.max(np.linalg.norm(triangle.vertices, axis=1)))
    lim = half - r - 0.002
    poses: list[np.ndarray] = []
    misses = 0
    while len(poses) < n:
        rho, phi = lim * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        q = np.array([rho * math.cos(phi), rho * math.sin(phi), rng.uniform(0, 2 * math.pi)])
        if all(np.linalg.norm(q[:2] - p[:2]) > 2 * r + gap for p in poses):
            poses.append(q)
        else:
            misses += 1
            if misses > 200:  # likely a dead end: start over
                poses, misses = [], 0
    return np.array(poses)


@pytest.mark.parametrize("size, n", [((0.020, 0.025), n) for n in (1, 2, 3, 4)]
                         + [((0.030, 0.035), n) for n in (1, 2, 3)])  # four 30 x 35 mm ones do not fit
def test_detect_poses_on_rendered_triangles(size, n):
    from scipy.optimize import linear_sum_assignment

    from acouman.control.triangles import Triangle

    tri = Triangle(*size)
    rng = np.random.default_rng(100 * n + int(size[0] * 1000))
    for _ in range(5):
        cal = stock_calibration(rng.uniform(-0.3, 0.3))
        poses = random_poses(rng, n, tri)
        found = detect_poses(render_frame(cal, triangles=poses, triangle=tri), n)
        assert found.shape == (n, 3) and np.isfinite(found).all()
        truth_px = np.array([cal.to_image(x, y) for x, y, _ in poses])
        dist = np.linalg.norm(truth_px[:, None, :] - found[None, :, :2], axis=2)
        rows, cols = linear_sum_assignment(dist)
        for r, c in zip(rows, cols):
            assert dist[r, c] <= POSE_PIXEL_TOL
            u, v, th = found[c]
            assert 0 <= th < 2 * math.pi
            assert math.degrees(angle_error(cal.angle_to_world(u, v, th), poses[r, 2])) <= POSE_ANGLE_TOL_DEG


def test_detect_poses_matches_detect_on_one_triangle():
    """One object wholly in detect's window: the same moments, so the same centroid and
    orientation as detect."""
    from acouman.control.triangles import Triangle

    cal = stock_calibration(0.02)
    for pose in [(0.01, -0.02, 0.4), (-0.025, 0.015, 3.9)]:
        frame = render_frame(cal, triangles=np.array([pose]), triangle=Triangle(0.020, 0.025))
        d = detect(frame, window=200)
        (x, y, th), = detect_poses(frame, 1)
        assert (x, y, th) == pytest.approx((d.x, d.y, d.theta), abs=TOL_VISION["same_moments_px"])


def test_detect_poses_order_padding_and_balls():
    """The largest first, NaN rows after the last found, NaN orientations when not asked for."""
    from acouman.control.triangles import Triangle

    cal = stock_calibration(0.02)
    ball, pose = (0.03, 0.03), (-0.02, -0.01, 1.0)
    frame = render_frame(cal, balls=np.array([ball]), triangles=np.array([pose]),
                         triangle=Triangle(0.020, 0.025))
    found = detect_poses(frame, 3)
    assert np.isfinite(found[:2]).all() and np.isnan(found[2]).all()
    assert np.linalg.norm(found[0, :2] - cal.to_image(*pose[:2])) <= POSE_PIXEL_TOL  # the triangle is larger
    assert np.linalg.norm(found[1, :2] - cal.to_image(*ball)) <= POSE_PIXEL_TOL
    plain = detect_poses(frame, 2, orientation=False)
    assert np.allclose(plain[:, :2], found[:2, :2]) and np.isnan(plain[:, 2]).all()
    assert np.isnan(detect_poses(render_frame(cal), 2)).all()
    assert detect_poses(frame, 0).shape == (0, 3)
    with pytest.raises(VisionError, match="BGR"):
        detect_poses(frame[:, :, 0], 1)
