"""The command line: outputs, files and one-line errors with exit code 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from acouman.cli import main

ROOT = Path(__file__).resolve().parents[1]


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_field_solve_json_has_the_documented_keys(capsys):
    code, out, err = run(capsys, "field", "solve", "--criterion", "local_max",
                         "--point", "0.01,0.02,0.075:2000", "--point", "-0.02,0,0.075:1500", "--json")
    assert code == 0, err
    d = json.loads(out)
    for key in ("criterion", "solver", "phases", "transducers", "constants", "points", "amplitudes",
                "gradients", "iterations", "solve_time_s"):
        assert key in d
    assert d["criterion"] == "local_max" and "lm" in d["solver"]
    assert len(d["phases"]) == 256 and np.array(d["transducers"]).shape == (256, 3)
    assert set(d["constants"]) >= {"P0", "radius", "frequency", "speed_of_sound"}
    assert np.allclose(d["amplitudes"], [2000, 1500], rtol=1e-3)
    assert np.abs(np.array(d["gradients"])).max() < 1e6
    assert np.array(d["gradients"]).shape == (2, 2)


def test_gradient_points_take_two_targets(capsys):
    code, out, _ = run(capsys, "field", "solve", "--criterion", "gradient",
                       "--point", "0,0,0.075:-7e8,-7e8", "--json")
    d = json.loads(out)
    assert code == 0 and np.allclose(d["gradients"][0], [-7e8, -7e8], rtol=1e-3)
    assert d["amplitudes"][0] <= 2450 * (1 + 1e-4)  # the ceiling of the gradient criterion


def test_readable_summary(capsys):
    code, out, _ = run(capsys, "field", "solve", "--point", "0.045,0.045,0.075:2500", "--criterion", "amplitude")
    assert code == 0
    assert "status converged" in out and "local maximum of |P|" in out and "whole degrees" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--point", "nan,0,0.075:2000"], "not finite"),
        (["--point", "0,0,75:2000"], "metres"),
        (["--point", "0,0,0.075:3000"], "2500 Pa cap"),
        (["--point", "0,0,0.075:2000", "--point", "0.0003,0,0.075:2000"], "1 mm apart"),
        (["--criterion", "nope", "--point", "0,0,0.075:2000"], "unknown criterion"),
        (["--point", "0,0,0.075"], "X,Y,Z:TARGET"),
        (["--point", "0,0,0.075:1,2"], "1 target"),
        (["--criterion", "gradient", "--point", "0,0,0.075:9e8,9e8"], "3.19"),
        (["--criteria", "/nonexistent.py", "--point", "0,0,0.075:2000"], "does not exist"),
        ([], "at least one --point"),
        (["--point", "0,0,0.075:2000", "--option", "wp"], "NAME=VALUE"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, argv, message):
    code, out, err = run(capsys, "field", "solve", *argv)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_usage_errors_from_a_real_process_are_one_line():
    p = subprocess.run([sys.executable, "-m", "acouman.cli", "field", "solve", "--bogus"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    p = subprocess.run([sys.executable, "-m", "acouman.cli", "field", "solve", "--point", "x,0,0.075:1"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "not a number" in p.stderr and "Traceback" not in p.stderr


def test_field_plot_writes_a_png(capsys, tmp_path):
    out = tmp_path / "f.png"
    code, text, err = run(capsys, "field", "plot", "--criterion", "local_max",
                          "--point", "0.045,0.045,0.075:2500", "--out", str(out))
    assert code == 0, err
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20000


def test_criteria_listing_includes_user_criteria(capsys):
    from acouman.problems import unregister

    try:
        code, out, _ = run(capsys, "criteria", "--criteria", str(ROOT / "examples" / "custom_criterion.py"))
        assert code == 0
        for name in ("amplitude", "local_max", "gradient", "true_max", "level_and_slope"):
            assert name in out
        code, out, _ = run(capsys, "field", "solve", "--criterion", "level_and_slope",
                           "--point", "0.01,0,0.075:1500,3e8,0", "--json")
        assert code == 0 and json.loads(out)["amplitudes"][0] == pytest.approx(1500, rel=1e-3)
    finally:
        unregister("level_and_slope")


def test_bench_field_json_shape(capsys, tmp_path):
    js, png = tmp_path / "b.json", tmp_path / "b.png"
    code, out, err = run(capsys, "bench", "field", "--repeats", "2", "--max-points", "2", "--criterion",
                         "amplitude", "--json", str(js), "--plot", str(png), "--quiet",
                         "--solver", "lm-numpy", "--solver", "bfgs-scipy", "--solver", "gspat-numpy")
    assert code == 0, err
    d = json.loads(js.read_text())
    assert len(d["cases"]) == 4 and len(d["peers"]) == 2  # 2 point counts x (2 solvers + 1 peer)
    err_of = {(c["solver"], c["n_points"]): c["amplitude_error_median"] for c in d["cases"] + d["peers"]}
    assert err_of[("lm-numpy", 2)] < 1e-3 < err_of[("gspat-numpy", 2)]  # GS-PAT cannot set |P| itself
    for c in d["cases"]:
        assert set(c) >= {"criterion", "n_points", "solver", "median_s", "min_s", "max_s",
                          "iterations_median", "success_rate"}
        assert "lm" in c["solver"] or "bfgs" in c["solver"]
        assert c["min_s"] <= c["median_s"] <= c["max_s"]
    assert png.stat().st_size > 10000 and "speed-up" in out
