"""Position sources: the raspi-ballpos service's System V shared memory and its HTTP
``/centers`` endpoint, both in image pixels (x = column, y = row) with the angle in radians.

Shared memory (key 0x3000BA): per object three native-endian float32 ``x, y, theta``, objects
in detector order, a missing object written as three NaN, guarded by a System V semaphore of
the same key (lock = -1, unlock = +1). HTTP: ``GET /centers`` returns one ``[x, y, theta]``
per object, NaN as null, or null for an object not found.

Without the service, :class:`CameraPositionSource` runs the built-in OpenCV detector
(:func:`acouman.runtime.vision.detect_poses`) on frames of a camera or a video file, in the
same units. :func:`make_position_source` opens any of them from a one-string spec (the
``[positions] source`` of ``rig.toml``).
"""

from __future__ import annotations

import json
import math
import re
import urllib.error
import urllib.request
from typing import Any, Protocol

import numpy as np

from ..errors import ConfigError, PositionSourceError

__all__ = ["PositionSourceError", "SHM_KEY", "SLOTS", "PositionSource", "ShmPositionReader",
           "HttpPositionReader", "ShmWriter", "CameraPositionSource", "make_position_source"]

#: Key of the shared memory segment and of its semaphore (raspi-ballpos).
SHM_KEY = 3145914
#: Slots allocated by recent versions of the service (1200 bytes).
SLOTS = 100


class PositionSource(Protocol):
    """What the loop reads poses from."""

    def read(self) -> np.ndarray:
        """Poses (objects, 3): x (column) and y (row) in pixels, theta in radians; NaN rows
        for objects not found."""

    def close(self) -> None:
        """Release the source (shared memory, camera)."""


class ShmPositionReader:
    """Reads ``objects`` poses from the service's shared memory under its semaphore.

    Parameters
    ----------
    objects : int
        Number of objects to read (at most 100).
    key : int
        System V key of the segment and semaphore.
    timeout : float
        Seconds to wait for the semaphore.
    """

    def __init__(self, objects: int, key: int = SHM_KEY, timeout: float = 0.02) -> None:
        import sysv_ipc

        if not 1 <= objects <= SLOTS:
            raise PositionSourceError(f"objects must be between 1 and {SLOTS}")
        self.objects, self.timeout = objects, timeout
        try:
            self.memory = sysv_ipc.SharedMemory(key)
            self.semaphore = sysv_ipc.Semaphore(key)
        except sysv_ipc.ExistentialError:
            raise PositionSourceError(
                f"no position service: System V shared memory or semaphore with key {key:#x} does not exist"
            ) from None
        if self.memory.size < 12 * objects:
            raise PositionSourceError(f"the shared memory holds {self.memory.size // 12} objects, {objects} asked for")

    def read(self) -> np.ndarray:
        """Poses (objects, 3) in pixels and radians; NaN where not found."""
        import sysv_ipc

        self._acquire(sysv_ipc)
        try:
            raw = self.memory.read(12 * self.objects)
        finally:
            self.semaphore.release()
        return np.frombuffer(raw, dtype=np.float32).reshape(self.objects, 3).astype(float)

    def _acquire(self, sysv_ipc) -> None:
        """Take the semaphore within ``timeout`` or raise :class:`PositionSourceError`. Where
        the platform has no timed semaphore wait (sysv_ipc built without ``semtimedop``, where
        ``acquire(timeout)`` would block for good), it is polled without blocking (IPC_NOWAIT) every 0.5 ms."""
        if sysv_ipc.SEMAPHORE_TIMEOUT_SUPPORTED:
            try:
                self.semaphore.acquire(self.timeout)
                return
            except sysv_ipc.BusyError:
                pass
        else:
            import time

            t_end = time.perf_counter() + self.timeout
            self.semaphore.block = False  # IPC_NOWAIT: a busy semaphore raises BusyError at once
            try:
                while True:
                    try:
                        self.semaphore.acquire()
                        return
                    except sysv_ipc.BusyError:
                        if time.perf_counter() >= t_end:
                            break
                        time.sleep(0.0005)
            finally:
                self.semaphore.block = True
        raise PositionSourceError("the position service holds its semaphore for too long")

    def close(self) -> None:
        try:
            self.memory.detach()
        except Exception:
            pass


class ShmWriter:
    """The service side of the layout (for tests and for feeding a rig from another detector)."""

    def __init__(self, key: int = SHM_KEY, slots: int = SLOTS) -> None:
        import sysv_ipc

        self.memory = sysv_ipc.SharedMemory(key, sysv_ipc.IPC_CREAT, size=12 * slots)
        self.semaphore = sysv_ipc.Semaphore(key, sysv_ipc.IPC_CREAT, initial_value=1)

    def write(self, poses: np.ndarray) -> None:
        data = np.asarray(poses, dtype=np.float32).reshape(-1, 3).tobytes()
        self.semaphore.acquire()
        try:
            self.memory.write(data)
        finally:
            self.semaphore.release()

    def remove(self) -> None:
        for obj in (self.memory, self.semaphore):
            try:
                obj.remove()
            except Exception:
                pass


