"""Position sensing with OpenCV: the detector of raspi-ballpos (colour projection, threshold,
coarse then fine centroid, orientation from image moments), the 8 x 8 dot-plate calibration
(homography and parallax correction), pixel-to-world conversion, and a renderer of frames for
tests and the simulated rig.

Pixels: x = column, y = row, origin top-left. World: metres, origin at the array centre; with
the stock set-up the world is the image rotated by 180 degrees (x decreases along columns,
y along rows).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import ConfigError, VisionError

__all__ = ["VisionError", "Calibration", "plate_world_points", "calibrate_from_plate", "find_plate_dots",
           "plate_residual", "detect", "Detection", "detect_all", "detect_poses"]


def plate_world_points(dots: int = 8, pitch: float = 0.010) -> np.ndarray:
    """World coordinates of the plate's dots in image order (rows of the image top to bottom,
    each left to right): x = +35 mm - 10 mm * column, y = +35 mm - 10 mm * row."""
    half = (dots - 1) / 2 * pitch
    r, c = np.mgrid[0:dots, 0:dots]
    return np.column_stack([half - pitch * c.ravel(), half - pitch * r.ravel()])


@dataclass
class Calibration:
    """Image-to-world homography (in the transducer plane) and the parallax correction.

    ``world = normalise(H [u, v, 1]) * correction`` with
    ``correction = (h - 2.44) / (h - 2.44 + 64)`` for a panel gap of h mm (``rig-protocols.md``
    section 3), or 1 when the homography was made in the object plane itself.
    """

    H: np.ndarray
    correction: float = 1.0

    def to_world(self, u: float, v: float) -> np.ndarray:
        p = self.H @ np.array([u, v, 1.0])
        return p[:2] / p[2] * self.correction

    def angle_to_world(self, u: float, v: float, theta: float, eps: float = 1.0) -> float:
        """An image angle at pixel (u, v) mapped to the world by the homography."""
        a = self.to_world(u, v)
        b = self.to_world(u + eps * math.cos(theta), v + eps * math.sin(theta))
        return float(math.atan2(b[1] - a[1], b[0] - a[0]) % (2 * math.pi))

    def to_image(self, x: float, y: float) -> np.ndarray:
        p = np.linalg.solve(self.H, np.array([x / self.correction, y / self.correction, 1.0]))
        return p[:2] / p[2]

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps({"H": self.H.tolist(), "correction": self.correction}, indent=1))

    @classmethod
    def load(cls, path: str | Path) -> "Calibration":
        try:
            d = json.loads(Path(path).read_text())
            if not isinstance(d, dict) or "H" not in d:
                raise ValueError("expected a JSON object with H (a 3x3 matrix) and correction")
            H = np.array(d["H"], float)
            if H.shape != (3, 3) or not np.all(np.isfinite(H)):
                raise ValueError(f"H must be a finite 3x3 matrix, got {json.dumps(d['H'])[:60]}")
            # a homography maps the image plane onto the world plane: it must be invertible
            if np.linalg.cond(H) > 1e12:
                raise ValueError("H is singular (all zero, or it maps the image onto a line): calibrate again")
            corr = d.get("correction", 1.0)
            if isinstance(corr, bool) or not isinstance(corr, (int, float)) or not (math.isfinite(corr) and 0 < corr <= 1):
                raise ValueError(f"correction must be a number in (0, 1], got {corr!r}")
            return cls(H, float(corr))
        except (OSError, ValueError, TypeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"calibration file {path}: {getattr(exc, 'strerror', None) or exc}") from None

    @staticmethod
    def parallax(gap_mm: float) -> float:
        return (gap_mm - 2.44) / (gap_mm - 2.44 + 64.0)


def calibrate_from_plate(image: np.ndarray, dots: int = 8, pitch: float = 0.010,
                         correction: float = 1.0) -> Calibration:
    """Find the plate's dark dots, order them as the image shows them and fit the homography."""
    img = find_plate_dots(image, dots)
    H, inliers = cv2.findHomography(img, plate_world_points(dots, pitch), 0)
    if H is None:
        raise VisionError("no homography fits the dots")
    return Calibration(H, correction)


