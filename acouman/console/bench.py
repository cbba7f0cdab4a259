"""``acouman bench console``: what the console costs the loop.

The same seeded sphere run on the simulated rig behind emulated boards, paced at 25 Hz, is run
without a console and with one that two browsers watch (headless chromium through Playwright
when it is there, else two websocket clients, and the result says which), alternately, and the
loop's compute p99 and overruns are compared. The server's CPU share is the CPU time of its
threads (the event loop and its workers) over the wall time of the run.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..experiments.runs import run_config, simulate
from ..runtime.operator import OperatorPort
from .server import ConsoleServer
from .state import ConsoleSession

__all__ = ["bench_console"]

CHROMIUM = "/usr/bin/chromium"


def _thread_cpu(prefix: str) -> float:
    """CPU seconds of the live threads whose names start with ``prefix``."""
    total = 0.0
    for t in threading.enumerate():
        if t.name.startswith(prefix) and t.ident is not None:
            try:
                total += time.clock_gettime(time.pthread_getcpuclockid(t.ident))
            except (OSError, ProcessLookupError):
                pass
    return total


def _browser_cpu(marker: str) -> float:
    """CPU seconds (user + system) of the live processes whose command line holds ``marker``
    (the benchmark's chromium processes, by their profile folders)."""
    import os

    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if marker.encode() not in (d / "cmdline").read_bytes():
                continue
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError, ValueError):
            pass
    return total


class _Watchers:
    """Two clients on the page for the length of a run: browsers if possible."""

    def __init__(self, url: str, browsers: bool, cpus: set[int] | None = None) -> None:
        self.url, self.kind = url, "none"
        self.cpus = cpus
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(browsers,), daemon=True, name="bench-watchers")
        self._ready = threading.Event()
        self.messages = 0
        self.marker = "acouman-bench-chromium-"

    def cpu(self) -> float | None:
        """CPU seconds of the browsers so far (None without browsers)."""
        return _browser_cpu(self.marker) if self.kind.endswith("pages") else None

    def __enter__(self) -> "_Watchers":
        self._thread.start()
        self._ready.wait(60)
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(30)

    def _run(self, browsers: bool) -> None:
        if self.cpus:  # this thread's children (Playwright's driver, the browsers) inherit it
            os.sched_setaffinity(0, self.cpus)
        if browsers and Path(CHROMIUM).exists():
            try:
                from playwright.sync_api import sync_playwright
            except ImportError:
                sync_playwright = None
            if sync_playwright is not None:
                self._browsers(sync_playwright)
                return
        self._websockets()

    def _browsers(self, sync_playwright: Any) -> None:
        args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run"]
        dirs = [tempfile.mkdtemp(prefix=self.marker) for _ in range(2)]
        try:
            with sync_playwright() as p:
                ctxs = [p.chromium.launch_persistent_context(d, executable_path=CHROMIUM, headless=True, args=args)
                        for d in dirs]
                pages = [c.new_page() for c in ctxs]
                for pg in pages:
                    pg.goto(self.url)
                self.kind = "2 headless chromium pages"
                self._ready.set()
                while not self._stop.wait(0.5):
                    pass
                self.messages = sum(int(pg.evaluate("window.acoumanConsole ? 1 : 0")) for pg in pages)
                for c in ctxs:
                    c.close()
        finally:
            for d in dirs:
                shutil.rmtree(d, ignore_errors=True)
            self._ready.set()

    def _websockets(self) -> None:
        import aiohttp

        async def one(session: aiohttp.ClientSession) -> None:
            async with session.ws_connect(self.url.replace("http", "ws") + "ws") as ws:
                while not self._stop.is_set():
                    try:
                        await asyncio.wait_for(ws.receive(), 0.5)
                        self.messages += 1
                    except asyncio.TimeoutError:
                        pass

        async def main() -> None:
            async with aiohttp.ClientSession() as session:
                self.kind = "2 websocket clients (no browser here)"
                self._ready.set()
                await asyncio.gather(one(session), one(session))

        asyncio.run(main())


def _run(duration: float, seed: int, out: Path, console: bool, browsers: bool,
         browser_cpus: set[int] | None = None) -> dict[str, Any]:
    cfg = run_config("spheres", {}, None, "bench", duration=duration, seed=seed, objects=1, trajectory="infinity")
    if not console:
        t0 = time.perf_counter()
        s = simulate(cfg, out, paced=True)
        return _figures(s, time.perf_counter() - t0)
    session = ConsoleSession(runs_root=out.parent)
    server = ConsoleServer(session, "127.0.0.1", 0).start()
    port = OperatorPort()
    try:
        with _Watchers(server.url, browsers, browser_cpus) as w:
            time.sleep(1.0)
            cpu0, b0, t0 = _thread_cpu("acouman-console"), w.cpu(), time.perf_counter()
            s = simulate(cfg, out, paced=True, operator=port, on_start=session.on_start(port, out, "simulated"))
            wall, cpu, b1 = time.perf_counter() - t0, _thread_cpu("acouman-console") - cpu0, w.cpu()
        res = _figures(s, wall)
        res.update({"clients": w.kind, "server_cpu_s": cpu, "server_cpu_share": cpu / wall,
                    "browsers_cpu_share": None if b0 is None or b1 is None else (b1 - b0) / wall,
                    "states_sent": server.sent_states})
        return res
    finally:
        server.stop()


def _figures(s: dict[str, Any], wall: float) -> dict[str, Any]:
    return {"periods": s["periods"], "compute_ms_p50": s["compute_ms_p50"], "compute_ms_p99": s["compute_ms_p99"],
            "overruns": s["overruns"], "missed_periods": s["missed_periods"], "wall_s": wall}


def bench_console(duration: float = 20.0, pairs: int = 2, seed: int = 0, browsers: bool = True,
                  out: str | Path | None = None, loop_cpus: set[int] | None = None,
                  browser_cpus: set[int] | None = None) -> dict[str, Any]:
    """Alternate runs without and with the console (and two watchers), ``pairs`` of each;
    the p99 and overruns of each, and the ratios of their medians.

    ``loop_cpus`` and ``browser_cpus`` place the run (the loop, the console's server and the
    emulated boards) and the browsers on separate cores, as on a rig, where the loop has the
    Pi and the browsers are on other machines; by default all share every core.
    """
    root = Path(out) if out else Path(tempfile.mkdtemp(prefix="acouman-bench-console-"))
    root.mkdir(parents=True, exist_ok=True)
    before = os.sched_getaffinity(0)
    rows: dict[str, list[dict[str, Any]]] = {"without": [], "with": []}
    try:
        if loop_cpus:
            os.sched_setaffinity(0, loop_cpus)  # this thread, and the boards' process it starts
        for i in range(pairs):
            for name in ("without", "with"):
                rows[name].append(_run(duration, seed, root / f"{name}-{i}", name == "with", browsers,
                                       browser_cpus))
    finally:
        os.sched_setaffinity(0, before)
    med = {k: float(np.median([r["compute_ms_p99"] for r in v])) for k, v in rows.items()}
    over = {k: float(np.median([r["overruns"] for r in v])) for k, v in rows.items()}
    return {"duration_s": duration, "pairs": pairs, "runs": rows, "p99_ms_median": med,
            "p99_ratio": med["with"] / med["without"], "overruns_median": over,
            "server_cpu_share_median": float(np.median([r["server_cpu_share"] for r in rows["with"]])),
            "clients": rows["with"][0]["clients"],
            "cpus": {"loop": sorted(loop_cpus) if loop_cpus else "all",
                     "browsers": sorted(browser_cpus) if browser_cpus else "all"}}
