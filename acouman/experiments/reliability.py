"""Reliability benchmarks (``acouman bench faults``, ``acouman bench soak``): the real driver and
the real loop against emulated generator boards in another process, over pseudo-terminals,
with faults injected on the line; what the boards applied is read back from the emulator's
record and compared with what was sent. Measured, not asserted: the figures go to
docs/benchmarks.md.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import AcoumanError, GeneratorError, InputError
from ..runtime import protocol as P

__all__ = ["EmulatedBoards", "bench_faults", "check_applications", "bench_soak", "rss_bytes"]


def rss_bytes(pid: int | str = "self") -> int:
    """Resident set size of a process (bytes), from ``/proc/PID/status``; 0 where unknown."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


class EmulatedBoards:
    """``acouman emulate-generators`` in a process of its own: the boards' ports, their trigger
    line (chained mode: a Unix socket), and at :meth:`stop` their record of applications.

    Parameters
    ----------
    folder : Path
        Where the record (and the trigger socket) go.
    faults : str
        ``--faults`` of the emulator (e.g. ``byte_lost=0.001,byte_corrupt=0.001``).
    chained : bool
        Boards hold new registers until the trigger (else standalone).
    seed : int
        Seed of the fault injection.
    """

    def __init__(self, folder: Path, faults: str = "", chained: bool = False, seed: int = 0, boards: int = 4,
                 timeout: float = 60.0) -> None:
        self.record = folder / "applied.npz"
        self.socket = str(folder / "trigger.sock") if chained else None
        args = [sys.executable, "-m", "acouman.cli", "emulate-generators", "--boards", str(boards), "--seed", str(seed),
                "--record", str(self.record), "--exit-with-parent"]
        args += ["--trigger-socket", self.socket] if chained else ["--standalone"]
        if faults:
            args += ["--faults", faults]
        self._p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.pid = self._p.pid
        import threading

        watchdog = threading.Timer(timeout, self._p.kill)  # a child that never prints its ports
        watchdog.start()
        lines: list[str] = []
        try:
            while len(lines) < boards + 1:
                line = self._p.stdout.readline()
                if not line:
                    break
                lines.append(line.strip())
        finally:
            watchdog.cancel()
        if len(lines) < boards + 1:
            self._p.kill()
            _, err = self._p.communicate()
            raise AcoumanError(f"the emulated boards did not start: {err.strip().splitlines()[-1:] or 'no output'}")
        self.paths = lines[1:]
        self.trigger_spec = f"unix:{self.socket}" if chained else "none"

    def stop(self, timeout: float = 60.0) -> dict[str, np.ndarray]:
        """Stop the boards (SIGTERM); their record (see
        :func:`acouman.runtime.emulator.record_applications`)."""
        if self._p.poll() is None:
            self._p.send_signal(signal.SIGTERM)
        try:
            _, self.stderr = self._p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._p.kill()
            self._p.communicate()
            raise AcoumanError("the emulated boards did not stop within a minute") from None
        if not self.record.exists():
            raise AcoumanError(f"the emulated boards left no record ({self.record})")
        with np.load(self.record) as d:
            return {k: d[k] for k in d.files}


def _rows(a: np.ndarray) -> list[bytes]:
    a = np.ascontiguousarray(np.asarray(a, np.int16))
    return [r.tobytes() for r in a]


