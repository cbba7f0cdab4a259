"""Position sources against real System V shared memory, a real HTTP server, and the built-in
detector reading a real video file of rendered frames."""

import importlib.util
import json
import math
import multiprocessing as mp
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer

import cv2
import numpy as np
import pytest

from acouman.errors import ConfigError
from acouman.runtime.positions import (SHM_KEY, CameraPositionSource, HttpPositionReader, PositionSourceError,
                                       ShmPositionReader, ShmWriter, make_position_source)
from acouman.simrig.render import render_frame

from .test_vision import stock_calibration

#: The camera source on an MJPG video (OpenCV's FFMPEG writer at its default quality) of
#: rendered 480 x 480 frames of three moving 20 x 25 mm triangles, 0.25 mm per pixel: measured
#: world position within 0.115 mm (95 % within 0.09 mm), orientation within 1.8 degrees (95 %
#: within 1.0 degree); the compression costs about twice the error of lossless frames.
VIDEO_POSITION_TOL = 0.3e-3  # m
VIDEO_ANGLE_TOL_DEG = 3.0  # degrees, modulo 2 pi
#: Frames of the test video, and the frames in which one triangle is out of view.
FRAMES = 40
HIDDEN = range(15, 20)

needs_sysv = pytest.mark.skipif(importlib.util.find_spec("sysv_ipc") is None,
                                reason="sysv_ipc is not installed")


def _writer(key, values, ready, done):
    w = ShmWriter(key)
    w.write(values)
    ready.set()
    done.wait(20)
    w.remove()


@needs_sysv
def test_shared_memory_reader_against_a_writer_in_another_process():
    key = 0x3000BA ^ (np.random.default_rng().integers(1, 1 << 16) << 8)
    values = np.array([[120.5, 240.25, 0.5], [np.nan, np.nan, np.nan], [10.0, 20.0, np.nan]], np.float32)
    ctx = mp.get_context("spawn")
    ready, done = ctx.Event(), ctx.Event()
    p = ctx.Process(target=_writer, args=(int(key), values, ready, done))
    p.start()
    try:
        assert ready.wait(20)
        r = ShmPositionReader(3, key=int(key))
        got = r.read()
        assert np.allclose(got[0], [120.5, 240.25, 0.5]) and np.isnan(got[1]).all()
        assert got[2, 0] == 10.0 and np.isnan(got[2, 2])
        r.close()
        src = make_position_source(f"shm:{int(key):#x}", 3)  # the factory's form of the same
        assert isinstance(src, ShmPositionReader) and np.array_equal(src.read(), got, equal_nan=True)
        src.close()
    finally:
        done.set()
        p.join(20)


@needs_sysv
def test_missing_service_is_a_clear_error():
    with pytest.raises(PositionSourceError, match="does not exist"):
        ShmPositionReader(2, key=0x7A11E5)


class _Handler(BaseHTTPRequestHandler):
    payload = "[]"

    def do_GET(self):
        body = self.payload.encode()
        self.send_response(200 if self.path == "/centers" else 404)
        self.send_header("Content-Type", "application/json")
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


def test_http_centers_reader():
    server = HTTPServer(("127.0.0.1", 0), _Handler)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    try:
        url = f"http://127.0.0.1:{server.server_port}/centers"
        _Handler.payload = json.dumps([[100.0, 50.0, None], None, [1.5, 2.5, 3.0]])
        got = HttpPositionReader(3, url).read()
        assert got[0, :2].tolist() == [100.0, 50.0] and np.isnan(got[0, 2]) and np.isnan(got[1]).all()
        src = make_position_source(url, 3)
        assert isinstance(src, HttpPositionReader) and src.url == url
        assert np.array_equal(src.read(), got, equal_nan=True)
        src.close()
        _Handler.payload = "not json"
        with pytest.raises(PositionSourceError, match="invalid JSON"):
            HttpPositionReader(3, url).read()
    finally:
        server.shutdown()
    with pytest.raises(PositionSourceError, match="unreachable"):
        HttpPositionReader(1, url, timeout=0.2).read()


def _scene(k):
    """World poses (3, 3) of the three triangles in frame ``k``: A and B cross each other's
    column (so the left-to-right order changes), C swings; 1.8 mm (7 px) per frame at most."""
    s = k / (FRAMES - 1)
    return np.array([[0.035 - 0.07 * s, 0.036, 0.3 + 0.08 * k],
                     [-0.035 + 0.07 * s, 0.0, 2.0 - 0.05 * k],
                     [0.02 * math.sin(2 * math.pi * s), -0.036, 4.0 + 0.1 * k]])


