"""The console's web server (aiohttp): the page, its static files, and one websocket per
browser that carries the live view out and the operator's commands in.

The server runs in its own thread with its own asyncio event loop, beside the control loop,
and never waits on it: it reads the loop's latest snapshot at 25 Hz, renders the camera image
(10 Hz) and the |P| slice (3 Hz) in a worker thread, and sends each browser what is new.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from aiohttp import WSMsgType, web

from ..array import AMPLITUDE_CAP, DEFAULT_OBJECT_PLANE_Z, TransducerArray
from ..errors import AcoumanError, InputError
from ..runtime.log import json_text
from . import commands as C
from .replay import Replay
from .state import ConsoleSession, RunState, finite_rows
from .views import CameraView, PressureSlice, calibration_from_frame

__all__ = ["ConsoleServer", "STATIC"]

_log = logging.getLogger("acouman.console")

STATIC = Path(__file__).resolve().parent / "static"
#: how often the server looks for a new snapshot, the camera image and the |P| slice, s
STATE_EVERY, CAMERA_EVERY, SLICE_EVERY = 0.02, 0.1, 0.33


class _Client:
    def __init__(self, ws: web.WebSocketResponse) -> None:
        self.ws = ws
        self.id = secrets.token_hex(6)
        self.replay: Replay | None = None


class ConsoleServer:
    """Serve ``session`` on ``host``:``port`` from a background thread.

    Parameters
    ----------
    session : ConsoleSession
    host, port : str, int
        Where to listen; port 0 picks a free one (:attr:`port` is then the one taken).
    """

    def __init__(self, session: ConsoleSession, host: str = "127.0.0.1", port: int = 8000,
                 array: TransducerArray | None = None) -> None:
        self.session = session
        self.host, self.port = host, port
        self.array = array or TransducerArray.acouman16()
        self.clients: dict[str, _Client] = {}
        self._thread: threading.Thread | None = None
        self._aloop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._stopped: asyncio.Event | None = None
        self._error: BaseException | None = None
        self.slice = PressureSlice(self.array, DEFAULT_OBJECT_PLANE_Z)
        self.camera = CameraView()
        self.sent_states = 0
        self.pending_calibration: Any = None

    # ------------------------------------------------------------ life
    def start(self) -> "ConsoleServer":
        # The server's threads share the interpreter with the loop: a thread holding the GIL
        # keeps it for up to the switch interval (5 ms by default) while the loop waits.
        # 0.5 ms bounds that wait to a small share of a period.
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))
        self._thread = threading.Thread(target=self._serve, name="acouman-console", daemon=True)
        self._thread.start()
        self._ready.wait(30)
        if self._error is not None:
            raise InputError(f"the console cannot listen on {self.host}:{self.port}: {self._error}")
        return self

    def stop(self) -> None:
        if self._aloop is not None and self._stopped is not None:
            self._aloop.call_soon_threadsafe(self._stopped.set)
        if self._thread is not None:
            self._thread.join(10)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def _serve(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # reported to start()
            self._error = exc
            self._ready.set()

    async def _main(self) -> None:
        self._aloop = asyncio.get_running_loop()
        # the camera image, |P| slice, replay and calibration work: two named workers
        self._aloop.set_default_executor(ThreadPoolExecutor(2, thread_name_prefix="acouman-console-worker"))
        self._stopped = asyncio.Event()
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/api/status", self._status)
        app.router.add_get("/favicon.ico", lambda r: web.Response(status=204))
        app.router.add_static("/static/", STATIC)
        runner = web.AppRunner(app, access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise InputError(str(exc)) from None
        sock = site._server.sockets[0] if site._server and site._server.sockets else None  # type: ignore[union-attr]
        if sock is not None:
            self.port = sock.getsockname()[1]
        self._ready.set()
        tasks = [asyncio.create_task(self._broadcast()), asyncio.create_task(self._camera_loop()),
                 asyncio.create_task(self._slice_loop())]
        await self._stopped.wait()
        for t in tasks:
            t.cancel()
        for c in list(self.clients.values()):
            await c.ws.close()
        await runner.cleanup()

    # ------------------------------------------------------------ http
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html")

    async def _status(self, request: web.Request) -> web.Response:
        return web.Response(text=json_text(self.status()), content_type="application/json")

    def status(self) -> dict[str, Any]:
        """The session's state (no secrets): for the page and for tests."""
        s, run = self.session, self.session.run
        port = run.port if run is not None else None
        return {"running": s.running, "attached": s.attached, "run_id": s.run_id,
                "task": run.task.name if run else None, "n": run.task.controller.n if run else 0,
                "pose_dims": run.task.controller.pose_dims if run else 0,
                "log": str(run.out / "log.npz") if run and run.out else (str(s.last_log) if s.last_log else None),
                "holder": s.lock.holder, "token_required": s.lock.token is not None,
                "estopped": bool(port and port.estopped),
                "estop_requested_at": port.estop_requested_at if port else None,
                "estop_sent_at": port.estop_sent_at if port else None,
                "loop_messages": list(port.messages[-5:]) if port else [],
                "notes": s.notes[-8:], "formations": s.formation_files(), "logs": s.logs(),
                "pool_half_width": C.POOL_HALF_WIDTH, "amplitude_cap": AMPLITUDE_CAP,
                "clients": len(self.clients), "states_sent": self.sent_states,
                "camera": self._camera_geometry(run)}

    def _camera_geometry(self, run: RunState | None) -> dict[str, Any]:
        """How the page maps the world onto the camera image: the image-to-world homography."""
        cal = self.camera.calibration(run.edges if run is not None else None)
        img = getattr(getattr(run.edges, "reader", None), "frame", None) if run is not None else None
        h, w = (img.shape[:2] if img is not None else (480, 480))
        return {"H": cal.H.tolist(), "correction": cal.correction, "width": int(w), "height": int(h)}

    # ------------------------------------------------------------ websocket
    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=1 << 16)
        await ws.prepare(request)
        client = _Client(ws)
        self.clients[client.id] = client
        await self._send(client, {"type": "hello", "client": client.id, **self.status()})
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                await self._command(client, msg.data)
        finally:
            self.clients.pop(client.id, None)
            if self.session.lock.holder == client.id:
                self.session.lock.release(client.id)
                self.session.note("the operator disconnected: control is free")
        return ws

    async def _send(self, client: _Client, obj: dict[str, Any]) -> None:
        try:
            await client.ws.send_str(json_text(obj))
        except (ConnectionError, RuntimeError):
            pass

    async def _command(self, client: _Client, text: str) -> None:
        try:
            cmd = json.loads(text)
            if not isinstance(cmd, dict) or not isinstance(cmd.get("type"), str):
                raise InputError("a command is a JSON object with a type")
            reply = await self._dispatch(client, cmd)
            await self._send(client, {"type": "ok", "command": cmd["type"], **(reply or {})})
        except (AcoumanError, json.JSONDecodeError, ValueError, TypeError) as exc:
            await self._send(client, {"type": "refused", "command": (cmd.get("type") if isinstance(cmd, dict)
                                                                     else None) if "cmd" in locals() else None,
                                      "message": str(exc).splitlines()[0]})

    async def _dispatch(self, client: _Client, cmd: dict[str, Any]) -> dict[str, Any] | None:
        s = self.session
        kind = cmd["type"]
        # watching needs nothing; the emergency stop is anyone's; the rest needs the lock
        if kind == "estop":
            s.emergency_stop()
            return None
        if kind == "take":
            s.lock.take(client.id, cmd.get("token"))
            s.note("an operator took control")
            return None
        if kind == "release":
            s.lock.release(client.id)
            s.note("control released")
            return None
        if kind == "replay_open":
            path = cmd.get("path")
            if path not in s.logs() and path != (str(s.last_log) if s.last_log else None):
                raise InputError(f"no such finished run log: {path!r}")
            client.replay = await asyncio.get_running_loop().run_in_executor(None, Replay.open, path)
            return {"replay": client.replay.overview()}
        if kind == "replay_seek":
            if client.replay is None:
                raise InputError("open a run log first")
            return {"frame": client.replay.frame(cmd.get("k"))}
        if kind == "replay_close":
            client.replay = None
            return None
        s.lock.check(client.id)
        if kind == "estop_clear":
            s.clear_emergency_stop()
        elif kind == "start":
            s.start(cmd)
        elif kind == "stop":
            s.stop()
        elif kind == "target":
            k = s.submit("target", lambda r: C.hold_command(r.held, cmd.get("object", 0), cmd.get("x"), cmd.get("y")))
            return {"queued_after": k}
        elif kind == "release_targets":
            s.submit("release", lambda r: C.release_command(r.held, cmd.get("object")))
        elif kind == "trajectory":
            s.submit("trajectory", lambda r: C.trajectory_command(r.held, cmd.get("name"), cmd.get("period")))
        elif kind == "point":
            s.submit("point", lambda r: C.point_command(cmd.get("x"), cmd.get("y"), cmd.get("amplitude"),
                                                        r.task.shaper.criteria))
        elif kind == "point_off":
            s.submit("point off", lambda r: C.point_off_command())
        elif kind == "mode":
            s.submit("mode", lambda r: C.mode_command(cmd.get("mode"), r.make_controller,
                                                      getattr(getattr(r.task.controller, "config", None), "mode", ""),
                                                      r.task.shaper.criteria))
        elif kind == "calibrate":
            res = await asyncio.get_running_loop().run_in_executor(None, self._calibrate)
            return {"calibration": res}
        elif kind == "calibration_save":
            return {"saved": self._save_calibration(cmd.get("path"))}
        else:
            raise InputError(f"unknown command {kind!r}")
        return None

    # ------------------------------------------------------------ calibration
    def _calibrate(self) -> dict[str, Any]:
        run = self.session.run if self.session.running else None
        on_rig = (run is not None and run.plant is None) or (run is None and self.session.rig_config is not None)
        if on_rig and getattr(getattr(run.edges if run else None, "reader", None), "frame", None) is None:
            raise InputError("no camera frame to calibrate from: the rig's frames come from a run whose [positions] "
                             "source is the camera; start one with the plate in view")
        frame, truth_cal = self.camera.plate_frame(run.edges if run else None)
        cal, result = calibration_from_frame(frame)
        self.pending_calibration = cal
        if truth_cal is not None:
            result["simulated"] = True
        result["image"] = self.camera.jpeg_b64(frame)
        return result

    def _save_calibration(self, path: Any) -> str:
        if self.pending_calibration is None:
            raise InputError("run a calibration first")
        if not isinstance(path, str) or not path.endswith(".json") or "/" in path or path.startswith("."):
            raise InputError("save the calibration as a file name ending in .json (in the runs folder)")
        self.session.runs_root.mkdir(parents=True, exist_ok=True)
        target = self.session.runs_root / path
        self.pending_calibration.save(target)
        self.session.note(f"calibration saved to {target}")
        return str(target)

    # ------------------------------------------------------------ live view
    def _state(self, run: RunState, snap: Any) -> dict[str, Any]:
        st = {"type": "state", "k": snap.k, "t": round(snap.t, 3), "measured": finite_rows(snap.measured),
              "estimate": finite_rows(snap.estimate), "reference": finite_rows(snap.reference),
              "truth": finite_rows(snap.truth), "points": finite_rows(snap.points[:, :2]),
              "amplitudes": [None if not np.isfinite(a) else round(float(a)) for a in snap.amplitudes],
              "compute_ms": round(snap.compute_s * 1e3, 3), "acked": snap.acked, "boards": snap.boards_failed,
              "duties_on": snap.duties_on, "estopped": snap.estopped, "overruns": snap.overruns,
              "mode": snap.mode, "held": snap.held.tolist(), "age_ms": round((time.monotonic() - snap.wall) * 1e3, 1),
              "second": None if snap.second is None else finite_rows(snap.second)}
        return st

    async def _broadcast(self) -> None:
        last_k, last_run, last_status, last_paths = -1, -1, 0.0, None
        while True:
            await asyncio.sleep(STATE_EVERY)
            if not self.clients:
                continue
            run = self.session.run
            now = time.monotonic()
            msgs = []
            if run is not None and self.session.run_id != last_run:
                last_k, last_run = -1, self.session.run_id
            snaps = run.port.since(last_k) if run is not None else []
            for snap in snaps:
                msgs.append(self._state(run, snap))
                self.sent_states += 1
            if snaps:
                snap = snaps[-1]
                last_k = snap.k
                key = (self.session.run_id, id(run.held.base) if run.held is not None else None)
                if key != last_paths:
                    last_paths = key
                    msgs.append(self._paths(run, snap.t))
            if now - last_status > 0.5:
                last_status = now
                msgs.append({"type": "status", **self.status()})
            for m in msgs:
                text = json_text(m)
                for c in list(self.clients.values()):
                    try:
                        await c.ws.send_str(text)
                    except (ConnectionError, RuntimeError):
                        pass

    def _paths(self, run: RunState, t: float) -> dict[str, Any]:
        """Each object's reference path over one period of its trajectory (or the assembly's goals)."""
        traj = run.held.base if run.held is not None else None
        if traj is None:
            goals = run.task.static.get("goals")
            return {"type": "paths", "paths": [], "goals": finite_rows(goals.reshape(-1, goals.shape[-1]))
                    if goals is not None else []}
        T = float(traj.params.get("period") or traj.params.get("orbit_period") or 60.0)
        ts = np.linspace(0.0, T, 200)
        pts = np.array([traj(float(x)) for x in ts])
        return {"type": "paths", "name": traj.name, "period": T,
                "paths": [finite_rows(pts[:, i, :2]) for i in range(pts.shape[1])], "goals": []}

    async def _camera_loop(self) -> None:
        aloop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(CAMERA_EVERY)
            run = self.session.run
            if not self.clients or run is None or not self.session.running:
                continue
            snap = run.port.latest()
            data = await aloop.run_in_executor(None, self.camera.frame, run, snap)
            if data is None:
                continue
            for c in list(self.clients.values()):
                try:
                    await c.ws.send_bytes(data)
                except (ConnectionError, RuntimeError):
                    pass

    async def _slice_loop(self) -> None:
        aloop = asyncio.get_running_loop()
        last = None
        while True:
            await asyncio.sleep(SLICE_EVERY)
            run = self.session.run
            if not self.clients or run is None:
                continue
            snap = run.port.latest()
            if snap is None or snap.k == last:
                continue
            last = snap.k
            msg = await aloop.run_in_executor(None, self.slice.message, snap)
            text = json.dumps(msg)
            for c in list(self.clients.values()):
                try:
                    await c.ws.send_str(text)
                except (ConnectionError, RuntimeError):
                    pass
