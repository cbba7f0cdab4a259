"""The one loop: every task through it writes the same log schema; what it reports of the edges
is what the edges measured; every exit path switches the outputs off and writes the log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from acouman.control.assembly import load_formation
from acouman.experiments.runs import load_run_config, run_task, simulate
from acouman.experiments.tasks import AssemblyRunConfig, TriangleRunConfig, build_task
from acouman.runtime.log import SCHEMA_VERSION, load_log
from acouman.simrig.edges import DirectEdges

#: what every task's log holds per period (the issue's schema)
PER_PERIOD = ["t", "phases", "phases_deg", "duties", "points", "amplitudes", "gradients", "reference", "measured",
              "true", "estimate", "poses", "u", "compute_s", "solve_ok", "generator_ok", "stage_s"]
ONCE = ["transducers", "periods", "complete", "outputs_off_at_exit"]  # and schema_version, checked by the reader


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("loop")
    cfgs = {"spheres": (load_run_config(None, objects=2, trajectory="hold", duration=1.0, generators="direct"), None),
            "triangles": (TriangleRunConfig(controller="lqr", trajectory="hold", duration=1.0, generators="direct"),
                          None),
            "assembly": (AssemblyRunConfig(duration=1.0, generators="direct"),
                         load_formation("examples/formations/four-triangles.toml"))}
    out = {}
    for task, (cfg, form) in cfgs.items():
        s = simulate(cfg, root / task, formation=form)
        out[task] = (s, *load_log(s["log"]))
    return out


@pytest.mark.parametrize("task, n, dims", [("spheres", 2, 2), ("triangles", 1, 3), ("assembly", 4, 3)])
def test_one_log_schema_for_every_task(logs, task, n, dims):
    s, a, config = logs[task]
    assert config["task"] == task and int(a["periods"]) == 25
    missing = [k for k in PER_PERIOD + ONCE if k not in a]
    assert not missing
    assert int(np.load(s["log"])["schema_version"]) == SCHEMA_VERSION
    for k in PER_PERIOD:
        assert a[k].shape[0] == 25, k
    assert a["phases"].shape == (25, 256) and a["phases_deg"].dtype == np.int16 and a["duties"].shape == (25, 256)
    assert np.array_equal(np.radians(a["phases_deg"].astype(float)), a["phases"])  # the log's phases are as sent
    assert set(np.unique(a["duties"])) <= {0, 180}
    assert a["points"].shape == (25, n, 3) and a["amplitudes"].shape == (25, n) and a["gradients"].shape == (25, n, 2)
    for k in ("reference", "measured", "true", "estimate"):
        assert a[k].shape == (25, n, dims), k
    assert a["poses"].shape == (25, n, 3)
    assert np.array_equal(a["poses"][:, :, :dims], a["measured"], equal_nan=True)
    assert json.loads(json.dumps(config))["period"] == 0.04
    assert s["task"] == task and s["outputs_off_at_exit"] is True


def test_the_assembly_log_also_holds_the_supervisors_state(logs):
    _, a, _ = logs["assembly"]
    assert a["slot"].shape == (25, 4) and a["stage"].shape == (25, 4) and a["goal"].shape == (25, 4, 3)
    assert "goal" not in logs["triangles"][1]


class _Edges(DirectEdges):
    """Direct edges that can fail to switch off, or fail at a given period."""

    def __init__(self, plant, camera, off_ok=True, fail_at=None, exc=RuntimeError):
        super().__init__(plant, camera)
        self.off_ok, self.fail_at, self.exc, self.k, self.offs = off_ok, fail_at, exc, 0, 0

    def apply(self, phases_deg, duties):
        if self.k == self.fail_at:
            raise self.exc("the board went away")
        self.k += 1
        return super().apply(phases_deg, duties)

    def off(self):
        self.offs += 1
        super().off()
        return self.off_ok


def _task(duration=1.0):
    cfg = TriangleRunConfig(controller="lqr", trajectory="hold", duration=duration, generators="direct")
    task = build_task(cfg)
    plant, camera = task.simulated_rig(np.random.default_rng(0))
    return task, plant, camera


def test_outputs_off_is_what_the_edges_measured(tmp_path):
    task, plant, camera = _task()
    edges = _Edges(plant, camera, off_ok=False)
    s = run_task(task, edges, tmp_path, where="test", array=plant.array)
    a, _ = load_log(tmp_path / "log.npz")
    assert edges.offs == 1 and s["outputs_off_at_exit"] is False and not bool(a["outputs_off_at_exit"])


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_an_exception_in_a_period_switches_off_and_keeps_log_and_summary(tmp_path, exc):
    task, plant, camera = _task()
    edges = _Edges(plant, camera, fail_at=10, exc=exc)
    with pytest.raises(exc):
        run_task(task, edges, tmp_path, where="test", array=plant.array)
    a, _ = load_log(tmp_path / "log.npz")
    s = json.loads((tmp_path / "summary.json").read_text())
    assert edges.offs == 1 and bool(a["outputs_off_at_exit"]) and not bool(a["complete"])
    assert len(a["t"]) == 10 and s["periods"] == 10 and s["complete"] is False


def test_a_controller_failure_switches_off(tmp_path):
    task, plant, camera = _task()
    edges = _Edges(plant, camera)
    step = task.controller.step
    calls = []

    def failing(measured, t):
        calls.append(t)
        if len(calls) == 5:
            raise ValueError("estimator diverged")
        return step(measured, t)

    task.controller.step = failing
    with pytest.raises(ValueError):
        run_task(task, edges, tmp_path, where="test", array=plant.array)
    assert edges.offs == 1 and not edges.duties.any() and len(load_log(tmp_path / "log.npz")[0]["t"]) == 4



def test_the_loop_keeps_compute_times_compactly_and_the_first_messages(tmp_path):
    """Each period's compute time is one double in an array (not a Python float in a list), the
    same values the log holds; of a message every period the loop keeps the first
    MESSAGES_KEPT and counts them all; the summary's figures are those of the logged periods."""
    import dataclasses
    from array import array

    from acouman.runtime.log import RunLog
    from acouman.runtime.loop import MESSAGES_KEPT, Loop

    task, plant, camera = _task(duration=1.6)  # 40 periods, a message in each
    shape = task.shaper.shape
    task.shaper.shape = lambda targets: dataclasses.replace(shape(targets), message="kept the last phases")
    log = RunLog(tmp_path / "log.npz", {"transducers": plant.array.positions}, {"task": task.name})
    loop = Loop(task.controller, task.shaper, DirectEdges(plant, camera), log)
    task.shaper.prepare()
    s = loop.run(task.periods).summary()
    a, _ = load_log(tmp_path / "log.npz")
    assert isinstance(loop.compute_s, array) and loop.compute_s.typecode == "d" and len(loop.compute_s) == 40
    assert np.array_equal(np.asarray(loop.compute_s), a["compute_s"])
    assert np.array_equal(loop.result.compute_s, a["compute_s"]) and loop.result.compute_s.dtype == np.float64
    c = a["compute_s"] * 1e3
    assert [s["compute_ms_p50"], s["compute_ms_p99"], s["compute_ms_max"]] == [
        float(np.percentile(c, 50)), float(np.percentile(c, 99)), float(c.max())]
    assert s["overruns"] == int(np.sum(a["compute_s"] > 0.040)) and s["periods"] == 40
    assert MESSAGES_KEPT < 40 and len(loop.messages) == MESSAGES_KEPT and loop.n_messages == 40
    assert s["n_messages"] == 40
    assert s["messages"] == [f"t={t:.2f}s: kept the last phases" for t in a["t"][:MESSAGES_KEPT]]

