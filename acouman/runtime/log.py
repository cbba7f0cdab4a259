"""Run logs: one self-describing ``.npz`` per run in one schema for every task; :func:`load_log`
is the one reader.

During the run the periods go to disk in chunks, one file a second, written by a thread of
their own, so that a period costs the loop the same at minute 1 and at minute 600; at the end
the chunks are joined into the ``.npz``, key by key and chunk by chunk, so that the join holds
about one chunk in memory however long the run was. A run interrupted by a signal joins them
as it stops; one killed outright leaves them, and :func:`load_log` reads them.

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

import io
import json
import math
import os
import queue
import re
import shutil
import signal
import struct
import threading
import time
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib import format as npy_format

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
    the writer, joins the chunks into ``path`` (compressed, streamed: one chunk's key in memory
    at a time) and removes them. A run killed before that (SIGKILL, power) leaves its chunks,
    up to the last ``flush_every`` seconds; :func:`load_log` reads them as a log marked
    incomplete.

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
        self._joined = False  # whether ``path`` holds periods of an earlier flush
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

        The join streams: ``path`` is written key by key, each key's periods copied chunk by
        chunk (see :func:`_join`), so that it holds about one chunk's key in memory whatever
        the length of the run. Periods recorded after a flush join the earlier ones at the
        next: they are read back from ``path`` piece by piece.

        Raises
        ------
        LogWriteError
            When a file cannot be written (a full disk): the chunks written so far are kept,
            and the message names the file.
        """
        self.complete = complete or self.complete
        self._finish_writing()
        statics = {**self._meta(self.complete), "periods": np.array(self._n)}
        keys = [k for k in (self._keys or ()) if k not in statics]
        parts: list[_Part] = []
        if self._joined:
            parts.append(_JoinedLog(self.path, keys))
        if self.chunks.is_dir():
            parts.append(_ChunkFiles(self.chunks))
        if self._rows:
            parts.append(_Rows(self._rows))
        try:
            _join(self.path, parts, statics)
        except OSError as exc:
            kept = self._keep_tail()
            raise LogWriteError(f"cannot write the run log {self.path}: {exc.strerror or exc}"
                                + (f"; {kept} in {self.chunks}" if kept else "")) from None
        if self.chunks.is_dir():
            shutil.rmtree(self.chunks, ignore_errors=True)
        # ``path`` now holds every period: later ones start a new chunk series and are joined
        # after these, read back from ``path``, at the next flush
        self._joined = self._n > 0
        self._rows, self._chunk = {}, 0
        return self.path

    def _finish_writing(self) -> None:
        """Wait for the writer thread to write every chunk handed to it, and stop it.

        Raises
        ------
        LogWriteError
            If it could not write one (the message names the file).
        """
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        if self._error is not None:
            raise LogWriteError(f"cannot write the run log: {self._error}; the periods written so far are in "
                                f"{self.chunks}")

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
    """The periods of a run's chunk files, joined in order (the static arrays not included):
    each key's array made at its final size and filled chunk by chunk."""
    parts: list[_Part] = [_ChunkFiles(folder)]
    out = {}
    for key, col in _columns(parts).items():
        a = np.empty((col.rows, *col.shape), col.dtype)
        r = 0
        for piece in parts[0].pieces(key):
            a[r: r + len(piece)] = piece
            r += len(piece)
        out[key] = a
    return out


# ---------------------------------------------------------------------------- the streaming join
#: the chunk files of a run (``chunk-NNNNNN.npz``; their ``.tmp`` names while being written are not)
_CHUNK_NAME = re.compile(r"chunk-(\d+)\.npz")
#: bytes of one piece of a key read back from a compressed log (the earlier periods at a later flush):
#: about one chunk's largest key (a second of 256 phases, 51,200 bytes)
_PIECE = 1 << 16


@dataclass
class _Column:
    """What the joined log holds under one per-period key: the dtype the old concatenation
    would give (the promotion of every part's), one period's shape and the number of periods."""

    dtype: np.dtype
    shape: tuple[int, ...]
    rows: int


class _Part:
    """Periods of a run in one place (the earlier log, the chunk files, the rows still in
    memory), read as columns: :meth:`scan` adds each key's dtype, shape and number of rows to
    ``columns`` without reading the data, :meth:`pieces` gives one key's periods in order, a
    bounded piece at a time."""

    keys: list[str]

    def scan(self, columns: dict[str, _Column], skip: set[str]) -> None:
        raise NotImplementedError

    def pieces(self, key: str) -> Iterator[np.ndarray]:
        raise NotImplementedError


