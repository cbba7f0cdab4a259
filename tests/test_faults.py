"""Serial faults: the emulator's per-byte line faults, random byte streams into the protocol's
parser model and into an emulated board, random fault schedules for the driver on real
pseudo-terminals, and the fault benchmark (a short version of the 20,000-period one)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from acouman.errors import InputError
from acouman.runtime import protocol as P
from acouman.runtime.emulator import HIT_CORRUPT, Faults, GeneratorEmulator, parse_faults
from acouman.runtime.generators import GeneratorBus


# ------------------------------------------------------------------ a reference parser
def reference_parse(stream: bytes) -> tuple[list[tuple[int, bytes]], int | None]:
    """The firmware's parser written out plainly: the frames with a good CRC it accepts
    (code, data), and where it ends (None at a frame boundary, else bytes still needed)."""
    accepted: list[tuple[int, bytes]] = []
    i, n = 0, len(stream)
    while i < n:
        code = stream[i]
        i += 1
        if code not in P.DATA_LENGTH:
            continue
        need = P.DATA_LENGTH[code] + 1
        if n - i < need:
            return accepted, need - (n - i)
        body = stream[i:i + need]
        i += need
        if P.crc8(bytes([code]) + body[:-1]) == body[-1]:
            accepted.append((code, bytes(body[:-1])))
    return accepted, None


def test_reference_parser_agrees_with_the_protocol():
    fr = P.frame(P.SET_PHASES, P.pack9(list(range(64))))
    assert reference_parse(fr) == ([(P.SET_PHASES, fr[1:-1])], None)
    assert reference_parse(fr[:-3]) == ([], 3)
    assert reference_parse(b"\x55" + P.frame(P.INQUIRE)) == ([(P.INQUIRE, b"")], None)


# ------------------------------------------------------------------ fault syntax
def test_fault_syntax():
    f = parse_faults("byte_lost=0.001, byte_corrupt=0.002,lost=0.1", seed=4)
    assert (f.byte_lost, f.byte_corrupt, f.lost, f.corrupt, f.seed) == (0.001, 0.002, 0.1, 0.0, 4)
    for bad, msg in [("byte_lost=2", "between 0 and 1"), ("nope=0.1", "unknown fault"), ("lost", "KEY=P"),
                     ("lost=x", "not a number"), ("lost=nan", "between 0 and 1"),
                     ("lost=0.6,corrupt=0.6", "more than 1")]:
        with pytest.raises(InputError, match=msg):
            parse_faults(bad)


@pytest.mark.parametrize("faults", ["byte_lost=2", "bogus=0.1"])
def test_emulate_generators_refuses_bad_faults_in_one_line(faults):
    r = subprocess.run([sys.executable, "-m", "acouman.cli", "emulate-generators", "--faults", faults,
                        "--duration", "0.1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def _feed(emu: GeneratorEmulator, board: int, data: bytes, settle: float = 2.0) -> None:
    """Write ``data`` to a board's port and wait until it has taken every byte from its line
    and its parser has taken them from its FIFO (at most ``settle`` seconds)."""
    fd = os.open(emu.paths[board], os.O_RDWR | os.O_NOCTTY)
    try:
        import tty

        tty.setraw(fd)
        before = emu.received[board]
        os.write(fd, data)
        t_end = time.monotonic() + settle
        def busy() -> bool:
            return emu.received[board] < before + len(data) or bool(emu._buffers[board])

        while busy() and time.monotonic() < t_end:
            time.sleep(0.002)
        time.sleep(0.05)  # (the last byte taken handled)
    finally:
        os.close(fd)


def test_per_byte_faults_are_seeded_per_board_and_counted():
    """The same bytes with the same seed meet the same faults on a board's line, whatever
    chunks the board reads them in (4096 bytes, 333, one at a time, as when it keeps up with
    the host on a loaded machine) and although it replies to most of them; another seed, or
    another board, meets others; each fault kind happens at about its probability."""
    data = bytes(range(256)) * 40  # 10240 bytes of which most are invalid codes (each answered)
    runs = []
    for seed, board, read_size in [(3, 1, 4096), (3, 1, 333), (3, 1, 1), (3, 0, 4096), (4, 1, 4096)]:
        faults = Faults(byte_lost=0.02, byte_corrupt=0.03, seed=seed)
        with GeneratorEmulator(2, chained=False, faults=faults, read_size=read_size) as emu:
            _feed(emu, board, data, settle=20.0)
            assert emu.received[board] == len(data)  # every byte taken
            st_ = emu.states[board]
            runs.append((st_.bytes_lost, st_.bytes_corrupted, list(st_.applied_info),
                         [(ph, du) for _, ph, du in st_.applied]))
            assert emu.received[1 - board] == emu.states[1 - board].bytes_lost == 0  # (it received nothing)
    assert runs[0] == runs[1] == runs[2]
    assert runs[0][:2] != runs[3][:2] and runs[0][:2] != runs[4][:2]
    lost, corrupted = runs[0][:2]
    assert 0.015 * len(data) < lost < 0.025 * len(data) and 0.024 * len(data) < corrupted < 0.036 * len(data)


# ------------------------------------------------------------------ random byte streams
STREAMS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def byte_streams(draw) -> bytes:
    """Random bytes with valid frames, frames with a byte lost or flipped, and stray codes."""
    parts = []
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["random", "frame", "lost", "flipped", "code"]))
        if kind == "random":
            parts.append(draw(st.binary(max_size=120)))
        elif kind == "code":
            parts.append(bytes([draw(st.sampled_from(sorted(P.DATA_LENGTH)))]))
        else:
            code = draw(st.sampled_from([P.SET_PHASES, P.SET_DUTIES, P.INQUIRE]))
            fr = bytearray(P.frame(code, draw(st.binary(min_size=P.DATA_LENGTH[code], max_size=P.DATA_LENGTH[code]))))
            if kind == "lost":
                del fr[draw(st.integers(0, len(fr) - 1))]
            elif kind == "flipped":
                fr[draw(st.integers(0, len(fr) - 1))] ^= 1 << draw(st.integers(0, 7))
            parts.append(bytes(fr))
    return b"".join(parts)


def _burst_completes_no_frame(sent: bytes) -> None:
    """The burst's guarantee for ``sent`` (from a frame boundary): with none or any one byte
    lost, in ``sent`` or in the burst, a board accepts no frame inside the burst and ends at a
    frame boundary."""
    burst = P.resync_burst(sent)
    assert all(b in P.FILLERS for b in burst)
    whole = sent + burst
    variants = [whole] + [whole[:i] + whole[i + 1:] for i in range(len(whole))]
    for k, variant in enumerate(variants):
        lost = k - 1  # -1: nothing lost
        before, _ = reference_parse(variant[:len(sent) - (0 <= lost < len(sent))])
        after, end = reference_parse(variant)
        assert after == before, f"byte {lost} lost: a frame completed by the burst passed its CRC"
        assert end is None, f"byte {lost} lost: the board is left inside a frame"


@STREAMS
@given(byte_streams())
def test_resync_burst_completes_no_frame_a_board_may_hold(sent):
    """For any bytes sent from a frame boundary, with none or any one of them lost (or one of
    the burst's), a board that then receives the resynchronisation burst accepts no frame
    inside the burst and ends at a frame boundary."""
    _burst_completes_no_frame(sent)


@STREAMS
@given(byte_streams(), byte_streams())
def test_hypotheses_fold_in_any_split(first, second):
    """Following the parser over ``first`` then ``second`` is following it over both: the
    driver folds what it sent into the hypotheses and keeps only the bytes since, and the
    burst it then chooses is the one chosen from the whole stream."""
    folded = P.BOUNDARY.after(first)
    assert folded.after(second) == P.BOUNDARY.after(first + second)
    assert P.resync_burst(second, start=folded) == P.resync_burst(first + second)


@STREAMS
@given(st.binary(max_size=300))
def test_parser_states_are_those_of_the_reference_parser(sent):
    """parser_states is exactly the set of mid-frame states of the reference parser over the
    stream and over the stream with any one byte lost."""
    want = set()
    for variant in [sent] + [sent[:i] + sent[i + 1:] for i in range(len(sent))]:
        _, end = reference_parse(variant)
        if end is not None:
            want.add(end)
    assert {need for _, need in P.parser_states(sent)} == want


def test_fillers_survive_one_bit_flip_as_invalid_codes():
    for b in P.FILLERS:
        assert b not in P.DATA_LENGTH and all(b ^ (1 << k) not in P.DATA_LENGTH for k in range(8))


@pytest.fixture(scope="module")
def board():
    """One standalone emulated board (with a second, untouched) for the stream tests."""
    with GeneratorEmulator(2, chained=False) as emu:
        yield emu


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(byte_streams())
def test_an_emulated_board_applies_exactly_the_good_frames_of_any_stream(board, sent):
    """Any byte stream into an emulated board over its pseudo-terminal: it never crashes, it
    applies exactly the phase and duty frames with a good CRC that the firmware's parser finds
    (never a frame whose CRC fails), and a resynchronisation burst then an inquiry bring it
    back: the inquiry is answered."""
    st_ = board.states[0]
    n0 = len(st_.applied)
    _feed(board, 0, sent)
    accepted, end = reference_parse(sent)
    applied = st_.applied[n0:]
    want = [c for c, _ in accepted if c in (P.SET_PHASES, P.SET_DUTIES)]
    assert len(applied) == len(want)
    for (code, data), (_, ph, du) in zip([a for a in accepted if a[0] in (P.SET_PHASES, P.SET_DUTIES)], applied):
        assert (ph if code == P.SET_PHASES else du) == tuple(P.unpack9(data))
    fd = os.open(board.paths[0], os.O_RDWR | os.O_NOCTTY)
    try:
        import select
        import tty

        tty.setraw(fd)
        while select.select([fd], [], [], 0.02)[0]:
            os.read(fd, 4096)  # the replies to the stream
        os.write(fd, P.resync_burst(sent) + P.frame(P.INQUIRE))
        replies = b""
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end and not (replies and replies[-1] == 0xF4):
            if select.select([fd], [], [], 0.05)[0]:
                replies += os.read(fd, 4096)
        assert replies[-1:] == b"\xf4", "the board did not come back to a frame boundary"
    finally:
        os.close(fd)
    assert board._threads[0].is_alive()


# ------------------------------------------------------------------ the driver, random schedules
@st.composite
def schedules(draw) -> dict[int, dict[int, int]]:
    """Per board, single line faults (a byte lost or one bit flipped) at random places, at
    most one in any 400 bytes (a frame, its resynchronisation and its second try)."""
    plan: dict[int, dict[int, int]] = {}
    for b in range(4):
        at = draw(st.integers(0, 200))
        faults: dict[int, int] = {}
        for _ in range(draw(st.integers(0, 6))):
            faults[at] = draw(st.sampled_from([-1, 0, 1, 2, 3, 4, 5, 6, 7]))
            at += draw(st.integers(400, 900))
        plan[b] = faults
    return plan


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(schedules(), st.booleans(), st.integers(0, 2**32 - 1))
def test_random_fault_schedules_never_apply_a_wrong_frame(plan, chained, seed):
    """The driver against four emulated boards on pseudo-terminals, with single line faults
    anywhere (in frames, code bytes, resynchronisation bursts, inquiries): no board ever
    applies a frame that was not sent, with a trigger no triggered period carries data of
    another period, and once the faults are over every period is acknowledged again."""
    rng = np.random.default_rng(seed)
    with GeneratorEmulator(4, chained=chained) as emu:
        bus = GeneratorBus(emu.paths, trigger=emu.trigger if chained else None, attempts=3)
        try:
            bus.off()
            bus.discover()
            plan_start = list(emu.received)
            emu.schedule = {b: {k + plan_start[b]: f for k, f in p.items()} for b, p in plan.items()}
            sent, triggered = [], []
            for k in range(45):
                ph = rng.integers(0, 360, 256)
                t0 = emu.triggers
                rep = bus.send(ph, np.full(256, 180))
                sent.append(ph)
                if chained and rep.ok:
                    assert emu.triggers == t0 + 1
                    drive = np.concatenate([o[0] for o in emu.outputs()])
                    assert np.array_equal(drive, ph), f"period {k}: a triggered period with other data"
                    triggered.append(k)
            emu.schedule = {}
            last = rng.integers(0, 360, 256)
            assert bus.send(last, np.full(256, 180)).ok  # back in step once the faults are over
            sent.append(last)
        finally:
            bus.close()
        for b, st_ in enumerate(emu.states):
            known = {tuple(s[64 * b:64 * (b + 1)].tolist()) for s in sent} | {(0,) * 64}
            for (_, ph, _), (_, hits) in zip(st_.applied, st_.applied_info):
                assert ph in known, f"board {b} applied a frame never sent (faults {hits})"
        reached = sum(sum(1 for k in p if k + plan_start[b] < emu.received[b]) for b, p in plan.items())
        assert sum(s.bytes_lost + s.bytes_corrupted for s in emu.states) == reached  # the faults happened


def test_a_flipped_bit_is_seen_by_the_crc_and_marked():
    """A scheduled bit flip in a phase frame: the board refuses the frame (bad CRC reply), the
    driver resends it, and the board applies only the frame as sent."""
    with GeneratorEmulator(4, chained=False) as emu:
        bus = GeneratorBus(emu.paths)
        try:
            bus.off()
            bus.discover()
            assert bus.send(np.zeros(256), np.full(256, 180)).ok  # duties on: the next period sends phases only
            emu.schedule = {2: {emu.received[2] + 30: 5}}
            ph = np.arange(256) % 360
            assert bus.send(ph, np.full(256, 180)).attempts[2] == 2
            assert emu.states[2].frames_bad >= 1 and emu.states[2].bytes_corrupted == 1
            assert emu.outputs()[2][0] == list(ph[128:192])
            assert all(h & HIT_CORRUPT == 0 for _, h in emu.states[2].applied_info)
        finally:
            bus.close()


# ------------------------------------------------------------------ the fault benchmark
@pytest.mark.slow
@pytest.mark.parametrize("chained", [False, True])
def test_fault_benchmark_short(tmp_path, chained):
    """A few hundred periods of `acouman bench faults` (the real driver against the emulator
    in another process): at 0.05 % lost and 0.05 % corrupted bytes no wrong frame is applied,
    nine periods in ten are acknowledged and applied, and every board is switched off."""
    from acouman.experiments.reliability import bench_faults

    res = bench_faults(400, 0.0005, 0.0005, chained=chained, seed=1, folder=tmp_path)
    assert sum(res["bytes_lost"]) > 20 and sum(res["bytes_corrupted"]) > 20  # the faults happened
    assert res["wrong"] == 0 and res["triggered_wrong"] == 0 and res["other_period"] == 0
    assert res["acknowledged_share"] >= 0.9 and res["applied_share"] >= 0.9
    assert res["periods_applied"] >= res["acknowledged"] - (0 if chained else 5)
    assert res["outputs_off_per_board"] == [True] * 4
    if chained:
        assert res["triggered"] == res["acknowledged"]


def test_check_applications_finds_wrong_and_stale_frames():
    """The benchmark's check can fail: a frame never sent, and in chained mode a triggered
    period that carries another period's data, are both counted."""
    from acouman.experiments.reliability import check_applications

    rng = np.random.default_rng(0)
    ph = rng.integers(0, 360, (3, 256)).astype(np.int16)
    du = np.full((3, 256), 180, np.int16)
    rec = {}
    for b in range(4):
        sl = slice(64 * b, 64 * (b + 1))
        rec[f"board{b}_phases"] = ph[:, sl].copy()
        rec[f"board{b}_duties"] = du[:, sl].copy()
        rec[f"board{b}_t"] = np.arange(3.0)
        rec[f"board{b}_trigger"] = np.arange(3)
        rec[f"board{b}_faults"] = np.zeros(3, np.int8)
    ok = check_applications(rec, ph, du, triggered=[0, 1, 2])
    assert ok["wrong"] == 0 and ok["triggered_wrong"] == 0 and ok["periods_applied"] == 3
    rec["board1_phases"][1, 5] += 1  # a frame never sent, two bytes of it corrupted on the line
    rec["board1_faults"][1] = 1 | 2 << 4
    rec["board2_phases"][2] = ph[1, 128:192]  # period 2 triggered with period 1's data on board 2
    bad = check_applications(rec, ph, du, triggered=[0, 1, 2])
    assert bad["wrong"] == 1 and bad["wrong_corrupted"] == 1 and bad["other_period"] == 1
    assert bad["triggered_wrong"] == 2


# ------------------------------------------------------------------ the soak
@pytest.mark.slow
@pytest.mark.parametrize("extra", [["--faults", "byte_lost=0.0005,byte_corrupt=0.0005"], ["--chained"]])
def test_a_short_soak(tmp_path, extra):
    """`acouman bench soak` for 6 s: a paced rig run against emulated boards in another process
    and poses from shared memory written by another process; its report adds up: every
    period ran, every frame the boards applied was a logged period's, the outputs were
    measured off at the end, the log is on disk and the memory was sampled."""
    import json

    r = subprocess.run([sys.executable, "-m", "acouman.cli", "bench", "soak", "--minutes", "0.1", "--out",
                        str(tmp_path), "--json", *extra], capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["periods"] == res["planned"] == 150 and res["complete"] is True and res["error"] is None
    assert res["wrong_frames"] == 0 and res["applications"] >= 4 * 100
    assert res["outputs_off_at_exit"] is True and res["generators"]["outputs_off_per_board"] == [True] * 4
    assert res["wall_s"] >= 6.0  # paced
    assert res["log_bytes"] == (tmp_path / "run" / "log.npz").stat().st_size > 0
    assert res["rss_start_bytes"] > 0 and len(res["rss_samples"]) >= 2
    assert res["generators"]["mode"] == ("triggered" if "--chained" in extra else "standalone")
    assert isinstance(res["overruns"], int) and res["failed_periods"] <= 30


@pytest.mark.parametrize("argv, message", [
    (["faults", "--lost", "2"], "--lost must be a per-byte probability"),
    (["faults", "--corrupt", "x"], "not a number"),
    (["faults", "--periods", "0"], "--periods must be at least 1"),
    (["faults", "--budget", "0.5"], "--budget"),
    (["soak", "--minutes", "0"], "--minutes"),
    (["soak", "--minutes", "1", "--faults", "bogus=1"], "unknown fault"),
])
def test_bench_faults_and_soak_refuse_bad_input_in_one_line(argv, message, capsys):
    from acouman.cli import main

    assert main(["bench", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


#: Found by the property test above (a random search in CI): three phase frames (the first with
#: a bad CRC), 222 bytes. With byte 159 (a data byte of the third frame) lost, the board waits
#: for one more byte and expects 0x07 as its CRC. The burst was chosen from the last 200 bytes
#: only, parsed as if byte 22 (a data byte of the first frame) were a frame boundary: that
#: parse never holds the state, and the burst began with 0x07, the first filler.
BURST_COUNTEREXAMPLE = b'\x01\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x01\x82\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x01\x82\x01\x0e\x00\x10\x01\xb5\x00\x7f\xdeo\xf8\x9e\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00o'


def test_resync_burst_known_counterexample():
    """The counterexample's board state is among those followed from the boundary (and not in
    a parse of its last 200 bytes), the burst fails it, and the burst's guarantee holds."""
    lost = BURST_COUNTEREXAMPLE[:159] + BURST_COUNTEREXAMPLE[160:]
    assert reference_parse(lost)[1] == 1 and P.crc8(lost[148:]) == 0x07
    assert (0x07, 1) in P.parser_states(BURST_COUNTEREXAMPLE)
    assert (0x07, 1) not in P.parser_states(BURST_COUNTEREXAMPLE[-200:])
    assert P.resync_burst(BURST_COUNTEREXAMPLE)[0] != 0x07
    _burst_completes_no_frame(BURST_COUNTEREXAMPLE)


def test_the_driver_follows_a_boards_parser_past_what_it_keeps():
    """Five good phase frames, then the counterexample, written by the driver with no reply
    taken (more than the 400 bytes it keeps): its burst is the one chosen from the whole stream
    from the boundary, and it fails the frame the counterexample's lost byte leaves open."""
    frames = b"".join(P.frame(P.SET_PHASES, P.pack9([k * 7 % 361] * 64)) for k in range(5))
    stream = frames + BURST_COUNTEREXAMPLE
    with GeneratorEmulator(1, chained=False) as emu:
        bus = GeneratorBus(emu.paths, n_transducers=64)
        try:
            bus._at_boundary(0)
            bus._write(0, frames)
            bus._write(0, BURST_COUNTEREXAMPLE)
            assert len(bus._since_boundary[0]) < len(stream)  # (the older bytes were folded in)
            burst = bus._burst(0)
        finally:
            bus.close()
    assert burst == P.resync_burst(stream) and burst[0] != 0x07
    _burst_completes_no_frame(stream)

