"""Run logs: one self-describing ``.npz`` per run in one schema for every task; :func:`load_log`
is the one reader.

During the run the periods go to disk in chunks, one file a second, written by a thread of
their own, so that a period costs the loop the same at minute 1 and at minute 600; at the end
the chunks are joined into the ``.npz``. A run interrupted by a signal joins them as it stops;
one killed outright leaves them, and :func:`load_log` reads them.

Every period records ``t`` (s), ``phases`` (rad, as sent), ``phases_deg`` (whole degrees),
``duties``, ``points`` (n, 3), ``amplitudes`` (n,), ``gradients`` (n, 2), ``reference``,
``measured``, ``true`` and ``estimate`` (n, 2 for balls, n, 3 x y theta for planar objects;
``true`` NaN on a real rig), ``poses`` (n, 3: the measured poses with their angle, NaN where
the source gives none), ``u`` (the controller's inputs), ``compute_s``, ``solve_ok``,
``solve_iterations``, ``generator_ok``, ``stage_s`` (the time of each of
:data:`acouman.runtime.loop.STAGES`), ``late_s`` (how late after its grid point the period
started, paced runs) and ``missed`` (grid points skipped before it), and a task's own values (assembly: ``goal``,
``slot``, ``stage``). Once per run: ``transducers``, ``config`` (JSON, with ``task``),
``schema_version``, ``periods``, ``complete`` and ``outputs_off_at_exit`` (as measured).
"""

from __future__ import annotations

import json
import math
import os
import queue
import shutil
import signal
import threading
import time
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import AcoumanError, InputError

__all__ = ["RunLog", "LogWriteError", "load_log", "sigterm_as_interrupt", "json_text", "json_safe", "SCHEMA_VERSION"]

#: Version of the log layout above; :func:`load_log` refuses logs of another.
SCHEMA_VERSION = 1


class LogWriteError(AcoumanError):
    """A run log cannot be written (a full disk, a read-only folder); the message names the file."""


