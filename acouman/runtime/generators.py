"""The driver of the FPGA generator boards over serial ports (pyserial).

Per period: every board is sent its phase frame (and its duty frame when a channel's on/off
state changed), the four ports written in parallel, and must acknowledge it; only then is the
trigger pulsed. A bad or missing
reply makes the driver resynchronise the board's parser and retry, up to ``attempts`` times;
a board that still fails marks the period failed and the trigger is *not* pulsed, so no board
ever applies new registers while another keeps old ones.
"""

from __future__ import annotations

import logging
import math
import termios
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import serial

from ..errors import BoardLostError, ConfigError, GeneratorError
from . import protocol as P

__all__ = ["GeneratorError", "GeneratorBus", "BoardMap", "PeriodReport"]

log = logging.getLogger("acouman.generators")


@dataclass(frozen=True)
class BoardMap:
    """Transducer index -> (board, channel); default transducer i -> (i // 64, i % 64)."""

    board: np.ndarray
    channel: np.ndarray

    @classmethod
    def default(cls, n: int, boards: int = 4) -> "BoardMap":
        if n > boards * P.CHANNELS:
            raise ConfigError(f"{n} transducers need more than {boards} boards of 64 channels")
        i = np.arange(n)
        return cls(i // P.CHANNELS, i % P.CHANNELS)

    @classmethod
    def load(cls, path: str, n: int, boards: int = 4) -> "BoardMap":
        """A map from a CSV file, one ``transducer,board,channel`` line per transducer (a header
        line is allowed); every transducer once, every (board, channel) at most once."""
        import csv

        board = np.full(n, -1)
        channel = np.full(n, -1)
        try:
            with open(path, newline="") as fh:
                rows = [r for r in csv.reader(fh) if r and not r[0].strip().startswith("#")]
        except OSError as exc:
            raise ConfigError(f"board map {path}: {exc}") from None
        if rows and not rows[0][0].strip().isdigit():
            rows = rows[1:]
        for k, r in enumerate(rows):
            try:
                i, b, c = (int(v) for v in r[:3])
            except ValueError:
                raise ConfigError(f"board map {path}, line {k + 1}: expected transducer,board,channel") from None
            if not (0 <= i < n and 0 <= b < boards and 0 <= c < P.CHANNELS):
                raise ConfigError(f"board map {path}, line {k + 1}: ({i}, {b}, {c}) out of range")
            if board[i] >= 0:
                raise ConfigError(f"board map {path}: transducer {i} appears twice")
            board[i], channel[i] = b, c
        if (board < 0).any():
            raise ConfigError(f"board map {path}: transducers {np.flatnonzero(board < 0)[:5].tolist()}... missing")
        if len(set(zip(board.tolist(), channel.tolist()))) != n:
            raise ConfigError(f"board map {path}: a (board, channel) is used twice")
        return cls(board, channel)

    def split(self, values: np.ndarray, boards: int, fill: int) -> list[list[int]]:
        """Per board, the 64 channel values of transducers 0..len(values)-1 (``fill`` on the
        channels no value maps to)."""
        v = np.asarray(values).astype(np.int64).reshape(-1)
        if v.size > self.board.size:
            raise ConfigError(f"{v.size} values for a map of {self.board.size} transducers")
        out = np.full((boards, P.CHANNELS), fill, dtype=np.int64)
        out[self.board[:v.size], self.channel[:v.size]] = v
        return out.tolist()


@dataclass
class PeriodReport:
    ok: bool
    attempts: list[int] = field(default_factory=list)
    failed_boards: list[int] = field(default_factory=list)
    seconds: float = 0.0


class GeneratorBus:
    """Four boards on four serial ports.

    Parameters
    ----------
    ports : sequence of str
        Serial device paths (``/dev/ttyUSB0``, ``/dev/serial/by-id/...``, or pseudo-terminals).
    trigger : callable, optional
        Pulses the shared TRIGGER line; None when the boards run standalone.
    attempts : int
        Tries per frame before a board is given up for the period.
    timeout : float
        Seconds to wait for one reply byte: a 74-byte frame takes 3.2 ms on the wire at
        230400 baud and an FTDI adapter adds its latency timer (set it to 1 ms), so 10 ms.
    board_map : BoardMap, optional
        Transducer to (board, channel); default i -> (i // 64, i % 64).
    budget : float, optional
        Seconds a period's serial work (:meth:`send`), and switching one board off, may take:
        retries and resynchronisation stop there and the boards not yet acknowledged count as
        failed for the period. None: no deadline (start-up).
    late_grace : float, optional
        Seconds a resynchronisation waits, beyond ``timeout``, for a late reply to its inquiry
        before it sends another burst (default ``timeout``; within ``budget``), unless every
        filler and the inquiry were answered. A reply later than both is read during the next
        burst's replies and taken for its own. Each wait costs up to this much when the
        inquiry itself lost a byte (no reply comes): 10 ms took the 99th percentile of a
        period from 25 to 34 ms with 5 % of frames losing a byte and 5 % corrupted.
    """

    def __init__(self, ports: Sequence[str], trigger: Callable[[], None] | None = None, attempts: int = 3,
                 timeout: float = 0.010, board_map: BoardMap | None = None, n_transducers: int = 256,
                 baudrate: int = 230400, budget: float | None = None, late_grace: float | None = None) -> None:
        import serial

        if attempts < 1:
            raise ConfigError("attempts must be at least 1")
        late_grace = timeout if late_grace is None else late_grace
        if not (math.isfinite(late_grace) and late_grace >= 0):
            raise ConfigError(f"late_grace must be a non-negative number of seconds, got {late_grace}")
        self.late_grace = late_grace
        self.trigger = trigger
        self.attempts = attempts
        self.timeout = timeout
        self.budget = budget
        self._deadline: float | None = None
        self.ports = []
        for p in ports:
            try:
                self.ports.append(serial.Serial(p, baudrate=baudrate, bytesize=8, parity="N", stopbits=1,
                                                timeout=timeout, write_timeout=1.0))
            except (serial.SerialException, OSError) as exc:
                self.close()
                raise GeneratorError(f"cannot open generator port {p}: {exc}") from None
        try:
            self.map = board_map or BoardMap.default(n_transducers, len(ports))
        except ConfigError:
            self.close()
            raise
        self._duties_sent: list[list[int] | None] = [None] * len(self.ports)
        #: per board, where its parser may be (:class:`~acouman.runtime.protocol.Hypotheses`)
        #: once the older bytes sent since it was last known at a frame boundary are folded in,
        #: the bytes sent since then, and whether it may be inside a frame now (resynchronised
        #: before its next frame)
        self._folded = [P.BOUNDARY for _ in self.ports]
        self._since_boundary = [bytearray() for _ in self.ports]
        self.dirty = [True] * len(self.ports)
        #: per board, whether its phase and duty registers hold what was last sent to them: false
        #: from an acknowledgement seen during a resynchronisation until the register is sent again
        self._clean = [{P.SET_PHASES: True, P.SET_DUTIES: True} for _ in self.ports]
        #: frames a board acknowledged during a resynchronisation (it took something not sent)
        self.unexpected_accepts = 0
        self.accepted_wrong = [False] * len(self.ports)
        self.port_names = [str(p) for p in ports]
        self._current = 0
        #: periods sent, acknowledged by every board, triggered; periods each board failed
        self.periods = self.acknowledged = self.triggered = 0
        self.failed_by_board = [0] * len(self.ports)
        #: whether each board acknowledged duty 0 at the last :meth:`off`
        self.off_by_board: list[bool] = [False] * len(self.ports)
        self.master: int | None = None

    # --------------------------------------------------------------- low level
    def _late(self) -> bool:
        return self._deadline is not None and time.perf_counter() >= self._deadline

    def _exchange(self, b: int, data: bytes) -> int | None:
        if self._late():
            return None
        s = self.ports[b]
        self._write(b, data)
        s.flush()
        r = s.read(1)
        return r[0] if r else None

    def _write(self, b: int, data: bytes) -> None:
        """Write to board ``b``, keeping the bytes sent since its parser was last known to be at
        a frame boundary (what a resynchronisation must reckon with). Beyond 400 of them they
        are folded into the board's parser hypotheses, which are followed from that boundary:
        a window of the last bytes alone would be parsed from a point inside a frame."""
        self.ports[b].write(data)
        held = self._since_boundary[b]
        held.extend(data)
        if len(held) > 400:
            self._folded[b] = self._folded[b].after(bytes(held))
            held.clear()

    def _read_until_inquiry(self, b: int, limit: int, window: float) -> bytes:
        """Board ``b``'s replies until the reply to an inquiry (master or slave, good CRC), at
        most ``limit``, waiting until ``window`` (a :func:`time.perf_counter` time) at most."""
        s = self.ports[b]
        out = bytearray()
        try:
            while len(out) < limit:
                left = window - time.perf_counter()
                if left <= 0:
                    break
                s.timeout = left
                n = s.in_waiting
                chunk = s.read(min(n, limit - len(out)) if n else 1)
                if not chunk:
                    break
                out.extend(chunk)
                last = out[-1]
                if P.answers_inquiry(last):
                    break
        finally:
            s.timeout = self.timeout
        return bytes(out)

    @staticmethod
    def _confirms(replies: bytes) -> bool:
        """The replies to a burst end with the inquiry's (master or slave, good CRC)."""
        return bool(replies) and P.answers_inquiry(replies[-1])

    def _burst(self, b: int) -> bytes:
        """The resynchronisation burst for board ``b``, chosen against every state its parser
        may be in since it was last known at a frame boundary."""
        return P.resync_burst(bytes(self._since_boundary[b]), start=self._folded[b])

    def _at_boundary(self, b: int) -> None:
        self._folded[b] = P.BOUNDARY
        self._since_boundary[b].clear()
        self.dirty[b] = False

    def resynchronise(self, b: int, tries: int = 3, sent: bytes | None = None) -> bool:
        """Bring board ``b``'s parser back to a frame boundary without letting it apply a frame
        that was not sent; True when the reply to an inquiry
        after the burst confirmed the boundary.

        The input is drained, then one burst of
        :func:`~acouman.runtime.protocol.resync_burst` bytes is written (up to ``tries``
        bursts): invalid codes a bit flip cannot turn into a code, longer than any frame, each
        byte that completes a frame the board may hold (from the bytes sent since its last
        boundary, with one of them lost, a lost code byte included) chosen to fail that frame's
        CRC, and then an inquiry. The replies are read up to the inquiry's: that reply, the
        burst's last, means the board is at a boundary and nothing more is on its way. A good acknowledgement of a frame among them means the board
        accepted something it was not sent: it is counted in ``unexpected_accepts`` and
        ``self.accepted_wrong[b]`` is set, for the caller to send the right frame at once.
        ``sent`` is the frame just sent, when the bytes since the boundary are not tracked.
        """
        if sent and not self._since_boundary[b] and self._folded[b] == P.BOUNDARY:
            self._since_boundary[b].extend(sent)
        return b in self._resynchronise_all([b], tries)

    def _resynchronise_all(self, boards: list[int], tries: int = 3) -> set[int]:
        """:meth:`resynchronise` for several boards at once (every burst written, then every
        board's replies read); the boards confirmed at a boundary."""
        done: set[int] = set()
        todo = list(boards)
        for b in todo:
            self._current = b
            self.ports[b].reset_input_buffer()
        for _ in range(tries):
            if not todo or self._late():
                break
            bursts = {}
            for b in todo:
                self._current = b
                # fillers, then an inquiry: its reply (master or slave) is the burst's last
                bursts[b] = self._burst(b) + P.frame(P.INQUIRE)
                self._write(b, bursts[b])
            for b in todo:
                self._current = b
                self.ports[b].flush()
            window = time.perf_counter() + self.timeout
            left = []
            replies_of: dict[int, bytes] = {}
            for b in todo:
                self._current = b
                replies_of[b] = self._read_until_inquiry(b, len(bursts[b]) + 1, window)
            # a board whose inquiry reply is late is waited for before another burst goes: read
            # during the next burst's, the late reply would confirm a boundary the board has not
            # reached (it still has that burst to read)
            # (not when every filler and the inquiry were answered: the inquiry then failed its CRC)
            late = [b for b in todo if not self._confirms(replies_of[b]) and len(replies_of[b]) <= len(bursts[b]) - 2]
            if late and self.late_grace > 0:
                grace = max(window, time.perf_counter()) + self.late_grace
                if self._deadline is not None:
                    grace = min(grace, self._deadline)
                for b in late:
                    self._current = b
                    replies_of[b] += self._read_until_inquiry(b, len(bursts[b]) + 1 - len(replies_of[b]), grace)
            for b in todo:
                self._current = b
                replies = replies_of[b]
                for r in replies:
                    if P.reply_ok(r) and P.reply_kind(r) in (P.R_PHASES, P.R_DUTIES, P.R_PLL):
                        self.unexpected_accepts += 1
                        self.accepted_wrong[b] = True
                        self._clean[b] = {P.SET_PHASES: False, P.SET_DUTIES: False}
                        log.warning("board %d acknowledged a frame during resynchronisation (a frame it was not "
                                    "sent, or a late reply): the period's frame is sent again", b)
                if self.accepted_wrong[b]:
                    self._duties_sent[b] = None  # it may have taken duties: they go again
                if self._confirms(replies):
                    self._at_boundary(b)
                    done.add(b)
                else:
                    left.append(b)
            todo = left
        for b in todo:
            self.dirty[b] = True
        return done

    def _send_frame(self, b: int, code: int, data: bytes, expect: int) -> int:
        """Send one frame with retries; return the attempts used, or 0 if the board failed."""
        fr = P.frame(code, data)
        self.accepted_wrong[b] = False
        if self.dirty[b] and not self.resynchronise(b):
            return 0  # no frame goes to a board whose parser may be inside one
        attempts = self.attempts
        attempt = 0
        while attempt < attempts and not self._late():
            attempt += 1
            r = self._exchange(b, fr)
            if r is not None and P.reply_ok(r) and P.reply_kind(r) == expect:
                self._at_boundary(b)
                if code in self._clean[b]:
                    self._clean[b][code] = True
                return attempt
            log.debug("board %d: bad reply %r to 0x%02x (attempt %d)", b, r, code, attempt)
            if not self.resynchronise(b, sent=fr):
                return 0  # no frame goes to a board whose parser may be inside one
            if self.accepted_wrong[b] and attempt == attempts:
                attempts += 1  # a wrong frame is on the board: the right one goes now, once more
        return 0

    # -------------------------------------------------------------- start-up
    def discover(self) -> int:
        """Find the master board (inquire every port) and synchronise the dividers."""
        masters = []
        for b in range(len(self.ports)):
            self.resynchronise(b)
            r = None
            for _ in range(max(self.attempts, 10)):  # start-up: no deadline, a line fault is retried
                r = self._exchange(b, P.frame(P.INQUIRE))
                if r is not None and P.answers_inquiry(r):
                    self._at_boundary(b)
                    break
                self.resynchronise(b)
            if r is None or not P.reply_ok(r):
                raise GeneratorError(f"generator on {self.ports[b].port} does not answer")
            if P.reply_kind(r) == P.R_MASTER:
                masters.append(b)
        if len(masters) != 1:
            raise GeneratorError(f"expected exactly one master board, found {len(masters)}")
        self.master = masters[0]
        s = self.ports[self.master]
        old = s.timeout
        s.timeout = max(old, 0.1)  # the master ignores bytes for about 10 ms while it syncs
        try:
            for _ in range(max(self.attempts, 10)):  # start-up has no deadline; synchronising again does no harm
                s.timeout = max(old, 0.1)  # (a resynchronisation sets the reply timeout back)
                r = self._exchange(self.master, P.frame(P.SYNC))
                if r is not None and P.reply_ok(r) and P.reply_kind(r) == P.R_SYNC_DONE:
                    self._at_boundary(self.master)
                    break
                time.sleep(0.012)  # the master may still be synchronising
                self.resynchronise(self.master)
        finally:
            s.timeout = old
        if r is None or P.reply_kind(r) != P.R_SYNC_DONE:
            raise GeneratorError("the master did not confirm synchronisation")
        return self.master

    # ------------------------------------------------------------- per period
    def _send_all(self, boards: list[int], code: int, payloads: dict[int, bytes], expect: int) -> dict[int, int]:
        """One frame to each of ``boards`` in parallel (every port written first, then every
        reply read), with up to ``attempts`` tries, the boards that failed a try resynchronised
        together before the next; attempts used per board (0 = failed).

        No frame goes to a board whose parser may be inside a frame: it is resynchronised
        first. A board that acknowledged a frame during a resynchronisation (it took something
        not sent) gets the period's frame once more even after its last attempt."""
        frames = {b: P.frame(code, payloads[b]) for b in boards}
        used = {b: 0 for b in boards}
        pending = list(boards)
        for b in pending:
            self.accepted_wrong[b] = False
        attempt = 0
        while pending and not self._late():
            dirty = [b for b in pending if self.dirty[b]]
            if dirty:
                self._resynchronise_all(dirty)
            repair = [b for b in pending if self.accepted_wrong[b]]
            if (attempt >= self.attempts and not repair) or attempt >= self.attempts + 2:
                break  # (at most two repairs beyond the attempts, also without a deadline)
            ready = [b for b in pending if not self.dirty[b] and (attempt < self.attempts or b in repair)]
            if not ready or self._late():
                break
            attempt += 1
            for b in ready:
                self._current = b
                self.accepted_wrong[b] = False
                self._write(b, frames[b])
            for b in ready:
                self._current = b
                self.ports[b].flush()
            window = time.perf_counter() + self.timeout  # the replies come together: one wait for all
            for b in ready:
                self._current = b
                s = self.ports[b]
                s.timeout = max(window - time.perf_counter(), 0.0005)
                r = s.read(1)
                s.timeout = self.timeout
                if r and P.reply_ok(r[0]) and P.reply_kind(r[0]) == expect:
                    self._at_boundary(b)
                    self._clean[b][code] = True
                    used[b] = attempt
                    pending.remove(b)
                else:
                    log.debug("board %d: bad reply %r to 0x%02x (attempt %d)", b, r, code, attempt)
                    self.dirty[b] = True
        for b in pending:  # left inside a frame, perhaps: resynchronised before its next one
            self.dirty[b] = True
        return used

    def send(self, phases_deg: np.ndarray, duties: np.ndarray) -> PeriodReport:
        """Write every board (the ports in parallel) and pulse the trigger only when all acknowledged.

        Raises
        ------
        BoardLostError
            When a board's port has gone (its device vanished): the message names the board.
        """
        try:
            rep = self._send(phases_deg, duties)
        except (OSError, serial.SerialException, termios.error) as exc:  # tcdrain's error is no OSError
            self._deadline = None
            b = self._current
            raise BoardLostError(f"generator board {b} ({self.port_names[b]}) is gone: {exc}") from None
        self.periods += 1
        for b in rep.failed_boards:
            self.failed_by_board[b] += 1
        if rep.ok:
            self.acknowledged += 1
            if self.trigger is not None:
                self.triggered += 1
        return rep

    def _send(self, phases_deg: np.ndarray, duties: np.ndarray) -> PeriodReport:
        t0 = time.perf_counter()
        self._deadline = None if self.budget is None else t0 + self.budget
        nb = len(self.ports)
        ph = self.map.split(np.asarray(phases_deg) % 360, nb, 0)
        du = self.map.split(duties, nb, 0)
        rep = PeriodReport(ok=True)
        a_ph = self._send_all(list(range(nb)), P.SET_PHASES, {b: P.pack9(ph[b]) for b in range(nb)}, P.R_PHASES)
        need = [b for b in range(nb) if a_ph[b] and du[b] != self._duties_sent[b]]
        a_du = self._send_all(need, P.SET_DUTIES, {b: P.pack9(du[b]) for b in need}, P.R_DUTIES) if need else {}
        # a board that took a frame it was not sent after its phases went (while its duties
        # did) gets its phases again, then its duties if that made them doubtful in turn
        again = [b for b in range(nb) if a_ph[b] and not self._clean[b][P.SET_PHASES]]
        if again:
            redo = self._send_all(again, P.SET_PHASES, {b: P.pack9(ph[b]) for b in again}, P.R_PHASES)
            for b in again:
                a_ph[b] = a_ph[b] and redo[b]
        again = [b for b in range(nb) if a_ph[b] and not self._clean[b][P.SET_DUTIES]]
        if again:
            redo = self._send_all(again, P.SET_DUTIES, {b: P.pack9(du[b]) for b in again}, P.R_DUTIES)
            for b in again:
                a_du[b] = a_du.get(b, 1) and redo[b]
        for b in range(nb):
            if not all(self._clean[b].values()):  # doubtful registers: the period is not applied
                a_ph[b] = 0
        for b in range(nb):
            a = a_ph[b]
            if b in a_du:
                if a_du[b]:
                    self._duties_sent[b] = du[b]
                a = a and a_du[b]
            rep.attempts.append(a)
            if not a:
                rep.failed_boards.append(b)
        rep.ok = not rep.failed_boards
        self._deadline = None
        if rep.ok and self.trigger is not None:
            self.trigger()
        rep.seconds = time.perf_counter() - t0
        return rep

    def off(self) -> bool:
        """Duty 0 on every channel of every board (and trigger); True when all acknowledged."""
        ok = True
        zeros = P.pack9([0] * P.CHANNELS)
        for b in range(len(self.ports)):
            self._deadline = None if self.budget is None else time.perf_counter() + self.budget
            try:
                a = self._send_frame(b, P.SET_DUTIES, zeros, P.R_DUTIES)
            except Exception as exc:  # a dead port: keep switching the others off
                log.error("board %d: could not switch off: %s", b, exc)
                a = 0
            finally:
                self._deadline = None
            ok = ok and bool(a)
            self.off_by_board[b] = bool(a)
            self._duties_sent[b] = [0] * P.CHANNELS if a else None
        if self.trigger is not None:
            self.trigger()
        return ok

    def report(self) -> dict:
        """Per run: periods sent, acknowledged by every board, applied (triggered; in standalone
        mode every acknowledged frame applies on receipt, so acknowledged), the periods each
        board failed, and each board's measured switch-off."""
        applied = self.triggered if self.trigger is not None else self.acknowledged
        return {"periods_sent": self.periods, "periods_acknowledged": self.acknowledged, "periods_applied": applied,
                "mode": "triggered" if self.trigger is not None else "standalone",
                "failed_periods_per_board": list(self.failed_by_board), "outputs_off_per_board": list(self.off_by_board),
                "unexpected_accepts": self.unexpected_accepts}

    def close(self) -> None:
        for s in self.ports:
            try:
                s.close()
            except Exception:
                pass


def latency_warning(port: str, sysfs: str = "/sys/bus/usb-serial/devices") -> str | None:
    """A warning when an FTDI port's latency timer is above 1 ms (it defaults to 16 ms, which
    holds every reply that long and eats the 40 ms period); None when fine or not an FTDI port."""
    import os

    name = os.path.basename(os.path.realpath(port))
    path = os.path.join(sysfs, name, "latency_timer")
    try:
        with open(path) as fh:
            ms = int(fh.read().strip())
    except (OSError, ValueError):
        return None
    if ms > 1:
        return (f"{port}: FTDI latency timer is {ms} ms; set it to 1 ms "
                f"(echo 1 > {path}) or every reply waits that long")
    return None