@pytest.mark.parametrize("task", ["spheres", "triangles", "assembly"])
def test_every_period_logs_the_time_of_each_stage(logs, task):
    from acouman.runtime.loop import STAGES

    _, a, config = logs[task]
    s = a["stage_s"]
    assert config["stages"] == list(STAGES) and s.shape == (25, len(STAGES))
    assert (s >= 0).all() and (s[:, STAGES.index("log")] > 0).all() and (s[:, STAGES.index("advance")] > 0).all()
    compute = s[:, : STAGES.index("send")].sum(axis=1)  # measure to quantise is what compute_s times
    assert np.allclose(compute, a["compute_s"], rtol=0, atol=1e-9)
    assert (s[:, STAGES.index("shape")] > 0).all()  # the compiled call quantises inside the shape stage


def test_bench_period_reports_every_stage(tmp_path, capsys):
    from acouman.cli import main
    from acouman.runtime.loop import STAGES

    out = tmp_path / "period.json"
    assert main(["bench", "period", "--task", "triangles", "--duration", "1", "--generators", "direct",
                 "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["task"] == "triangles" and list(d["stages"]) == list(STAGES)
    a, _ = load_log(d["log"])
    own = [STAGES.index(n) for n in STAGES if n != "advance"]
    assert d["period"]["max_ms"] == pytest.approx(a["stage_s"][:, own].sum(axis=1).max() * 1e3)
    shape = a["stage_s"][:, STAGES.index("shape")] * 1e3
    assert d["stages"]["shape"]["p99_ms"] == pytest.approx(np.percentile(shape, 99))
    assert d["period"]["p50_ms"] >= d["stages"]["shape"]["p50_ms"]
    compute = [STAGES.index(n) for n in ("measure", "estimate", "control", "shape", "quantise")]
    assert d["compute"]["p99_ms"] == pytest.approx(np.percentile(a["stage_s"][:, compute].sum(axis=1), 99) * 1e3)
    assert d["compute"]["p50_ms"] < d["period"]["p50_ms"]  # without the exchange and the log
    assert {"overruns", "realtime_factor"} <= set(d) and "period" in capsys.readouterr().out
    assert main(["bench", "period", "--duration", "0.5"]) == 2


def test_the_log_keeps_only_the_last_second_in_memory_and_writes_off_the_loop(tmp_path, monkeypatch):
    """record() hands a second's rows to the writer thread and keeps nothing older; the file
    at the end holds every period; the chunk files go once joined."""
    import threading

    from acouman.runtime import log as runlog

    main_thread = threading.get_ident()
    writers = set()
    save = runlog._save

    def spy(path, arrays, compressed):
        writers.add(threading.get_ident())
        return save(path, arrays, compressed)

    monkeypatch.setattr(runlog, "_save", spy)
    log = runlog.RunLog(tmp_path / "log.npz", {"transducers": np.zeros((4, 3))}, {"task": "test"}, flush_every=0.05)
    kept = 0
    for k in range(400):
        log.record(t=k * 0.04, x=np.full(3, k))
        kept = max(kept, len(log._rows["x"]))
        if k % 50 == 49:
            threading.Event().wait(0.06)  # a second of the log's time passes
    assert kept <= 51 and len(list(log.chunks.glob("chunk-*.npz"))) >= 6
    assert writers and main_thread not in writers  # every chunk written by the writer thread
    log.flush(complete=True)
    a, config = runlog.load_log(tmp_path / "log.npz")
    assert np.array_equal(a["x"][:, 0], np.arange(400)) and bool(a["complete"]) and not log.chunks.exists()
    for k in range(400, 460):  # periods after a flush join the ones before at the next
        log.record(t=k * 0.04, x=np.full(3, k))
        if k == 430:
            threading.Event().wait(0.06)
    log.flush(complete=True)
    a, _ = runlog.load_log(tmp_path / "log.npz")
    assert np.array_equal(a["x"][:, 0], np.arange(460)) and int(a["periods"]) == 460


def test_a_killed_run_leaves_its_log_up_to_the_last_second_and_no_orphan(tmp_path):
    """SIGKILL to ``acouman run``: the chunks written so far read as an incomplete log, and the
    emulated boards' process, a child of the killed one, exits by itself."""
    import os
    import signal
    import subprocess
    import sys
    import time

    p = subprocess.Popen([sys.executable, "-m", "acouman.cli", "run", "--unpaced", "--duration", "600",
                          "--out", str(tmp_path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    chunks = tmp_path / "log.npz.d"
    deadline = time.time() + 90
    while len(list(chunks.glob("chunk-*.npz"))) < 3 and time.time() < deadline:
        time.sleep(0.1)
    children = [int(c) for c in Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()]
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    a, config = load_log(tmp_path / "log.npz")
    assert config["task"] == "spheres" and bool(a["recovered"]) and not bool(a["complete"])
    assert len(a["t"]) >= 3 and np.array_equal(a["t"], np.arange(len(a["t"])) * 0.04)
    assert children
    deadline = time.time() + 20
    while any(Path(f"/proc/{c}").exists() and "zombie" not in Path(f"/proc/{c}/status").read_text()
              for c in children) and time.time() < deadline:
        time.sleep(0.2)
    alive = [c for c in children if Path(f"/proc/{c}").exists() and "zombie" not in Path(f"/proc/{c}/status").read_text()]
    survivors = {c: Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:200]
                 for c in alive}  # which child it was, for the message
    for c in alive:
        os.kill(c, signal.SIGKILL)
    assert not alive, f"children outlived the run by 20 s: {survivors}"


def test_a_paced_loop_keeps_the_clock_after_an_overrun(tmp_path):
    """A period that takes 100 ms: the ticker skips the grid points passed, the loop's time is
    the grid's (the reference moved on), the skipped periods are logged, and the estimator
    predicted across them (the plant moved on too)."""
    import time

    from acouman.runtime.ticker import Ticker

    task, plant, camera = _task(duration=1.0)
    step = task.controller.step
    calls = []

    def slow(measured, t):
        calls.append(t)
        if len(calls) == 10:
            time.sleep(0.1)
        return step(measured, t)

    task.controller.step = slow
    s = run_task(task, DirectEdges(plant, camera), tmp_path, where="test", array=plant.array,
                 ticker=Ticker(0.04))
    a, _ = load_log(tmp_path / "log.npz")
    k = np.rint(a["t"] / 0.04).astype(int)
    gaps = np.diff(k)
    assert gaps[9] >= 3 and (gaps[:9] == 1).all()  # period 9 overran: at least two grid points skipped
    assert a["missed"][10] == gaps[9] - 1 and a["missed"].sum() == s["missed_periods"] == (gaps - 1).sum()
    assert np.allclose(a["reference"], np.stack([task.controller.trajectory(t) for t in a["t"]]))
    assert (a["late_s"] >= 0).all() and (a["late_s"] < 0.04).mean() > 0.9  # each starts at its grid point
    assert s["overruns"] >= 1


def test_coasting_predicts_with_the_held_input_and_keeps_the_objects():
    """coast(k) is k periods of the predictor's time update with the last input held: the same
    as k steps without a detection, except that no object counts as missed."""
    from acouman.control.spheres import SphereController
    from acouman.control.trajectories import hold

    a, b = (SphereController(2, trajectory=hold(2)) for _ in range(2))
    y = np.array([[0.01, 0.0], [-0.01, 0.005]])
    for k in range(6):
        a.step(y, k * 0.04)
        b.step(y, k * 0.04)
    a.coast(3)
    u = b._last_u.copy()
    for _ in range(3):
        b.predictor.update(np.full((2, 2), np.nan))
        b.predictor.push_input(u)
    assert np.array_equal(a.predictor.xd, b.predictor.xd) and np.array_equal(a.predictor.u_hist, b.predictor.u_hist)
    assert (a.predictor.missed == 0).all() and (b.predictor.missed == 3).all()
    assert not np.allclose(a.predictor.xd, SphereController(2, trajectory=hold(2)).predictor.xd, equal_nan=True)


def test_json_output_is_always_valid_json():
    """NaN and infinities (a run shorter than the settling time, a gradient run's amplitudes)
    come out as null, which every JSON reader takes; numpy scalars as numbers."""
    from acouman.runtime.log import json_text

    text = json_text({"a": float("nan"), "b": np.float32("inf"), "c": [np.nan, 1.5], "d": np.int64(3),
                      "e": np.array([[1.0, np.nan]]), "f": np.bool_(True)})
    assert json.loads(text) == {"a": None, "b": None, "c": [None, 1.5], "d": 3, "e": [[1.0, None]], "f": True}
    assert "NaN" not in text and "Infinity" not in text


def test_the_loop_leaves_the_objects_made_before_it_out_of_the_collectors_scans():
    import gc

    from acouman.runtime.loop import _frozen_heap

    before = gc.get_freeze_count()
    with _frozen_heap():
        assert gc.get_freeze_count() > before + 1000  # modules, numpy, the package: frozen
    assert gc.get_freeze_count() == 0
