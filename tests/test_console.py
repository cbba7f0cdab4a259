"""The operator console: its loop side (commands between periods, the emergency stop, the held
references) without a browser, then the page itself in a real browser (Debian's chromium driven
by Playwright) against the simulated rig behind emulated generator boards.

The browser tests share one console (``acouman console`` in its own process, the sphere task,
paced at 25 Hz) whose phases go to emulated boards served here, in the test's process, so that
every frame the boards applied is on record with its time (``time.monotonic``, the same clock in
both processes).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from acouman.array import AMPLITUDE_CAP, TransducerArray
from acouman.console import commands as C
from acouman.control.override import HeldTrajectory, install_override
from acouman.control.trajectories import infinity
from acouman.errors import InputError
from acouman.models import CONTROL_PERIOD
from acouman.runtime.emulator import GeneratorEmulator
from acouman.runtime.log import RunLog, load_log
from acouman.runtime.loop import Loop
from acouman.runtime.operator import OperatorPort
from acouman.runtime.vision import Calibration, calibrate_from_plate, find_plate_dots, plate_residual

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------- without a browser
def test_held_trajectory_holds_and_follows():
    base = infinity(3, period=20.0)
    h = HeldTrajectory(base)
    t = 3.7
    assert np.array_equal(h(t), base(t))
    h.hold(1, 0.01, -0.02)
    out = h(t)
    assert np.array_equal(out[[0, 2]], base(t)[[0, 2]])
    assert np.array_equal(out[1], [0.01, -0.02])
    assert np.allclose(h.velocity(t)[1], 0.0) and not np.allclose(h.velocity(t)[0], 0.0)
    assert h.held.tolist() == [False, True, False]
    h.release(1)
    assert np.array_equal(h(t), base(t))
    with pytest.raises(InputError):
        h.hold(3, 0.0, 0.0)


def test_held_trajectory_keeps_the_base_orientation():
    from acouman.control.planar import orbit

    base = orbit(2, 0.012, 30.0, 30.0, np.array([[-0.03, 0.0], [0.03, 0.0]]))
    h = HeldTrajectory(base, dims=3)
    h.hold(0, 0.02, 0.02)
    assert np.array_equal(h(5.0)[0, :2], [0.02, 0.02])
    assert h(5.0)[0, 2] == base(5.0)[0, 2]


def test_commands_refuse_as_the_command_line_does():
    h = HeldTrajectory(infinity(2))
    with pytest.raises(InputError, match="outside the pool"):
        C.hold_command(h, 0, 0.051, 0.0)
    with pytest.raises(InputError, match="finite"):
        C.hold_command(h, 0, float("nan"), 0.0)
    with pytest.raises(InputError, match="does not exist"):
        C.hold_command(h, 2, 0.0, 0.0)
    with pytest.raises(InputError, match="cap|2500"):
        C.point_command(0.0, 0.0, AMPLITUDE_CAP + 1, {"amplitude": "true_max"})
    with pytest.raises(InputError, match="finite"):
        C.point_command(0.0, 0.0, "nan", {"amplitude": "true_max"})
    with pytest.raises(InputError, match="period"):
        C.trajectory_command(h, "infinity", 0.5)
    with pytest.raises(InputError, match="unknown trajectory"):
        C.trajectory_command(h, "spiral", 20)
    with pytest.raises(InputError, match="plans its own"):
        C.hold_command(None, 0, 0.0, 0.0)
    C.point_command(0.0, 0.0, AMPLITUDE_CAP, {"amplitude": "true_max"})  # the cap itself is allowed
    cmd = C.hold_command(h, 1, 0.02, 0.01)
    cmd(None)
    assert np.array_equal(h(0.0)[1], [0.02, 0.01])


class _Edges:
    """Edges that record what was sent (no plant: the balls stand still)."""

    stop_after_failed = None

    def __init__(self, n: int, array: TransducerArray) -> None:
        self.n, self.sent = n, []
        self.pos = np.zeros((n, 2))

    def measure(self):
        return self.pos.copy()

    def command(self, u):
        pass

    def apply(self, phases_deg, duties):
        self.sent.append((time.monotonic(), np.asarray(duties).copy()))
        return True

    def truth(self):
        return self.pos.copy()

    def advance(self, period):
        pass

    def report(self):
        return {}

    def off(self):
        return True


class _Broken:
    """A controller gone wrong: it raises from its second period on."""

    def __init__(self, ctrl):
        self.inner, self.calls = ctrl, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, measured, t):
        self.calls += 1
        if self.calls > 1:
            raise RuntimeError("controller misbehaves")
        return self.inner.step(measured, t)


def _loop(tmp_path, controller=None):
    from acouman.control.spheres import SphereController
    from acouman.shaping import FieldShaper

    array = TransducerArray.acouman16()
    ctrl = controller or SphereController(1, trajectory=infinity(1))
    inner = getattr(ctrl, "inner", ctrl)
    held = install_override(inner)
    edges = _Edges(1, array)
    port = OperatorPort()
    log = RunLog(tmp_path / "log.npz", {}, {})
    shaper = FieldShaper(array, {"amplitude": "true_max", "gradient": "gradient"}, backend="numpy")
    loop = Loop(ctrl, shaper, edges, log, operator=port)
    return loop, port, edges, held


def test_loop_runs_commands_between_periods_and_never_dies_of_one(tmp_path):
    loop, port, _, held = _loop(tmp_path)
    port.submit("target", C.hold_command(held, 0, 0.02, -0.01))

    def bad(loop):
        raise ValueError("boom")

    port.submit("bad", bad)
    loop.run(3)
    a, _ = load_log(tmp_path / "log.npz")
    assert np.allclose(a["reference"][0], [[0.02, -0.01]])  # the first period already follows it
    assert any("boom" in m for m in port.messages)
    assert port.latest() is not None and port.latest().k == 2 and port.latest().held.tolist() == [True]


def test_emergency_stop_holds_even_when_the_controller_fails(tmp_path):
    from acouman.control.spheres import SphereController

    loop, port, edges, _ = _loop(tmp_path, _Broken(SphereController(1, trajectory=infinity(1))))
    loop.step()
    assert np.count_nonzero(edges.sent[-1][1]) > 0
    port.emergency_stop()
    for _ in range(3):
        loop.step()  # the broken controller is not called while the stop holds
    assert all(np.count_nonzero(d) == 0 for _, d in edges.sent[1:])
    assert port.estop_sent_at is not None and port.estop_sent_at >= port.estop_requested_at
    port.clear_emergency_stop()
    with pytest.raises(RuntimeError, match="misbehaves"):
        loop.step()


def test_emergency_stop_during_a_period_zeroes_that_period(tmp_path):
    loop, port, edges, _ = _loop(tmp_path)
    orig = loop.shaper.shape

    def shape_then_stop(targets):
        res = orig(targets)
        port.emergency_stop()  # arrives while the period computes
        return res

    loop.shaper.shape = shape_then_stop
    loop.step()
    assert np.count_nonzero(edges.sent[-1][1]) == 0


def test_stop_request_ends_the_run_with_outputs_off(tmp_path):
    loop, port, _, _ = _loop(tmp_path)
    port.request_stop()
    res = loop.run(50)
    assert res.periods == 1 and res.complete and res.outputs_off


def test_point_mode_trajectory_switch_and_mode_switch_in_the_loop(tmp_path):
    from acouman.array import DEFAULT_OBJECT_PLANE_Z
    from acouman.control.spheres import SphereController, SphereControllerConfig
    from acouman.control.trajectories import double_link

    loop, port, _, held = _loop(tmp_path)
    port.submit("point", C.point_command(0.01, -0.02, 2100, loop.shaper.criteria))
    loop.step()
    port.submit("point off", C.point_off_command())
    port.submit("trajectory", C.trajectory_command(held, "double-link", 30))
    loop.step()
    made = []

    def make(mode):
        made.append(SphereController(1, SphereControllerConfig(mode=mode), trajectory=held))
        return made[-1]

    port.submit("mode", C.mode_command("gradient", make, "amplitude"))
    loop.step()
    loop.run(1)
    a, _ = load_log(tmp_path / "log.npz")
    assert np.allclose(a["points"][0, 0], [0.01, -0.02, DEFAULT_OBJECT_PLANE_Z]) and a["amplitudes"][0, 0] == 2100
    assert np.allclose(a["reference"][1], double_link(1, period=30.0)(a["t"][1]))
    assert loop.controller is made[0] and np.isfinite(a["gradients"][2]).all()  # gradient targets from then on
    with pytest.raises(InputError, match="amplitude or gradient"):
        C.mode_command("both", make, "amplitude")
    with pytest.raises(InputError, match="only the sphere task"):
        C.mode_command("gradient", None, "amplitude")
    with pytest.raises(InputError, match="no gradient criterion"):
        C.mode_command("gradient", make, "amplitude", {"amplitude": "local_max"})


def test_a_run_started_by_the_session_assembles_from_a_formation_file(tmp_path):
    """The page's start of an assembly: a formation picked from the list, run in this (the
    main) thread until the operator stops it; its log is the assembly task's."""
    import threading

    from acouman.console.state import ConsoleSession

    session = ConsoleSession(generators="direct", runs_root=tmp_path, duration=30.0)
    assert "two-triangles.toml" in session.formation_files()
    with pytest.raises(InputError, match="unknown formation"):
        session.start({"task": "assembly", "formation": "../../etc/passwd"})
    session.start({"task": "assembly", "formation": "two-triangles.toml"})
    with pytest.raises(InputError, match="stop it first"):
        session.start({"task": "spheres"})

    def stopper():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            run = session.run
            if run is not None and run.port.latest() is not None and run.port.latest().k >= 5:
                session.stop()
                return
            time.sleep(0.05)

    threading.Thread(target=stopper, daemon=True).start()
    assert session.serve_runs(timeout=5)
    assert session.run.task.name == "assembly" and session.run.held is None
    arrays, config = load_log(session.last_log)
    assert config["task"] == "assembly" and config["formation"]["name"] == "two-triangles"
    assert 5 <= len(arrays["t"]) < 30 / CONTROL_PERIOD and session.summary["outputs_off_at_exit"]
    # the second foci reach the live view and the replay, as logged
    from acouman.console.replay import Replay
    from acouman.console.state import finite_rows

    snap = session.run.port.latest()
    assert snap.second is not None and snap.second.shape == (2, 2)
    k = len(arrays["t"]) - 1
    assert np.array_equal(np.isnan(snap.second), np.isnan(arrays["second_point"][k]))
    frame = Replay(arrays, config, str(session.last_log)).frame(k)
    assert frame["second"] == finite_rows(arrays["second_point"][k])