class HttpPositionReader:
    """Reads poses from ``http://host:port/centers``."""

    def __init__(self, objects: int, url: str = "http://127.0.0.1:5001/centers", timeout: float = 0.05) -> None:
        self.objects, self.url, self.timeout = objects, url, timeout

    def read(self) -> np.ndarray:
        try:
            with urllib.request.urlopen(self.url, timeout=self.timeout) as resp:
                data = json.loads(resp.read().decode())
        except (urllib.error.URLError, OSError, TimeoutError) as exc:
            raise PositionSourceError(f"position service at {self.url} is unreachable: {exc}") from None
        except json.JSONDecodeError as exc:
            raise PositionSourceError(f"position service at {self.url} sent invalid JSON: {exc}") from None
        if not isinstance(data, list):
            raise PositionSourceError(f"position service at {self.url} sent {type(data).__name__}, not a list")
        out = np.full((self.objects, 3), np.nan)
        for i, item in enumerate(data[: self.objects]):
            if item is None:
                continue
            if not isinstance(item, list) or len(item) != 3:
                raise PositionSourceError(f"object {i}: expected [x, y, theta], got {item!r}")
            out[i] = [math.nan if v is None else float(v) for v in item]
        return out

    def close(self) -> None:
        """Nothing to release (every read is its own request)."""


#: Cost of a pairing beyond the allowed jump in the assignment (pixels; far above any real one).
_NO_MATCH = 1e9


class CameraPositionSource:
    """Poses of ``objects`` objects from a camera or a video file by the built-in detector.

    Every :meth:`read` grabs one frame, finds the objects in it with
    :func:`~acouman.runtime.vision.detect_poses` (connected components above the threshold,
    centroid and orientation from each one's image moments) and gives each detection to the
    object it continues: detections are assigned to the objects' last seen positions by
    minimum total distance (``scipy.optimize.linear_sum_assignment``), a pairing only counting
    when the detection lies within ``max_jump`` pixels of where the object was last seen, or
    ``(k + 1) max_jump`` after ``k`` frames in which it was missed. Detections left over go to
    objects not seen yet, numbered left to right in the image (increasing column); with the
    stock set-up (world = image turned by 180 degrees) that is decreasing world x.

    Parameters
    ----------
    objects : int
        Number of objects tracked (>= 1).
    device : int or str
        A camera index for ``cv2.VideoCapture`` (``0`` is ``/dev/video0``), or a path or URL
        OpenCV can open (a video file, ``/dev/video2``, an ``rtsp://`` stream).
    coef : tuple of float
        Weights of red, green and blue in the detector's colour projection.
    threshold : float
        Projection above which a pixel belongs to an object.
    min_pixels : int
        Smallest connected component counted as an object, in pixels.
    orientation : bool
        Whether to measure orientations (triangles); False (balls) leaves theta NaN.
    max_jump : float
        Largest move of an object between two consecutive frames, in pixels.

    Raises
    ------
    ConfigError
        For ``objects < 1`` or ``max_jump <= 0``.
    PositionSourceError
        When the camera or file cannot be opened.

    Examples
    --------
    >>> source = CameraPositionSource(3, 0)                         # doctest: +SKIP
    >>> poses = source.read()       # (3, 3): pixels and radians    # doctest: +SKIP
    >>> source.close()                                              # doctest: +SKIP
    """

    def __init__(self, objects: int, device: int | str = 0, *,
                 coef: tuple[float, float, float] = (1.0, -0.5, -0.5), threshold: float = 60.0,
                 min_pixels: int = 20, orientation: bool = True, max_jump: float = 40.0) -> None:
        import cv2

        if objects < 1:
            raise ConfigError(f"a camera position source needs at least 1 object, got {objects}")
        if not max_jump > 0:
            raise ConfigError(f"max_jump must be > 0 pixels, got {max_jump}")
        self.objects, self.device = int(objects), device
        self.coef, self.threshold, self.min_pixels = coef, float(threshold), int(min_pixels)
        self.orientation, self.max_jump = bool(orientation), float(max_jump)
        #: frames read so far
        self.frames = 0
        #: the last frame grabbed (BGR), for inspection
        self.frame: np.ndarray | None = None
        self._last = np.full((self.objects, 3), np.nan)
        self._missed = np.zeros(self.objects, int)
        logging = getattr(cv2, "utils", None) and getattr(cv2.utils, "logging", None)
        level = logging.getLogLevel() if logging else None
        if logging:  # OpenCV warns on stderr about every backend that cannot open the device
            logging.setLogLevel(logging.LOG_LEVEL_ERROR)
        try:
            self.capture = cv2.VideoCapture(device)
        finally:
            if logging:
                logging.setLogLevel(level)
        if not self.capture.isOpened():
            self.capture.release()
            raise PositionSourceError(f"camera {device!r} cannot be opened (no such device or file, "
                                      "or no OpenCV backend reads it)")
        if isinstance(device, int):  # a live camera: keep the newest frame, not a queue of old ones
            self.capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)

    def read(self) -> np.ndarray:
        """Grab a frame and return the poses in it.

        Returns
        -------
        numpy.ndarray
            (objects, 3): x (column) and y (row) in pixels, theta in radians in image
            coordinates in [0, 2 pi) (NaN without ``orientation``); a row of NaN for an object
            not found in this frame.

        Raises
        ------
        PositionSourceError
            When no frame comes (the camera was disconnected, or the video ended).
        """
        from .vision import detect_poses

        ok, frame = self.capture.read()
        if not ok or frame is None:
            raise PositionSourceError(f"camera {self.device!r} gave no frame (disconnected, closed, "
                                      f"or the end of the video after {self.frames} frames)")
        self.frame = frame
        self.frames += 1
        found = detect_poses(frame, self.objects, coef=self.coef, threshold=self.threshold,
                             min_pixels=self.min_pixels, orientation=self.orientation)
        return self._match(found[np.isfinite(found[:, 0])])

    def _match(self, found: np.ndarray) -> np.ndarray:
        """Give the detections (k, 3) to the objects; update the last seen positions."""
        from scipy.optimize import linear_sum_assignment

        out = np.full((self.objects, 3), np.nan)
        seen_before = np.isfinite(self._last[:, 0])
        known = np.flatnonzero(seen_before)
        used: set[int] = set()
        if known.size and len(found):
            dist = np.linalg.norm(self._last[known, None, :2] - found[None, :, :2], axis=2)
            far = dist > self.max_jump * (1 + self._missed[known, None])
            rows, cols = linear_sum_assignment(np.where(far, _NO_MATCH, dist))
            for r, c in zip(rows, cols):
                if not far[r, c]:
                    out[known[r]] = found[c]
                    used.add(int(c))
        rest = sorted((j for j in range(len(found)) if j not in used), key=lambda j: found[j, 0])
        for i, j in zip(np.flatnonzero(~seen_before), rest):
            out[i] = found[j]
        seen = np.isfinite(out[:, 0])
        self._last[seen] = out[seen]
        self._missed[seen] = 0
        self._missed[~seen & seen_before] += 1
        return out

    def close(self) -> None:
        """Release the camera or file."""
        self.capture.release()

    def __enter__(self) -> CameraPositionSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_FORMS = "'shm', 'shm:KEY', 'http://HOST:PORT/centers', 'camera:INDEX' or 'camera:PATH'"