def check_applications(record: dict[str, np.ndarray], phases: np.ndarray, duties: np.ndarray,
                       boards: int = 4, triggered: list[int] | None = None,
                       starts: np.ndarray | None = None) -> dict[str, Any]:
    """Compare every application the boards recorded with what was sent.

    Parameters
    ----------
    record : dict
        The emulator's record.
    phases, duties : ndarray (periods, 64 * boards)
        Each period's phases (whole degrees, 0..359) and duties as the host sent them.
    triggered : list of int, optional
        Chained boards: the period of each trigger pulse (-1 for a pulse that applies no
        period, e.g. switching off); None for standalone boards.
    starts : ndarray, optional
        Standalone: each period's start on the monotonic clock, to tell a wrong frame replaced
        within its own period from one driven until a later period.

    Returns
    -------
    dict
        ``applications``; ``wrong`` (an applied frame that matches no sent period's frame of
        that board, nor the power-up or off state), split by the line faults the emulator put
        on the bytes the board took for it: ``wrong_corrupted`` (two or more bytes corrupted,
        none lost: bit errors CRC-8 cannot see), ``wrong_misaligned`` (a byte lost and another
        fault: a frame completed by chance in a state no host can foresee) and
        ``wrong_inherited`` (fewer than two faults on its own bytes: the board began it inside
        a stretch that earlier faults had left misaligned); ``wrong_two_faults`` (those hit by
        two or more faults);         ``wrong_replaced_within_period`` and ``wrong_longest_s``
        (standalone); ``other_period`` (chained: a triggered period whose board applied the
        data of another period) and ``triggered_wrong`` (chained: triggered periods with some
        board's applied data not the period's own); ``periods_applied`` (periods whose frame
        every board applied).
    """
    n = len(phases)
    out: dict[str, Any] = {"applications": 0, "wrong": 0, "wrong_corrupted": 0, "wrong_misaligned": 0,
                           "wrong_replaced_within_period": 0, "wrong_longest_s": 0.0, "other_period": 0,
                           "triggered_wrong": 0, "wrong_two_faults": 0, "wrong_inherited": 0, "wrong_examples": []}
    applied_by_board = []
    bad_trigger_periods: set[int] = set()
    for b in range(boards):
        sl = slice(P.CHANNELS * b, P.CHANNELS * (b + 1))
        zero = np.zeros(P.CHANNELS, np.int16).tobytes()
        ph_index: dict[bytes, int] = {}
        for k, r in enumerate(_rows(phases[:, sl])):
            ph_index[r] = k
        du_known = set(_rows(duties[:, sl])) | {zero}
        a_ph, a_du = record[f"board{b}_phases"], record[f"board{b}_duties"]
        t = record[f"board{b}_t"]
        trig = record.get(f"board{b}_trigger", np.full(len(a_ph), -1))
        hits = record.get(f"board{b}_faults", np.zeros(len(a_ph), np.int8))
        rows_ph, rows_du = _rows(a_ph), _rows(a_du)
        out["applications"] += len(rows_ph)
        seen: set[int] = set()
        for j, (rp, rd) in enumerate(zip(rows_ph, rows_du)):
            k = ph_index.get(rp, -1 if rp != zero else -2)
            ok = k != -1 and rd in du_known
            if k >= 0:
                seen.add(k)
            if triggered is not None and 0 <= trig[j] < len(triggered):
                want = triggered[trig[j]]
                if want >= 0 and (k != want or rd != _rows(duties[want:want + 1, sl])[0]):
                    bad_trigger_periods.add(want)
                    if ok:
                        out["other_period"] += 1
            if ok:
                continue
            out["wrong"] += 1
            h = int(hits[j])
            nl, nc = (h >> 2) & 3, (h >> 4) & 3
            if nl == 0 and nc >= 2:
                out["wrong_corrupted"] += 1
            elif nl >= 1 and nl + nc >= 2:
                out["wrong_misaligned"] += 1
            else:
                out["wrong_inherited"] += 1
            if nl + nc >= 2:
                out["wrong_two_faults"] += 1
            if starts is not None and triggered is None:
                p = int(np.searchsorted(starts, t[j], side="right")) - 1
                end = starts[p + 1] if p + 1 < len(starts) else np.inf
                nxt = t[j + 1] if j + 1 < len(t) else np.inf
                out["wrong_longest_s"] = max(out["wrong_longest_s"], float(min(nxt, time.monotonic()) - t[j]))
                if nxt < end:
                    out["wrong_replaced_within_period"] += 1
            if len(out["wrong_examples"]) < 10:
                out["wrong_examples"].append({"board": b, "application": j, "faults": h, "bytes_lost": nl,
                                              "bytes_corrupted": nc,
                                              "trigger": int(trig[j]) if triggered is not None else None})
        applied_by_board.append(seen)
    out["triggered_wrong"] = len(bad_trigger_periods)
    common = set.intersection(*applied_by_board) if applied_by_board else set()
    out["periods_applied"] = len(common)
    out["applied_share"] = len(common) / n if n else 0.0
    return out