def _add(columns: dict[str, _Column], key: str, dtype: np.dtype, shape: tuple[int, ...], where: Path | str) -> None:
    """Add one part's array of ``key`` (``shape``: periods first) to ``columns``; a
    ``ValueError`` where its periods' shape differs from the earlier parts' (as
    ``np.concatenate`` raises)."""
    if dtype.hasobject:
        raise ValueError(f"{where}: {key!r} holds Python objects")
    if not shape:
        raise ValueError(f"{where}: {key!r} has no period axis")
    col = columns.get(key)
    if col is None:
        columns[key] = _Column(dtype, shape[1:], shape[0])
        return
    if shape[1:] != col.shape:
        raise ValueError(f"{where}: the periods of {key!r} have the shape {shape[1:]}, the earlier ones {col.shape}")
    col.dtype = np.promote_types(col.dtype, dtype)
    col.rows += shape[0]


def _columns(parts: list[_Part], skip: frozenset[str] = frozenset()) -> dict[str, _Column]:
    """The columns of the joined log, in the first part's order, the keys in ``skip`` left
    out (once-per-run names, which win as they did when the joined arrays were a dict); every
    part with periods must hold the same keys."""
    columns: dict[str, _Column] = {}
    for part in parts:
        part.scan(columns, skip)
    for part in parts:
        keys = set(part.keys) - skip
        if keys and keys != set(columns):
            raise ValueError(f"log parts hold different keys: {sorted(keys ^ set(columns))}")
    return columns


#: the ``.npy`` headers parsed so far, by their bytes: a run's chunks repeat a few (one per key
#: and number of periods in a chunk), and parsing one (``ast.literal_eval``) leaves garbage
#: cycles that only the collector frees
_HEADERS: dict[bytes, tuple[np.dtype, tuple[int, ...], bool]] = {}


def _npy_header(fh: Any) -> tuple[np.dtype, tuple[int, ...], bool]:
    """dtype, shape and Fortran order of the ``.npy`` data starting at ``fh``'s position; the
    position is left at the first byte of the data."""
    start = fh.read(8)  # the magic string and the version
    if len(start) != 8 or start[:6] != npy_format.MAGIC_PREFIX or start[6] not in (1, 2):
        raise ValueError(f"not an npy header of version 1.0 or 2.0 (a run log's): {start!r}")
    size = fh.read(2 if start[6] == 1 else 4)
    raw = start + size + fh.read(int.from_bytes(size, "little"))
    header = _HEADERS.get(raw)
    if header is None:
        b = io.BytesIO(raw)
        version = npy_format.read_magic(b)
        read = npy_format.read_array_header_1_0 if version == (1, 0) else npy_format.read_array_header_2_0
        shape, fortran, dtype = read(b)
        header = np.dtype(dtype), tuple(int(n) for n in shape), bool(fortran)
        if len(_HEADERS) >= 1024:
            _HEADERS.clear()
        _HEADERS[raw] = header
    return header


def _write_npy_header(out: Any, dtype: np.dtype, shape: tuple[int, ...]) -> None:
    """The header :func:`numpy.lib.format.write_array` writes for a C-ordered array of
    ``dtype`` and ``shape`` (version 1.0, or 2.0 when 1.0 cannot hold it)."""
    d = {"descr": npy_format.dtype_to_descr(dtype), "fortran_order": False, "shape": tuple(int(n) for n in shape)}
    try:
        npy_format.write_array_header_1_0(out, d)
    except ValueError:
        npy_format.write_array_header_2_0(out, d)