def test_lock_one_operator_and_the_token():
    from acouman.cli.console import _loopback
    from acouman.console.state import Lock

    lock = Lock("s3cret")
    with pytest.raises(InputError, match="token"):
        lock.take("a", "wrong")
    with pytest.raises(InputError, match="token"):
        lock.take("a", None)
    lock.take("a", "s3cret")
    lock.check("a")
    with pytest.raises(InputError, match="another operator"):
        lock.take("b", "s3cret")
    with pytest.raises(InputError, match="take control first"):
        lock.check("b")
    lock.release("b")  # not the holder: nothing happens
    assert lock.holder == "a"
    lock.release("a")
    lock.take("b", "s3cret")
    assert lock.holder == "b"
    open_lock = Lock(None)
    open_lock.take("c")
    assert open_lock.holder == "c"
    assert _loopback("127.0.0.1") and _loopback("localhost") and _loopback("::1")
    assert not _loopback("0.0.0.0") and not _loopback("192.0.2.1")


def test_plate_calibration_reports_dots_and_residual():
    from acouman.simrig.render import render_plate

    s = 0.12 / 480
    true = Calibration(np.array([[-s, 0.02 * s, 0.06], [-0.01 * s, -s * 1.01, 0.061], [1e-5, 2e-5, 1.0]]))
    img = render_plate(true)
    cal = calibrate_from_plate(img)
    dots = find_plate_dots(img)
    assert dots.shape == (64, 2)
    r = plate_residual(cal, dots)
    assert r.max() < 2e-4  # the fitted homography explains every dot to 0.2 mm
    shifted = Calibration(cal.H + np.array([[0, 0, 0.002], [0, 0, 0], [0, 0, 0]]))
    assert plate_residual(shifted, dots).min() > 1e-3


