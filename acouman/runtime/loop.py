"""The control loop of every task, on the rig as on the simulated rig: measure, estimate,
control, shape the field, quantise, send, log, advance. Only the edges differ."""

from __future__ import annotations

import contextlib

import time
from array import array
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..control.targets import Controller
from ..errors import GeneratorError
from ..models import CONTROL_PERIOD
from ..phases import degrees_to_phases
from ..shaping import FieldShaper, FieldTargets
from .edges import Edges
from .log import LogWriteError, RunLog, sigterm_as_interrupt
from .operator import OperatorPort, PointTarget, Snapshot
from .ticker import Ticker

__all__ = ["Loop", "LoopResult", "STAGES", "MESSAGES_KEPT"]

#: how many of a run's shaping messages the loop keeps (the first ones; every one is counted):
#: a run whose solves fail every period would otherwise keep a string a period
MESSAGES_KEPT = 20


def _point_targets(point: PointTarget, u: np.ndarray) -> FieldTargets:
    """The operator's pressure point instead of the controller's targets (object 0's row)."""
    return FieldTargets("amplitude", np.array([0]), np.array([[point.x, point.y, point.z]]),
                        np.array([point.amplitude]), None, np.zeros_like(u))

#: The stages of one period, timed every period and logged as ``stage_s`` (T, 8) in this order.
#: ``compute`` (what ``compute_s`` logs) is measure to quantise; ``advance`` is the simulated
#: plant's step (nothing on a real rig), outside the period's own work.
STAGES = ("measure", "estimate", "control", "shape", "quantise", "send", "log", "advance")


@dataclass
class LoopResult:
    """What a run of the loop did, as measured.

    ``overruns`` counts the periods whose compute took longer than the period, plus, when
    paced, the deadlines the ticker found already past; ``missed_periods`` the grid points a
    paced loop skipped after them (its time follows the clock: the reference moves on and the
    estimator predicts across them). ``failed_periods`` are periods that
    some generator board did not acknowledge (the plant kept the previous phases),
    ``first_failed_s`` the time of the first of them, ``solve_failures`` the periods that kept
    their last phases. ``outputs_off`` is what :meth:`Edges.off` measured at the end.
    ``messages`` are the first :data:`MESSAGES_KEPT` of the shaper's messages, ``n_messages``
    how many there were (None: as many as ``messages``).
    """

    periods: int
    planned: int
    complete: bool
    compute_s: np.ndarray
    overruns: int
    failed_periods: int
    solve_failures: int
    missed_periods: int
    outputs_off: bool
    wall_s: float
    messages: list[str] = field(default_factory=list)
    first_failed_s: float | None = None
    n_messages: int | None = None

    @property
    def realtime_factor(self) -> float:
        """Simulated (or rig) seconds per wall-clock second."""
        return self.periods * CONTROL_PERIOD / self.wall_s if self.wall_s > 0 else float("nan")

    def summary(self) -> dict:
        """Compute-time percentiles and counts for a run's summary."""
        c = self.compute_s * 1e3
        pct = (lambda q: float(np.percentile(c, q))) if c.size else (lambda q: None)
        return {"periods": self.periods, "complete": self.complete, "compute_ms_p50": pct(50),
                "compute_ms_p99": pct(99), "compute_ms_max": float(c.max()) if c.size else None,
                "overruns": self.overruns, "missed_periods": self.missed_periods,
                "failed_periods": self.failed_periods, "first_failed_period_s": self.first_failed_s,
                "solve_failures": self.solve_failures, "outputs_off_at_exit": self.outputs_off,
                "realtime_factor": self.realtime_factor, "wall_time_s": self.wall_s,
                "messages": self.messages[:MESSAGES_KEPT],
                "n_messages": len(self.messages) if self.n_messages is None else self.n_messages}


