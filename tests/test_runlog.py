"""The run log's join at the end of a run: the file it streams is the one concatenating the
chunks in memory wrote, and it holds about one chunk in memory, not the log."""

from __future__ import annotations

import gc
import math
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np

from acouman.runtime.log import RunLog, load_log


def _old_join(base: dict[str, np.ndarray], folder: Path, rows: dict[str, list[np.ndarray]],
              meta: dict[str, np.ndarray], periods: int) -> dict[str, np.ndarray]:
    """The arrays the join wrote before it streamed: every chunk read and concatenated in
    memory after the periods of an earlier flush, then the rows still in memory, then the
    once-per-run arrays (written with ``np.savez_compressed``)."""
    arrays = dict(base)
    parts: dict[str, list[np.ndarray]] = {}
    for f in sorted(folder.glob("chunk-*.npz")):
        with np.load(f, allow_pickle=False) as d:
            for k in d.files:
                parts.setdefault(k, []).append(d[k])
    for k, v in {k: np.concatenate(v) for k, v in parts.items()}.items():
        arrays[k] = np.concatenate([arrays[k], v]) if k in arrays else v
    for k, v in rows.items():
        tail = np.stack(v)
        arrays[k] = np.concatenate([arrays[k], tail]) if k in arrays else tail
    arrays.update(meta)
    arrays["periods"] = np.array(periods)
    return arrays


def _assert_same_file(path: Path, want: dict[str, np.ndarray]) -> None:
    """``path`` is the file ``np.savez_compressed(**want)`` writes: the same members in the
    same order, each compressed, each with the same bytes (header and data) once inflated."""
    ref = path.with_name("reference.npz")
    np.savez_compressed(ref, **want)
    with zipfile.ZipFile(path) as got, zipfile.ZipFile(ref) as old:
        assert got.namelist() == old.namelist()
        for name in old.namelist():
            assert got.getinfo(name).compress_type == zipfile.ZIP_DEFLATED, name
            assert got.read(name) == old.read(name), name
    with np.load(path, allow_pickle=False) as d:
        for k, v in want.items():
            assert d[k].dtype == v.dtype and d[k].shape == v.shape, k
            assert np.array_equal(d[k], v, equal_nan=v.dtype.kind == "f"), k


def test_the_streamed_join_writes_what_concatenating_the_chunks_wrote(tmp_path):
    """Several chunks, periods still in memory, keys whose dtype changes between chunks (ints
    then floats, short then longer strings, int16 then int32 after a flush), NaN, 0-d and 2-d
    periods; then periods recorded after the flush, joined after the earlier ones. The chunks
    alone, as a killed run leaves them, read with load_log as their concatenation."""
    log = RunLog(tmp_path / "log.npz", {"transducers": np.arange(12.0).reshape(4, 3)},
                 {"task": "test", "gain": 0.5}, flush_every=math.inf)  # chunks handed off here, by hand
    rng = np.random.default_rng(3)

    def record(k: int) -> None:
        measured = rng.normal(0, 1e-3, (3, 2))
        if k % 7 == 0:
            measured[1] = np.nan  # a missed detection
        log.record(t=k * 0.04, phases=rng.uniform(0, 2 * np.pi, 8),
                   phases_deg=rng.integers(0, 360, 8).astype(np.int16), measured=measured, solve_ok=k % 5 != 0,
                   iterations=k % 4,
                   late_s=0 if k < 50 else k * 1e-4,  # Python ints in the first two chunks, floats after
                   stage=("hold" if k < 60 else "assemble") if k < 110 else "assemble-again",
                   level=np.int16(k) if k < 110 else np.int32(70_000 + k))
        if k % 25 == 24:
            log._hand_off()

    for k in range(110):  # four chunks of 25 and 10 periods in memory
        record(k)
    log._finish_writing()
    assert len(list(log.chunks.glob("chunk-*.npz"))) == 4 and len(log._rows["t"]) == 10
    recovered, _ = load_log(log.path)  # the chunks as a killed run leaves them, read the same way
    assert bool(recovered["recovered"]) and len(recovered["t"]) == 100
    chunks = _old_join({}, log.chunks, {}, {}, 0)
    for k in log._keys:
        assert recovered[k].dtype == chunks[k].dtype and recovered[k].shape == chunks[k].shape
        assert np.array_equal(recovered[k], chunks[k], equal_nan=chunks[k].dtype.kind == "f"), k
    want = _old_join({}, log.chunks, log._rows, log._meta(True), len(log))
    assert want["late_s"].dtype == np.float64 and want["stage"].dtype == np.dtype("<U8")  # the changes are there
    log.flush(complete=True)
    _assert_same_file(log.path, want)
    a, config = load_log(log.path)
    assert int(a["periods"]) == 110 and bool(a["complete"]) and config["gain"] == 0.5 and not log.chunks.exists()

    base = {k: want[k] for k in log._keys}  # what the log kept in memory for a later flush
    for k in range(110, 170):  # after the flush: two chunks and 20 periods in memory
        record(k)
    log._finish_writing()
    assert len(list(log.chunks.glob("chunk-*.npz"))) == 2 and len(log._rows["t"]) == 20
    want = _old_join(base, log.chunks, log._rows, log._meta(True), len(log))
    assert want["level"].dtype == np.int32 and want["stage"].dtype == np.dtype("<U14")
    log.flush(complete=True)
    _assert_same_file(log.path, want)
    a, _ = load_log(log.path)
    assert np.array_equal(a["t"], np.arange(170) * 0.04) and int(a["periods"]) == 170


