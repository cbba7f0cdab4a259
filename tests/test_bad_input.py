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
