"""The loop's side of an operator console: commands in, one snapshot per period out.

An :class:`OperatorPort` sits between the loop (:class:`acouman.runtime.loop.Loop`) and
whatever serves the operator (:mod:`acouman.console`), which runs in other threads. The loop
never waits on it:

- commands are checked and built off the loop's thread and put in a thread-safe queue as
  callables; the loop takes them without blocking at the start of a period and calls each one
  on itself, so a command never changes the controller while it is computing. A command that
  raises is reported in :attr:`OperatorPort.messages` and never stops the loop;
- the emergency stop is a flag, not a queued command: every period checks it just before
  sending, and it wakes the paced loop's sleep, so every output is off within one period of the
  request whatever the controller does (the controller and the shaper are not even called
  while it holds);
- after each period the loop publishes a small snapshot into a latest-only slot (one
  reference assignment, no lock, a few small copies; the last 16 are also kept in a bounded
  deque, so a reader that polls a little late still gets every period); readers never hold
  the loop.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

__all__ = ["OperatorPort", "Snapshot", "PointTarget"]

_log = logging.getLogger("acouman.operator")

#: A command as the loop runs it: called with the loop at the start of a period.
Command = Callable[[Any], None]


@dataclass(frozen=True)
class PointTarget:
    """One high-pressure point the operator asked for, at (x, y, z) m with ``amplitude`` Pa;
    checked against the pool and the cap before it reaches the loop."""

    x: float
    y: float
    z: float
    amplitude: float


@dataclass
class Snapshot:
    """What one period did, for the console: small copies only.

    ``boards_failed`` is each generator board's count of periods it did not acknowledge so far
    (empty where there are no boards); ``estopped`` whether the period was sent with every
    output off.
    """

    k: int
    t: float
    wall: float
    measured: np.ndarray
    estimate: np.ndarray
    reference: np.ndarray
    truth: np.ndarray | None
    points: np.ndarray
    amplitudes: np.ndarray
    compute_s: float
    period_s: float
    acked: bool
    boards_failed: list[int]
    phases_deg: np.ndarray
    duties_on: int
    estopped: bool
    overruns: int
    mode: str
    held: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    second: np.ndarray | None = None  # (n, 2) each object's second high-pressure point, NaN where none


class OperatorPort:
    """The thread-safe meeting point of the loop and a console.

    Thread roles: :meth:`submit`, :meth:`emergency_stop`, :meth:`request_stop`,
    :meth:`latest` are called from any thread; :meth:`begin`, :meth:`publish` and
    :meth:`sleep` only from the loop's.
    """

    def __init__(self) -> None:
        self._commands: queue.SimpleQueue[tuple[str, Command]] = queue.SimpleQueue()
        self._estop = threading.Event()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._latest: Snapshot | None = None
        self._recent: collections.deque[Snapshot] = collections.deque(maxlen=16)
        #: when the emergency stop was requested (``time.monotonic``, s), and when the loop
        #: first sent every output off after it
        self.estop_requested_at: float | None = None
        self.estop_sent_at: float | None = None
        #: the pressure point the loop drives instead of the controller's targets, or None
        self.point: PointTarget | None = None
        #: commands that failed in the loop, and other notes for the operator (newest last)
        self.messages: list[str] = []
        self.applied = 0

    # ------------------------------------------------------------ any thread
    def submit(self, name: str, command: Command) -> None:
        """Queue a checked command for the loop's next period."""
        self._commands.put((name, command))

    def emergency_stop(self) -> None:
        """Every output off from the current period on, until :meth:`clear_emergency_stop`."""
        if not self._estop.is_set():
            self.estop_requested_at = time.monotonic()
            self.estop_sent_at = None
        self._estop.set()
        self._wake.set()

    def clear_emergency_stop(self) -> None:
        self._estop.clear()

    @property
    def estopped(self) -> bool:
        return self._estop.is_set()

    def request_stop(self) -> None:
        """End the run after the current period (outputs off, log written, as at any exit)."""
        self._stop.set()
        self._wake.set()

    @property
    def stop_requested(self) -> bool:
        return self._stop.is_set()

    def latest(self) -> Snapshot | None:
        """The newest snapshot (None before the first period)."""
        return self._latest

    def since(self, k: int) -> list[Snapshot]:
        """The snapshots after period ``k`` still held (the last 16), oldest first: a reader
        that polls slower than the loop now and then still gets every period."""
        return [s for s in list(self._recent) if s.k > k]

    # ------------------------------------------------------------ the loop's thread
    def begin(self, loop: Any) -> None:
        """Run the queued commands on ``loop``, without blocking; a failing one is reported."""
        self._wake.clear()
        while True:
            try:
                name, cmd = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                cmd(loop)
                self.applied += 1
            except Exception as exc:  # a command must never stop the loop
                msg = f"command {name} failed in the loop: {exc}"
                _log.warning(msg)
                self.messages.append(msg)

    def sent_off(self) -> None:
        """The loop sent a period with every output off while the emergency stop holds."""
        if self.estop_sent_at is None:
            self.estop_sent_at = time.monotonic()

    def publish(self, snap: Snapshot) -> None:
        self._recent.append(snap)  # one append and one assignment: no lock, no wait
        self._latest = snap

    def sleep(self, seconds: float) -> None:
        """The paced loop's sleep: ends early on an emergency stop or a stop request."""
        if seconds > 0:
            self._wake.wait(seconds)