def plate_residual(calibration: Calibration, dots_px: np.ndarray, dots: int = 8, pitch: float = 0.010) -> np.ndarray:
    """Each dot's distance (m, in the homography's plane) between where ``calibration`` maps its
    pixel and where it is on the plate: what a calibration leaves unexplained."""
    uv1 = np.column_stack([dots_px, np.ones(len(dots_px))]) @ calibration.H.T
    world = uv1[:, :2] / uv1[:, 2:]
    return np.linalg.norm(world - plate_world_points(dots, pitch), axis=1)


def find_plate_dots(image: np.ndarray, dots: int = 8) -> np.ndarray:
    """The centres (pixels, (dots^2, 2)) of the plate's dark dots, row by row as the image
    shows them: the points :func:`calibrate_from_plate` fits."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    _, mask = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask)
    areas = stats[1:, cv2.CC_STAT_AREA]
    if n - 1 < dots * dots:
        raise VisionError(f"found {n - 1} dark blobs, the plate has {dots * dots} dots")
    keep = np.argsort(areas)[::-1][: dots * dots] + 1  # the largest blobs are the dots
    pts = cents[keep]
    med = np.median(stats[keep, cv2.CC_STAT_AREA])
    if np.any(stats[keep, cv2.CC_STAT_AREA] < 0.3 * med):
        raise VisionError("the plate's dots differ too much in size: is the whole plate in view?")
    order = np.argsort(pts[:, 1])
    rows = [pts[order[r * dots:(r + 1) * dots]] for r in range(dots)]
    return np.vstack([row[np.argsort(row[:, 0])] for row in rows])


@dataclass
class Detection:
    """One object found by :func:`detect`: centroid ``x`` (column) and ``y`` (row) in pixels,
    orientation ``theta`` in radians in image coordinates (NaN when not asked for), and the
    number of pixels above the threshold."""

    x: float
    y: float
    theta: float
    pixels: int


def _projection(image: np.ndarray, coef: tuple[float, float, float]) -> np.ndarray:
    """``f = coef . (r, g, b)`` per pixel of a BGR image, as float32 (rows, columns)."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise VisionError(f"expected a BGR image (rows, columns, 3), got shape {image.shape}")
    img = image.astype(np.float32)
    return coef[0] * img[:, :, 2] + coef[1] * img[:, :, 1] + coef[2] * img[:, :, 0]


def _orientation(m: dict[str, float]) -> float:
    """The orientation in [0, 2 pi), image coordinates, of a binary region from its moments
    (``cv2.moments``): the axis ``0.5 atan2(2 mu11, mu20 - mu02)`` of the second-order
    central moments, turned by pi where the third-order moment of the region's projection on
    that axis says the long tail (a triangle's apex) lies the other way."""
    th = 0.5 * math.atan2(2 * m["mu11"], m["mu20"] - m["mu02"])
    c, s = math.cos(th), math.sin(th)
    # third moment of the projection on the axis (c, s): positive when the tail is along +axis
    m3 = c**3 * m["mu30"] + 3 * c * c * s * m["mu21"] + 3 * c * s * s * m["mu12"] + s**3 * m["mu03"]
    if m3 < 0:
        th += math.pi
    return th % (2 * math.pi)


def detect(image: np.ndarray, coef: tuple[float, float, float] = (1.0, -0.5, -0.5), threshold: float = 60.0,
           window: int = 112, orientation: bool = True) -> Detection | None:
    """The object in ``image`` (BGR), as raspi-ballpos finds it, or None.

    ``f = coef . (r, g, b)`` per pixel; a coarse centroid from every 8th pixel above
    ``threshold``, then the centroid of all pixels above it in a ``window``-pixel square around
    the coarse one; the orientation from the second-order central moments,
    ``0.5 atan2(2 mu11, mu20 - mu02)``, turned by pi where the third-order moment along that
    axis says the long tail (the apex) lies the other way. Angles in image coordinates, in
    [0, 2 pi).
    """
    f = _projection(image, coef)
    coarse = f[::8, ::8] > threshold
    if not coarse.any():
        return None
    rr, cc = np.nonzero(coarse)
    cy, cx = rr.mean() * 8, cc.mean() * 8
    h = window // 2
    y0, y1 = max(int(cy) - h, 0), min(int(cy) + h, f.shape[0])
    x0, x1 = max(int(cx) - h, 0), min(int(cx) + h, f.shape[1])
    sub = f[y0:y1, x0:x1] > threshold
    if not sub.any():
        return None
    m = cv2.moments(sub.astype(np.uint8), binaryImage=True)
    x, y = x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]
    theta = _orientation(m) if orientation else float("nan")
    return Detection(float(x), float(y), theta, int(m["m00"]))


