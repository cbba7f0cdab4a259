"""Position sources against real System V shared memory and a real HTTP server."""

import json
import multiprocessing as mp
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pytest

from acouman.runtime.positions import HttpPositionReader, PositionSourceError, ShmPositionReader, ShmWriter

sysv_ipc = pytest.importorskip("sysv_ipc")


def _writer(key, values, ready, done):
    w = ShmWriter(key)
    w.write(values)
    ready.set()
    done.wait(20)
    w.remove()


def test_shared_memory_reader_against_a_writer_in_another_process():
    key = 0x3000BA ^ (np.random.default_rng().integers(1, 1 << 16) << 8)
    values = np.array([[120.5, 240.25, 0.5], [np.nan, np.nan, np.nan], [10.0, 20.0, np.nan]], np.float32)
    ctx = mp.get_context("spawn")
    ready, done = ctx.Event(), ctx.Event()
    p = ctx.Process(target=_writer, args=(int(key), values, ready, done))
    p.start()
    try:
        assert ready.wait(20)
        r = ShmPositionReader(3, key=int(key))
        got = r.read()
        assert np.allclose(got[0], [120.5, 240.25, 0.5]) and np.isnan(got[1]).all()
        assert got[2, 0] == 10.0 and np.isnan(got[2, 2])
        r.close()
    finally:
        done.set()
        p.join(20)


def test_missing_service_is_a_clear_error():
    with pytest.raises(PositionSourceError, match="does not exist"):
        ShmPositionReader(2, key=0x7A11E5)


class _Handler(BaseHTTPRequestHandler):
    payload = "[]"

    def do_GET(self):
        body = self.payload.encode()
        self.send_response(200 if self.path == "/centers" else 404)
        self.send_header("Content-Type", "application/json")
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


def test_http_centers_reader():
    server = HTTPServer(("127.0.0.1", 0), _Handler)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    try:
        url = f"http://127.0.0.1:{server.server_port}/centers"
        _Handler.payload = json.dumps([[100.0, 50.0, None], None, [1.5, 2.5, 3.0]])
        got = HttpPositionReader(3, url).read()
        assert got[0, :2].tolist() == [100.0, 50.0] and np.isnan(got[0, 2]) and np.isnan(got[1]).all()
        _Handler.payload = "not json"
        with pytest.raises(PositionSourceError, match="invalid JSON"):
            HttpPositionReader(3, url).read()
    finally:
        server.shutdown()
    with pytest.raises(PositionSourceError, match="unreachable"):
        HttpPositionReader(1, url, timeout=0.2).read()
