"""Dead parts with real parts: a position service that holds its System V semaphore, and
emulated boards whose parent dies by SIGKILL. Each test reads back what the boards drove from
the emulator's record."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from acouman.runtime.log import load_log

pytestmark = pytest.mark.slow

PIXEL = 0.12 / 480
H = [[-PIXEL, 0.0, 0.06], [0.0, -PIXEL, 0.06], [0.0, 0.0, 1.0]]

#: a pose service that writes one moving ball until the file argv[2] exists, then takes its
#: semaphore and never gives it back (a service hung inside its critical section)
HOLDER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from acouman.runtime.emulator import exit_with_parent
    from acouman.runtime.positions import ShmWriter
    exit_with_parent()
    import os
    key, hold = int(sys.argv[1]), sys.argv[2]
    w = ShmWriter(key)
    print("ready", flush=True)
    try:
        while not os.path.exists(hold):
            t = time.monotonic()
            w.write(np.array([[240 + 4 * np.cos(t), 240 + 4 * np.sin(t), 0.0]]))
            time.sleep(0.04)
        w.semaphore.acquire()
        print("holding", flush=True)
        time.sleep(600)
    finally:
        w.remove()
""")


def _gone(pid: int) -> bool:
    p = Path(f"/proc/{pid}/status")
    try:
        return "zombie" in p.read_text()
    except OSError:
        return True