def make_position_source(spec: str, objects: int, **camera_options: Any) -> PositionSource:
    """Open the position source ``spec`` names for ``objects`` objects.

    Parameters
    ----------
    spec : str
        ``"shm"`` (the raspi-ballpos service's shared memory, key 0x3000BA) or ``"shm:KEY"``
        (``KEY`` decimal or ``0x`` hexadecimal); ``"http://HOST:PORT/centers"`` (the service's
        HTTP endpoint; ``https://`` too); ``"camera:INDEX"`` (the built-in detector on
        ``cv2.VideoCapture(INDEX)``) or ``"camera:PATH"`` (a video file, device path or stream
        URL).
    objects : int
        Number of objects to read.
    **camera_options
        Keyword arguments of :class:`CameraPositionSource` (``threshold``, ``orientation``,
        ``max_jump``, ...); the other sources ignore them.

    Returns
    -------
    PositionSource
        A :class:`ShmPositionReader`, :class:`HttpPositionReader` or
        :class:`CameraPositionSource`; ``read()`` gives (objects, 3) pixels and radians.

    Raises
    ------
    ConfigError
        When ``spec`` is none of the forms above.
    PositionSourceError
        When the source it names cannot be opened.
    """
    text = spec.strip() if isinstance(spec, str) else ""
    kind, sep, rest = text.partition(":")
    if text == "shm":
        return ShmPositionReader(objects)
    if kind == "shm" and sep:
        try:
            key = int(rest, 0)
        except ValueError:
            raise ConfigError(f"position source {spec!r}: the shared memory key must be an integer; "
                              f"use {_FORMS}") from None
        return ShmPositionReader(objects, key=key)
    if text.startswith(("http://", "https://")) and len(text.split("://", 1)[1]) > 0:
        return HttpPositionReader(objects, text)
    if kind == "camera" and rest:
        device: int | str = int(rest) if re.fullmatch(r"\d+", rest) else rest
        return CameraPositionSource(objects, device, **camera_options)
    raise ConfigError(f"position source {spec!r} not understood; use {_FORMS}")
