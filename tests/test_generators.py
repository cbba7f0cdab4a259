"""The generators' protocol, the driver over real pseudo-terminal serial ports, the emulator."""


import numpy as np
import pytest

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
            for b, st in enumerate(emu.states):
                for _, phases, _ in st.applied:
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