# ---------------------------------------------------------------- in a real browser
CHROMIUM = "/usr/bin/chromium"


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    """``acouman console`` on a free port, the sphere task started, its boards emulated here."""
    runs = tmp_path_factory.mktemp("console-runs")
    emu = GeneratorEmulator(4, chained=False)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "acouman.cli", "console", "--port", "0", "--task", "spheres",
                             "--generator-ports", ",".join(emu.paths), "--runs", str(runs), "--duration", "120"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert line.startswith("acouman console on http://"), line + proc.stderr.read()
        url = line.split()[-1]
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not _get(url + "api/status")["running"]:
            time.sleep(0.2)
        yield {"url": url, "emu": emu, "proc": proc, "runs": runs}
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
        emu.close()


@pytest.fixture(scope="module")
def browsers():
    sync_api = pytest.importorskip("playwright.sync_api", reason="the browser tests need playwright")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} missing (apt-get install chromium)")
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run"]
    dirs = [tempfile.mkdtemp(prefix="acouman-chromium-") for _ in range(2)]
    with sync_api.sync_playwright() as p:
        ctxs = [p.chromium.launch_persistent_context(d, executable_path=CHROMIUM, headless=True, args=args,
                                                     viewport={"width": 1100, "height": 900}) for d in dirs]
        try:
            yield ctxs
        finally:
            for c in ctxs:
                c.close()
            for d in dirs:
                shutil.rmtree(d, ignore_errors=True)