def _write_video(path, frames):
    """Frames (BGR, 480 x 480) to an MJPG .avi with OpenCV's own writer."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (480, 480))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for f in frames:
        writer.write(f)
    writer.release()
    return path


@pytest.fixture(scope="module")
def triangle_video(tmp_path_factory):
    """A video of the scene (triangle C out of view in the frames HIDDEN) and its calibration."""
    from acouman.control.triangles import Triangle

    cal = stock_calibration(0.02)
    tri = Triangle(0.020, 0.025)
    frames = [render_frame(cal, triangles=_scene(k)[:2] if k in HIDDEN else _scene(k), triangle=tri)
              for k in range(FRAMES)]
    return _write_video(tmp_path_factory.mktemp("video") / "triangles.avi", frames), cal


def test_camera_source_reads_a_video_of_moving_triangles(triangle_video):
    """World poses match the rendered ones in every frame, each object keeps its identity while
    A and B swap columns and while C is out of view, C is NaN while hidden, and the end of the
    video is a PositionSourceError."""
    path, cal = triangle_video
    errors, angles = [], []
    with CameraPositionSource(3, str(path), max_jump=20.0) as src:
        # first frame: numbered left to right in the image = decreasing world x (A, C, B)
        identity = [0, 2, 1]
        for k in range(FRAMES):
            got = src.read()
            assert got.shape == (3, 3)
            truth = _scene(k)[identity]
            for i in range(3):
                if k in HIDDEN and identity[i] == 2:
                    assert np.isnan(got[i]).all()
                    continue
                u, v, th = got[i]
                errors.append(np.linalg.norm(cal.to_world(u, v) - truth[i, :2]))
                turn = cal.angle_to_world(u, v, th) - truth[i, 2]
                angles.append(abs((turn + math.pi) % (2 * math.pi) - math.pi))
                assert errors[-1] <= VIDEO_POSITION_TOL, (k, i)
                assert math.degrees(angles[-1]) <= VIDEO_ANGLE_TOL_DEG, (k, i)
        assert src.frames == FRAMES and len(errors) == 3 * FRAMES - len(HIDDEN)
        with pytest.raises(PositionSourceError, match="gave no frame") as err:
            src.read()
        assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_camera_source_on_balls_through_the_factory(tmp_path):
    """``camera:PATH`` with a detector option: balls, no orientation."""
    cal = stock_calibration(0.02)
    balls = [np.array([[0.02 - 0.001 * k, 0.01], [-0.03, -0.02 + 0.001 * k]]) for k in range(5)]
    path = _write_video(tmp_path / "balls.avi", [render_frame(cal, balls=b) for b in balls])
    src = make_position_source(f"camera:{path}", 2, orientation=False)
    try:
        assert isinstance(src, CameraPositionSource)
        for b in balls:
            got = src.read()
            assert np.isnan(got[:, 2]).all()
            world = np.array([cal.to_world(u, v) for u, v, _ in got])
            assert np.linalg.norm(world - b, axis=1).max() <= VIDEO_POSITION_TOL  # left to right = b's order
    finally:
        src.close()


@pytest.mark.parametrize("device", ["/nonexistent/video.avi", 99])
def test_camera_that_cannot_be_opened(device):
    with pytest.raises(PositionSourceError, match="cannot be opened") as err:
        CameraPositionSource(1, device)
    assert repr(device) in str(err.value) and "\n" not in str(err.value)


def test_position_source_specs():
    with pytest.raises(PositionSourceError, match="camera 99 cannot be opened"):
        make_position_source("camera:99", 1)  # digits name a camera index
    with pytest.raises(PositionSourceError, match="'/nonexistent/v.avi' cannot be opened"):
        make_position_source("camera:/nonexistent/v.avi", 1)
    if importlib.util.find_spec("sysv_ipc") is not None:
        try:
            src = make_position_source("shm", 1)
        except PositionSourceError as exc:  # no raspi-ballpos service here: the default key was tried
            assert f"{SHM_KEY:#x}" in str(exc)
        else:
            assert isinstance(src, ShmPositionReader)
            src.close()
    bad_specs = ["", "camera:", "camera", "shm:xyz", "shm:", "ftp://host/centers", "http://", "tcp:5001", "cam:0"]
    for bad in bad_specs:
        forms = "'shm:KEY'.*'http://HOST:PORT/centers'.*'camera:INDEX'"
        with pytest.raises(ConfigError, match=forms) as err:
            make_position_source(bad, 2)
        assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="at least 1 object"):
        CameraPositionSource(0, "/nonexistent/video.avi")
