"""An emulator of the four FPGA generator boards on pseudo-terminals.

Each board reads its port byte by byte as the firmware does: a code byte, then exactly the
number of data bytes that code takes and a CRC byte, with no inter-byte timeout (a lost byte
makes it swallow the next frame's first byte); an invalid code byte is answered at once with
low nibble 8 and a stale high nibble. In chained mode new phases and duties are held until a
trigger; in standalone mode they apply on receipt. Every application is recorded.

Faults are injected per frame (a lost byte, a corrupted byte, or no reply, drawn once per frame
a board starts) and per byte on the line (each byte, host to board and reply, lost or with one
bit flipped with a probability of its own), from seeded generators of their own per board and
kind (frames, bytes to the board, replies), each drawn once per frame, byte or reply in turn:
the fault a byte meets is a function of the seed, the board and the byte's index in its stream
alone, however the pseudo-terminal splits the stream into reads and however the threads are
scheduled. Each application records which faults touched the bytes of the frames it applies
(:data:`HIT_CORRUPT`, :data:`HIT_LOST`), so that a wrong application can be told apart as a
corruption the CRC cannot see or a misaligned frame.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
import tty
from dataclasses import dataclass, field

from . import protocol as P

__all__ = ["BoardState", "EmulatorProcess", "GeneratorEmulator", "Faults", "parse_faults", "HIT_CORRUPT", "HIT_LOST",
           "record_applications", "hit_counts"]

#: flags of an application: a byte of the frame(s) it applies was corrupted on the line ...
HIT_CORRUPT = 1
#: ... or a byte was lost on the line while the frame was being received; bits 2-3 of the
#: flags count the bytes lost, bits 4-5 those corrupted (each up to 3)
HIT_LOST = 2


def _add_hit(hits: int, flag: int) -> int:
    """``hits`` with the line fault(s) of one byte's ``flag`` added (flags and counts)."""
    if flag & HIT_LOST:
        hits = (hits & ~0b1100) | min(((hits >> 2) & 3) + 1, 3) << 2 | HIT_LOST
    if flag & HIT_CORRUPT:
        hits = (hits & ~0b110000) | min(((hits >> 4) & 3) + 1, 3) << 4 | HIT_CORRUPT
    return hits


def hit_counts(hits: int) -> tuple[int, int]:
    """(bytes lost, bytes corrupted) in an application's fault flags (each counted up to 3)."""
    return (hits >> 2) & 3, (hits >> 4) & 3


@dataclass
class Faults:
    """Fault probabilities: per frame (``lost``: one of its bytes lost, ``corrupt``: one bit of
    one of its bytes flipped, ``silence``: no reply) and per byte on the line, in both
    directions (``byte_lost``, ``byte_corrupt``: one bit flipped); ``seed`` seeds them."""

    lost: float = 0.0
    corrupt: float = 0.0
    silence: float = 0.0
    byte_lost: float = 0.0
    byte_corrupt: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        from ..errors import InputError

        for name in ("lost", "corrupt", "silence", "byte_lost", "byte_corrupt"):
            p = getattr(self, name)
            if not (isinstance(p, (int, float)) and 0.0 <= p <= 1.0):
                raise InputError(f"fault {name}={p!r}: a probability between 0 and 1")
        if self.lost + self.corrupt + self.silence > 1.0:
            raise InputError("the per-frame faults lost + corrupt + silence add up to more than 1")
        if self.byte_lost + self.byte_corrupt > 1.0:
            raise InputError("the per-byte faults byte_lost + byte_corrupt add up to more than 1")


#: the keys of ``--faults``
FAULT_KEYS = ("lost", "corrupt", "silence", "byte_lost", "byte_corrupt")


def parse_faults(text: str | None, seed: int = 0) -> Faults:
    """``lost=P,corrupt=P,silence=P,byte_lost=P,byte_corrupt=P`` (any subset; probabilities in
    [0, 1]) as :class:`Faults`; a one-line :class:`~acouman.errors.InputError` otherwise."""
    import math

    from ..errors import InputError

    values: dict[str, float] = {}
    for item in (text.split(",") if text else []):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise InputError(f"--faults {item!r}: expected KEY=P with KEY one of {', '.join(FAULT_KEYS)}")
        k, v = (x.strip() for x in item.split("=", 1))
        if k not in FAULT_KEYS:
            raise InputError(f"--faults: unknown fault {k!r}; use {', '.join(FAULT_KEYS)}")
        try:
            p = float(v)
        except ValueError:
            raise InputError(f"--faults {item!r}: {v!r} is not a number") from None
        if not (math.isfinite(p) and 0 <= p <= 1):
            raise InputError(f"--faults {item!r}: a probability between 0 and 1")
        values[k] = p
    return Faults(seed=seed, **values)


