"""Every task on the rig path, paced in real time: ``acouman run --config rig.toml --task ...``
against generator boards on pseudo-terminals (``acouman emulate-generators``, another process)
with poses written into System V shared memory by another process.

What the boards applied is read back from the emulator's record: every frame they applied
carries a logged period's phases, and every board's outputs are off at the end.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from acouman.runtime.log import load_log

pytestmark = pytest.mark.slow

#: pixels -> world of the rendered camera: 480 x 480 pixels over 120 mm, the world turned by
#: 180 degrees against the image (the stock set-up)
PIXEL = 0.12 / 480
H = [[-PIXEL, 0.0, 0.06], [0.0, -PIXEL, 0.06], [0.0, 0.0, 1.0]]

#: the pose service: writes (x, y, theta) pixels of ``poses`` into shared memory at 25 Hz, each
#: pose circling 1 mm about its place so that the loop sees moving objects
WRITER = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    from acouman.runtime.positions import ShmWriter
    key, poses = int(sys.argv[1]), np.array(json.loads(sys.argv[2]), float)
    w = ShmWriter(key)
    print("ready", flush=True)
    t0 = time.monotonic()
    try:
        while True:
            t = time.monotonic() - t0
            p = poses.copy()
            p[:, 0] += 4 * np.cos(t)
            p[:, 1] += 4 * np.sin(t)
            w.write(p)
            time.sleep(0.04)
    finally:
        w.remove()
""")


def _pixels(world: np.ndarray) -> np.ndarray:
    """World poses (n, 3) to the service's pixel poses (the image angle turned by pi)."""
    w = np.asarray(world, float)
    return np.column_stack([(0.06 - w[:, 0]) / PIXEL, (0.06 - w[:, 1]) / PIXEL, (w[:, 2] + np.pi) % (2 * np.pi)])


def _silence_after(emu, periods: int) -> threading.Thread:
    """Silence every emulated board once it has taken ``periods`` periods' phase frames."""
    def watch() -> None:
        from acouman.runtime.emulator import Faults

        while sum(s.frames_good for s in emu.states) < 4 * periods + 8:  # discovery and switch-off frames first
            time.sleep(0.005)
        emu.faults = Faults(silence=1.0)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    return th