class RunLog:
    """Collects per-period records and writes them to ``path``, at a cost to the loop that does
    not grow with the run.

    During the run every ``flush_every`` seconds the periods recorded since the last hand-off
    go, as they are, to a writer thread, which writes them as one chunk file
    ``<path>.d/chunk-NNNNNN.npz`` (numpy's own format, written to a temporary name and renamed),
    next to ``<path>.d/meta.npz`` with the static arrays and the configuration. The loop's
    thread only appends to lists and hands a reference over. :meth:`flush` at the end waits for
    the writer, joins the chunks into ``path`` (compressed) and removes them. A run killed
    before that (SIGKILL, power) leaves its chunks, up to the last ``flush_every`` seconds;
    :func:`load_log` reads them as a log marked incomplete.

    Parameters
    ----------
    path : path
        The ``.npz`` file.
    static : dict of arrays
        Arrays written once (``transducers``...).
    config : dict
        The configuration of the run, stored as JSON text under ``config``.
    flush_every : float
        Seconds of wall time between hand-offs of a chunk to the writer.
    """

    def __init__(self, path: str | Path, static: dict[str, np.ndarray], config: dict[str, Any],
                 flush_every: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.chunks = self.path.with_name(self.path.name + ".d")
        self.static = {k: np.asarray(v) for k, v in static.items()}
        self.config = config
        self.flush_every = float(flush_every)
        self.complete = False
        self._keys: tuple[str, ...] | None = None
        self._rows: dict[str, list[np.ndarray]] = {}
        self._base: dict[str, np.ndarray] = {}
        self._n = 0
        self._chunk = 0
        self._last = time.monotonic()
        self._queue: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._error: str | None = None

    def __len__(self) -> int:
        return self._n

    def record(self, **values: Any) -> None:
        """Append one period; every period must give the same keys. Arrays are kept as given
        (not copied) until their chunk is written: a caller may complete a row after recording
        it, before the next :meth:`record`.

        Raises
        ------
        LogWriteError
            Once the writer could not write a chunk (a full disk): the run stops rather than
            go on unlogged; the chunks written so far stay readable by :func:`load_log`.
        """
        if self._error is not None:
            raise LogWriteError(f"cannot write the run log: {self._error}; the periods written so far are in "
                                f"{self.chunks}")
        if self._keys is None:
            self._keys = tuple(values)
        elif set(values) != set(self._keys):
            missing = set(self._keys) ^ set(values)
            raise ValueError(f"log record keys differ from earlier periods: {sorted(missing)}")
        if self._rows and time.monotonic() - self._last >= self.flush_every:
            self._hand_off()  # the rows so far are complete: the previous period has ended
        for k, v in values.items():
            self._rows.setdefault(k, []).append(np.asarray(v))
        self._n += 1

    def _hand_off(self) -> None:
        self._last = time.monotonic()
        if not self._rows:
            return
        if self._thread is None:
            self.chunks.mkdir(parents=True, exist_ok=True)
            self._queue.put(("meta", self._meta(complete=False)))
            self._thread = threading.Thread(target=self._write, name="acouman-log", daemon=True)
            self._thread.start()
        self._queue.put((f"chunk-{self._chunk:06d}", self._rows))
        self._chunk += 1
        self._rows = {}

    def _meta(self, complete: bool) -> dict[str, np.ndarray]:
        return {**self.static, "config": np.array(json_text(self.config)),
                "schema_version": np.array(SCHEMA_VERSION), "complete": np.array(complete)}

    def _write(self) -> None:
        """The writer thread: one file per item, until the end marker."""
        while True:
            item = self._queue.get()
            if item is None:
                return
            name, data = item
            if self._error is not None:
                continue
            arrays = data if name == "meta" else {k: np.stack(v) for k, v in data.items()}
            try:
                _save(self.chunks / f"{name}.npz", arrays, compressed=False)
            except OSError as exc:
                self._error = f"{self.chunks / name}.npz: {exc.strerror or exc}"

    def flush(self, complete: bool = False) -> Path:
        """End of the run: every record written, the chunks joined into ``path``.

        Raises
        ------
        LogWriteError
            When a file cannot be written (a full disk): the chunks written so far are kept,
            and the message names the file.
        """
        self.complete = complete or self.complete
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        if self._error is not None:
            raise LogWriteError(f"cannot write the run log: {self._error}; the periods written so far are in "
                                f"{self.chunks}")
        arrays = dict(self._base)  # the periods of an earlier flush
        for k, v in (_read_chunks(self.chunks) if self.chunks.is_dir() else {}).items():
            arrays[k] = np.concatenate([arrays[k], v]) if k in arrays else v
        for k, v in self._rows.items():
            tail = np.stack(v)
            arrays[k] = np.concatenate([arrays[k], tail]) if k in arrays else tail
        arrays.update(self._meta(self.complete))
        arrays["periods"] = np.array(self._n)
        try:
            _save(self.path, arrays, compressed=True)
        except OSError as exc:
            kept = self._keep_tail()
            raise LogWriteError(f"cannot write the run log {self.path}: {exc.strerror or exc}"
                                + (f"; {kept} in {self.chunks}" if kept else "")) from None
        if self.chunks.is_dir():
            shutil.rmtree(self.chunks, ignore_errors=True)
        # the log now holds every row: later rows start a new chunk series after these arrays
        # (kept whole: a list of one array per period cost 1.8 million objects after an hour)
        self._base = {k: arrays[k] for k in (self._keys or ()) if k in arrays}
        self._rows, self._chunk = {}, 0
        return self.path


    def _keep_tail(self) -> str:
        """After the joined log could not be written: the periods still in memory as one more
        chunk (a small file, where the large join did not fit), so that :func:`load_log` reads
        every period. What is on disk, for the message ('' when nothing is)."""
        try:
            if not self.chunks.is_dir():
                self.chunks.mkdir(parents=True)
                _save(self.chunks / "meta.npz", self._meta(complete=False), compressed=False)
            if self._rows:
                _save(self.chunks / f"chunk-{self._chunk:06d}.npz", {k: np.stack(v) for k, v in self._rows.items()},
                      compressed=False)
            return "every period is"
        except OSError:
            return "the periods written so far are" if (self.chunks / "meta.npz").is_file() else ""


def _save(path: Path, arrays: dict[str, np.ndarray], compressed: bool) -> None:
    """Write ``arrays`` atomically: to a temporary name, then renamed."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            (np.savez_compressed if compressed else np.savez)(fh, **arrays)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def _read_chunks(folder: Path) -> dict[str, np.ndarray]:
    """The periods of a run's chunk files, joined in order (the static arrays not included)."""
    parts: dict[str, list[np.ndarray]] = {}
    for f in sorted(folder.glob("chunk-*.npz")):
        with np.load(f, allow_pickle=False) as d:
            for k in d.files:
                parts.setdefault(k, []).append(d[k])
    return {k: np.concatenate(v) for k, v in parts.items()}


def json_safe(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None and numpy values as Python ones: valid JSON."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def json_text(obj: Any, indent: int | None = None) -> str:
    """``obj`` as JSON text that every JSON reader takes: NaN and infinities as null."""
    return json.dumps(json_safe(obj), indent=indent, allow_nan=False)


def load_log(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays of a run log and its configuration, for every task.

    Raises
    ------
    InputError
        If the file is missing, not a run log, or of another schema version.
    """
    p = Path(path)
    chunks = p.with_name(p.name + ".d")
    if not p.is_file() and (chunks / "meta.npz").is_file():
        return _recover(p, chunks)
    if not p.is_file():
        raise InputError(f"run log {str(p)!r} does not exist")
    if not zipfile.is_zipfile(p):
        raise InputError(f"{p}: not a run log (not an .npz archive)")
    try:
        with np.load(p, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{p}: not a readable run log ({type(exc).__name__}: {exc})") from None
    if "config" not in arrays or "t" not in arrays:
        raise InputError(f"{p}: not a run log (no config or t)")
    version = _version(arrays.pop("schema_version", 0))
    if version != SCHEMA_VERSION:
        raise InputError(f"{p}: log schema version {version}, this acouman reads version {SCHEMA_VERSION}")
    return arrays, _config(arrays.pop("config"), p)


def _config(value: np.ndarray, path: Path) -> dict[str, Any]:
    """The configuration a log stores as JSON text; an :class:`InputError` naming ``path`` when it is not."""
    try:
        config = json.loads(str(value))
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: the log's configuration is not JSON: {exc}") from None
    if not isinstance(config, dict):
        raise InputError(f"{path}: the log's configuration is not a JSON object")
    return config


def _version(value: Any) -> int | str:
    """The schema version stored in a log, or what was stored there when it is not one integer."""
    v = np.asarray(value)
    if v.shape == () and np.issubdtype(v.dtype, np.integer):
        return int(v)
    return repr(v.tolist())[:20]


def _recover(path: Path, chunks: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The log of a run that ended before joining its chunks (killed): what was written, marked
    incomplete, the outputs' state at the end unknown (False)."""
    try:
        with np.load(chunks / "meta.npz", allow_pickle=False) as d:
            meta = {k: d[k] for k in d.files}
        arrays = _read_chunks(chunks)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{chunks}: the chunks of the run log {path} cannot be read ({exc})") from None
    version = _version(meta.pop("schema_version", 0))
    if version != SCHEMA_VERSION:
        raise InputError(f"{chunks}: log schema version {version}, this acouman reads version {SCHEMA_VERSION}")
    if "config" not in meta:
        raise InputError(f"{chunks}: not the chunks of a run log (no config)")
    config = _config(meta.pop("config"), chunks / "meta.npz")
    if "t" not in arrays:
        raise InputError(f"{chunks}: the run log {path} holds no period (the run stopped before its first chunk "
                         "was written)")
    arrays.update(meta)
    n = len(arrays["t"])
    arrays.update({"periods": np.array(n), "complete": np.array(False), "outputs_off_at_exit": np.array(False),
                   "recovered": np.array(True)})
    return arrays, config


@contextmanager
def sigterm_as_interrupt():
    """Within the block SIGTERM raises KeyboardInterrupt("SIGTERM"), so that every ``finally``
    (outputs off, log written) runs as on Ctrl-C; the previous handler is restored after."""
    previous = signal.getsignal(signal.SIGTERM)

    def on_term(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