@dataclass
class BoardState:
    """Registers and history of one emulated board."""

    index: int
    master: bool
    phases: list[int] = field(default_factory=lambda: [0] * P.CHANNELS)
    duties: list[int] = field(default_factory=lambda: [0] * P.CHANNELS)  # power-up: off
    pending_phases: list[int] | None = None
    pending_duties: list[int] | None = None
    applied: list[tuple[float, tuple[int, ...], tuple[int, ...]]] = field(default_factory=list)
    #: per application: the trigger pulse that applied it (0, 1, ...; -1 on receipt, standalone)
    #: and the :data:`HIT_CORRUPT` / :data:`HIT_LOST` flags of the frames it applies
    applied_info: list[tuple[int, int]] = field(default_factory=list)
    pending_hits: int = 0
    bytes_lost: int = 0
    bytes_corrupted: int = 0
    frames_good: int = 0
    frames_bad: int = 0
    synced: bool = False


def _fault_rng(seed: int, board: int, stream: str) -> random.Random:
    """The generator of one board's faults of one kind (``frames``, ``line``: bytes to the
    board, ``replies``), a function of the seed, the board and the kind alone."""
    return random.Random(f"acouman-emulator/{seed}/{board}/{stream}")


def _byte_fault(rng: random.Random, lost: float, corrupt: float) -> int | None:
    """One byte's line fault, from exactly one draw of ``rng``: -1 lost, 0..7 the bit flipped,
    None when it passes intact."""
    x = rng.random()
    if x < lost:
        return -1
    if x < lost + corrupt:
        return min(int((x - lost) / corrupt * 8), 7)
    return None


