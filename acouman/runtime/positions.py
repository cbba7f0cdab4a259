"""Position sources: the raspi-ballpos service's System V shared memory and its HTTP
``/centers`` endpoint, both in image pixels (x = column, y = row) with the angle in radians.

Shared memory (key 0x3000BA): per object three native-endian float32 ``x, y, theta``, objects
in detector order, a missing object written as three NaN, guarded by a System V semaphore of
the same key (lock = -1, unlock = +1). HTTP: ``GET /centers`` returns one ``[x, y, theta]``
per object, NaN as null, or null for an object not found.
"""

from __future__ import annotations

import json
import math
import urllib.error
import urllib.request

import numpy as np

from ..errors import AcoumanError

__all__ = ["PositionSourceError", "SHM_KEY", "SLOTS", "ShmPositionReader", "HttpPositionReader", "ShmWriter"]

#: Key of the shared memory segment and of its semaphore (raspi-ballpos).
SHM_KEY = 3145914
#: Slots allocated by recent versions of the service (1200 bytes).
SLOTS = 100


class PositionSourceError(AcoumanError):
    """The position service cannot be reached or returned malformed data."""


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

        try:
            self.semaphore.acquire(self.timeout)
        except sysv_ipc.BusyError:
            raise PositionSourceError("the position service holds its semaphore for too long") from None
        try:
            raw = self.memory.read(12 * self.objects)
        finally:
            self.semaphore.release()
        return np.frombuffer(raw, dtype=np.float32).reshape(self.objects, 3).astype(float)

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
