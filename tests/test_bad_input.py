"""Bad input at the command line ends in one line on stderr and exit code 2: never a
traceback, never "internal error", never a run with an absurd setting."""

import subprocess
import sys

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