def test_the_join_holds_about_one_chunk_in_memory_not_the_log(tmp_path):
    """240 chunks of 25 periods of a rig's log (256 phases, whole degrees and duties, two
    measured poses), written by the log's own writer thread; the allocations that Python and
    numpy trace during the join, at their peak, are bounded by one piece and zlib's state, not
    by the log; the same for a second flush, which reads the first one's periods back."""
    log = RunLog(tmp_path / "log.npz", {"transducers": np.zeros((256, 3))}, {"task": "test"}, flush_every=math.inf)
    rng = np.random.default_rng(0)

    def record(k0: int, n: int) -> None:
        for k in range(k0, k0 + n):
            log.record(t=k * 0.04, phases=rng.uniform(0, 2 * np.pi, 256),
                       phases_deg=rng.integers(0, 360, 256).astype(np.int16), duties=np.full(256, 511, np.int16),
                       measured=rng.normal(0, 1e-3, (2, 2)))
            if k % 25 == 24:
                log._hand_off()

    # one chunk: 25 periods x (256 x 8 + 256 x 2 + 256 x 2 + 8 + 4 x 8) bytes = 77,800 bytes, of
    # which its largest key (phases) is 25 x 256 x 8 = 51,200; the log, 240 chunks: 18.7 MB
    chunk = 25 * (256 * 8 + 256 * 2 + 256 * 2 + 8 + 4 * 8)
    whole = 240 * chunk
    # zlib's deflate state at the default level (zconf.h: (1 << (windowBits + 2)) + (1 << (memLevel
    # + 9)) bytes, windowBits 15, memLevel 8): 262,144 bytes, what any compressed write costs
    deflate = (1 << 17) + (1 << 17)
    # the join holds at once one key of one chunk as read (or a 64 KiB piece of the earlier log),
    # zlib's output for it, the offsets of the chunks' members (8 bytes a key and chunk) and
    # the parsed headers: 8 chunks' worth bounds that with room, and is 4 % of the log
    bound = deflate + 8 * chunk
    assert bound < whole / 20
    def flush_peak() -> int:
        log._finish_writing()  # every chunk on disk: what is traced is the join's
        assert len(list(log.chunks.glob("chunk-*.npz"))) == len(log) // 25 - joined
        gc.collect()
        tracemalloc.start()
        try:
            log.flush(complete=True)
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    joined = 0
    record(0, 240 * 25)
    peak = flush_peak()
    assert peak < bound, f"the join's peak traced allocation {peak:,} bytes (bound {bound:,}, log {whole:,})"
    joined = 240
    record(6000, 500)  # 20 more chunks, joined after the 240 read back from log.npz
    peak = flush_peak()
    assert peak < bound, f"the second join's peak traced allocation {peak:,} bytes (bound {bound:,})"
    a, _ = load_log(log.path)
    assert np.array_equal(a["t"], np.arange(6500) * 0.04) and a["phases"].shape == (6500, 256)
    assert (a["duties"] == 511).all() and a["phases_deg"].dtype == np.int16