class _ChunkFiles(_Part):
    """The chunk files of ``folder``, in the order of their numbers. :meth:`scan` opens each
    once and keeps where each key's member starts in it (8 bytes a key and chunk, with the
    chunk's number); :meth:`pieces` reads one key of one chunk at a time from there."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        numbers = (int(m.group(1)) for e in os.scandir(folder) if (m := _CHUNK_NAME.fullmatch(e.name)))
        self.numbers = np.sort(np.fromiter(numbers, np.int64))
        self.keys = []
        self._offsets = np.zeros((len(self.numbers), 0), np.int64)

    def _path(self, number: int) -> str:
        # a str, not a Path: pathlib interns each name, which grows the interpreter's table of
        # interned strings by one a chunk
        return os.path.join(self.folder, f"chunk-{number:06d}.npz")

    @staticmethod
    def _member(fh: Any, offset: int, path: str) -> tuple[np.dtype, tuple[int, ...], bool]:
        """The ``.npy`` header of the stored member whose local header starts at ``offset``;
        ``fh`` left at its data."""
        fh.seek(offset)
        local = fh.read(30)
        if len(local) != 30 or local[:4] != b"PK\x03\x04":
            raise zipfile.BadZipFile(f"{path}: no zip member at byte {offset}")
        method, = struct.unpack_from("<H", local, 8)
        if method != zipfile.ZIP_STORED:
            raise zipfile.BadZipFile(f"{path}: a compressed member (chunks are written uncompressed)")
        name_len, extra_len = struct.unpack_from("<HH", local, 26)
        fh.seek(offset + 30 + name_len + extra_len)
        return _npy_header(fh)

    def scan(self, columns: dict[str, _Column], skip: set[str]) -> None:
        for c, number in enumerate(self.numbers):
            path = self._path(int(number))
            with open(path, "rb") as fh:
                with zipfile.ZipFile(fh) as zf:
                    infos = zf.infolist()
                names = [info.filename.removesuffix(".npy") for info in infos]
                if c == 0:
                    self.keys = names
                    self._offsets = np.zeros((len(self.numbers), len(names)), np.int64)
                elif sorted(names) != sorted(self.keys):
                    raise ValueError(f"{path}: keys {sorted(names)}, the first chunk's {sorted(self.keys)}")
                for info, name in zip(infos, names):
                    self._offsets[c, self.keys.index(name)] = info.header_offset
                    if name not in skip:
                        dtype, shape, _ = self._member(fh, info.header_offset, path)
                        _add(columns, name, dtype, shape, path)

    def pieces(self, key: str) -> Iterator[np.ndarray]:
        j = self.keys.index(key)
        for c, number in enumerate(self.numbers):
            path = self._path(int(number))
            with open(path, "rb") as fh:
                dtype, shape, fortran = self._member(fh, int(self._offsets[c, j]), path)
                count = math.prod(shape)
                if count and dtype.itemsize:
                    a = np.fromfile(fh, dtype=dtype, count=count)
                else:
                    a = np.empty(count, dtype)
            if a.size != count:
                raise ValueError(f"{path}: {key!r} is cut short ({a.size} of {count} values)")
            yield a.reshape(shape[::-1]).T if fortran else a.reshape(shape)


class _JoinedLog(_Part):
    """The per-period ``keys`` of a joined log (written by an earlier flush), read back
    through its compression in pieces of at most :data:`_PIECE` bytes."""

    def __init__(self, path: Path, keys: list[str]) -> None:
        self.path, self.keys = path, list(keys)

    def scan(self, columns: dict[str, _Column], skip: set[str]) -> None:
        with zipfile.ZipFile(self.path) as zf:
            for key in self.keys:
                if key in skip:
                    continue
                with zf.open(key + ".npy") as member:
                    dtype, shape, _ = _npy_header(member)
                _add(columns, key, dtype, shape, self.path)

    def pieces(self, key: str) -> Iterator[np.ndarray]:
        with zipfile.ZipFile(self.path) as zf, zf.open(key + ".npy") as member:
            dtype, shape, fortran = _npy_header(member)
            if fortran:
                raise ValueError(f"{self.path}: {key!r} is in Fortran order (a joined log never is)")
            row = math.prod(shape[1:]) * dtype.itemsize
            if row == 0:
                yield np.empty(shape, dtype)
                return
            step = max(1, _PIECE // row)
            for start in range(0, shape[0], step):
                n = min(step, shape[0] - start)
                data = member.read(n * row)
                if len(data) != n * row:
                    raise ValueError(f"{self.path}: {key!r} is cut short")
                yield np.frombuffer(data, dtype).reshape(n, *shape[1:])


class _Rows(_Part):
    """The periods still in memory (the last ``flush_every`` seconds), one array per key."""

    def __init__(self, rows: dict[str, list[np.ndarray]]) -> None:
        self.arrays = {k: np.stack(v) for k, v in rows.items()}
        self.keys = list(self.arrays)

    def scan(self, columns: dict[str, _Column], skip: set[str]) -> None:
        for key, a in self.arrays.items():
            if key not in skip:
                _add(columns, key, a.dtype, a.shape, "the periods in memory")

    def pieces(self, key: str) -> Iterator[np.ndarray]:
        yield self.arrays[key]


def _join(path: Path, parts: list[_Part], statics: dict[str, Any]) -> None:
    """Write the joined log ``path`` (atomically, as :func:`_save`): the per-period keys of
    ``parts`` joined in order, then ``statics``, in the file ``np.savez_compressed`` writes for
    the joined arrays (the same members, headers, bytes and compression).

    It streams: each key's member is opened in the archive, its header written for the final
    shape, then every part's periods of that key copied into it a piece at a time (a chunk's
    key, or :data:`_PIECE` bytes of an earlier log), cast to the dtype that concatenating them
    would give. What it holds at once is one piece (twice when it is cast), zlib's state and
    the chunks' offsets, not the log.
    """
    columns = _columns(parts, frozenset(statics))
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh, \
                zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
            for key, col in columns.items():
                with zf.open(key + ".npy", "w", force_zip64=True) as out:
                    _write_npy_header(out, col.dtype, (col.rows, *col.shape))
                    rows = 0
                    for part in parts:
                        for piece in part.pieces(key):
                            piece = np.ascontiguousarray(piece, dtype=col.dtype)
                            rows += len(piece)
                            if piece.nbytes:
                                out.write(piece.reshape(-1).view(np.uint8))
                    if rows != col.rows:
                        raise ValueError(f"{key!r}: {rows} periods read, {col.rows} expected")
            for key, value in statics.items():
                with zf.open(key + ".npy", "w", force_zip64=True) as out:
                    npy_format.write_array(out, np.asanyarray(value))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
