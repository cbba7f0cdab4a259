"""An emulator of the four FPGA generator boards on pseudo-terminals.

Each board reads its port byte by byte as the firmware does: a code byte, then exactly the
number of data bytes that code takes and a CRC byte, with no inter-byte timeout (a lost byte
makes it swallow the next frame's first byte); an invalid code byte is answered at once with
low nibble 8 and a stale high nibble. In chained mode new phases and duties are held until a
trigger; in standalone mode they apply on receipt. Faults can be injected per frame: a lost
byte, a corrupted byte, or no reply. Every application is recorded.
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

__all__ = ["BoardState", "EmulatorProcess", "GeneratorEmulator", "Faults"]


@dataclass
class Faults:
    """Per-frame fault probabilities."""

    lost: float = 0.0
    corrupt: float = 0.0
    silence: float = 0.0
    seed: int = 0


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
    frames_good: int = 0
    frames_bad: int = 0
    synced: bool = False


class GeneratorEmulator:
    """``boards`` emulated generators, each behind its own pseudo-terminal.

    Parameters
    ----------
    boards : int
        Number of boards (board 0 is the master).
    chained : bool
        Hold new registers until :meth:`trigger` (True) or apply on receipt (standalone).
    faults : Faults
        Fault injection.
    """

    def __init__(self, boards: int = 4, chained: bool = True, faults: Faults | None = None) -> None:
        self.chained = chained
        self.faults = faults or Faults()
        self._rng = random.Random(self.faults.seed)
        self._lock = threading.Lock()
        self.states = [BoardState(i, master=(i == 0)) for i in range(boards)]
        self._fds: list[tuple[int, int]] = []
        self.paths: list[str] = []
        for _ in range(boards):
            master_fd, slave_fd = os.openpty()
            tty.setraw(slave_fd)
            tty.setraw(master_fd)
            self._fds.append((master_fd, slave_fd))
            self.paths.append(os.ttyname(slave_fd))
        self._stop = threading.Event()
        self._buffers: dict[int, bytearray] = {}
        self._threads = [threading.Thread(target=self._serve, args=(i,), daemon=True) for i in range(boards)]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ board side
    def _read(self, fd: int) -> int | None:
        """The next byte from the host (bytes are taken from the port in chunks and then
        handed to the parser one at a time, as the firmware's UART FIFO does)."""
        import select

        buf = self._buffers.setdefault(fd, bytearray())
        while not buf:
            if self._stop.is_set():
                return None
            r, _, _ = select.select([fd], [], [], 0.05)
            if r:
                try:
                    chunk = os.read(fd, 4096)
                except OSError:
                    return None
                buf.extend(chunk)
        return buf.pop(0)

    def _take(self, fd: int, count: int) -> list[int] | None:
        """The next ``count`` bytes, waiting for them as long as it takes (no inter-byte timeout)."""
        out: list[int] = []
        buf = self._buffers.setdefault(fd, bytearray())
        while len(out) < count:
            if not buf:
                b = self._read(fd)
                if b is None:
                    return None
                out.append(b)
                continue
            k = min(count - len(out), len(buf))
            out.extend(buf[:k])
            del buf[:k]
        return out

    def _serve(self, i: int) -> None:
        fd = self._fds[i][0]
        st = self.states[i]
        last_reply_high = 0xF0
        while not self._stop.is_set():
            code = self._read(fd)
            if code is None:
                return
            if code not in P.DATA_LENGTH:  # answered at once, high nibble stale
                os.write(fd, bytes([last_reply_high | P.R_INVALID]))
                continue
            with self._lock:
                fault = self._draw()
            n = P.DATA_LENGTH[code] + 1
            skip_at = self._rng.randrange(n) if fault == "lost" else -1
            body = self._take(fd, n + (1 if skip_at >= 0 else 0))
            if body is None:
                return
            if skip_at >= 0:  # one byte of the frame was lost on the line: the board waits for
                del body[skip_at]  # one more, which is the next frame's first byte
            if fault == "corrupt":
                j = self._rng.randrange(n)
                body[j] ^= 1 << self._rng.randrange(8)
            data, crc = bytes(body[:-1]), body[-1]
            good = P.crc8(bytes([code]) + data) == crc
            reply = self._execute(st, code, data) if good else {
                P.SET_PHASES: P.R_PHASES, P.SET_DUTIES: P.R_DUTIES, P.PLL: P.R_PLL}.get(code, P.R_INVALID)
            high = 0xF0 if good else 0x00
            last_reply_high = high
            with self._lock:
                if good:
                    st.frames_good += 1
                else:
                    st.frames_bad += 1
            if fault != "silence":
                os.write(fd, bytes([high | reply]))

    def _draw(self) -> str | None:
        f, x = self.faults, self._rng.random()
        if x < f.lost:
            return "lost"
        if x < f.lost + f.corrupt:
            return "corrupt"
        if x < f.lost + f.corrupt + f.silence:
            return "silence"
        return None

    def _execute(self, st: BoardState, code: int, data: bytes) -> int:
        with self._lock:
            if code == P.SET_PHASES:
                vals = P.unpack9(data)
                if self.chained:
                    st.pending_phases = vals
                else:
                    st.phases = vals
                    self._record(st)
                return P.R_PHASES
            if code == P.SET_DUTIES:
                vals = P.unpack9(data)
                if self.chained:
                    st.pending_duties = vals
                else:
                    st.duties = vals
                    self._record(st)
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

    def _record(self, st: BoardState) -> None:
        st.applied.append((time.monotonic(), tuple(st.phases), tuple(st.duties)))

    # ----------------------------------------------------------------- host side
    def trigger(self) -> None:
        """The shared TRIGGER line pulled low: every board applies its pending registers."""
        if not self.chained:
            return
        with self._lock:
            for st in self.states:
                changed = False
                if st.pending_phases is not None:
                    st.phases, st.pending_phases, changed = st.pending_phases, None, True
                if st.pending_duties is not None:
                    st.duties, st.pending_duties, changed = st.pending_duties, None, True
                if changed:
                    self._record(st)

    def outputs(self) -> list[tuple[list[int], list[int]]]:
        """(phases, duties) each board drives now."""
        with self._lock:
            return [(list(s.phases), list(s.duties)) for s in self.states]

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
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


class EmulatorProcess:
    """Emulated boards served by a separate interpreter (``python -m acouman.runtime.emulator``),
    so that their threads do not compete with the control loop for the interpreter.

    The child is started as a module, not forked or spawned from the caller, so it neither
    inherits the caller's threads nor re-runs the caller's main script. It prints the boards'
    port paths as one JSON line, serves until its standard input closes or receives a line,
    then prints the boards' final outputs and exits.

    Raises
    ------
    AcoumanError
        If the child does not report its ports within ``timeout`` seconds.
    """

    def __init__(self, boards: int = 4, faults: dict | None = None, timeout: float = 60.0) -> None:
        import selectors

        from ..errors import AcoumanError

        args = [sys.executable, "-m", "acouman.runtime.emulator", str(boards), json.dumps(faults or {})]
        self._p = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        sel = selectors.DefaultSelector()
        sel.register(self._p.stdout, selectors.EVENT_READ)
        line = self._p.stdout.readline() if sel.select(timeout) else ""
        sel.close()
        if not line:
            self._p.kill()
            self._p.wait()
            raise AcoumanError(f"the generator emulator did not start within {timeout:.0f} s")
        self.paths: list[str] = json.loads(line)

    def stop(self, timeout: float = 10.0) -> list | None:
        """Stop the boards; their final (phases, duties), or None if the child did not answer."""
        try:
            out, _ = self._p.communicate("stop\n", timeout=timeout)
            return json.loads(out.strip().splitlines()[-1]) if out.strip() else None
        except (subprocess.TimeoutExpired, ValueError, OSError):
            self._p.kill()
            self._p.wait()
            return None


def _serve(boards: int, faults: dict) -> None:
    # Like real boards, the emulated ones do not hear the terminal's Ctrl-C or a SIGTERM sent
    # to the process group: the parent switches them off first, then closes their input
    # (which its death closes too). Without this they died first, with a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    emu = GeneratorEmulator(boards, chained=False, faults=Faults(**faults) if faults else None)
    try:
        print(json.dumps(emu.paths), flush=True)
        sys.stdin.readline()  # a line, or the parent gone (end of file), stops the boards
    finally:
        outs = emu.outputs()
        emu.close()
        try:
            print(json.dumps([list(map(list, o)) for o in outs]), flush=True)
        except (BrokenPipeError, OSError):
            pass


if __name__ == "__main__":
    _serve(int(sys.argv[1]), json.loads(sys.argv[2]))
