"""The OpenCV detector on rendered frames, and the dot-plate calibration."""

import math

import numpy as np
import pytest

from acouman.runtime.vision import Calibration, calibrate_from_plate, detect, plate_world_points
from acouman.simrig.render import render_frame, render_plate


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
        assert np.linalg.norm(cal.to_world(u, v) - truth.to_world(u, v)) < 5e-5  # 50 um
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
    assert np.linalg.norm(xy - pose[:2]) <= 0.3e-3
    err = abs((theta - pose[2] + math.pi) % (2 * math.pi) - math.pi)
    assert math.degrees(err) <= 2.0


def test_detector_on_a_ball_and_on_an_empty_frame():
    cal = stock_calibration()
    d = detect(render_frame(cal, balls=np.array([[0.013, -0.021]])), orientation=False)
    assert np.linalg.norm(cal.to_world(d.x, d.y) - [0.013, -0.021]) <= 0.3e-3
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
    from acouman.experiments.simulate import load_run_config, simulate_spheres
    from acouman.runtime.log import load_log

    s = simulate_spheres(load_run_config(None, objects=2, trajectory="hold", duration=6.0, camera_kind="render"),
                         tmp_path)
    a, _ = load_log(tmp_path / "log.npz")
    seen = np.isfinite(a["measured"][:, :, 0])
    assert seen[2:].mean() > 0.95  # detected in (almost) every frame after the 2-period delay
    err = np.linalg.norm(a["measured"][2:] - a["true"][:-2], axis=2)[seen[2:]]
    assert np.percentile(err, 95) < 0.3e-3  # the detector reads the rendered balls to 0.3 mm
    assert max(s["rms_error_mm"]) < 3.0