def test_a_held_semaphore_counts_as_missed_and_stops_the_run_with_outputs_off(tmp_path):
    """The pose service takes its semaphore and keeps it: each period's read gives up after
    its 20 ms wait (the loop is not blocked: no overrun), the ball counts as missed and
    releases its field point, and after stop_after (1 s) the run stops with one line, every
    output measured off, and the boards' record shows them off at the end."""
    key = 0x5D100 + os.getpid() % 4096
    record = tmp_path / "applied.npz"
    boards = subprocess.Popen([sys.executable, "-m", "acouman.cli", "emulate-generators", "--standalone",
                               "--exit-with-parent", "--record", str(record)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    hold = tmp_path / "hold"
    service = subprocess.Popen([sys.executable, "-c", HOLDER, str(key), str(hold)], stdout=subprocess.PIPE, text=True)
    try:
        boards.stdout.readline()
        ports = [boards.stdout.readline().strip() for _ in range(4)]
        assert service.stdout.readline().strip() == "ready"
        (tmp_path / "cal.json").write_text(json.dumps({"H": H, "correction": 1.0}))
        cfg = tmp_path / "rig.toml"
        cfg.write_text("[generators]\nports = [" + ", ".join(repr(p) for p in ports) + "]\ntrigger = 'none'\n"
                       f"[positions]\nsource = 'shm:{key}'\ncalibration = '{tmp_path / 'cal.json'}'\n"
                       "stop_after = 1.0\n[run]\nobjects = 1\ntrajectory = 'hold'\n")
        run = subprocess.Popen([sys.executable, "-m", "acouman.cli", "run", "--config", str(cfg), "--duration", "30",
                                "--out", str(tmp_path / "run")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
        t_end = time.monotonic() + 60
        while not (tmp_path / "run" / "log.npz.d").exists() and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(2.5)  # a good stretch of periods with fresh poses first
        hold.touch()
        assert service.stdout.readline().strip() == "holding"  # it does hold the semaphore
        _, err = run.communicate(timeout=60)
    finally:
        service.kill()
        service.communicate(timeout=20)
        boards.send_signal(signal.SIGTERM)
        boards.communicate(timeout=30)
    errors = [line for line in err.splitlines() if line.startswith("acouman: error")]
    assert run.returncode == 2 and len(errors) == 1 and "semaphore" in errors[0] and "stops" in errors[0], err
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    a, _ = load_log(tmp_path / "run" / "log.npz")
    assert s["outputs_off_at_exit"] is True and s["periods"] < 30 / 0.04
    lost = ~np.isfinite(a["measured"][:, 0, 0])
    # a second of missed periods at the end (the 25th stops the run before it is logged)
    assert lost[-24:].all() and not lost[-25] and not lost[10:50].any()
    assert np.isnan(a["points"][-3:]).all() and np.isfinite(a["points"][10:50]).all()  # the point released
    held = a["stage_s"][-24:, 0]
    assert (held >= 0.015).all() and (held < 0.035).all()  # each read waited its 20 ms, no longer
    assert s["overruns"] <= 2
    with np.load(record) as d:
        for b in range(4):
            sl = slice(64 * b, 64 * (b + 1))
            phases = {tuple(x) for x in a["phases_deg"][:, sl]} | {(0,) * 64}
            assert all(tuple(p) in phases for p in d[f"board{b}_phases"])
            assert not d[f"board{b}_duties"][-1].any(), f"board {b} drives outputs after the run"
        assert d["board0_duties"][:-1].any()  # they were on during the run


#: a parent that starts both kinds of emulated boards, drives each with ten periods (leaving
#: the outputs on), says which processes are its boards, and waits to be killed
PARENT = textwrap.dedent("""
    import json, subprocess, sys, time
    import numpy as np
    from acouman.runtime.emulator import EmulatorProcess
    from acouman.runtime.generators import GeneratorBus
    rec1, rec2, sent_file = sys.argv[1:4]
    e = EmulatorProcess(4, record=rec1)
    c = subprocess.Popen([sys.executable, "-m", "acouman.cli", "emulate-generators", "--standalone",
                          "--exit-with-parent", "--record", rec2], stdout=subprocess.PIPE, text=True)
    c.stdout.readline()
    ports = [c.stdout.readline().strip() for _ in range(4)]
    sent = []
    for paths in (e.paths, ports):
        bus = GeneratorBus(paths)
        bus.off()
        bus.discover()
        for k in range(10):
            ph = (np.arange(256) * 7 + 13 * k) % 360
            assert bus.send(ph, np.full(256, 180)).ok
            sent.append(ph.tolist())
        bus.close()
    json.dump(sent, open(sent_file, "w"))
    print(json.dumps([e.pid, c.pid]), flush=True)
    time.sleep(600)
""")


def test_emulated_boards_exit_when_their_parent_is_killed(tmp_path):
    """SIGKILL to the process that started the boards (as a module child, and as
    ``acouman emulate-generators --exit-with-parent``): both boards' processes exit by
    themselves and leave their record, which shows what the boards drove when the host died:
    the frames it sent, the last one last."""
    rec1, rec2, sent_file = tmp_path / "module.npz", tmp_path / "cli.npz", tmp_path / "sent.json"
    p = subprocess.Popen([sys.executable, "-c", PARENT, str(rec1), str(rec2), str(sent_file)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    assert line, p.stderr.read()
    children = json.loads(line)
    assert all(not _gone(c) for c in children)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    t_end = time.time() + 20
    while not all(_gone(c) for c in children) and time.time() < t_end:
        time.sleep(0.1)
    alive = [c for c in children if not _gone(c)]
    for c in alive:
        os.kill(c, signal.SIGKILL)
    assert not alive, "emulated boards outlived their parent"
    sent = np.array(json.loads(sent_file.read_text()))
    for rec, mine in ((rec1, sent[:10]), (rec2, sent[10:])):
        with np.load(rec) as d:
            for b in range(4):
                sl = slice(64 * b, 64 * (b + 1))
                known = {tuple(s[sl]) for s in mine} | {(0,) * 64}
                ph = d[f"board{b}_phases"]
                assert len(ph) >= 10 and all(tuple(x) in known for x in ph)
                assert np.array_equal(ph[-1], mine[-1][sl])  # still driving the last frame sent
                assert (d[f"board{b}_duties"][-1] == 180).all()  # the host died with the outputs on



def test_a_parent_death_always_leaves_the_record(tmp_path):
    """A parent's death brings the death signal (SIGUSR1) and the end of the boards' standard
    input together. Whichever the board process sees first, and however close together they
    come, it writes its record and exits with 0: ten deaths, ten records."""
    from acouman.runtime.emulator import EmulatorProcess

    missing = []
    for k in range(10):
        rec = tmp_path / f"rec{k}.npz"
        e = EmulatorProcess(1, record=str(rec))
        e._p.stdin.close()
        os.kill(e.pid, signal.SIGUSR1)
        try:
            e._p.wait(timeout=20)
        finally:
            if e._p.poll() is None:
                e._p.kill()
                e._p.wait()
        e._p.stdout.close()
        if e._p.returncode != 0 or not rec.exists():
            missing.append((k, e._p.returncode))
    assert not missing
