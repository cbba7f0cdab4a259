"""Rendered camera frames of the dot plate, balls and triangles, for the simulated rig and tests."""

from __future__ import annotations

import cv2
import numpy as np

from ..runtime.vision import Calibration, plate_world_points


def _canvas_homography(world_to_image: np.ndarray, scale: float, half: float) -> np.ndarray:
    # canonical canvas pixel (i, j) -> world (x, y) = (i / scale - half, half - j / scale)
    C = np.array([[1 / scale, 0, -half], [0, -1 / scale, half], [0, 0, 1]])
    return world_to_image @ C


def render_plate(calibration: Calibration, size: int = 480, dots: int = 8, pitch: float = 0.010,
                 dot_radius: float = 0.002) -> np.ndarray:
    """A camera image of the dot plate (BGR) as ``calibration`` sees it."""
    half, scale = 0.06, 20000.0  # canvas: 120 mm at 50 um per pixel
    n = int(2 * half * scale)
    canvas = np.full((n, n), 230, np.uint8)
    for x, y in plate_world_points(dots, pitch):
        cv2.circle(canvas, (int(round((x + half) * scale * 16)), int(round((half - y) * scale * 16))),
                   int(dot_radius * scale * 16), 20, -1, cv2.LINE_AA, shift=4)
    W2I = np.linalg.inv(calibration.H)
    img = cv2.warpPerspective(canvas, _canvas_homography(W2I, scale, half), (size, size),
                              flags=cv2.INTER_AREA, borderValue=230)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def render_frame(calibration: Calibration, balls: np.ndarray | None = None, triangles: np.ndarray | None = None,
                 triangle=None, ball_radius: float = 0.005, size: int = 480, scale: float = 16000.0) -> np.ndarray:
    """A camera frame (BGR) of red objects on a dark background: balls at (n, 2) world
    positions, triangles at (n, 3) poses, in the object plane of ``calibration``."""
    from ..control.triangles import Triangle

    half = 0.07  # the canvas: 140 mm at 1/scale m per pixel, then warped into the camera
    n = int(2 * half * scale)
    canvas = np.zeros((n, n, 3), np.uint8)
    canvas[:] = (25, 20, 20)
    red = (30, 30, 220)

    def px(p):
        return [int(round((p[0] / calibration.correction + half) * scale * 16)),
                int(round((half - p[1] / calibration.correction) * scale * 16))]

    for b in (balls if balls is not None else []):
        cv2.circle(canvas, tuple(px(b)), int(ball_radius / calibration.correction * scale * 16), red, -1,
                   cv2.LINE_AA, shift=4)
    tri = triangle or Triangle()
    for q in (triangles if triangles is not None else []):
        V = tri.world_vertices(*q)
        cv2.fillPoly(canvas, [np.array([px(v) for v in V], np.int32)], red, cv2.LINE_AA, shift=4)
    W2I = np.linalg.inv(calibration.H)
    return cv2.warpPerspective(canvas, _canvas_homography(W2I, scale, half), (size, size), flags=cv2.INTER_AREA)