class GeneratorEmulator:
    """``boards`` emulated generators, each behind its own pseudo-terminal.

    Parameters
    ----------
    boards : int
        Number of boards (board 0 is the master).
    chained : bool
        Hold new registers until :meth:`trigger` (True) or apply on receipt (standalone).
    faults : Faults
        Fault injection; :attr:`faults` may be replaced while the boards run (the generators
        keep the seed given here).
    read_size : int
        The most bytes a board takes from its port in one read (a small value emulates a board
        that keeps up with the host byte by byte, as on a loaded machine); no fault depends on it.
    """

    def __init__(self, boards: int = 4, chained: bool = True, faults: Faults | None = None,
                 read_size: int = 4096) -> None:
        self.chained = chained
        self.faults = faults or Faults()
        self.read_size = read_size
        # per board and kind: a board's faults follow its own frames, bytes and replies only,
        # each drawn in the order of its stream
        seed = self.faults.seed
        self._frame_rngs = [_fault_rng(seed, i, "frames") for i in range(boards)]
        self._line_rngs = [_fault_rng(seed, i, "line") for i in range(boards)]
        self._reply_rngs = [_fault_rng(seed, i, "replies") for i in range(boards)]
        self._lock = threading.Lock()
        self.states = [BoardState(i, master=(i == 0)) for i in range(boards)]
        #: trigger pulses so far
        self.triggers = 0
        self._fds: list[tuple[int, int]] = []
        self.paths: list[str] = []
        for _ in range(boards):
            master_fd, slave_fd = os.openpty()
            tty.setraw(slave_fd)
            tty.setraw(master_fd)
            self._fds.append((master_fd, slave_fd))
            self.paths.append(os.ttyname(slave_fd))
        self._stop = threading.Event()
        self._buffers = [bytearray() for _ in range(boards)]
        self._flags = [bytearray() for _ in range(boards)]  # per buffered byte: HIT_* of that byte
        self._hits = [0] * boards  # HIT_* of the bytes taken since the current frame began
        self._gap = [0] * boards  # HIT_LOST when the line's last byte was lost (marks the next one)
        #: bytes each board received from its line so far
        self.received = [0] * boards
        #: deterministic line faults, host to board: {board: {byte number: -1 (lost) or the bit
        #: flipped, 0..7}}, byte numbers counted from 0 over everything the board received
        self.schedule: dict[int, dict[int, int]] = {}
        #: late replies: {board: seconds} holds that board's next reply to an inquiry (master or
        #: slave) this long before sending it (once), as a board or an adapter that answers late
        self.late_inquiry: dict[int, float] = {}
        self._threads = [threading.Thread(target=self._serve, args=(i,), daemon=True) for i in range(boards)]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ the line
    def _line(self, i: int, chunk: bytes) -> None:
        """Bytes from the host through the line's faults into board ``i``'s FIFO.

        Byte ``k`` of everything the board received meets the :attr:`schedule`'s fault at ``k``
        if there is one, else the fault of the board's line generator's next draw (one draw per
        byte while per-byte faults are on, whether or not a scheduled fault overrides it). A
        lost byte marks the next byte taken (across reads), so the frame it belonged to is
        marked whatever the reads were.
        """
        f = self.faults
        buf, flags = self._buffers[i], self._flags[i]
        start, n = self.received[i], len(chunk)
        plan = self.schedule.get(i)
        random_faults = bool(f.byte_lost or f.byte_corrupt)
        if not (plan or random_faults or self._gap[i]):
            buf.extend(chunk)
            flags.extend(bytes(n))
            self.received[i] += n  # (counted once handled: a reader of it sees the faults done)
            return
        rng, st = self._line_rngs[i], self.states[i]
        gap = self._gap[i]
        for k, b in enumerate(chunk):
            fault = _byte_fault(rng, f.byte_lost, f.byte_corrupt) if random_faults else None
            if plan and start + k in plan:
                fault = plan[start + k]
            if fault is None:
                buf.append(b)
                flags.append(gap)
            elif fault < 0:
                st.bytes_lost += 1
                gap = HIT_LOST  # the next byte taken follows a gap
                continue
            else:
                st.bytes_corrupted += 1
                buf.append(b ^ (1 << (fault % 8)))
                flags.append(HIT_CORRUPT | gap)
            gap = 0
        self._gap[i] = gap
        self.received[i] += n

    def _reply(self, i: int, fd: int, byte: int) -> None:
        """One reply byte through the line's per-byte faults to the host."""
        f = self.faults
        if i in self.late_inquiry and P.answers_inquiry(byte):
            time.sleep(self.late_inquiry.pop(i))  # the board's thread waits: it reads nothing meanwhile
        if f.byte_lost or f.byte_corrupt:  # the board's replies draw from a generator of their own
            fault = _byte_fault(self._reply_rngs[i], f.byte_lost, f.byte_corrupt)
            if fault is not None and fault < 0:
                return
            if fault is not None:
                byte ^= 1 << fault
        try:
            os.write(fd, bytes([byte]))
        except OSError:
            pass

    # ------------------------------------------------------------------ board side
    def _read(self, i: int) -> int | None:
        """The next byte from the host (bytes are taken from the port in chunks and then
        handed to the parser one at a time, as the firmware's UART FIFO does)."""
        import select

        fd = self._fds[i][0]
        buf = self._buffers[i]
        while not buf:
            if self._stop.is_set():
                return None
            r, _, _ = select.select([fd], [], [], 0.05)
            if r:
                try:
                    chunk = os.read(fd, self.read_size)
                except OSError:
                    return None
                self._line(i, chunk)
        self._hits[i] = _add_hit(self._hits[i], self._flags[i].pop(0))
        return buf.pop(0)

    def _take(self, i: int, count: int) -> list[int] | None:
        """The next ``count`` bytes, waiting for them as long as it takes (no inter-byte timeout)."""
        out: list[int] = []
        buf, flags = self._buffers[i], self._flags[i]
        while len(out) < count:
            if not buf:
                b = self._read(i)
                if b is None:
                    return None
                out.append(b)
                continue
            k = min(count - len(out), len(buf))
            out.extend(buf[:k])
            for x in flags[:k]:
                self._hits[i] = _add_hit(self._hits[i], x)
            del buf[:k]
            del flags[:k]
        return out

    def _serve(self, i: int) -> None:
        fd = self._fds[i][0]
        st = self.states[i]
        last_reply_high = 0xF0
        while not self._stop.is_set():
            self._hits[i] = 0
            code = self._read(i)
            if code is None:
                return
            if code not in P.DATA_LENGTH:  # answered at once, high nibble stale
                self._reply(i, fd, last_reply_high | P.R_INVALID)
                continue
            fault = self._draw(i)
            rng = self._frame_rngs[i]
            n = P.DATA_LENGTH[code] + 1
            skip_at = rng.randrange(n) if fault == "lost" else -1
            body = self._take(i, n + (1 if skip_at >= 0 else 0))
            if body is None:
                return
            if skip_at >= 0:  # one byte of the frame was lost on the line: the board waits for
                del body[skip_at]  # one more, which is the next frame's first byte
                self._hits[i] = _add_hit(self._hits[i], HIT_LOST)
            if fault == "corrupt":
                j = rng.randrange(n)
                body[j] ^= 1 << rng.randrange(8)
                self._hits[i] = _add_hit(self._hits[i], HIT_CORRUPT)
            data, crc = bytes(body[:-1]), body[-1]
            good = P.crc8(bytes([code]) + data) == crc
            reply = self._execute(st, code, data, self._hits[i]) if good else {
                P.SET_PHASES: P.R_PHASES, P.SET_DUTIES: P.R_DUTIES, P.PLL: P.R_PLL}.get(code, P.R_INVALID)
            high = 0xF0 if good else 0x00
            last_reply_high = high
            with self._lock:
                if good:
                    st.frames_good += 1
                else:
                    st.frames_bad += 1
            if fault != "silence":
                self._reply(i, fd, high | reply)

    def _draw(self, i: int) -> str | None:
        """Board ``i``'s per-frame fault for the frame it starts: ``lost``, ``corrupt``,
        ``silence`` or None."""
        f, x = self.faults, self._frame_rngs[i].random()
        if x < f.lost:
            return "lost"
        if x < f.lost + f.corrupt:
            return "corrupt"
        if x < f.lost + f.corrupt + f.silence:
            return "silence"
        return None

    def _execute(self, st: BoardState, code: int, data: bytes, hits: int = 0) -> int:
        with self._lock:
            if code == P.SET_PHASES:
                vals = P.unpack9(data)
                if self.chained:
                    st.pending_phases = vals
                    st.pending_hits |= hits
                else:
                    st.phases = vals
                    self._record(st, -1, hits)
                return P.R_PHASES
            if code == P.SET_DUTIES:
                vals = P.unpack9(data)
                if self.chained:
                    st.pending_duties = vals
                    st.pending_hits |= hits
                else:
                    st.duties = vals
                    self._record(st, -1, hits)
                return P.R_DUTIES
            if code == P.PLL:
                return P.R_PLL
            if code == P.INQUIRE:
                return P.R_MASTER if st.master else P.R_SLAVE
            # SYNC
            if not st.master:
                return P.R_SYNC_IGNORED
        time.sleep(0.010)  # the master synchronises for about 10 ms
        with self._lock:
            for s in self.states:
                s.synced = True
        return P.R_SYNC_DONE

    def _record(self, st: BoardState, trigger: int, hits: int) -> None:
        st.applied.append((time.monotonic(), tuple(st.phases), tuple(st.duties)))
        st.applied_info.append((trigger, hits))

    # ----------------------------------------------------------------- host side
    def trigger(self) -> None:
        """The shared TRIGGER line pulled low: every board applies its pending registers."""
        if not self.chained:
            return
        with self._lock:
            pulse = self.triggers
            self.triggers += 1
            for st in self.states:
                changed = False
                if st.pending_phases is not None:
                    st.phases, st.pending_phases, changed = st.pending_phases, None, True
                if st.pending_duties is not None:
                    st.duties, st.pending_duties, changed = st.pending_duties, None, True
                if changed:
                    self._record(st, pulse, st.pending_hits)
                    st.pending_hits = 0

    def serve_trigger(self, path: str) -> None:
        """Take trigger pulses from a Unix stream socket at ``path`` (the TRIGGER line of boards
        in another process): each byte received pulses the line, and one byte is sent back once
        every board has applied, so that the host's pulse is over when its call returns (as a
        GPIO pulse is)."""
        import socket

        srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        srv.bind(path)
        srv.listen(4)
        srv.settimeout(0.1)
        self._trigger_socket = srv

        def accept() -> None:
            while not self._stop.is_set():
                try:
                    conn, _ = srv.accept()
                except (TimeoutError, OSError):
                    continue
                threading.Thread(target=pulses, args=(conn,), daemon=True).start()

        def pulses(conn) -> None:
            with conn:
                while not self._stop.is_set():
                    try:
                        data = conn.recv(64)
                    except OSError:
                        return
                    if not data:
                        return
                    for _ in data:
                        self.trigger()
                    try:
                        conn.sendall(b"\x01" * len(data))
                    except OSError:
                        return

        th = threading.Thread(target=accept, daemon=True)
        th.start()
        self._threads.append(th)

    def outputs(self) -> list[tuple[list[int], list[int]]]:
        """(phases, duties) each board drives now."""
        with self._lock:
            return [(list(s.phases), list(s.duties)) for s in self.states]

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        srv = getattr(self, "_trigger_socket", None)
        if srv is not None:
            srv.close()
        for a, b in self._fds:
            for fd in (a, b):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __enter__(self) -> "GeneratorEmulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def record_applications(states: list[BoardState], path: str, triggers: int = 0) -> None:
    """Every board's applications as arrays in an ``.npz`` file, for checking what the boards
    drove: ``board<i>_t`` (monotonic clock, s), ``board<i>_phases``, ``board<i>_duties``,
    ``board<i>_trigger`` (the pulse that applied it, -1 on receipt) and ``board<i>_faults``
    (:data:`HIT_CORRUPT` | :data:`HIT_LOST` of the frames it applies), ``board<i>_bytes_lost``
    and ``board<i>_bytes_corrupted`` (the line's per-byte faults), and ``triggers``."""
    import numpy as np

    arrays = {"triggers": np.array(triggers)}
    for st in states:
        a = st.applied
        info = st.applied_info + [(-1, 0)] * (len(a) - len(st.applied_info))
        arrays[f"board{st.index}_t"] = np.array([x[0] for x in a], float)
        arrays[f"board{st.index}_phases"] = np.array([x[1] for x in a], np.int16).reshape(len(a), P.CHANNELS)
        arrays[f"board{st.index}_duties"] = np.array([x[2] for x in a], np.int16).reshape(len(a), P.CHANNELS)
        arrays[f"board{st.index}_trigger"] = np.array([x[0] for x in info], np.int64)
        arrays[f"board{st.index}_faults"] = np.array([x[1] for x in info], np.int8)
        arrays[f"board{st.index}_bytes_lost"] = np.array(st.bytes_lost)
        arrays[f"board{st.index}_bytes_corrupted"] = np.array(st.bytes_corrupted)
    tmp = f"{path}.tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def exit_with_parent(sig: int | None = None) -> None:
    """Have the kernel send this process ``sig`` (SIGTERM by default) when its parent dies,
    however it dies (Linux ``PR_SET_PDEATHSIG``; nothing elsewhere), and send it at once if the
    parent is already gone. Linux sends it when the parent's *thread* that started this process
    ends: start the boards from a thread that lives as long as they should (the main thread)."""
    import ctypes
    import signal

    sig = signal.SIGTERM if sig is None else sig
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(sig), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the call
        os.kill(os.getpid(), sig)


