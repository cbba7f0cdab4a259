"""The command line: outputs, files and one-line errors with exit code 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from acouman.array import GRADIENT_CAP
from acouman.cli import main

from .conftest import GRADIENT_CEILING_PA, TOL_SOLVERS, colour_mask, crop, near, read_png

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
    assert np.allclose(d["amplitudes"], [2000, 1500], rtol=TOL_SOLVERS["target_met"])
    assert np.abs(np.array(d["gradients"])).max() < TOL_SOLVERS["target_met"] * GRADIENT_CAP  # local maxima
    assert np.array(d["gradients"]).shape == (2, 2)


def test_gradient_points_take_two_targets(capsys):
    code, out, _ = run(capsys, "field", "solve", "--criterion", "gradient",
                       "--point", "0,0,0.075:-7e8,-7e8", "--json")
    d = json.loads(out)
    assert code == 0 and np.allclose(d["gradients"][0], [-7e8, -7e8], rtol=TOL_SOLVERS["target_met"])
    assert d["amplitudes"][0] <= GRADIENT_CEILING_PA * (1 + TOL_SOLVERS["solve_residual"])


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


def viridis_levels(img, box):
    """|P| on the 0-1 scale of the viridis image inside ``box`` (NaN where something else is
    drawn over it: arrows, markers, antialiased edges)."""
    from matplotlib import colormaps
    from scipy.spatial import cKDTree

    c0, r0, c1, r1 = box
    sub = img[r0:r1 + 1, c0:c1 + 1]
    dist, idx = cKDTree(colormaps["viridis"](np.linspace(0, 1, 256))[:, :3]).query(sub.reshape(-1, 3))
    return np.where(dist < 0.02, idx / 255, np.nan).reshape(sub.shape[:2])


def test_field_plot_draws_the_foci_where_they_were_asked(capsys, tmp_path, saved_figures):
    """The PNG shows |P| (viridis, scaled to the image's range) over a square around both points,
    whose centre is neither: the brightest pixels of the field are at the 2500 Pa point, the
    1500 Pa point's focus reaches about 0.6 of the scale, and each point has the green target
    cross on it and the red ring of its local maximum around it."""
    out = tmp_path / "f.png"
    code, text, err = run(capsys, "field", "plot", "--criterion", "local_max", "--point", "0.03,-0.015,0.075:2500",
                          "--point", "0.015,-0.005,0.075:1500", "--out", str(out))
    assert code == 0, err
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fig = saved_figures.to(out)
    img = read_png(out)
    assert img.shape[:2] == (fig.height, fig.width)
    ax = fig.axes[0]  # the field; axes[1] is its colour bar
    box = fig.box(ax)
    level = viridis_levels(img, box)
    assert np.isfinite(level).mean() > 0.8  # the field fills the axes
    rows, cols = np.mgrid[box[1]:box[3] + 1, box[0]:box[2] + 1]
    px_per_mm = fig.to_pixels(ax, [1.0], [0.0])[0][0] - fig.to_pixels(ax, [0.0], [0.0])[0][0]
    (ca, cb), (ra, rb) = fig.to_pixels(ax, [30.0, 15.0], [-15.0, -5.0])  # the points, mm
    from_a = np.hypot(rows - ra, cols - ca) / px_per_mm
    from_b = np.hypot(rows - rb, cols - cb) / px_per_mm
    top = level >= 0.9
    assert top.sum() > 100
    assert np.hypot(rows[top].mean() - ra, cols[top].mean() - ca) < 0.5 * px_per_mm  # measured 0.09 mm
    assert from_a[top].max() < 3.0  # mm; measured 2.0
    assert 0.45 < np.nanmax(np.where(from_b < 2.5, level, np.nan)) < 0.75  # 1500 / 2500 Pa; measured 0.65
    cross = colour_mask(img, "#2ecc40", 0.1)
    ring = crop(colour_mask(img, "#ff4136", 0.1), box, fig.legend_box(ax))
    for c, r, d in ((ca, ra, from_a), (cb, rb, from_b)):
        assert near(cross, [c], [r], 3).all()
        mine = ring[box[1]:box[3] + 1, box[0]:box[2] + 1] & (d < 3.0)
        assert mine.sum() > 50 and np.hypot(rows[mine].mean() - r, cols[mine].mean() - c) < 3  # the maximum on it


def test_criteria_listing_includes_user_criteria(capsys):
    from acouman.problems import unregister

    try:
        code, out, _ = run(capsys, "criteria", "--criteria", str(ROOT / "examples" / "custom_criterion.py"))
        assert code == 0
        for name in ("amplitude", "local_max", "gradient", "true_max", "level_and_slope"):
            assert name in out
        code, out, _ = run(capsys, "field", "solve", "--criterion", "level_and_slope",
                           "--point", "0.01,0,0.075:1500,3e8,0", "--json")
        assert code == 0 and json.loads(out)["amplitudes"][0] == pytest.approx(1500, rel=TOL_SOLVERS["target_met"])
    finally:
        unregister("level_and_slope")


def test_bench_field_json_shape_and_figure(capsys, tmp_path, saved_figures):
    js, png = tmp_path / "b.json", tmp_path / "b.png"
    code, out, err = run(capsys, "bench", "field", "--repeats", "2", "--max-points", "2", "--criterion",
                         "amplitude", "--json", str(js), "--plot", str(png), "--quiet",
                         "--solver", "lm-numpy", "--solver", "bfgs-scipy", "--solver", "gspat-numpy")
    assert code == 0, err
    d = json.loads(js.read_text())
    assert len(d["cases"]) == 4 and len(d["peers"]) == 2  # 2 point counts x (2 solvers + 1 peer)
    err_of = {(c["solver"], c["n_points"]): c["amplitude_error_median"] for c in d["cases"] + d["peers"]}
    # LM meets the amplitudes; GS-PAT cannot set |P| itself
    assert err_of[("lm-numpy", 2)] < TOL_SOLVERS["target_met"] < err_of[("gspat-numpy", 2)]
    for c in d["cases"]:
        assert set(c) >= {"criterion", "n_points", "solver", "median_s", "min_s", "max_s",
                          "iterations_median", "success_rate"}
        assert "lm" in c["solver"] or "bfgs" in c["solver"]
        assert c["success_rate"] == 1.0 and c["max_residual_median"] <= TOL_SOLVERS["solve_residual"]
    assert "speed-up" in out
    # the figure: one marker per solver and point count at its median time (log axis), solvers
    # in name order each in its colour of the default cycle, offset sideways by 0.08 apiece
    fig = saved_figures.to(png)
    img = read_png(png)
    ax, = fig.axes
    rows = d["cases"] + d["peers"]
    solvers = sorted({c["solver"] for c in rows})
    assert len(solvers) == 3
    for k, solver in enumerate(solvers):
        mine = [c for c in rows if c["solver"] == solver]
        x = [c["n_points"] + (k - (len(solvers) - 1) / 2) * 0.08 for c in mine]
        cols, rws = fig.to_pixels(ax, x, [c["median_s"] * 1e3 for c in mine])
        assert near(colour_mask(img, f"C{k}"), cols, rws, 2).all(), solver
        others = [j for j in range(len(solvers)) if j != k]
        assert not any(near(colour_mask(img, f"C{j}"), cols, rws, 1).all() for j in others), solver


def test_the_default_formation_holds_outside_the_checkout(tmp_path, monkeypatch, capsys):
    """Run from another folder, the assembly's default formation is the checkout's; where
    there is none, one line asks for --formation."""
    import acouman.control.assembly as assembly
    from acouman.cli import main

    monkeypatch.chdir(tmp_path)
    path = assembly.formation_file(None)
    assert Path(path).is_absolute() and Path(path).exists() and path.endswith("four-triangles.toml")
    assert assembly.formation_file("mine.toml") == "mine.toml"
    monkeypatch.setattr(assembly, "DEFAULT_FORMATION", "examples/formations/none-such.toml")
    assert main(["bench", "assembly", "--seeds", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "give --formation FILE" in err and len(err.splitlines()) == 1