def _random_duties(rng: np.random.Generator, n: int) -> np.ndarray:
    d = np.full(n, 180, np.int64)
    d[rng.random(n) < 0.1] = 0
    return d


def bench_faults(periods: int = 20000, lost: float = 0.001, corrupt: float = 0.001, *, chained: bool = False,
                 seed: int = 0, attempts: int = 3, timeout: float = 0.010, budget: float = 0.020,
                 progress: Callable[[int], None] | None = None, folder: str | Path | None = None) -> dict[str, Any]:
    """Drive the real :class:`~acouman.runtime.generators.GeneratorBus` against four emulated
    boards in another process over pseudo-terminals, unpaced, with ``lost`` and ``corrupt``
    per-byte probabilities on the line, and count what the boards applied that was never sent.

    Each period sends fresh random phases (0..359) to every board; every 50 periods a tenth of
    the channels are switched off or on again, so duty frames are sent too. ``chained``:
    boards hold their registers until the trigger, pulsed over a Unix socket when every board
    acknowledged; the check is then that no triggered period carries data of another period.

    Returns
    -------
    dict
        ``periods``, ``acknowledged`` and its share, ``failed_periods``, per board failures,
        ``unexpected_accepts`` (acknowledgements the driver saw during resynchronisation), the
        checks of :func:`check_applications`, the injected faults per board, the period's
        serial time p50 / p99 / max (ms) and the wall time.
    """
    from ..runtime.generators import GeneratorBus
    from ..runtime.trigger import make_trigger
    from .bench import machine_info

    if periods < 1:
        raise InputError(f"--periods must be at least 1, got {periods}")
    for name, p in (("--lost", lost), ("--corrupt", corrupt)):
        if not (0.0 <= p <= 0.5):
            raise InputError(f"{name} must be a per-byte probability between 0 and 0.5, got {p:g}")
    root = Path(folder) if folder else Path(tempfile.mkdtemp(prefix="acouman-bench-faults-"))
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    boards = EmulatedBoards(root, f"byte_lost={lost},byte_corrupt={corrupt}", chained=chained, seed=seed)
    n = 4 * P.CHANNELS
    sent_ph = np.zeros((periods, n), np.int16)
    sent_du = np.zeros((periods, n), np.int16)
    starts = np.zeros(periods)
    seconds = np.zeros(periods)
    ok = np.zeros(periods, bool)
    triggered: list[int] = []
    bus = None
    t0 = time.perf_counter()
    try:
        trig = make_trigger(boards.trigger_spec)
        pulses = triggered

        def pulse() -> None:
            pulses.append(current[0])
            trig()

        current = [-1]
        bus = GeneratorBus(boards.paths, trigger=pulse if trig is not None else None, attempts=attempts,
                           timeout=timeout)
        for attempt in range(5):  # the line's faults hit discovery too: try it again
            try:
                bus.off()
                bus.discover()
                break
            except GeneratorError:
                if attempt == 4:
                    raise
        bus.budget = budget
        bus.periods = bus.acknowledged = bus.triggered = 0
        bus.failed_by_board = [0] * 4
        bus.unexpected_accepts = 0
        du = _random_duties(rng, n)
        for k in range(periods):
            ph = rng.integers(0, 360, n)
            if k % 50 == 49:
                du = _random_duties(rng, n)
            sent_ph[k], sent_du[k] = ph, du
            current[0] = k
            starts[k] = time.monotonic()
            rep = bus.send(ph, du)
            ok[k], seconds[k] = rep.ok, rep.seconds
            if progress is not None:
                progress(1)
        current[0] = -1
        bus.off()
        report = bus.report()
    finally:
        if bus is not None:
            bus.close()
        record = boards.stop()
    wall = time.perf_counter() - t0
    np.savez_compressed(root / "sent.npz", phases=sent_ph, duties=sent_du, starts=starts, ok=ok,
                        triggered=np.array(triggered, np.int64))  # for a closer look at what went wrong
    check = check_applications(record, sent_ph, sent_du, triggered=triggered if chained else None, starts=starts)
    ms = seconds * 1e3
    return {"benchmark": "faults", "machine": machine_info(),
            "settings": {"periods": periods, "lost_per_byte": lost, "corrupt_per_byte": corrupt,
                         "mode": "chained" if chained else "standalone", "seed": seed, "attempts": attempts,
                         "timeout_s": timeout, "budget_s": budget},
            "periods": periods, "acknowledged": int(ok.sum()), "acknowledged_share": float(ok.mean()),
            "failed_periods": int((~ok).sum()), "failed_periods_per_board": report["failed_periods_per_board"],
            "triggered": report["periods_applied"] if chained else None,
            "unexpected_accepts": report["unexpected_accepts"], "outputs_off_per_board": report["outputs_off_per_board"],
            **check,
            "bytes_lost": [int(record[f"board{b}_bytes_lost"]) for b in range(4)],
            "bytes_corrupted": [int(record[f"board{b}_bytes_corrupted"]) for b in range(4)],
            "send_ms": {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
                        "max": float(ms.max())},
            "wall_s": wall, "record": str(boards.record), "sent": str(root / "sent.npz")}