#: the threads awaiting the exit of board processes stopped without waiting (stop(wait=False)):
#: a new board process starts only once they are done, so that no exiting child competes with
#: the next run's boards for the cores
_REAPERS: list[threading.Thread] = []


def await_stopped(timeout: float = 10.0) -> None:
    """Wait for every board process stopped without waiting to have exited."""
    while _REAPERS:
        _REAPERS.pop().join(timeout)


class EmulatorProcess:
    """Emulated boards served by a separate interpreter (``python -m acouman.runtime.emulator``),
    so that their threads do not compete with the control loop for the interpreter.

    The child is started as a module, not forked or spawned from the caller, so it neither
    inherits the caller's threads nor re-runs the caller's main script. It prints the boards'
    port paths as one JSON line, serves until its standard input closes (its parent gone, even
    killed by SIGKILL) or receives a line, then prints the boards' final outputs, writes their
    applications to ``record`` (an ``.npz``, see :func:`record_applications`) if given, and
    exits.

    Raises
    ------
    AcoumanError
        If the child does not report its ports within ``timeout`` seconds.
    """

    def __init__(self, boards: int = 4, faults: dict | None = None, timeout: float = 60.0,
                 record: str | None = None) -> None:
        import selectors

        from ..errors import AcoumanError

        args = [sys.executable, "-m", "acouman.runtime.emulator", str(boards), json.dumps(faults or {})]
        if record:
            args.append(str(record))
        self._record = record
        await_stopped(timeout)
        self._p = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.pid = self._p.pid
        sel = selectors.DefaultSelector()
        sel.register(self._p.stdout, selectors.EVENT_READ)
        line = self._p.stdout.readline() if sel.select(timeout) else ""
        sel.close()
        if not line:
            self._p.kill()
            self._p.wait()
            raise AcoumanError(f"the generator emulator did not start within {timeout:.0f} s")
        self.paths: list[str] = json.loads(line)

    def stop(self, timeout: float = 10.0, wait: bool = True) -> list | None:
        """Stop the boards; their final (phases, duties), or None if the child did not answer.

        With ``wait`` (the default), or a ``record`` (written when the child exits), the child
        has exited when this returns. Without, the final outputs are read from the child's
        line and its exit is awaited by a thread of its own (the boards' threads take up to
        50 ms to notice the stop, and the interpreter as long again to exit).
        """
        if self._record or wait:
            try:
                out, _ = self._p.communicate("stop\n", timeout=timeout)
                return json.loads(out.strip().splitlines()[-1]) if out.strip() else None
            except (subprocess.TimeoutExpired, ValueError, OSError):
                self._kill()
                return None
        import selectors

        try:
            self._p.stdin.write("stop\n")
            self._p.stdin.close()
            sel = selectors.DefaultSelector()
            sel.register(self._p.stdout, selectors.EVENT_READ)
            line = self._p.stdout.readline() if sel.select(timeout) else ""
            sel.close()
            outs = json.loads(line) if line.strip() else None
        except (ValueError, OSError):
            outs = None
        if outs is None:
            self._kill()
            return None
        reaper = threading.Thread(target=self._reap, args=(timeout,), daemon=True)
        reaper.start()
        _REAPERS.append(reaper)
        return outs

    def _reap(self, timeout: float) -> None:
        try:
            self._p.wait(timeout)
        except subprocess.TimeoutExpired:
            self._kill()
        finally:
            self._p.stdout.close()

    def _kill(self) -> None:
        self._p.kill()
        self._p.wait()


