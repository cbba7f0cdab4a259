"""What the console draws that the loop does not compute: the camera image and the |P| slice of
the field the last sent phases make, both in a worker thread of the server, from the loop's
latest snapshot."""

from __future__ import annotations

import base64
from typing import Any

import cv2
import numpy as np

from ..array import TransducerArray
from ..errors import InputError, VisionError
from ..field import propagators
from ..phases import degrees_to_phases
from ..runtime.operator import Snapshot
from ..runtime.vision import Calibration, calibrate_from_plate, find_plate_dots, plate_residual
from ..simrig.cameras import RenderedCamera
from ..simrig.render import render_frame, render_plate

__all__ = ["PressureSlice", "CameraView", "calibration_from_frame", "SIMULATED_CALIBRATION"]

#: The simulated rig's camera: the rendered camera's own view of the pool (480 px over 120 mm).
SIMULATED_CALIBRATION: Calibration = RenderedCamera(1).calibration


class PressureSlice:
    """|P| on a ``size`` x ``size`` grid over ``half_width`` (m) round the centre at height ``z``:
    the propagators are made once, each slice is one (size^2 x N) product."""

    def __init__(self, array: TransducerArray, z: float, size: int = 41, half_width: float = 0.06) -> None:
        self.size, self.half_width = size, half_width
        g = np.linspace(-half_width, half_width, size)
        X, Y = np.meshgrid(g, g)
        self.points = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])
        self.array = array
        self._m: np.ndarray | None = None

    def magnitude(self, phases_deg: np.ndarray, on: bool) -> np.ndarray:
        """|P| (Pa), rows from y = -half_width up, for the phases in whole degrees."""
        if self._m is None:
            self._m = propagators(self.array, self.points, 0).m
        if not on:
            return np.zeros((self.size, self.size))
        return np.abs(self._m @ np.exp(1j * degrees_to_phases(phases_deg))).reshape(self.size, self.size)

    def message(self, snap: Snapshot) -> dict[str, Any]:
        p = self.magnitude(snap.phases_deg, snap.duties_on > 0)
        return {"type": "slice", "k": snap.k, "size": self.size, "half_width": self.half_width,
                "max": float(p.max()), "values": np.round(p).astype(int).ravel().tolist()}


class CameraView:
    """Camera images for the page: the rig's camera frames where its position source keeps them
    (:class:`~acouman.runtime.positions.CameraPositionSource`), frames rendered from the true
    poses on the simulated rig."""

    def __init__(self) -> None:
        self.quality = 70

    @staticmethod
    def calibration(edges: Any) -> Calibration:
        cal = getattr(edges, "calibration", None)
        return cal if isinstance(cal, Calibration) else SIMULATED_CALIBRATION

    def frame(self, run: Any, snap: Snapshot | None) -> bytes | None:
        """The newest image as JPEG bytes, or None where there is none."""
        reader = getattr(run.edges, "reader", None)
        img = getattr(reader, "frame", None)
        if img is None and run.plant is not None and snap is not None and snap.truth is not None:
            truth = snap.truth
            if truth.shape[1] == 2:
                img = render_frame(SIMULATED_CALIBRATION, balls=truth, scale=6000.0)
            else:
                img = render_frame(SIMULATED_CALIBRATION, triangles=truth, triangle=getattr(run.plant, "tri", None),
                                   scale=6000.0)
        if img is None:
            return None
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        return buf.tobytes() if ok else None

    def plate_frame(self, edges: Any) -> tuple[np.ndarray, Calibration | None]:
        """A frame of the 8 x 8 dot plate: the rig camera's newest, or on the simulated rig one
        rendered through a slightly tilted camera (returned too, as the truth)."""
        img = getattr(getattr(edges, "reader", None), "frame", None)
        if img is not None:
            return img, None
        s = 0.12 / 480
        tilted = Calibration(np.array([[-s, 0.02 * s, 0.06], [-0.01 * s, -s * 1.01, 0.061], [1e-5, 2e-5, 1.0]]))
        return render_plate(tilted), tilted

    def jpeg_b64(self, img: np.ndarray) -> str:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
        return base64.b64encode(buf.tobytes()).decode() if ok else ""


def calibration_from_frame(frame: np.ndarray) -> tuple[Calibration, dict[str, Any]]:
    """Run the plate calibration on ``frame``: the calibration, and for the page the detected
    dots (pixels), each dot's residual and their RMS (mm)."""
    try:
        cal = calibrate_from_plate(frame)
        dots = find_plate_dots(frame)
    except VisionError as exc:
        raise InputError(f"calibration failed: {exc}") from None
    r = plate_residual(cal, dots)
    return cal, {"dots": np.round(dots, 2).tolist(), "residual_mm": np.round(r * 1e3, 4).tolist(),
                 "rms_mm": float(np.sqrt(np.mean(r ** 2)) * 1e3), "max_mm": float(r.max() * 1e3),
                 "H": cal.H.tolist(), "width": int(frame.shape[1]), "height": int(frame.shape[0])}
