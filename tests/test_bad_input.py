"""Bad input at the command line ends in one line on stderr and exit code 2: never a
traceback, never "internal error", never a run with an absurd setting. Interrupted runs
write their summary, failed starts leave no empty run folder, a full disk keeps the log
written so far, and every kind of input file, broken at random, gives one line or a valid
configuration."""

import copy
import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

CASES = [
    ("simulate spheres --seed -1 --duration 1", "seed"),
    ("simulate spheres --duration 0.01", "at least one period"),
    ("simulate spheres --duration inf", "duration"),
    ("simulate triangles --duration 0.01", "at least one period"),
    ("simulate triangles --duration nan", "duration"),
    ("field plot --point 0,0,0.075:2000 --extent 0", "--extent"),
    ("simulate spheres --duration 1 --out /proc/no/such/folder", "cannot make the run folder"),
    ("run --duration 0.01", "at least one period"),
    ("run --duration inf", "at least one period"),
    ("run --seed -1", "seed"),
    ("run --task assembly --formation /no/such.toml --unpaced", "does not exist"),
    ("run --task triangles --trajectory infinity --unpaced --duration 1", "trajectory"),
    ("bench period --duration 0.5", "--duration"),
]


@pytest.mark.parametrize("args, words", CASES)
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, words):
    r = subprocess.run([sys.executable, "-m", "acouman.cli", *args.split()], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    err = [line for line in r.stderr.splitlines() if "period/s" not in line and line.strip()]
    assert r.returncode == 2, r.stderr
    assert len(err) == 1 and err[0].startswith("acouman") and words in err[0], r.stderr
    assert "Traceback" not in r.stderr and "internal error" not in r.stderr


def test_a_rig_config_with_bad_types_names_the_table_and_key(tmp_path):
    from acouman.cli import main

    for text, words in [("[generators]\nports = '/dev/ttyUSB0'\n", "[generators] ports"),
                        ("[generators]\nports = [1, 2]\n", "[generators] ports"),
                        ("run = 5\n[generators]\nports = ['/dev/x']\n", "[run] must be a table"),
                        ("[generators]\nports = ['/dev/x']\nattempts = true\n", "[generators] attempts")]:
        cfg = tmp_path / "rig.toml"
        cfg.write_text(text)
        r = subprocess.run([sys.executable, "-m", "acouman.cli", "run", "--config", str(cfg), "--json"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert main(["run", "--config", str(tmp_path / "missing.toml")]) == 2


def test_a_criterion_that_gives_nan_never_succeeds(tmp_path, monkeypatch):
    """Residuals that are NaN at run time (a square root of a negative number): the numpy and
    the compiled LM both report a failed solve (the compiled one said converged before), the
    shaper never sends NaN and keeps no outputs on without a solution, and codegen's
    comparison says NaN instead of a difference of 0."""
    import casadi as ca

    from acouman.codegen import codegen, compare, load
    from acouman.problems import TargetSpec, criterion
    from acouman.problems.registry import unregister
    from acouman.shaping import FieldShaper, shape_field

    @criterion("nan_at_run_time", features=("p",), targets=[TargetSpec("amplitude", "Pa", "amplitude")],
               replace=True)
    def nan_at_run_time(f, t, o):
        """A square root of a negative number."""
        return [ca.sqrt(-f.abs2 - 1.0)]

    try:
        _check_nan_criterion(tmp_path, monkeypatch, shape_field, FieldShaper, codegen, compare, load)
    finally:
        unregister("nan_at_run_time")  # the other tests see the registered criteria only


def _check_nan_criterion(tmp_path, monkeypatch, shape_field, FieldShaper, codegen, compare, load):
    import numpy as np

    from acouman.array import TransducerArray

    s = shape_field([[0, 0, 0.075]], [2000.0], "nan_at_run_time", backend="numpy")
    assert s.status == "failed" and not s.success
    shaper = FieldShaper(TransducerArray.acouman16(), {"amplitude": "nan_at_run_time"}, backend="numpy")
    r = shaper.solve("amplitude", np.array([[0, 0, 0.075]]), np.array([2000.0]))
    assert not r.ok and not r.duties.any() and np.isfinite(r.phases).all()
    monkeypatch.setenv("ACOUMAN_GENERATED", str(tmp_path))
    rep = codegen(out=tmp_path)
    c = shape_field([[0, 0, 0.075]], [2000.0], "nan_at_run_time", backend="c")
    assert c.backend == "c" and c.status == "failed" and not c.success
    cmp = compare(load(rep.out, "double", "native"), "nan_at_run_time")
    assert cmp["finite"] is False


def test_failed_solves_keep_the_last_phases_for_a_while_then_switch_off():
    """A good solve, then solves that fail: the last good phases stay on for keep_last periods,
    then every output is off until a solve succeeds again."""
    import numpy as np

    from acouman.array import TransducerArray
    from acouman.shaping import FieldShaper

    sh = FieldShaper(TransducerArray.acouman16(), {"amplitude": "local_max"}, backend="numpy", keep_last=3)
    good = sh.solve("amplitude", np.array([[0.0, 0.0, 0.075]]), np.array([2000.0]))
    assert good.ok and good.duties.any()
    bad = [sh.solve("amplitude", np.array([[0.0, 0.0, 0.075]]), np.array([np.nan])) for _ in range(5)]
    assert [b.duties.any() for b in bad] == [True, True, True, False, False]
    assert all(np.array_equal(b.phases, good.phases) for b in bad) and "outputs off" in bad[-1].message
    again = sh.solve("amplitude", np.array([[0.0, 0.0, 0.075]]), np.array([2000.0]))
    assert again.ok and again.duties.any()


# ------------------------------------------------------------------------------ more of item 10, in-process
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
FORMATION = str(EXAMPLES / "formations" / "two-triangles.toml")

_HEAD = "from acouman.problems import OptionSpec, TargetSpec, criterion\nimport casadi as ca\nimport math\n"
_AMP = "features=('p',), targets=[TargetSpec('amplitude', 'Pa', 'amplitude')]"
CRITERIA_FILES = {
    "nan_constant.py": _HEAD + f"@criterion('nan_constant', {_AMP})\ndef nan_constant(f, t, o):\n"
                               "    return (f.abs2 - t.amplitude**2) / t.amplitude**2 * math.nan\n",
    "nan_default.py": _HEAD + f"@criterion('nan_default', {_AMP}, options=[OptionSpec('w', math.nan)])\n"
                              "def nan_default(f, t, o):\n    return (f.abs2 - t.amplitude**2) * o.w\n",
    "nan_at_run_time.py": _HEAD + f"@criterion('nan_sqrt', {_AMP})\ndef nan_sqrt(f, t, o):\n"
                                  "    return [ca.sqrt(-f.abs2 - 1.0)]\n",
    "raises.py": _HEAD + f"@criterion('raises', {_AMP})\ndef raises(f, t, o):\n    raise ZeroDivisionError('boom')\n",
    "syntax.py": "this is not python(\n",
}

P = "--point 0,0,0.075:2000"
#: (command line, words the one line must hold); {d} is the folder of broken files
IN_PROCESS = [
    # numbers
    ("simulate spheres --seed -1 --duration 1 --generators direct", "seed"),
    ("simulate assembly --formation {formation} --seed -1 --duration 1", "seed"),
    ("simulate assembly --formation {formation} --duration inf", "duration"),
    ("simulate assembly --formation {formation} --duration 1 --second-focus 200", "--second-focus"),
    ("simulate assembly --formation {formation} --duration 1 --second-focus nan", "--second-focus"),
    ("demo --duration 0.01 --out {d}/demo", "duration"),
    ("demo --seed -1 --out {d}/demo", "seed"),
    ("emulate-generators --duration inf", "--duration"),
    ("emulate-generators --duration -1", "--duration"),
    ("emulate-generators --seed -1 --duration 0.1", "--seed"),
    ("bench spheres --seeds 0", "--seeds"),
    ("rig map --config {d}/rig.toml --dwell -1", "--dwell"),
    ("rig map --config {d}/rig.toml --transducers 0", "--transducers"),
    (f"field solve {P} --tolerance -1", "--tolerance"),
    (f"field solve {P} --tolerance nan", "--tolerance"),
    (f"field solve {P} --option wp=-5", "'wp' must be > 0"),
    ("field solve --criterion gradient --point 0,0,0.075:3e8,0 --option ceiling=0", "'ceiling' must be > 0"),
    ("field solve --criterion true_max --point 0,0,0.075:2000 --option curvature=-1", "'curvature' must be >= 0"),
    (f"field plot {P} --extent 0 --out {{d}}/f.png", "--extent"),
    # output paths: a folder, a file in the way, a path that cannot be made
    (f"field plot {P} --out {{d}}", "is a folder"),
    (f"field plot {P} --out {{d}}/afile/x.png", "cannot make its folder"),
    (f"field plot {P} --out /proc/acouman-none/x.png", "cannot make its folder"),
    ("figure pseudo-forces --out {d}", "is a folder"),
    ("calibrate {d}/no-such.png", "does not exist"),
    ("simulate spheres --duration 1 --generators direct --out {d}/afile", "cannot make the run folder"),
    ("simulate spheres --duration 1 --generators direct --out /proc/acouman-none/run", "cannot make the run folder"),
    ("run --duration 1 --unpaced --out {d}/afile", "cannot make the run folder"),
    ("tune kalman {d}/whole.npz --plot {d}", "is a folder"),
    # configuration files
    ("simulate spheres --config {d}/objects_true.toml", "[run] objects must be an integer"),
    ("simulate spheres --config {d}/run_5.toml", "[run] must be a table"),
    ("simulate spheres --config {d}/binary.toml", "not valid TOML"),
    ("simulate spheres --config {d}/backend_gpu.toml", "[run] backend must be one of"),
    ("simulate spheres --config {d}/period_huge.toml", "period must be between"),
    ("simulate spheres --config {d}/duration_huge.toml", "duration must be at most"),
    ("simulate spheres --config {d}/ports_string.toml", "[run] generator_ports must be an array of strings"),
    ("simulate spheres --config {d}/substeps_huge.toml", "substeps must be at most 1000"),
    ("simulate spheres --config {d}/camera_delay_huge.toml", "camera delay must be at most 100"),
    ("simulate spheres --config {d}/controller_V_huge.toml", "[run.controller] V must be <= 0.01 m^2"),
    ("simulate spheres --config {d}/controller_delay_huge.toml", "[run.controller] delay must be <= 25"),
    ("simulate spheres --config {d}/controller_g_zero.toml", "[run.controller] g must not be 0"),
    ("run --sim-config {d}/objects_true.toml", "[run] objects must be an integer"),
    ("run --config {d}/rig_ports_int.toml", "[generators] ports item 1 must be a string"),
    ("run --config {d}/rig_ports_string.toml", "[generators] ports must be an array of strings"),
    ("run --config {d}/rig_cal_list.toml", "H must be a finite 3x3 matrix"),
    ("run --config {d}/rig_cal_zero.toml", "H is singular"),
    ("run --config {d}/rig_cal_not_object.toml", "calibration file"),
    # logs
    ("identify --model sphere-amplitude {d}/empty.npz", "not an .npz archive"),
    ("identify --model sphere-amplitude {d}/truncated.npz", "truncated.npz"),
    ("identify --model sphere-amplitude {d}/array.npy", "not an .npz archive"),
    ("tune kalman {d}/empty.npz", "empty.npz"),
    ("tune kalman {d}/truncated.npz", "truncated.npz"),
    ("tune kalman {d}/chunks_only/log.npz", "holds no period"),
    ("tune kalman {d}/whole.npz --rest {d}/short.npz", "at least 30 periods"),
    # criteria files
    (f"field solve --criteria {{d}}/nan_constant.py --criterion nan_constant {P} --backend numpy", "NaN"),
    (f"field solve --criteria {{d}}/nan_default.py --criterion nan_default {P}", "not finite"),
    (f"field solve --criteria {{d}}/nan_at_run_time.py --criterion nan_sqrt {P}", "nan_at_run_time.py"),
    (f"field solve --criteria {{d}}/nan_at_run_time.py --criterion nan_sqrt {P} --backend numpy", "NaN"),
    (f"field solve --criteria {{d}}/raises.py --criterion raises {P}", "boom"),
    (f"field solve --criteria {{d}}/syntax.py {P}", "syntax.py"),
]


def _write_log(path: Path, periods: int) -> None:
    from acouman.runtime.log import RunLog

    log = RunLog(path, {"transducers": np.zeros((4, 3))}, {"task": "spheres", "controller": {"delay": 2}})
    rng = np.random.default_rng(0)
    for k in range(periods):
        log.record(t=k * 0.04, measured=rng.normal(0, 1e-3, (3, 2)), u=np.zeros((3, 2)))
    log.flush(complete=True)


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    """A folder of broken inputs: configuration files, calibrations, logs, criteria files."""
    d = tmp_path_factory.mktemp("bad")
    (d / "afile").write_text("a file, not a folder\n")
    toml = {
        "objects_true.toml": "[run]\nobjects = true\n",
        "run_5.toml": "run = 5\n",
        "backend_gpu.toml": '[run]\nbackend = "gpu"\nduration = 1\ngenerators = "direct"\n',
        "period_huge.toml": '[run]\nperiod = 1e308\nduration = 1\ngenerators = "direct"\n',
        "duration_huge.toml": '[run]\nduration = 1e12\ngenerators = "direct"\n',
        "ports_string.toml": '[run]\ngenerators = "ports"\ngenerator_ports = "/dev/x"\n',
        "substeps_huge.toml": "[plant]\nsubsteps = 4611686018427387904\n",
        "camera_delay_huge.toml": "[camera]\ndelay = 4611686018427387904\n",
        "controller_V_huge.toml": "[controller]\nV = 1e300\n",
        "controller_delay_huge.toml": "[controller]\ndelay = 4611686018427387904\n",
        "controller_g_zero.toml": "[controller]\ng = 0.0\n",
        "rig.toml": "[generators]\nports = ['/dev/acouman-none']\n",
        "rig_ports_int.toml": "[generators]\nports = [1, 2]\n",
        "rig_ports_string.toml": "[generators]\nports = '/dev/x'\n",
    }
    for name, text in toml.items():
        (d / name).write_text(text)
    (d / "binary.toml").write_bytes(bytes(range(256)) * 4)
    for name, cal in {"list": '{"H": [1, 2, 3]}', "zero": '{"H": [[0, 0, 0], [0, 0, 0], [0, 0, 0]]}',
                      "not_object": "[1, 2, 3]"}.items():
        (d / f"cal_{name}.json").write_text(cal)
        (d / f"rig_cal_{name}.toml").write_text(
            f"[generators]\nports = ['/dev/acouman-none']\n[positions]\ncalibration = '{d / f'cal_{name}.json'}'\n")
    (d / "empty.npz").write_bytes(b"")
    _write_log(d / "whole.npz", 200)
    _write_log(d / "short.npz", 12)
    data = (d / "whole.npz").read_bytes()
    (d / "truncated.npz").write_bytes(data[: len(data) // 2])
    np.save(d / "array.npy", np.arange(10))
    chunks = d / "chunks_only" / "log.npz.d"  # a run that died before its first chunk was on disk
    chunks.mkdir(parents=True)
    np.savez(chunks / "meta.npz", config=np.array("{}"), schema_version=np.array(1))
    for name, text in CRITERIA_FILES.items():
        (d / name).write_text(text)
    return d


@pytest.fixture
def no_new_criteria():
    """The criteria a test's files register are unregistered after it."""
    from acouman.problems import criteria
    from acouman.problems.registry import unregister

    before = set(criteria())
    yield
    for name in set(criteria()) - before:
        unregister(name)


def _one_line(capsys, args: list[str]) -> tuple[int, str]:
    """Exit code and the one line on stderr of ``acouman ARGS`` run in this process."""
    from acouman.cli import main

    code = main(args)
    err = capsys.readouterr().err
    lines = [line for line in err.replace("\r", "\n").splitlines() if line.strip() and "period/s" not in line]
    assert "Traceback" not in err and "internal error" not in err, err
    assert len(lines) == 1 and lines[0].startswith("acouman"), err
    return code, lines[0]


@pytest.mark.parametrize("args, words", IN_PROCESS)
def test_bad_input_in_process_is_one_line_and_exit_2(capsys, monkeypatch, bad_files, no_new_criteria, args, words):
    monkeypatch.chdir(bad_files)
    code, line = _one_line(capsys, args.format(d=bad_files, formation=FORMATION).split())
    assert code == 2 and words in line, line


def test_option_bounds_are_checked_for_user_criteria_too(no_new_criteria):
    """A criterion's own bounds on an option: its default must meet them, and so must a value given."""
    from acouman.errors import CriterionDefinitionError
    from acouman.problems import OptionSpec, TargetSpec, criterion, get_criterion

    def declare(default):
        @criterion("bounded", features=("p",), targets=[TargetSpec("amplitude", "Pa", "amplitude")],
                   options=[OptionSpec("w", default, gt=0, le=10)], replace=True)
        def bounded(f, t, o):
            """A weighted amplitude."""
            return o.w * (f.abs2 - t.amplitude**2) / t.amplitude**2

    with pytest.raises(CriterionDefinitionError, match="'w' must be > 0 and <= 10, got 0"):
        declare(0.0)
    declare(2.0)
    c = get_criterion("bounded")
    assert c.option_values({"w": 10}).tolist() == [10.0]
    for bad in (11, -1, float("nan"), float("inf")):
        with pytest.raises(CriterionDefinitionError, match="'w'"):
            c.option_values({"w": bad})


def test_a_nan_constant_evaluates_as_nan_in_the_python_backend():
    """The generated Python of a criterion holding a NaN constant ran into NameError: nan."""
    import casadi as ca

    from acouman.problems.pyfunc import python_function

    x = ca.SX.sym("x")
    f = python_function(ca.Function("f", [x], [x * float("nan") + float("inf")]))
    assert np.isnan(f([1.0])[0][0])


def test_field_plot_writes_the_file_it_names(capsys, tmp_path):
    """``--out NAME`` without a suffix writes NAME.png and says so (it said NAME, and wrote NAME.png)."""
    from acouman.cli import main

    code = main(["field", "plot", "--point", "0,0,0.075:2000", "--out", str(tmp_path / "sub" / "field")])
    out = capsys.readouterr().out
    assert code == 0 and (tmp_path / "sub" / "field.png").is_file() and not (tmp_path / "sub" / "field").exists()
    assert out.strip().splitlines()[-1] == f"wrote {tmp_path / 'sub' / 'field.png'}"


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder nothing may be written in: a read-only tmpfs when running as root (root ignores
    the permission bits), else a folder without write permission."""
    d = tmp_path / "ro"
    d.mkdir()
    if os.geteuid() != 0:
        d.chmod(0o555)
        yield d
        d.chmod(0o755)
        return
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(d)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a read-only tmpfs: {r.stderr.decode().strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=False)


@pytest.mark.parametrize("args", ["simulate spheres --duration 1 --generators direct --out {ro}/run",
                                  "run --duration 1 --unpaced --out {ro}/run",
                                  "field plot --point 0,0,0.075:2000 --out {ro}/f.png",
                                  "figure pseudo-forces --out {ro}/f.png",
                                  "calibrate {png} --out {ro}/cal.json",
                                  "emulate-generators --duration 0.1 --record {ro}/r.npz"])
def test_a_read_only_folder_is_one_line(capsys, tmp_path, read_only_dir, args):
    png = tmp_path / "plate.png"
    png.write_bytes(b"")
    code, line = _one_line(capsys, args.format(ro=read_only_dir, png=png).split())
    assert code == 2 and str(read_only_dir) in line, line


def test_json_output_is_valid_json_everywhere(capsys, tmp_path, bad_files, no_new_criteria):
    """Every --json output parses with a reader that refuses NaN and Infinity: a run shorter
    than the settling time (no tracking figures: None, not NaN), a field solve, the criteria,
    identification and Kalman tuning of that run's log (or one line when the log is too short)."""
    from acouman.cli import main

    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in --json output"))

    run = tmp_path / "run"
    assert main(["run", "--duration", "2", "--unpaced", "--out", str(run), "--json"]) == 0
    s = strict(capsys.readouterr().out)
    assert s["rms_error_mm"] == [None, None, None] and s["interrupted"] is None
    strict((run / "summary.json").read_text())
    assert main(["field", "solve", "--point", "0,0,0.075:2000", "--json"]) == 0
    assert strict(capsys.readouterr().out)["status"] == "converged"
    assert main(["criteria", "--criteria", str(bad_files / "nan_at_run_time.py"), "--json"]) == 0
    assert "nan_sqrt" in [c["name"] for c in strict(capsys.readouterr().out)]
    for args in (["identify", "--model", "sphere-amplitude", str(run / "log.npz"), "--json"],
                 ["tune", "kalman", str(run / "log.npz"), "--json"]):
        code = main(args)
        out, err = capsys.readouterr()
        assert (code == 0 and strict(out)) or (code == 2 and not out and len(err.strip().splitlines()) == 1), err


# ------------------------------------------------------------------------------ failed starts
@pytest.mark.parametrize("args", [
    "simulate spheres --duration 1 --generator-ports /dev/acouman-none --out {tmp}/run",
    "run --config {d}/rig_cal_zero.toml --out {tmp}/run",
    "run --config {d}/rig.toml",  # the default folder, runs/<timestamp>-run-rig/
])
def test_a_failed_start_leaves_no_empty_run_folder(capsys, monkeypatch, tmp_path, bad_files, args):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    code, _ = _one_line(capsys, args.format(tmp=tmp_path, d=bad_files).split())
    assert code == 2
    assert not (tmp_path / "run").exists() and list((tmp_path / "runs").iterdir()) == []


def test_a_failed_start_keeps_a_folder_it_did_not_make(capsys, tmp_path):
    (tmp_path / "mine").mkdir()
    code, _ = _one_line(capsys, ["simulate", "spheres", "--duration", "1", "--generator-ports", "/dev/acouman-none",
                                 "--out", str(tmp_path / "mine")])
    assert code == 2 and (tmp_path / "mine").is_dir()


# ------------------------------------------------------------------------------ interruptions
def _start_run(out: Path, *extra: str) -> subprocess.Popen:
    """``acouman run`` (paced, behind emulated boards in their own process) in a session of its
    own, as a terminal's foreground job is; returned once its log has its first chunk on disk."""
    # Ctrl-C reaches a terminal's foreground job; a job started in the background of a shell
    # without job control (a CI script's `&`) inherits SIGINT ignored, which the run keeps
    p = subprocess.Popen([sys.executable, "-m", "acouman.cli", "run", "--duration", "30", "--out", str(out), *extra],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 90
    while not (out / "log.npz.d" / "meta.npz").exists() and time.time() < deadline and p.poll() is None:
        time.sleep(0.1)
    time.sleep(0.5)
    return p


@pytest.mark.slow
@pytest.mark.parametrize("sig, group", [(signal.SIGINT, True), (signal.SIGTERM, True), (signal.SIGINT, False)],
                         ids=["ctrl-c-to-the-group", "sigterm-to-the-group", "sigint-to-the-run"])
def test_an_interrupted_run_writes_its_summary_marked_interrupted(tmp_path, sig, group):
    """Ctrl-C (SIGINT to the terminal's process group) or SIGTERM to the group: the emulated
    boards' process ignores both (it printed a KeyboardInterrupt traceback and died before the
    run could switch its boards off); the run switches the boards off, measures it, writes
    log.npz and summary.json, marked interrupted, and says so in its last line (it claimed
    "outputs are off" after three "could not switch off" lines)."""
    from acouman.runtime.log import load_log

    out = tmp_path / "run"
    p = _start_run(out)
    (os.killpg if group else os.kill)(p.pid, sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err and "could not switch off" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("acouman: interrupted") and "outputs off at exit (measured): True" in last, err
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] == ("SIGTERM" if sig == signal.SIGTERM else "SIGINT")
    assert s["complete"] is False and s["outputs_off_at_exit"] is True and 0 < s["periods"] < 750
    assert s["generators"]["outputs_off_per_board"] == [True] * 4
    a, _ = load_log(out / "log.npz")
    assert len(a["t"]) == s["periods"] and bool(a["outputs_off_at_exit"]) and not bool(a["complete"])


# ------------------------------------------------------------------------------ a full disk
def _fill(folder: Path) -> None:
    """Fill the file system of ``folder`` to the last byte."""
    with open(folder / "filler", "wb", buffering=0) as fh:
        for size in (1 << 16, 1):
            try:
                while True:
                    fh.write(b"\0" * size)
            except OSError:
                pass


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MB tmpfs mounted for the test (needs root; skipped elsewhere, where the
    RLIMIT_FSIZE test below still runs)."""
    d = tmp_path / "disk"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(d)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)


@pytest.mark.slow
def test_a_disk_that_fills_during_a_run_keeps_the_log_so_far(small_disk):
    """A real small file system (a 4 MB tmpfs), filled to the last byte once the run's first
    chunk is on disk: the next chunk cannot be written and the run stops (it went on unlogged
    to its end before), the boards switched off; one line names the chunk file and the
    measured outputs, exit 2; the chunks written so far read with load_log."""
    from acouman.runtime.log import load_log

    out = small_disk / "run"
    p = _start_run(out)
    while not list((out / "log.npz.d").glob("chunk-*.npz")) and p.poll() is None:
        time.sleep(0.05)
    _fill(small_disk)
    t0 = time.time()
    _, err = p.communicate(timeout=60)
    lines = [line for line in err.splitlines() if line.startswith("acouman")]
    assert p.returncode == 2 and "Traceback" not in err and len(lines) == 1, err
    assert "No space left on device" in lines[0] and str(out / "log.npz.d" / "chunk-") in lines[0]
    assert "outputs off at exit (measured): True" in lines[0] and time.time() - t0 < 20
    a, _ = load_log(out / "log.npz")
    assert 20 <= len(a["t"]) < 750 and not bool(a["complete"]) and np.isfinite(a["t"]).all()


@pytest.mark.slow
def test_a_file_size_limit_keeps_the_log_so_far(tmp_path):
    """RLIMIT_FSIZE (works without root; Python ignores SIGXFSZ, so a write past it fails with
    EFBIG): every chunk of a paced run (a second, about 90 kB) fits under 150 kB, the joined
    log.npz of 8 s (about 260 kB compressed) does not. The join fails; the periods of its last
    second, in memory, go to one more chunk (they were lost); the one line names log.npz and
    the chunks, which read with load_log, every period in them."""
    import resource

    from acouman.runtime.log import load_log

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (150_000, 150_000))

    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "acouman.cli", "run", "--duration", "8", "--out", str(out)],
                       capture_output=True, text=True, timeout=120, preexec_fn=limit)
    lines = [line for line in p.stderr.splitlines() if line.startswith("acouman")]
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(lines) == 1, p.stderr
    assert f"cannot write the run log {out / 'log.npz'}: File too large" in lines[0]
    assert f"every period is in {out / 'log.npz.d'}" in lines[0]
    assert "outputs off at exit (measured): True" in lines[0]
    a, _ = load_log(out / "log.npz")
    assert len(a["t"]) + int(a["missed"].sum()) == 200 and bool(a["recovered"]) and np.all(np.diff(a["t"]) > 0)


# ------------------------------------------------------------------------------ broken files, at random
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

FILES = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
#: what a careless or hostile user writes: wrong types, NaN and infinities, negative, huge, empty
#: (each draw a fresh copy: a table replaced by {} and then given a key must not give that key to
#: every other {} drawn, nor make a table that holds itself)
JUNK = (st.sampled_from([0, -1, -0.5, 1e308, -1e308, float("nan"), float("inf"), 2**62, -2**63, "", "gpu", [], {},
                         True, "/dev/x", [1, 2, 3], [[0, 0, 0]] * 3]).map(copy.deepcopy)
        | st.integers(-2**63, 2**63 - 1) | st.floats() | st.text(max_size=6)
        | st.lists(st.integers(-5, 5) | st.floats(), max_size=3))


@st.composite
def _broken(draw, base: dict) -> dict:
    """``base`` (a file's tables) with one to three changes: a value replaced by junk, a key
    removed, an unknown key added, or a whole table replaced by a value."""
    doc = json.loads(json.dumps(base))
    for _ in range(draw(st.integers(1, 3))):
        table = draw(st.sampled_from(sorted(doc)))
        what = draw(st.sampled_from(["value", "value", "value", "remove", "unknown", "table"]))
        if not isinstance(doc[table], dict) or what == "table":
            doc[table] = draw(JUNK)
            continue
        keys = sorted(doc[table])
        if what == "unknown" or not keys:
            doc[table][draw(st.sampled_from(["bogus", "Objects", "duration_s", "port"]))] = draw(JUNK)
        elif what == "remove":
            del doc[table][draw(st.sampled_from(keys))]
        else:
            doc[table][draw(st.sampled_from(keys))] = draw(JUNK)
    return doc


def _toml(doc: dict) -> str:
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if v != v else ("inf" if v == float("inf") else "-inf" if v == float("-inf") else repr(v))
        if isinstance(v, (int, str)):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return "{" + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items()) + "}"

    top = "".join(f"{json.dumps(k)} = {value(v)}\n" for k, v in doc.items() if not isinstance(v, dict))
    return top + "".join(f"[{k}]\n" + "".join(f"{json.dumps(a)} = {value(b)}\n" for a, b in v.items())
                         for k, v in doc.items() if isinstance(v, dict))


SPHERE_RUN = {"run": {"objects": 2, "trajectory": "hold", "mode": "amplitude", "duration": 1.0, "seed": 1,
                      "backend": "numpy", "generators": "direct", "period": 20.0},
              "plant": {"radius": 0.005, "drag": 2.2, "rim_points": 12, "substeps": 8, "pool_half_width": 0.06},
              "camera": {"delay": 2, "noise_variance": 1.17e-6, "miss_probability": 0.02},
              "controller": {"d": 2.48, "V": 1.17e-6, "delay": 2, "repulsion": 2e-6, "lost_after": 10}}
TRIANGLE_RUN = {"run": {"controller": "lqr", "objects": 1, "trajectory": "hold", "duration": 1.0, "seed": 0,
                        "backend": "numpy", "generators": "direct", "qr_scale": 1.0, "shaping": "subaperture",
                        "radius": 0.025, "orbit_period": 30.0},
                "controller": {"translation": [0.814, 5.99e-6], "rotation": [1.16, 0.0243]}}
ASSEMBLY_RUN = {"run": {"controller": "lqr", "duration": 1.0, "seed": 0, "backend": "numpy", "generators": "direct",
                        "qr_scale": 33.0, "position_tolerance": 0.0015, "shaping": "lm",
                        "planner": {"cv": 0.8, "ca": 0.2}, "contact": {}}}


def _config_or_one_line(path: Path, load) -> object | None:
    """What ``load(path)`` gives: a configuration, or None after a ConfigError of one line that names the file."""
    from acouman.errors import AcoumanError

    try:
        return load(path)
    except AcoumanError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc), exc
        event(str(exc).replace(str(path), "FILE")[:50])
        return None


@functools.lru_cache(maxsize=1)
def _array_and_formation():
    from acouman.array import TransducerArray
    from acouman.control.assembly import load_formation

    return TransducerArray.acouman16(), load_formation(FORMATION)


@pytest.mark.parametrize("task, base", [("spheres", SPHERE_RUN), ("triangles", TRIANGLE_RUN),
                                        ("assembly", ASSEMBLY_RUN)])
@FILES
@given(doc=_broken(SPHERE_RUN) | st.binary(max_size=64))
def test_any_broken_run_config_gives_one_line_or_a_task(tmp_path_factory, task, base, doc):
    """Broken run.toml files of each task (the run, plant, camera and controller tables; the
    sphere tables given to the other tasks too): a ConfigError of one line naming the file, or
    a configuration the task and the simulated rig are built from."""
    from acouman.errors import AcoumanError
    from acouman.experiments.runs import load_run_config
    from acouman.experiments.tasks import build_task

    p = tmp_path_factory.getbasetemp() / f"run-{task}.toml"
    p.write_bytes(doc) if isinstance(doc, bytes) else p.write_text(_toml(doc))
    cfg = _config_or_one_line(p, lambda q: load_run_config(q, task))
    if cfg is None:
        return
    event("loaded")
    assert 0.04 <= cfg.duration <= 7 * 24 * 3600 and cfg.backend in ("auto", "numpy", "c", "c-float")
    array, formation = _array_and_formation()
    try:
        t = build_task(cfg, array, formation, "simulated")
        t.simulated_rig(np.random.default_rng(cfg.seed))
    except AcoumanError as exc:  # found only where the task is built: still one line
        assert "\n" not in str(exc)
        event("refused when built")


@pytest.mark.parametrize("task, base", [("triangles", TRIANGLE_RUN), ("assembly", ASSEMBLY_RUN)])
@FILES
@given(data=st.data())
def test_any_broken_planar_run_config_gives_one_line_or_a_task(tmp_path_factory, task, base, data):
    """The same for the triangle and assembly tasks' own tables."""
    doc = data.draw(_broken(base))
    test_any_broken_run_config_gives_one_line_or_a_task.hypothesis.inner_test(tmp_path_factory, task, base, doc)


RIG = {"generators": {"ports": ["/dev/acouman-none-0", "/dev/acouman-none-1"], "trigger": "none", "attempts": 3,
                      "timeout": 0.01, "budget": 0.02, "stop_after_failed": 25},
       "positions": {"source": "shm", "calibration": "cal.json", "stale_after": 0.5, "stop_after": 1.0},
       "run": {"task": "spheres", "duration": 1.0, "objects": 2},
       "controller": {"d": 2.48, "g": 1.34e-4}}


@FILES
@given(doc=_broken(RIG))
def test_any_broken_rig_config_is_one_line_and_no_run_folder(tmp_path_factory, capsys, doc):
    """``acouman run --config`` on broken rig.toml files: exit 2 and one line, whatever is
    wrong (a valid file fails at its missing ports or calibration, also in one line), and no
    run folder is left behind."""
    from acouman.cli import main

    folder = tmp_path_factory.getbasetemp()
    p = folder / "rig.toml"
    p.write_text(_toml(doc))
    code = main(["run", "--config", str(p), "--out", str(folder / "rig-run")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "internal error" not in err, err
    assert not (folder / "rig-run").exists()
    event(err.replace(str(p), "FILE")[15:60])


CALIBRATION = {"H": [[-1e-4, 0, 0.032], [0, -1e-4, 0.024], [0, 0, 1]], "correction": 0.53}


@FILES
@given(st.one_of(*[_broken({"cal": CALIBRATION}).map(lambda d: d["cal"])] * 6, st.just(CALIBRATION), JUNK,
                 st.binary(max_size=40)))
def test_any_broken_calibration_gives_one_line_or_an_invertible_map(tmp_path_factory, doc):
    from acouman.runtime.vision import Calibration

    p = tmp_path_factory.getbasetemp() / "cal.json"
    p.write_bytes(doc) if isinstance(doc, bytes) else p.write_text(json.dumps(doc))
    cal = _config_or_one_line(p, Calibration.load)
    if cal is not None:
        assert np.isfinite(cal.H).all() and abs(np.linalg.det(cal.H)) > 0 and 0 < cal.correction <= 1
        x, y = cal.to_world(320.0, 240.0)
        assert np.allclose(cal.to_image(x, y), [320.0, 240.0])
        event("loaded")


ROWS = [f"{i},{i % 2},{i // 2}" for i in range(8)]
ROW = (st.tuples(st.integers(-2, 9), st.integers(-1, 2), st.integers(-1, 65)).map(lambda r: ",".join(map(str, r)))
       | st.text(max_size=12) | st.sampled_from(["1,0", "1.5,0,0", "nan,0,0", "# a comment", ""]))


@st.composite
def _map_rows(draw) -> list[str]:
    rows = list(ROWS)
    for _ in range(draw(st.integers(0, 2))):
        k = draw(st.integers(0, len(rows) - 1))
        what = draw(st.sampled_from(["replace", "drop", "repeat", "add"]))
        if what == "replace":
            rows[k] = draw(ROW)
        elif what == "drop":
            rows.pop(k)
        elif what == "repeat":
            rows.append(rows[k])
        else:
            rows.append(draw(ROW))
        if not rows:
            break
    return draw(st.permutations(rows))


@FILES
@given(_map_rows(), st.booleans())
def test_any_broken_board_map_gives_one_line_or_a_one_to_one_map(tmp_path_factory, rows, header):
    """Board maps of 8 transducers on 2 boards: rows out of range, repeated, missing, not numbers."""
    from acouman.runtime.generators import BoardMap

    p = tmp_path_factory.getbasetemp() / "map.csv"
    p.write_text(("transducer,board,channel\n" if header else "") + "\n".join(rows) + "\n")
    m = _config_or_one_line(p, lambda q: BoardMap.load(str(q), 8, 2))
    if m is not None:
        pairs = set(zip(m.board.tolist(), m.channel.tolist()))
        assert len(pairs) == 8 and all(0 <= b < 2 and 0 <= c < 64 for b, c in pairs)
        event("loaded")


@FILES
@given(st.sampled_from(["math.nan", "math.inf", "-math.inf", "1e308", "0.0", "1.0"]),
       st.sampled_from(["math.nan", "-1.0", "0.0", "2.0", "'x'", "None"]),
       st.sampled_from(["f.abs2 - t.amplitude**2", "ca.sqrt(-f.abs2 - 1)", "ca.log(f.abs2 - 1e12)",
                        "1 / (f.abs2 - f.abs2)", "[]", "t.nope", "undefined_name"]))
def test_any_broken_criteria_file_is_one_line(tmp_path_factory, capsys, constant, default, residual):
    """Criteria files with NaN, infinite or huge constants, bad option defaults and residuals
    that are NaN at run time or fail: field solve gives a solution or one line, exit 2."""
    from acouman.cli import main
    from acouman.problems import criteria
    from acouman.problems.registry import unregister

    p = tmp_path_factory.getbasetemp() / "crit.py"
    p.write_text(_HEAD + f"@criterion('random_file', {_AMP}, options=[OptionSpec('w', {default})], replace=True)\n"
                 f"def random_file(f, t, o):\n    return ({residual}) * {constant} * o.w / t.amplitude**2\n")
    before = set(criteria())
    try:
        code = main(["field", "solve", "--criteria", str(p), "--criterion", "random_file", "--point",
                     "0,0,0.075:2000", "--backend", "numpy", "--json"])
    finally:
        for name in set(criteria()) - before:
            unregister(name)
    out, err = capsys.readouterr()
    event(f"exit {code}")
    if code == 0:
        assert np.isfinite(json.loads(out)["max_residual"])
    else:
        assert code == 2 and len(err.strip().splitlines()) == 1 and "internal error" not in err, err


@st.composite
def _broken_log(draw) -> dict:
    n = draw(st.sampled_from([0, 1, 12, 150, 150]))
    rng = np.random.default_rng(0)
    arrays = {"t": np.arange(n) * 0.04, "measured": rng.normal(0, 1e-3, (n, 3, 2)), "u": np.zeros((n, 3, 2)),
              "config": np.array(json.dumps({"task": "spheres", "run": {"mode": "amplitude"}})),
              "schema_version": np.array(1)}
    for _ in range(draw(st.integers(0, 3))):
        key = draw(st.sampled_from(sorted(arrays)))
        what = draw(st.sampled_from(["drop", "nan", "shape", "text"]))
        if what == "drop":
            arrays.pop(key)
        elif what == "nan":
            arrays[key] = np.full(np.shape(arrays[key]) or (1,), np.nan)
        elif what == "shape":
            arrays[key] = np.zeros(draw(st.sampled_from([(2,), (n, 5), (3, 3, 3), ()])))
        else:
            arrays[key] = np.array(draw(st.sampled_from(["", "{", "[]", "null", '{"task": 5}'])))
    return arrays


@FILES
@given(_broken_log(), st.integers(0, 100), st.sampled_from(["identify", "tune"]))
def test_any_broken_log_is_one_line(tmp_path_factory, capsys, arrays, cut, command):
    """Logs with arrays missing, NaN, of the wrong shape, a configuration that is not JSON,
    or the file cut short: identify and tune kalman give a result or one line, exit 2."""
    from acouman.cli import main

    p = tmp_path_factory.getbasetemp() / "log.npz"
    np.savez(p, **arrays)
    if cut < 100:
        data = p.read_bytes()
        p.write_bytes(data[: len(data) * cut // 100])
    args = ["identify", "--model", "sphere-amplitude"] if command == "identify" else ["tune", "kalman"]
    code = main([*args, str(p), "--json"])
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    event(f"exit {code}")
    assert (code == 0 and json.loads(out)) or (code == 2 and len(lines) == 1), err
    assert "internal error" not in err and "Traceback" not in err


def test_numpy_warnings_do_not_add_lines(tmp_path):
    """A criterion with an infinite constant: numpy warned in two more lines on stderr
    ("RuntimeWarning: invalid value encountered in matmul") before the one-line error."""
    crit = tmp_path / "inf_constant.py"
    crit.write_text(_HEAD + f"@criterion('inf_constant', {_AMP})\ndef inf_constant(f, t, o):\n"
                            "    return (f.abs2 - t.amplitude**2) * math.inf / t.amplitude**2\n")
    r = subprocess.run([sys.executable, "-m", "acouman.cli", "field", "solve", "--criteria", str(crit), "--criterion",
                        "inf_constant", "--point", "0,0,0.075:2000", "--backend", "numpy"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "NaN or infinite" in r.stderr, r.stderr