def _await_stop(parent_gone: threading.Event, poll: float = 0.1) -> None:
    """Return on a line on the standard input, its end (the parent gone) or ``parent_gone``."""
    import select

    while not parent_gone.is_set():
        try:
            ready, _, _ = select.select([sys.stdin], [], [], poll)
            if ready:
                sys.stdin.readline()
                return
        except (OSError, ValueError):
            return


def _serve(boards: int, faults: dict, record: str | None = None) -> None:
    # Like real boards, the emulated ones do not hear the terminal's Ctrl-C or a SIGTERM sent
    # to the process group: the parent switches them off first, then closes their input
    # (which its death closes too). Without this they died first, with a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)

    # The parent's death only sets a flag: a handler that raised could interrupt the record's
    # writing below, as the death signal and the end of the standard input come together.
    parent_gone = threading.Event()
    signal.signal(signal.SIGUSR1, lambda signum, frame: parent_gone.set())
    exit_with_parent(signal.SIGUSR1)  # also a parent whose pipe is held open by another process
    emu = GeneratorEmulator(boards, chained=False, faults=Faults(**faults) if faults else None)
    try:
        print(json.dumps(emu.paths), flush=True)
        _await_stop(parent_gone)
    finally:
        outs = emu.outputs()  # final: the host switched the boards off and closed its ports first
        if record:
            emu.close()
            record_applications(emu.states, record, emu.triggers)
        try:  # without a record the outputs go first: the parent need not wait for the threads
            print(json.dumps([list(map(list, o)) for o in outs]), flush=True)
        except (BrokenPipeError, OSError):
            pass
        if not record:
            emu.close()


if __name__ == "__main__":
    _serve(int(sys.argv[1]), json.loads(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else None)