@contextlib.contextmanager
def _frozen_heap():
    """While the loop runs, the objects made before it (modules, models, tables, buffers: a
    few hundred thousand) are left out of the garbage collector's scans (``gc.freeze``), so
    that a full collection walks only what the periods made: it took milliseconds at a time
    when it walked them all."""
    import gc

    gc.freeze()  # no full collection first (70 ms here): start-up garbage is held until the run ends
    try:
        yield
    finally:
        gc.unfreeze()


class Loop:
    """One fixed-rate loop for every task.

    Parameters
    ----------
    controller : Controller
        Spheres, triangles or assembly: measured poses in, :class:`~acouman.shaping.FieldTargets` out.
    shaper : FieldShaper
        Makes the field the targets ask for (LM or sub-apertures).
    edges : Edges
        The rig's or the simulated rig's.
    log : RunLog
        Every period is recorded here, in one schema for every task.
    period : float
        s (40 ms).
    ticker : Ticker, optional
        Paces the loop in real time; None runs as fast as it can (the simulated rig).
    operator : OperatorPort, optional
        A console's commands, emergency stop and snapshots (:mod:`acouman.runtime.operator`):
        commands run at the start of a period, the emergency stop is checked again just
        before sending, and one snapshot is published after each period.
    """

    def __init__(self, controller: Controller, shaper: FieldShaper, edges: Edges, log: RunLog,
                 period: float = CONTROL_PERIOD, ticker: Ticker | None = None,
                 operator: OperatorPort | None = None) -> None:
        self.controller, self.shaper, self.edges, self.log = controller, shaper, edges, log
        self.operator = operator
        self._record: dict = {}
        self._u: np.ndarray | None = None
        self._phases_deg = np.zeros(shaper.array.n)
        self.period = period
        self.ticker = ticker
        self.k = 0
        #: each period's compute time, s: 8 bytes a period (a list of floats took 32)
        self.compute_s = array("d")
        self.overruns = 0
        self.failed_periods = 0
        self.first_failed_s: float | None = None
        self.solve_failures = 0
        self.missed_periods = 0
        self._failed_in_a_row = 0
        self._grid: int | None = None
        #: the first :data:`MESSAGES_KEPT` messages of the shaper, and how many there were
        self.messages: list[str] = []
        self.n_messages = 0
        #: what the last :meth:`run` did; set on every exit, an interrupted one included
        self.result: LoopResult | None = None
        n = controller.n
        self._nan_truth = np.full((n, controller.pose_dims), np.nan)

    def step(self) -> None:
        """One control period."""
        op = self.operator
        if op is not None:
            op.begin(self)  # the operator's commands, between periods, never during one
        c = self.controller
        if self.ticker is not None:  # the loop's time is the clock's grid point
            grid, late = self.ticker.k, max(0.0, self.ticker.lateness())
        else:
            grid, late = self.k, 0.0
        missed = grid - (self._grid + 1 if self._grid is not None else 0)
        if missed > 0:  # grid points skipped after an overrun: the world went on, the estimate follows
            for _ in range(missed):
                self.edges.advance(self.period)
            c.coast(missed)
            self.missed_periods += missed
        self._grid = grid
        t = grid * self.period
        if op is not None and op.estopped:
            self._off_period(c, op, t, late, missed)
            return
        clock = time.perf_counter
        t0 = clock()
        measured = self.edges.measure()
        t1 = clock()
        targets = c.step(measured, t)
        if op is not None and op.point is not None:
            targets = _point_targets(op.point, targets.u)
        self.edges.command(targets.u)
        t2 = clock()
        res = self.shaper.shape(targets)
        t3 = clock()
        compute = t3 - t0
        duties = res.duties
        if op is not None and op.estopped:  # requested during this period's compute
            duties = np.zeros_like(duties)
        acked = self.edges.apply(res.phases_deg, duties)
        if op is not None and op.estopped and acked:
            op.sent_off()
        t4 = clock()
        est = min(c.estimate_s, t2 - t1)
        # the row is completed after it is recorded (log and advance are timed then); the log
        # keeps the array itself, so the row it writes at the end holds every stage
        stages = np.array([t1 - t0, est, t2 - t1 - est, t3 - t2 - res.quantise_s, res.quantise_s, t4 - t3, 0.0, 0.0])
        self.compute_s.append(compute)
        if compute > self.period:
            self.overruns += 1
        if not acked:
            self._failed(t)
            self._failed_in_a_row += 1
        else:
            self._failed_in_a_row = 0
        if not res.ok:
            self.solve_failures += 1
        if res.message:
            self.n_messages += 1
            if len(self.messages) < MESSAGES_KEPT:
                self.messages.append(f"t={t:.2f}s: {res.message}")
        truth = self.edges.truth()
        rec = c.record()
        points, amps, grads = targets.per_object(c.n)
        poses = np.full((c.n, 3), np.nan)
        poses[:, : measured.shape[1]] = measured
        self.log.record(
            t=t, phases=degrees_to_phases(res.phases_deg), phases_deg=res.phases_deg.astype(np.int16),
            duties=np.asarray(duties).astype(np.int16), points=points, amplitudes=amps, gradients=grads,
            reference=c.reference, measured=measured, poses=poses,
            true=self._nan_truth if truth is None else truth, estimate=c.estimate, u=targets.u,
            compute_s=compute, solve_ok=res.ok, solve_iterations=res.iterations, generator_ok=acked,
            stage_s=stages, late_s=late, missed=max(missed, 0), **rec)
        self._phases_deg, self._u = res.phases_deg, targets.u
        if op is not None:
            self._record = rec
            op.publish(self._snapshot(c, t, measured, truth, points, amps, compute, acked, res.phases_deg, duties,
                                      op))
        self.k += 1  # the period is logged: it counts, even if advancing is interrupted (Ctrl-C)
        t5 = clock()
        self.edges.advance(self.period)
        stages[6:] = (t5 - t4, clock() - t5)
        limit = self.edges.stop_after_failed
        if limit is not None and self._failed_in_a_row >= limit:
            raise GeneratorError(f"{self._failed_in_a_row} periods in a row not acknowledged by every generator "
                                 "board: the run stops with every output off")

    def _failed(self, t: float) -> None:
        """A period some board did not acknowledge: counted, and the first one's time kept."""
        self.failed_periods += 1
        if self.first_failed_s is None:
            self.first_failed_s = t

    def _snapshot(self, c: Controller, t: float, measured: np.ndarray, truth: np.ndarray | None,
                  points: np.ndarray, amps: np.ndarray, compute: float, acked: bool, phases_deg: np.ndarray,
                  duties: np.ndarray, op: OperatorPort) -> Snapshot:
        """The period for the console: small arrays copied (at most 256 phases)."""
        bus = getattr(self.edges, "bus", None)
        held = getattr(getattr(c, "trajectory", None), "held", None)
        return Snapshot(k=self.k, t=t, wall=time.monotonic(), measured=np.array(measured, float),
                        estimate=np.array(c.estimate, float), reference=np.array(c.reference, float),
                        truth=None if truth is None else np.array(truth, float), points=points, amplitudes=amps,
                        compute_s=compute, period_s=self.period, acked=bool(acked),
                        boards_failed=list(bus.failed_by_board) if bus is not None else [],
                        phases_deg=np.array(phases_deg, np.int16), duties_on=int(np.count_nonzero(duties)),
                        estopped=op.estopped, overruns=self.overruns + (self.ticker.overruns if self.ticker else 0),
                        mode="point" if op.point is not None else getattr(getattr(c, "config", None), "mode", ""),
                        held=np.zeros(c.n, bool) if held is None else held.copy(),
                        second=None if "second_point" not in self._record else np.array(self._record["second_point"],
                                                                                       float))

    def _off_period(self, c: Controller, op: OperatorPort, t: float, late: float, missed: int) -> None:
        """A period under the emergency stop: measured, every output sent off, logged; neither
        the controller nor the shaper is called, so nothing they do can keep an output on."""
        clock = time.perf_counter
        t0 = clock()
        measured = self.edges.measure()
        duties = np.zeros(self.shaper.array.n, np.int16)
        phases_deg = np.asarray(self._phases_deg).copy()
        t1 = clock()
        acked = self.edges.apply(phases_deg, duties)
        if acked:
            op.sent_off()
        t2 = clock()
        self.compute_s.append(t1 - t0)  # the measurement: nothing else is computed
        if not acked:
            self._failed(t)
        n = c.n
        u = np.zeros((n, 2)) if self._u is None else np.zeros_like(self._u)
        poses = np.full((n, 3), np.nan)
        poses[:, : measured.shape[1]] = measured
        truth = self.edges.truth()
        nan3 = np.full((n, 3), np.nan)
        self.log.record(
            t=t, phases=degrees_to_phases(phases_deg), phases_deg=phases_deg.astype(np.int16), duties=duties,
            points=nan3, amplitudes=np.full(n, np.nan), gradients=np.full((n, 2), np.nan),
            reference=np.array(c.reference, float), measured=measured, poses=poses,
            true=self._nan_truth if truth is None else truth, estimate=np.array(c.estimate, float), u=u,
            compute_s=t1 - t0, solve_ok=True, solve_iterations=0, generator_ok=acked,
            stage_s=np.array([t1 - t0, 0, 0, 0, 0, t2 - t1, 0, 0.0]), late_s=late, missed=max(missed, 0),
            **{k: np.asarray(v).copy() for k, v in self._record.items()})
        op.publish(self._snapshot(c, t, measured, truth, nan3, np.full(n, np.nan), t1 - t0, acked, phases_deg, duties,
                                  op))
        self.k += 1  # logged: it counts
        self.edges.advance(self.period)

    def run(self, periods: int, progress: Callable[[int], None] | None = None,
            until: Callable[[], bool] | None = None) -> LoopResult:
        """Run up to ``periods`` periods (fewer when ``until()`` turns true after a period).

        SIGTERM acts as Ctrl-C; on every exit the outputs are switched off through the edges,
        the measured outcome is logged as ``outputs_off_at_exit``, and the log is written.
        """
        from threadpoolctl import threadpool_limits

        stopped = False
        outputs_off = False
        t_wall = time.perf_counter()
        try:
            # The loop's matrices are small (at most 256 x 48): a second BLAS thread only adds
            # synchronisation (measured 20 % slower here), and on the rig the core is shared.
            with sigterm_as_interrupt(), threadpool_limits(limits=1, user_api="blas"), _frozen_heap():
                if self.ticker is not None:
                    self.ticker.start()
                for _ in range(periods):
                    self.step()
                    if progress is not None:
                        progress(1)
                    if until is not None and until():
                        stopped = True
                        break
                    if self.operator is not None and self.operator.stop_requested:
                        stopped = True
                        break
                    if self.ticker is not None:
                        self.ticker.wait()
        finally:
            try:
                outputs_off = bool(self.edges.off())
            finally:
                complete = stopped or self.k >= periods
                self.log.static["outputs_off_at_exit"] = np.array(outputs_off)
                try:
                    self.log.flush(complete=complete)
                except LogWriteError as exc:  # a full disk: say what the outputs did, in the same line
                    raise LogWriteError(f"{exc}; outputs off at exit (measured): {outputs_off}") from None
                overruns = self.overruns + (self.ticker.overruns if self.ticker is not None else 0)
                self.result = LoopResult(self.k, periods, complete, np.array(self.compute_s, dtype=float),
                                         overruns, self.failed_periods, self.solve_failures, self.missed_periods,
                                         outputs_off, time.perf_counter() - t_wall, list(self.messages),
                                         self.first_failed_s, self.n_messages)
        return self.result