class Rig:
    """Boards on pseudo-terminals in one process, a pose service in another, and a rig.toml."""

    def __init__(self, tmp: Path, poses_world: np.ndarray, key: int, run: str) -> None:
        self.tmp, self.record = tmp, tmp / "applied.npz"
        self.boards = subprocess.Popen(
            [sys.executable, "-m", "acouman.cli", "emulate-generators", "--standalone", "--duration", "300",
             "--record", str(self.record)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.boards.stdout.readline()
        self.ports = [self.boards.stdout.readline().strip() for _ in range(4)]
        self.service = subprocess.Popen([sys.executable, "-c", WRITER, str(key), json.dumps(_pixels(poses_world).tolist())],
                                        stdout=subprocess.PIPE, text=True)
        assert self.service.stdout.readline().strip() == "ready"
        (tmp / "cal.json").write_text(json.dumps({"H": H, "correction": 1.0}))
        self.config = tmp / "rig.toml"
        self.config.write_text(
            "[generators]\nports = [" + ", ".join(repr(p) for p in self.ports) + "]\ntrigger = 'none'\n"
            f"[positions]\nsource = 'shm:{key}'\ncalibration = '{tmp / 'cal.json'}'\n" + run)

    def stop(self) -> dict[str, np.ndarray]:
        """Stop the boards; what they applied."""
        self.service.terminate()
        self.service.communicate(timeout=20)
        self.boards.send_signal(signal.SIGTERM)
        self.boards.communicate(timeout=30)
        with np.load(self.record) as d:
            return {k: d[k] for k in d.files}


def _check_applied(applied: dict[str, np.ndarray], log: dict[str, np.ndarray]) -> int:
    """Every frame a board applied carries a logged period's phases (or the power-up zeros) and
    a logged period's duties (or all off); every board ends with every output off. Returns the
    number of applications checked."""
    count = 0
    for b in range(4):
        sl = slice(64 * b, 64 * (b + 1))
        phases = {tuple(r) for r in log["phases_deg"][:, sl]} | {(0,) * 64}
        duties = {tuple(r) for r in log["duties"][:, sl]} | {(0,) * 64}
        ph, du = applied[f"board{b}_phases"], applied[f"board{b}_duties"]
        assert len(ph) > 0
        for p, d in zip(ph, du):
            assert tuple(p) in phases and tuple(d) in duties
        assert not du[-1].any(), f"board {b} still drives outputs at the end"
        count += len(ph)
    return count


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "acouman.cli", "run", *args], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("task, poses, extra", [
    ("triangles", np.array([[0.0, 0.0, 0.3]]), "[run]\ntrajectory = 'hold'\n[controller]\nparameters = 'thesis'\n"),
    ("assembly", np.array([[-0.045, -0.04, 0.0], [0.045, -0.04, 1.0], [-0.045, 0.04, 2.0], [0.045, 0.04, 3.0]]),
     "[run]\nformation = 'examples/formations/four-triangles.toml'\n"),
    ("spheres", np.array([[0.01, 0.0, 0.0], [-0.01, 0.0, 0.0]]), "[run]\nobjects = 2\ntrajectory = 'hold'\n"),
])
def test_every_task_runs_paced_on_the_rig_path(tmp_path, task, poses, extra):
    rig = Rig(tmp_path, poses, 0x5A000 + os.getpid() % 4096 + {"spheres": 0, "triangles": 1, "assembly": 2}[task],
              extra)
    try:
        t0 = time.monotonic()
        r = _run("--config", str(rig.config), "--task", task, "--duration", "3", "--out", str(tmp_path / "run"),
                 "--json")
        wall = time.monotonic() - t0
    finally:
        applied = rig.stop()
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    a, config = load_log(tmp_path / "run" / "log.npz")
    assert config["task"] == task and s["task"] == task and "rig on" in s["where"]
    assert s["periods"] == 75 and len(a["t"]) == 75 and bool(a["complete"])
    assert wall >= 3.0  # paced: 75 periods of 40 ms take at least 3 s
    assert a["generator_ok"].all() and s["failed_periods"] == 0 and s["first_failed_period_s"] is None
    assert s["outputs_off_at_exit"] is True and bool(a["outputs_off_at_exit"])
    assert np.isnan(a["true"]).all()  # a real rig knows no truth
    seen = np.isfinite(a["measured"][:, :, 0])
    assert seen[10:].all()  # the pose service's objects, every period once the first ones came in
    got = a["measured"][seen.all(axis=1)]
    assert np.abs(got[:, :, :2] - poses[None, :, :2]).max() < 0.0011  # within the 1 mm circle
    if task != "spheres":
        ang = (got[:, :, 2] - poses[None, :, 2] + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(ang).max() < 1e-3  # the angle through the calibration
        assert a["poses"].shape == (75, len(poses), 3)
    assert (a["duties"] > 0).any(axis=1).sum() > 40  # the field was on for most periods
    assert _check_applied(applied, a) >= 75
    wrong = {**a, "phases_deg": (a["phases_deg"] + 1) % 360}  # the check itself can fail
    with pytest.raises(AssertionError):
        _check_applied(applied, wrong)
    if task == "assembly":  # triangles far from their orientations get a second focus (the default)
        second = np.isfinite(a["second_point"][:, :, 0])
        assert second.any() and second.sum(axis=1).max() <= 2
        assert (a["solve_ok"][second.any(axis=1)]).mean() > 0.9  # the field with the second points is made
    if task == "spheres":
        assert any("thesis" in n for n in s["notes"])  # no parameters of the rig's own: said so
    assert any("standalone" in n for n in s["notes"])  # trigger none: the boards must run standalone


@contextlib.contextmanager
def _boards_in_this_process(tmp: Path, key: int, generators: str):
    """Four emulated boards in this process (their faults can be changed mid-run), one ball's
    moving pose in shared memory, and a rig.toml with ``generators`` added to its [generators]
    table."""
    from acouman.runtime.emulator import GeneratorEmulator
    from acouman.runtime.positions import ShmWriter

    w = ShmWriter(key)
    w.write(_pixels(np.array([[0.0, 0.0, 0.0]])))
    done = threading.Event()

    def service() -> None:  # a live service: the pose moves a little every period
        k = 0
        while not done.wait(0.04):
            k += 1
            w.write(_pixels(np.array([[1e-4 * np.sin(k / 5), 0.0, 0.0]])))

    threading.Thread(target=service, daemon=True).start()
    emu = GeneratorEmulator(4, chained=False)
    try:
        (tmp / "cal.json").write_text(json.dumps({"H": H, "correction": 1.0}))
        cfg = tmp / "rig.toml"
        cfg.write_text("[generators]\nports = [" + ", ".join(repr(p) for p in emu.paths) + "]\n" + generators
                       + f"[positions]\nsource = 'shm:{key}'\ncalibration = '{tmp / 'cal.json'}'\n"
                       "[run]\nobjects = 1\ntrajectory = 'hold'\n")
        yield emu, cfg
    finally:
        done.set()
        emu.close()
        w.remove()


def test_a_board_that_stops_answering_is_measured_not_off(tmp_path, capsys):
    """The boards answer at start, then go silent: the periods fail, switching off cannot be
    confirmed, the summary says so, and the exit code is 3."""
    from acouman.cli import main

    with _boards_in_this_process(tmp_path, 0x5B000 + os.getpid() % 4096, "attempts = 1\ntimeout = 0.002\n") as (emu, cfg):
        _silence_after(emu, 36)
        code = main(["run", "--config", str(cfg), "--duration", "1.6", "--out", str(tmp_path / "run"), "--json"])
    out, err = capsys.readouterr()
    s = json.loads(out)
    a, _ = load_log(tmp_path / "run" / "log.npz")
    assert s["outputs_off_at_exit"] is False and not bool(a["outputs_off_at_exit"])
    assert code == 3 and "not measured off" in err
    assert s["failed_periods"] >= 1 and not a["generator_ok"][-1]


def test_silent_boards_cost_a_period_each_and_stop_the_run(tmp_path, capsys):
    """Boards that fall silent mid-run: each failed period's serial work ends at its budget
    (no seconds-long stall), and after stop_after_failed periods in a row the run stops with
    the outputs switched off as far as the boards let it, the log and summary written."""
    from acouman.cli import main

    with _boards_in_this_process(tmp_path, 0x5C000 + os.getpid() % 4096,
                                 "budget = 0.015\nstop_after_failed = 10\n") as (emu, cfg):
        _silence_after(emu, 25)
        t0 = time.monotonic()
        code = main(["run", "--config", str(cfg), "--duration", "60", "--out", str(tmp_path / "run")])
        wall = time.monotonic() - t0
    err = capsys.readouterr().err
    a, _ = load_log(tmp_path / "run" / "log.npz")
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert code == 2 and "10 periods in a row" in err
    assert wall < 6.0  # 25 good periods, 10 failed ones of at most about 40 ms each, four boards switched off
    assert (~a["generator_ok"][-10:]).all() and a["generator_ok"][:20].all()
    assert s["failed_periods"] >= 10 and s["outputs_off_at_exit"] is False and not bool(a["complete"])
    first = int(np.argmin(a["generator_ok"]))  # the summary says when the first failed period was
    assert s["failed_periods"] == (~a["generator_ok"]).sum() and s["first_failed_period_s"] == a["t"][first]


def test_a_board_whose_port_vanishes_stops_the_run_in_one_line(tmp_path, capsys):
    """Board 2's pseudo-terminal goes away mid-run (its cable pulled): the run stops at once
    with one line naming the board and exit code 3; the others are switched off, which the
    summary reports per board; the log is complete up to then."""
    from acouman.cli import main

    with _boards_in_this_process(tmp_path, 0x5E000 + os.getpid() % 4096, "") as (emu, cfg):
        def pull() -> None:
            # start-up: each board resynchronised (an inquiry), switched off, inquired, and the sync
            while sum(s.frames_good for s in emu.states) < 4 * 20 + 13:
                time.sleep(0.005)
            os.close(emu._fds[2][0])  # the board's end of its line: the host's port fails

        threading.Thread(target=pull, daemon=True).start()
        code = main(["run", "--config", str(cfg), "--duration", "30", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    a, _ = load_log(tmp_path / "run" / "log.npz")
    assert code == 3 and len(err) == 1 and "board 2" in err[0] and "is gone" in err[0]
    assert 18 <= s["periods"] < 40 and len(a["t"]) == s["periods"]
    g = s["generators"]
    assert g["outputs_off_per_board"] == [True, True, False, True] and s["outputs_off_at_exit"] is False
    assert g["mode"] == "standalone" and g["periods_acknowledged"] >= 18


def test_a_pose_service_that_stops_writing_releases_the_objects_then_stops_the_run(tmp_path):
    """The shared-memory service is killed mid-run, its last poses left in the segment: after
    stale_after the poses count as missed, the objects release their field points, and after
    stop_after the run stops with every output off (measured), in one line."""
    rig = Rig(tmp_path, np.array([[0.0, 0.0, 0.0]]), 0x5F000 + os.getpid() % 4096,
              "[run]\nobjects = 1\ntrajectory = 'hold'\n")
    try:
        p = subprocess.Popen([sys.executable, "-m", "acouman.cli", "run", "--config", str(rig.config), "--duration",
                              "30", "--out", str(tmp_path / "run")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
        while not (tmp_path / "run" / "log.npz.d").exists():
            time.sleep(0.05)
        time.sleep(1.0)
        rig.service.kill()  # SIGKILL: the segment keeps its last poses, nobody updates them
        out, err = p.communicate(timeout=60)
    finally:
        applied = rig.stop()
    a, _ = load_log(tmp_path / "run" / "log.npz")
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    errors = [line for line in err.splitlines() if line.startswith("acouman: error")]
    assert p.returncode == 2 and len(errors) == 1 and "have not changed" in errors[0], err
    assert s["outputs_off_at_exit"] is True and s["periods"] < 30 / 0.04
    lost = ~np.isfinite(a["measured"][:, 0, 0])
    assert lost[-12:].all() and not lost[10:20].any()  # the stale stretch at the end, fresh poses before
    assert np.isnan(a["points"][-3:]).all() and np.isfinite(a["points"][10:20]).all()  # the point released
    assert not applied["board0_duties"][-1].any()


def test_a_position_service_that_goes_down_stops_the_run(tmp_path, capsys):
    """The HTTP position service answers, then goes away: the reads fail, the objects are
    missed, and after stop_after the run stops with one line, the outputs measured off."""
    import http.server

    from acouman.cli import main
    from acouman.runtime.emulator import GeneratorEmulator

    pose = _pixels(np.array([[0.0, 0.0, 0.0]]))[0].tolist()

    class Centers(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - the http.server name
            pose[0] += 0.01  # the poses change, as a camera's do
            body = json.dumps([pose]).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Centers)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    emu = GeneratorEmulator(4, chained=False)

    def down() -> None:
        while sum(s.frames_good for s in emu.states) < 4 * 20 + 8:
            time.sleep(0.005)
        server.shutdown()
        server.server_close()

    try:
        (tmp_path / "cal.json").write_text(json.dumps({"H": H, "correction": 1.0}))
        cfg = tmp_path / "rig.toml"
        cfg.write_text("[generators]\nports = [" + ", ".join(repr(p) for p in emu.paths) + "]\n"
                       f"[positions]\nsource = 'http://127.0.0.1:{server.server_address[1]}/centers'\n"
                       f"calibration = '{tmp_path / 'cal.json'}'\n[run]\nobjects = 1\ntrajectory = 'hold'\n")
        threading.Thread(target=down, daemon=True).start()
        code = main(["run", "--config", str(cfg), "--duration", "30", "--out", str(tmp_path / "run")])
    finally:
        emu.close()
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("acouman: error")]
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    a, _ = load_log(tmp_path / "run" / "log.npz")
    assert code == 2 and len(err) == 1 and "unreachable" in err[0] and "stops" in err[0]
    assert s["outputs_off_at_exit"] is True and 40 <= s["periods"] < 100
    assert (~np.isfinite(a["measured"][-20:, 0, 0])).all() and np.isfinite(a["measured"][5:15, 0, 0]).all()