def bench_soak(minutes: float, *, faults: str = "", task: str = "spheres", chained: bool = False, seed: int = 0,
               folder: str | Path | None = None, sample_every: float = 10.0,
               progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """A paced rig run of ``minutes``, as ``acouman run --config rig.toml`` makes it: the same
    loop, against four emulated boards in another process (``faults`` on their line) and poses
    written into System V shared memory by another process (the objects circling 4 pixels
    about their places). Reports periods, overruns, missed and failed periods, wrong frames
    (applications matching no logged period), the log's size, and the loop process's memory
    (RSS at the first period, every ``sample_every`` seconds and at the last period; and after
    the run, with the log joined into one file and the summary made).
    """
    from ..experiments.runs import run_on_rig
    from .bench import machine_info

    if not (np.isfinite(minutes) and minutes > 0):
        raise InputError(f"--minutes must be a positive number, got {minutes:g}")
    root = Path(folder) if folder else Path(tempfile.mkdtemp(prefix="acouman-bench-soak-"))
    root.mkdir(parents=True, exist_ok=True)
    key = 0x50A000 + os.getpid() % 4096
    objects = {"spheres": [[0.01, 0.0, 0.0], [-0.01, 0.0, 0.0]], "triangles": [[0.0, 0.0, 0.3]]}
    if task not in objects:
        raise InputError(f"--task {task!r}: the soak runs spheres or triangles")
    poses = np.array(objects[task])
    pixel = 0.12 / 480
    pix = np.column_stack([(0.06 - poses[:, 0]) / pixel, (0.06 - poses[:, 1]) / pixel, (poses[:, 2] + np.pi) % (2 * np.pi)])
    writer = subprocess.Popen([sys.executable, "-c", _POSE_WRITER, str(key), json.dumps(pix.tolist())],
                              stdout=subprocess.PIPE, text=True)
    boards = None
    try:
        if writer.stdout.readline().strip() != "ready":
            raise AcoumanError("the pose service did not start")
        boards = EmulatedBoards(root, faults, chained=chained, seed=seed)
        (root / "cal.json").write_text(json.dumps({"H": [[-pixel, 0, 0.06], [0, -pixel, 0.06], [0, 0, 1]],
                                                   "correction": 1.0}))
        run = ("[run]\nobjects = 2\ntrajectory = 'hold'\n" if task == "spheres"
               else "[run]\ntrajectory = 'hold'\n[controller]\nparameters = 'thesis'\n")
        cfg = root / "rig.toml"
        cfg.write_text("[generators]\nports = [" + ", ".join(repr(p) for p in boards.paths) + "]\n"
                       f"trigger = '{boards.trigger_spec}'\n"
                       f"[positions]\nsource = 'shm:{key}'\ncalibration = '{root / 'cal.json'}'\n" + run)
        samples: list[tuple[float, int]] = []
        count = [0]
        t_start = [0.0]
        every = max(1, int(round(sample_every / 0.04)))

        last = [0]

        def tick(k: int) -> None:
            count[0] += k
            last[0] = rss_bytes()  # about 20 us a period
            if count[0] == 1:
                t_start[0] = time.monotonic()
            if count[0] == 1 or count[0] % every == 0:
                samples.append((time.monotonic() - t_start[0], rss_bytes()))
            if progress is not None:
                progress(k)

        t0 = time.monotonic()
        error = None
        summary: dict[str, Any] = {}
        try:
            summary = run_on_rig(cfg, root / "run", task=task, duration=minutes * 60.0, progress=tick)
        except AcoumanError as exc:  # the run stopped early: reported, with what it logged
            error = str(exc)
            p = root / "run" / "summary.json"
            summary = json.loads(p.read_text()) if p.exists() else {}
        wall = time.monotonic() - t0
        samples.append((time.monotonic() - (t_start[0] or t0), last[0]))
        after = rss_bytes()  # with the log joined and the summary made
    finally:
        writer.terminate()
        writer.communicate(timeout=30)
        record = boards.stop() if boards is not None else None
    from ..runtime.log import load_log

    log_path = root / "run" / "log.npz"
    a, _ = load_log(log_path)
    check = check_applications(record, a["phases_deg"], a["duties"])
    rss0, rss1 = samples[0][1], samples[-1][1]  # the loop's first and last period
    return {"benchmark": "soak", "machine": machine_info(),
            "settings": {"minutes": minutes, "faults": faults, "task": task,
                         "mode": "chained" if chained else "standalone", "seed": seed},
            "periods": summary.get("periods", len(a["t"])), "planned": int(round(minutes * 60 / 0.04)),
            "complete": summary.get("complete"), "error": error,
            "overruns": summary.get("overruns"), "missed_periods": summary.get("missed_periods"),
            "failed_periods": summary.get("failed_periods"), "outputs_off_at_exit": summary.get("outputs_off_at_exit"),
            "compute_ms_p50": summary.get("compute_ms_p50"), "compute_ms_p99": summary.get("compute_ms_p99"),
            "late_ms_p99": float(np.percentile(a["late_s"], 99) * 1e3) if len(a["late_s"]) else None,
            "log_ms_p99": float(np.percentile(a["stage_s"][:, 6], 99) * 1e3) if len(a["stage_s"]) else None,
            "wrong_frames": check["wrong"], "applications": check["applications"],
            "log_bytes": log_path.stat().st_size, "rss_start_bytes": rss0, "rss_end_bytes": rss1,
            "rss_growth_bytes": rss1 - rss0, "rss_after_run_bytes": after, "rss_samples": [{"t_s": t, "rss_bytes": r} for t, r in samples],
            "generators": summary.get("generators"), "wall_s": wall, "folder": str(root)}


#: the pose service of the soak: (x, y, theta) pixels of argv[2] into shared memory at 25 Hz,
#: each pose circling 4 pixels about its place
_POSE_WRITER = """
import json, sys, time
import numpy as np
from acouman.runtime.emulator import exit_with_parent
from acouman.runtime.positions import ShmWriter
exit_with_parent()
key, poses = int(sys.argv[1]), np.array(json.loads(sys.argv[2]), float)
w = ShmWriter(key)
print("ready", flush=True)
t0 = time.monotonic()
try:
    import signal
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
    while True:
        t = time.monotonic() - t0
        p = poses.copy()
        p[:, 0] += 4 * np.cos(t)
        p[:, 1] += 4 * np.sin(t)
        w.write(p)
        time.sleep(0.04)
finally:
    w.remove()
"""