def _components(f: np.ndarray, n: int, threshold: float,
                min_pixels: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Connected components of ``f > threshold``: labels, stats and the labels of the (up to)
    ``n`` largest with at least ``min_pixels`` pixels, largest first."""
    mask = (f > threshold).astype(np.uint8)
    _, labels, stats, cents = cv2.connectedComponentsWithStats(mask)
    order = [int(i) for i in np.argsort(stats[1:, cv2.CC_STAT_AREA], kind="stable")[::-1] + 1
             if stats[i, cv2.CC_STAT_AREA] >= min_pixels][:n]
    return labels, np.column_stack([stats, cents]), order


def detect_all(image: np.ndarray, n: int, coef: tuple[float, float, float] = (1.0, -0.5, -0.5),
               threshold: float = 60.0, min_pixels: int = 20) -> np.ndarray:
    """Centroids (k, 2) in pixels of up to ``n`` separate objects above the threshold, the
    largest first (a ball touching another merges with it and counts once)."""
    _, stats, order = _components(_projection(image, coef), n, threshold, min_pixels)
    return stats[order, 5:7] if order else np.zeros((0, 2))


def detect_poses(image: np.ndarray, n: int, coef: tuple[float, float, float] = (1.0, -0.5, -0.5),
                 threshold: float = 60.0, min_pixels: int = 20, orientation: bool = True) -> np.ndarray:
    """Poses of up to ``n`` separate objects in ``image``, each from its own image moments.

    The pixels with ``f = coef . (r, g, b)`` above ``threshold`` are split into connected
    components (8-connected, as :func:`detect_all`); for each of the ``n`` largest with at
    least ``min_pixels`` pixels, its centroid and, from the moments of that component alone,
    its orientation exactly as :func:`detect` finds it (second-order central moments, the
    third-order moment choosing the apex side). Objects touching one another merge into one
    component and are reported once.

    Parameters
    ----------
    image : numpy.ndarray
        A BGR frame (rows, columns, 3), as ``cv2.VideoCapture`` and ``cv2.imread`` give it.
    n : int
        Number of objects wanted (>= 0).
    coef : tuple of float
        Weights of red, green and blue in the colour projection.
    threshold : float
        Projection above which a pixel belongs to an object.
    min_pixels : int
        Smallest component counted as an object (noise and specks are smaller).
    orientation : bool
        Whether to compute the orientation (a ball's is meaningless: leave it NaN).

    Returns
    -------
    numpy.ndarray
        (n, 3): ``x`` (column) and ``y`` (row) of the centroid in pixels and the orientation
        in radians in image coordinates, in [0, 2 pi); the largest object first, rows of NaN
        after the last object found; the orientation column NaN when ``orientation`` is False.

    Raises
    ------
    VisionError
        When ``image`` is not a BGR image.
    """
    if n < 0:
        raise VisionError(f"the number of objects must be >= 0, got {n}")
    out = np.full((n, 3), np.nan)
    if n == 0:
        return out
    labels, stats, order = _components(_projection(image, coef), n, threshold, min_pixels)
    for row, i in enumerate(order):
        x0, y0, w, h = (int(v) for v in stats[i, :4])
        m = cv2.moments((labels[y0:y0 + h, x0:x0 + w] == i).astype(np.uint8), binaryImage=True)
        out[row, 0] = x0 + m["m10"] / m["m00"]
        out[row, 1] = y0 + m["m01"] / m["m00"]
        if orientation:
            out[row, 2] = _orientation(m)
    return out
