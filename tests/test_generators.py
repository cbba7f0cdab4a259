"""The generators' protocol, the driver over real pseudo-terminal serial ports, the emulator."""


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acouman.errors import InputError
from acouman.runtime import protocol as P
from acouman.runtime.emulator import Faults, GeneratorEmulator
from acouman.runtime.generators import BoardMap, GeneratorBus, GeneratorError


def test_crc_check_value_and_frames():
    assert P.crc8(b"123456789") == 0xF4
    fr = P.frame(P.INQUIRE)
    assert fr == bytes([0x08, P.crc8(b"\x08")])
    with pytest.raises(Exception, match="72 data bytes"):
        P.frame(P.SET_PHASES, b"\x00")


def test_nine_bit_packing_round_trip_and_layout():
    vals = list(range(0, 64 * 5, 5))
    data = P.pack9(vals)
    assert len(data) == 72 and P.unpack9(data) == vals
    one = P.pack9([360] + [0] * 63)  # channel 0 first, MSB first: 360 = 0b101101000
    assert one[0] == 0b10110100 and one[1] == 0b00000000


# ------------------------------------------------------------------ properties of the protocol
PROPERTY = settings(max_examples=200, deadline=None)
NINE_BIT = st.lists(st.integers(0, 511), min_size=P.CHANNELS, max_size=P.CHANNELS)


@PROPERTY
@given(NINE_BIT)
def test_any_64_nine_bit_values_round_trip(vals):
    data = P.pack9(vals)
    assert len(data) == 72 and P.unpack9(data) == vals


@PROPERTY
@given(st.binary(min_size=72, max_size=72))
def test_any_72_bytes_are_64_nine_bit_values(data):
    """pack9 and unpack9 are inverse bijections: every 72-byte payload a board may receive is
    64 values in 0..511, and packing them gives the same bytes."""
    vals = P.unpack9(data)
    assert len(vals) == 64 and all(0 <= v <= 511 for v in vals) and P.pack9(vals) == data


@PROPERTY
@given(NINE_BIT, st.integers(0, P.CHANNELS - 1), st.integers(512, 1 << 16) | st.integers(-(1 << 16), -1))
def test_a_value_outside_nine_bits_is_refused(vals, i, bad):
    vals[i] = bad
    with pytest.raises(InputError, match="9-bit"):
        P.pack9(vals)


