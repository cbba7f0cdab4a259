"""The rig runtime: pacing, configuration, the simulated rig behind emulated generators, the
channel-mapping procedure, signals."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from acouman.errors import ConfigError
from acouman.runtime.log import load_log
from acouman.runtime.rig import channel_map_steps, load_rig_config
from acouman.runtime.ticker import Ticker
from acouman.runtime.trigger import make_trigger


def test_ticker_counts_overruns_and_keeps_the_grid():
    now = [0.0]
    slept = []

    def clock():
        return now[0]

    def sleep(s):
        slept.append(s)
        now[0] += s

    t = Ticker(0.04, clock, sleep)
    now[0] = 0.01
    t.wait()  # on time: sleeps to 0.04
    assert now[0] == pytest.approx(0.04) and t.overruns == 0
    now[0] = 0.13  # the next period ran 90 ms
    t.wait()
    assert t.overruns == 1 and now[0] == pytest.approx(0.16)  # next grid point, not 0.13 + 0.04
    assert t.late.typecode == "d" and list(t.late) == pytest.approx([0.05])  # 0.13 against the 0.08 deadline


@pytest.mark.parametrize("text, message", [
    ("[generators]\ntrigger = 'none'\n", r"\[generators\] ports"),
    ("[generators]\nports = ['/dev/x']\nbogus = 1\n", "unknown key"),
    ("[nope]\n", "unknown table"),
    ("[generators]\nports = ['/dev/x']\n[positions]\nsource = 'camera'\n", "shm"),
])
def test_rig_config_validation(tmp_path, text, message):
    f = tmp_path / "rig.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_rig_config(f)


def test_trigger_specs():
    assert make_trigger("none") is None
    with pytest.raises(ConfigError):
        make_trigger("gpio17")
    # no GPIO chip exists on this machine: a clear error, not a traceback
    with pytest.raises(ConfigError):
        make_trigger("gpiod:/dev/gpiochip99:17")


def test_acouman_run_without_a_config_is_the_simulated_rig_through_the_serial_path(tmp_path, capsys):
    import json

    from acouman.cli import main

    assert main(["run", "--unpaced", "--duration", "3", "--out", str(tmp_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    a, config = load_log(tmp_path / "log.npz")
    assert config["task"] == "spheres" and "emulated" in s["where"]
    assert a["generator_ok"].all() and len(a["t"]) == 75
    assert s["outputs_off_at_exit"] and s["failed_periods"] == 0


def test_channel_map_switches_one_channel_at_a_time():
    from acouman.runtime.emulator import GeneratorEmulator
    from acouman.runtime.generators import GeneratorBus

    with GeneratorEmulator(4) as emu:
        bus = GeneratorBus(emu.paths, trigger=emu.trigger)
        try:
            bus.discover()
            for i in channel_map_steps(256, bus):
                duties = np.concatenate([o[1] for o in emu.outputs()])
                assert duties.sum() == 180 and duties[i] == 180
                if i == 70:
                    break
            assert np.concatenate([o[1] for o in emu.outputs()]).sum() == 0  # off when stopped
        finally:
            bus.close()


@pytest.mark.slow
def test_sigterm_during_acouman_run(tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "acouman.cli", "run", "--duration", "600", "--out", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = tmp_path / "log.npz"
    deadline = time.time() + 60
    while not (log.exists() or log.with_name("log.npz.d").exists()) and time.time() < deadline:  # chunks on disk
        time.sleep(0.2)
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode != 0 and "interrupted" in err and "Traceback" not in err
    a, _ = load_log(log)
    assert not bool(a["complete"]) and bool(a["outputs_off_at_exit"]) and len(a["t"]) > 0


def test_dead_generator_port_in_a_config_is_one_line(tmp_path, capsys):
    from acouman.cli import main

    cal = tmp_path / "cal.json"
    cal.write_text('{"H": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "correction": 1.0}')
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f"[generators]\nports = ['/dev/nonexistent-ttyUSB0']\n[positions]\nsource = 'http://127.0.0.1:9/centers'\n"
                   f"calibration = '{cal}'\n")
    code = main(["run", "--config", str(cfg), "--duration", "1", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and "cannot open generator port" in err and len(err.strip().splitlines()) == 1


def test_simulate_through_emulated_and_external_ports(tmp_path, capsys):
    from acouman.cli import main
    from acouman.experiments.runs import load_run_config, simulate

    simulate(load_run_config(None, objects=2, trajectory="hold", duration=2.0, generators="emulated"),
                         tmp_path / "emu")
    a, _ = load_log(tmp_path / "emu" / "log.npz")
    assert a["generator_ok"].all() and bool(a["outputs_off_at_exit"])
    p = subprocess.Popen([sys.executable, "-m", "acouman.cli", "emulate-generators", "--standalone", "--duration", "60"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        p.stdout.readline()
        ports = ",".join(p.stdout.readline().strip() for _ in range(4))
        code = main(["simulate", "spheres", "--objects", "2", "--trajectory", "hold", "--duration", "2",
                     "--generator-ports", ports, "--out", str(tmp_path / "ext"), "--json"])
        assert code == 0
        a, _ = load_log(tmp_path / "ext" / "log.npz")
        assert a["generator_ok"].all() and len(a["t"]) == 50
    finally:
        p.terminate()
        p.communicate(timeout=20)


def test_cli_rig_map_against_the_emulator(tmp_path, capsys):
    from acouman.cli import main

    p = subprocess.Popen([sys.executable, "-m", "acouman.cli", "emulate-generators", "--duration", "60"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        p.stdout.readline()
        ports = [p.stdout.readline().strip() for _ in range(4)]
        cfg = tmp_path / "rig.toml"
        cfg.write_text("[generators]\nports = [" + ", ".join(repr(q) for q in ports) + "]\n")
        code = main(["rig", "map", "--config", str(cfg), "--transducers", "3", "--dwell", "0.01"])
        out = capsys.readouterr().out
        assert code == 0 and "transducer 2: board 0, channel 2 is on" in out and "every output is off" in out
    finally:
        p.terminate()
        p.communicate(timeout=20)


def test_emulated_generators_are_the_default_and_change_nothing(tmp_path):
    """Every simulated run crosses the emulated boards by default; the plant feels what they
    acknowledged, which is what was sent: the run is the same as without the serial path."""
    from acouman.experiments.runs import load_run_config, simulate
    from acouman.experiments.tasks import TriangleRunConfig

    assert load_run_config(None).generators == "emulated" and TriangleRunConfig().generators == "emulated"
    runs = {}
    for g in ("emulated", "direct"):
        s = simulate(TriangleRunConfig(controller="lqr", duration=3.0, generators=g), tmp_path / g)
        runs[g], _ = load_log(s["log"])
    assert runs["emulated"]["generator_ok"].all() and bool(runs["emulated"]["outputs_off_at_exit"])
    assert np.array_equal(runs["emulated"]["true"], runs["direct"]["true"])
    assert np.array_equal(runs["emulated"]["phases"], runs["direct"]["phases"])


def test_emulator_process_from_a_script_without_main_guard(tmp_path):
    """The boards' process is a module of its own: a user's script without an
    ``if __name__ == "__main__"`` guard runs once, and the child is gone afterwards."""
    script = tmp_path / "run.py"
    script.write_text(
        "from acouman.runtime.emulator import EmulatorProcess\n"
        "import os\n"
        "open(os.environ['MARK'], 'a').write('x')\n"
        "e = EmulatorProcess(2)\n"
        "assert all(os.path.exists(p) for p in e.paths), e.paths\n"
        "outs = e.stop()\n"
        "assert e._p.poll() is not None\n"
        "print(len(outs), sum(sum(d) for _, d in outs))\n")
    mark = tmp_path / "mark"
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                       env={**__import__("os").environ, "MARK": str(mark)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["2", "0"]
    assert mark.read_text() == "x"  # the script ran once


def test_emulated_boards_take_their_mode_from_the_rigs_trigger(tmp_path):
    """trigger = 'none' needs boards that apply frames on receipt: emulate-generators --config
    starts them standalone, chained for a trigger line, and refuses --standalone with a trigger."""
    for trigger, mode in [("none", "standalone"), ("gpiod:/dev/gpiochip0:17", "chained")]:
        cfg = tmp_path / f"{mode}.toml"
        cfg.write_text(f"[generators]\nports = ['/dev/ttyUSB0']\ntrigger = '{trigger}'\n")
        r = subprocess.run([sys.executable, "-m", "acouman.cli", "emulate-generators", "--config", str(cfg),
                            "--boards", "1", "--duration", "0.2"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and f"{mode} mode" in r.stdout.splitlines()[0], r.stderr
    r = subprocess.run([sys.executable, "-m", "acouman.cli", "emulate-generators", "--config",
                        str(tmp_path / "chained.toml"), "--standalone", "--duration", "0.2"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "chained" in r.stderr