def _page(ctx, url):
    page = ctx.new_page()
    page.goto(url)
    page.wait_for_function("window.acoumanConsole && window.acoumanConsole.state && window.acoumanConsole.H")
    return page


def _state(page):
    return page.evaluate("window.acoumanConsole.state")


def _click_world(page, x, y):
    u, v = page.evaluate(f"window.acoumanConsole.toCanvas({x}, {y})")
    box = page.locator("#view").bounding_box()
    page.mouse.click(box["x"] + u * box["width"] / 560, box["y"] + v * box["height"] / 560)


def _clear(page):
    page.evaluate("document.getElementById('message').textContent = ''")


def _message(page, contains, timeout=5.0):
    page.wait_for_function(f"document.getElementById('message').textContent.includes({json.dumps(contains)})",
                           timeout=timeout * 1e3)
    return page.locator("#message").text_content()


@pytest.mark.slow
def test_run_with_console_serves_that_run(tmp_path):
    """``acouman run --console``: the page serves the command's own run, which cannot be
    replaced from the page, and the run ends as without it (outputs off, exit 0)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "acouman.cli", "run", "--task", "spheres", "--duration", "4",
                             "--out", str(tmp_path / "run"), "--console", "--port", "0", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        line = proc.stdout.readline()
        assert line.startswith("acouman console on http://"), line + proc.stderr.read()
        url = line.split()[-1]
        deadline = time.monotonic() + 60
        st = _get(url + "api/status")
        while time.monotonic() < deadline and not st["running"]:
            time.sleep(0.1)
            st = _get(url + "api/status")
        assert st["running"] and st["attached"] and st["task"] == "spheres" and not st["token_required"]
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["outputs_off_at_exit"] and summary["periods"] == 100


@pytest.mark.slow
def test_console_in_a_browser(console, browsers):
    url, emu = console["url"], console["emu"]
    a = _page(browsers[0], url)
    # the page loads and the objects on it move; every period reaches the page
    first = _state(a)["truth"][0]
    a.evaluate("window.acoumanConsole.received = []")
    time.sleep(2.0)
    ks = a.evaluate("window.acoumanConsole.received")
    assert ks[-1] - ks[0] >= 10 and ks == list(range(ks[0], ks[-1] + 1))  # every period, in order
    assert np.hypot(*np.subtract(_state(a)["truth"][0], first)) > 2e-4  # the ball moved by more than 0.2 mm

    # control: take the lock, click a target; the log's reference follows within two periods
    a.click("#take")
    _message(a, "take: done")
    _click_world(a, 0.02, -0.015)
    a.wait_for_function("window.acoumanConsole.lastOk.target !== undefined", timeout=5000)
    target = a.evaluate("window.acoumanConsole.lastTarget")  # where the click fell, in m
    assert np.allclose(target, (0.02, -0.015), atol=5e-4)
    k_queued = a.evaluate("window.acoumanConsole.lastOk.target.queued_after")  # the loop's period then
    a.wait_for_function("window.acoumanConsole.state.held[0] === true", timeout=5000)
    b = _page(browsers[1], url)

    # a second browser without the lock cannot steer
    b.click("#take")
    assert "another operator holds control" in _message(b, "Refused")
    _clear(b)
    _click_world(b, -0.03, 0.03)
    assert "take control first" in _message(b, "Refused")

    # a bad command (a target outside the pool) is refused with a message on the page
    _clear(a)
    _click_world(a, 0.057, 0.0)
    assert "outside the pool" in _message(a, "Refused")

    # the screenshot of docs/console.md: the ball held, the bad click refused
    shot = os.environ.get("ACOUMAN_CONSOLE_SCREENSHOT")
    if shot:
        a.screenshot(path=shot)

    time.sleep(1.3)  # the log hands its rows to the writer every second
    log = Path(_get(url + "api/status")["log"])
    arrays, _ = load_log(log)
    ref = arrays["reference"][:, 0]
    at = np.flatnonzero(np.all(np.abs(ref - target) < 1e-12, axis=1))
    assert at.size and 1 <= at[0] - k_queued <= 2  # within two periods of the command's arrival
    assert np.all(np.abs(ref[at[0]:] - target) < 1e-12)  # neither the second browser nor the bad click moved it

    # drag: the hold follows the pointer, the last position sent is where the ball is held
    u0, v0 = a.evaluate("window.acoumanConsole.toCanvas(0.02, -0.015)")
    u1, v1 = a.evaluate("window.acoumanConsole.toCanvas(-0.01, 0.02)")
    box = a.locator("#view").bounding_box()
    sx, sy = box["width"] / 560, box["height"] / 560
    a.mouse.move(box["x"] + u0 * sx, box["y"] + v0 * sy)
    a.mouse.down()
    a.mouse.move(box["x"] + u1 * sx, box["y"] + v1 * sy, steps=8)
    time.sleep(0.2)
    a.mouse.move(box["x"] + u1 * sx + 1, box["y"] + v1 * sy, steps=1)
    a.mouse.up()
    last = a.evaluate("window.acoumanConsole.lastTarget")
    assert np.allclose(last, (-0.01, 0.02), atol=1e-3)
    a.wait_for_function(f"Math.abs(window.acoumanConsole.state.reference[0][0] - {last[0]}) < 1e-5 && "
                        f"Math.abs(window.acoumanConsole.state.reference[0][1] - {last[1]}) < 1e-5",
                        timeout=5000)  # the page's poses are rounded to 0.01 mm

    # the pressure-point mode: its slider stops at the cap; a click drives one point there
    assert a.locator("#amp").get_attribute("max") == "2500"
    a.check("#point-mode")
    a.locator("#amp").fill("2500")
    _click_world(a, 0.01, 0.01)
    a.wait_for_function("window.acoumanConsole.state.mode === 'point' && "
                        "window.acoumanConsole.state.amplitudes[0] === 2500", timeout=5000)
    assert np.allclose(_state(a)["points"][0], (0.01, 0.01), atol=1e-3)
    a.uncheck("#point-mode")
    a.wait_for_function("window.acoumanConsole.state.mode === 'amplitude'", timeout=5000)

    # the emergency stop: every board's duties 0 within one period, as the boards record it
    before = [len(s.applied) for s in emu.states]
    assert all(any(d for d in s.duties) for s in emu.states)
    a.click("#estop")
    a.wait_for_function("window.acoumanConsole.state.estopped === true", timeout=5000)
    time.sleep(0.3)
    st = _get(url + "api/status")
    t_req = st["estop_requested_at"]
    assert st["estopped"] and t_req is not None
    for s, n0 in zip(emu.states, before):
        with emu._lock:
            recs = list(s.applied[n0:])
        offs = [t for t, _, d in recs if t >= t_req and not any(d)]
        assert offs, f"board {s.index} never switched off"
        assert offs[0] - t_req <= CONTROL_PERIOD, f"board {s.index} off {1e3 * (offs[0] - t_req):.1f} ms after the stop"
        assert all(not any(d) for t, _, d in recs if t >= offs[0])  # and stays off
        assert not any(s.duties)

    # the lock frees when its holder disconnects; then the other browser steers
    a.close()
    b.wait_for_function("window.acoumanConsole.status.holder === null", timeout=5000)
    _clear(b)
    b.click("#take")
    _message(b, "take: done")

    # stop the run from the page, then replay its log with the timeline
    b.click("#estop-clear")
    b.click("#stop")
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and _get(url + "api/status")["running"]:
        time.sleep(0.2)
    assert not _get(url + "api/status")["running"]
    b.wait_for_function(f"Array.from(document.getElementById('logs').options).some(o => o.value === {json.dumps(str(log))})",
                        timeout=5000)
    b.select_option("#logs", str(log))
    b.click("#replay-open")
    _message(b, "replaying")
    n = int(b.locator("#timeline").get_attribute("max")) + 1
    assert n == len(load_log(log)[0]["t"])
    b.locator("#timeline").fill(str(at[0] + 1))
    b.wait_for_function(f"window.acoumanConsole.replayFrame && window.acoumanConsole.replayFrame.k === {at[0] + 1}",
                        timeout=5000)
    fr = b.evaluate("window.acoumanConsole.replayFrame")
    assert np.allclose(fr["reference"][0], target, atol=1e-5)

    # calibration from the page: the plate's dots and the residual before saving
    b.click("#calibrate")
    b.wait_for_function("window.acoumanConsole.cal !== null", timeout=15000)
    cal = b.evaluate("window.acoumanConsole.cal")
    assert len(cal["dots"]) == 64 and cal["max_mm"] < 0.2
    _clear(b)
    b.click("#cal-save")
    _message(b, "calibration saved")
    saved = Calibration.load(console["runs"] / "calibration.json")
    assert np.allclose(saved.H, cal["H"])
    b.close()