@PROPERTY
@given(st.sampled_from(sorted(P.DATA_LENGTH)), st.data())
def test_a_frame_is_code_data_crc_and_its_crc_catches_any_one_bit_error(code, data):
    body = data.draw(st.binary(min_size=P.DATA_LENGTH[code], max_size=P.DATA_LENGTH[code]))
    fr = P.frame(code, body)
    assert fr[0] == code and fr[1:-1] == body and len(fr) == len(body) + 2
    assert P.crc8(fr) == 0  # CRC-8/SMBUS (no reflection, no final XOR) of a frame with its CRC
    bit = data.draw(st.integers(0, 8 * len(fr) - 1))
    bad = bytearray(fr)
    bad[bit // 8] ^= 1 << (bit % 8)
    assert P.crc8(bytes(bad[:-1])) != bad[-1]  # what a board checks: the flipped bit is seen


@PROPERTY
@given(st.integers(0, 255), st.binary(max_size=80))
def test_frame_refuses_unknown_codes_and_wrong_lengths(code, body):
    if code in P.DATA_LENGTH and len(body) == P.DATA_LENGTH[code]:
        assert len(P.frame(code, body)) == len(body) + 2
    else:
        with pytest.raises(InputError, match="unknown command code|data bytes"):
            P.frame(code, body)


def test_board_map_default():
    m = BoardMap.default(256)
    assert (m.board[70], m.channel[70]) == (1, 6)
    parts = m.split(np.arange(256), 4, -1)
    assert parts[3][63] == 255


def test_discovery_and_invalid_code_behaviour():
    with GeneratorEmulator(4) as emu:
        bus = GeneratorBus(emu.paths, trigger=emu.trigger)
        try:
            assert bus.discover() == 0 and all(s.synced for s in emu.states)
            r = bus._exchange(1, b"\x55")  # not a code: answered at once with low nibble 8
            assert P.reply_kind(r) == P.R_INVALID
            assert emu.outputs()[0][1] == [0] * 64  # power-up state: every output off
        finally:
            bus.close()


@pytest.mark.slow
def test_driver_against_emulator_with_faults_2000_periods():
    """5 % lost bytes and 5 % corrupted bytes: every period is applied on all boards or marked
    failed, no board ever applies data of a period other than the one it was sent, and the
    loop keeps its 40 ms budget."""
    rng = np.random.default_rng(3)
    with GeneratorEmulator(4, chained=True, faults=Faults(lost=0.05, corrupt=0.05, seed=7)) as emu:
        bus = GeneratorBus(emu.paths, trigger=emu.trigger, attempts=4)
        try:
            bus.discover()
            sent, ok, times = [], [], []
            for k in range(2000):
                ph = rng.integers(0, 360, 256)
                rep = bus.send(ph, np.full(256, 180))
                sent.append(ph)
                ok.append(rep.ok)
                times.append(rep.seconds)
                if rep.ok:
                    drive = np.concatenate([o[0] for o in emu.outputs()])
                    assert np.array_equal(drive, ph), f"period {k}: boards drive other phases than sent"
            # every application recorded by any board is one period's data for that board
            by_board = [{tuple(s[b * 64:(b + 1) * 64].tolist()) for s in sent} for b in range(4)]
            for b, state in enumerate(emu.states):
                for _, phases, _ in state.applied:
                    assert phases in by_board[b] or phases == tuple([0] * 64)
            good = np.mean(ok)
            assert good > 0.95
            assert sum(s.frames_bad for s in emu.states) > 50  # the faults did happen
            assert np.percentile(times, 99) < 0.040
        finally:
            bus.close()


def test_a_silent_board_fails_the_period_and_nothing_is_triggered():
    with GeneratorEmulator(4, chained=True) as emu:
        bus = GeneratorBus(emu.paths, trigger=emu.trigger, attempts=2, timeout=0.01)
        try:
            bus.discover()
            first = np.full(256, 10)
            assert bus.send(first, np.full(256, 180)).ok
            emu.faults.silence = 1.0  # every board stops answering
            rep = bus.send(np.full(256, 20), np.full(256, 180))
            assert not rep.ok and rep.failed_boards
            assert all(o[0] == [10] * 64 for o in emu.outputs())  # old phases everywhere
        finally:
            bus.close()


def test_off_switches_every_duty_to_zero():
    with GeneratorEmulator(4, chained=True) as emu:
        bus = GeneratorBus(emu.paths, trigger=emu.trigger)
        try:
            bus.discover()
            bus.send(np.zeros(256, int), np.full(256, 180))
            assert all(o[1] == [180] * 64 for o in emu.outputs())
            assert bus.off()
            assert all(o[1] == [0] * 64 for o in emu.outputs())
        finally:
            bus.close()


def test_dead_port_is_a_clear_error():
    with pytest.raises(GeneratorError, match="cannot open generator port /dev/does-not-exist"):
        GeneratorBus(["/dev/does-not-exist"])


def test_latency_timer_warning(tmp_path):
    from acouman.runtime.generators import latency_warning

    d = tmp_path / "ttyUSB0"
    d.mkdir()
    (d / "latency_timer").write_text("16\n")
    w = latency_warning("/dev/ttyUSB0", sysfs=str(tmp_path))
    assert w and "16 ms" in w
    (d / "latency_timer").write_text("1\n")
    assert latency_warning("/dev/ttyUSB0", sysfs=str(tmp_path)) is None


def test_cli_emulator_prints_ports_and_a_standalone_bus_drives_them():
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "acouman.cli", "emulate-generators", "--standalone",
                          "--duration", "20"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        head = p.stdout.readline()
        assert "4 emulated generator board(s), standalone" in head
        ports = [p.stdout.readline().strip() for _ in range(4)]
        assert all(q.startswith("/dev/pts/") for q in ports)
        bus = GeneratorBus(ports, trigger=None)
        try:
            assert bus.discover() == 0
            assert bus.send(np.arange(256) % 360, np.full(256, 180)).ok
            assert bus.off()
        finally:
            bus.close()
    finally:
        p.terminate()
        out, err = p.communicate(timeout=20)
    assert "board 0:" in err and "application(s)" in err


def test_board_map_file(tmp_path):
    from acouman.errors import ConfigError

    f = tmp_path / "map.csv"
    lines = ["transducer,board,channel"] + [f"{i},{3 - i // 64},{63 - i % 64}" for i in range(256)]
    f.write_text("\n".join(lines) + "\n")
    m = BoardMap.load(str(f), 256)
    assert (m.board[0], m.channel[0]) == (3, 63) and (m.board[255], m.channel[255]) == (0, 0)
    f.write_text("\n".join(lines[:-1] + ["255,0,1"]) + "\n")  # (0, 1) used twice
    with pytest.raises(ConfigError, match="used twice"):
        BoardMap.load(str(f), 256)
    f.write_text("0,0,0\n")
    with pytest.raises(ConfigError, match="missing"):
        BoardMap.load(str(f), 256)


@given(st.integers(0, 4), st.lists(st.integers(0, 511), min_size=64, max_size=64))
def test_no_single_lost_byte_lets_resynchronisation_complete_a_frame(which, values):
    """For a phase or duty frame with any one byte after its code lost, the board takes the
    first resynchronisation byte as the frame's CRC: it never matches, and it is an invalid
    code for a board at a frame boundary. (A fixed 0x00 matches in about 1 of 256 cases.)"""
    code = [P.SET_PHASES, P.SET_DUTIES, P.SET_PHASES, P.SET_DUTIES, P.SET_PHASES][which]
    fr = P.frame(code, P.pack9(values))
    b = P.resync_byte(fr)
    assert b not in P.DATA_LENGTH
    for i in range(1, len(fr)):
        held = fr[:i] + fr[i + 1:]  # what the board holds: the frame without byte i
        assert P.crc8(held) != b


def test_a_fixed_resynchronisation_byte_would_complete_misaligned_frames():
    """The regression the choice guards against: with 0x00 some misaligned frames pass."""
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(300):
        fr = P.frame(P.SET_PHASES, P.pack9(rng.integers(0, 360, 64).tolist()))
        hits += sum(P.crc8(fr[:i] + fr[i + 1:]) == 0x00 for i in range(1, len(fr)))
    assert hits > 0


@pytest.mark.slow
def test_lost_bytes_never_apply_a_frame_that_was_not_sent():
    """Standalone boards, 30 % of frames with a lost byte, 1000 periods: every application on
    every board is a frame that was sent. With a fixed 0x00 as the resynchronisation byte the
    same run applied 9 frames that were never sent in 1500 periods (measured)."""
    rng = np.random.default_rng(11)
    with GeneratorEmulator(4, chained=False, faults=Faults(lost=0.3, seed=5)) as emu:
        bus = GeneratorBus(emu.paths, attempts=4)
        try:
            bus.discover()
            sent = []
            for _ in range(1000):
                ph = rng.integers(0, 360, 256)
                bus.send(ph, np.full(256, 180))
                sent.append(ph)
            by_board = [{tuple(s[b * 64:(b + 1) * 64].tolist()) for s in sent} | {(0,) * 64} for b in range(4)]
            applied = [ph for b, st_ in enumerate(emu.states) for _, ph, _ in st_.applied]
            wrong = sum(ph not in by_board[b] for b, st_ in enumerate(emu.states) for _, ph, _ in st_.applied)
            assert wrong == 0 and len(applied) >= 4 * 1000 * 0.9
            # (an acknowledgement seen during a resynchronisation is then a reply later than the
            # 10 ms timeout on this loaded machine: wrong == 0 shows no board took a frame not sent)
            assert sum(s.frames_bad for s in emu.states) > 200
        finally:
            bus.close()


def test_a_late_inquiry_reply_is_not_taken_for_the_next_bursts():
    """A board loses a byte of its phase frame and answers the resynchronisation's inquiry
    20 ms late (the reply timeout is 10 ms, the grace for a late inquiry reply 60 ms here; the
    default grace is the timeout). The late reply is awaited as that burst's: taken
    for a later burst's, it would confirm a boundary while the board still had that burst to
    read, and the next frame's reply would be one of the burst's. Measured: one more attempt
    for that board, then every frame acknowledged at the first attempt, nothing acknowledged
    unexpectedly, and exactly the one bad frame on the board."""
    rng = np.random.default_rng(3)
    with GeneratorEmulator(4, chained=False) as emu:
        bus = GeneratorBus(emu.paths, attempts=3, late_grace=0.060)
        try:
            bus.discover()
            assert bus.send(rng.integers(0, 360, 256), np.full(256, 180)).ok
            bad0 = emu.states[1].frames_bad
            emu.schedule[1] = {emu.received[1] + 10: -1}  # byte 10 of board 1's next phase frame
            emu.late_inquiry[1] = 0.020
            rep = bus.send(rng.integers(0, 360, 256), np.full(256, 180))
            assert rep.ok and rep.attempts == [1, 2, 1, 1]
            assert 1 not in emu.late_inquiry  # the late reply was sent
            for _ in range(5):
                ph = rng.integers(0, 360, 256)
                rep = bus.send(ph, np.full(256, 180))
                assert rep.ok and rep.attempts == [1, 1, 1, 1]
            assert list(emu.states[1].phases) == [int(v) for v in ph[64:128]]
            assert bus.unexpected_accepts == 0 and emu.states[1].frames_bad == bad0 + 1
        finally:
            bus.close()


@pytest.mark.parametrize("grace", [-0.01, float("nan"), float("inf")])
def test_a_bad_late_grace_is_a_config_error(grace):
    from acouman.errors import ConfigError

    with pytest.raises(ConfigError, match="late_grace"):
        GeneratorBus(["/dev/null"], late_grace=grace)
