"""Seed sweeps through joblib: seed ranges, and the same results on any number of workers."""

import numpy as np
import pytest

from acouman.errors import InputError
from acouman.experiments.sweeps import parse_seeds, sweep


@pytest.mark.parametrize("text, seeds", [("3", [0, 1, 2]), ("1000-1003", [1000, 1001, 1002, 1003]),
                                         ("4, 7,9", [4, 7, 9]), (2, [0, 1])])
def test_seed_ranges(text, seeds):
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["0", "5-3", "-1", "1.5", "a-b", "3,3", ""])
def test_bad_seed_ranges_are_refused_in_one_line(text):
    with pytest.raises(InputError) as e:
        parse_seeds(text)
    assert "\n" not in str(e.value)


def _square(x, y):
    return {"x": x, "y": y, "v": x * x + y}


def test_sweep_keeps_the_order_of_its_jobs():
    jobs = [(i, 10 * i) for i in range(7)]
    assert sweep(_square, jobs, n_jobs=2) == [_square(*j) for j in jobs] == sweep(_square, jobs, n_jobs=1)
    with pytest.raises(InputError):
        sweep(_square, jobs, n_jobs=0)


def test_a_sweep_on_two_workers_gives_each_seed_what_one_worker_gives(tmp_path):
    """The spheres benchmark, two seeds, serially and on two processes: the same logged
    phases and the same true trajectories, seed by seed (idealised edges: no serial timing)."""
    from acouman.experiments.bench import bench_spheres
    from acouman.runtime.log import load_log

    kw = dict(seeds=[3, 4], duration=2.0, modes=("amplitude",), generators="direct")
    one = bench_spheres(out_root=str(tmp_path / "one"), jobs=1, **kw)
    two = bench_spheres(out_root=str(tmp_path / "two"), jobs=2, **kw)
    assert [r["seed"] for r in one["runs"]] == [r["seed"] for r in two["runs"]] == [3, 4]
    for a, b in zip(one["runs"], two["runs"]):
        la, lb = load_log(a["log"])[0], load_log(b["log"])[0]
        assert np.array_equal(la["phases_deg"], lb["phases_deg"]) and np.array_equal(la["true"], lb["true"])
        assert a["min_distance_mm"] == b["min_distance_mm"]
    l3, l4 = load_log(one["runs"][0]["log"])[0], load_log(one["runs"][1]["log"])[0]
    assert not np.array_equal(l3["true"], l4["true"])  # the seeds differ, so the check can fail


def test_cli_bench_triangles_takes_a_seed_range_and_jobs(tmp_path, capsys):
    import json

    from acouman.cli import main

    js = tmp_path / "t.json"
    assert main(["bench", "triangles", "--seeds", "5-6", "--duration", "1", "--jobs", "2", "--json", str(js),
                 "--out", str(tmp_path / "runs")]) == 0
    res = json.loads(js.read_text())
    assert [r["seed"] for r in res["runs"]] == [5, 6] and all(r["mpc_backend"] for r in res["runs"])
    assert main(["bench", "assembly", "--seeds", "5-3"]) == 2
    assert "range ends before it starts" in capsys.readouterr().err


def test_cli_bench_assembly_with_direct_edges_on_two_workers_matches_one(tmp_path, capsys):
    """`bench assembly --generators direct`: the same per-seed outcome serially and on two
    processes, the wall time and the jobs recorded."""
    import json

    from acouman.cli import main

    res = {}
    for jobs in (1, 2):
        js = tmp_path / f"a{jobs}.json"
        assert main(["bench", "assembly", "--formation", "examples/formations/two-triangles.toml", "--seeds", "7-8",
                     "--duration", "2", "--generators", "direct", "--jobs", str(jobs), "--json", str(js),
                     "--out", str(tmp_path / f"runs{jobs}")]) == 0
        res[jobs] = json.loads(js.read_text())
    assert "wall time" in capsys.readouterr().out and res[2]["settings"]["jobs"] == 2 and res[1]["wall_s"] > 0
    lo, hi = res[1]["success_interval"]  # the Wilson interval of the rate over the 2 seeds
    assert 0 <= lo <= res[1]["success_rate"] <= hi <= 1 and hi - lo > 0.5
    assert res[1]["settings"]["overrides"] == {"generators": "direct"}
    keys = ("seed", "assembled", "pose_errors_mm", "orientation_errors_deg", "max_overlap_mm")
    assert [[r[k] for k in keys] for r in res[1]["runs"]] == [[r[k] for k in keys] for r in res[2]["runs"]]
    assert res[1]["runs"][0]["pose_errors_mm"] != res[1]["runs"][1]["pose_errors_mm"]  # two different seeds


def test_cli_bench_assembly_takes_run_settings_checked_once(tmp_path, capsys):
    """`bench assembly --set NAME=VALUE`: the settings reach every seed's run (its saved
    config) and the results; a wrong name, type or form fails once, in one line, before any
    run."""
    import json

    from acouman.cli import main
    from acouman.runtime.log import load_log

    js = tmp_path / "a.json"
    assert main(["bench", "assembly", "--formation", "examples/formations/two-triangles.toml", "--seeds", "3-3",
                 "--duration", "1", "--generators", "direct", "--jobs", "1", "--json", str(js), "--out",
                 str(tmp_path / "runs"), "--set", "rigid_groups=false", "--set", "planner.turn_priority=true",
                 "--set", "qr_scale_assembled=33"]) == 0
    res = json.loads(js.read_text())
    assert res["settings"]["overrides"] == {"rigid_groups": False, "planner": {"turn_priority": True},
                                            "qr_scale_assembled": 33, "generators": "direct"}
    _, config = load_log(tmp_path / "runs" / "seed-3" / "log.npz")
    assert config["run"]["rigid_groups"] is False and config["run"]["qr_scale_assembled"] == 33
    assert config["run"]["planner"]["turn_priority"] is True
    capsys.readouterr()
    for bad, said in ((["nope=1"], "unknown key"), (["rigid_groups=3"], "rigid_groups must be true or false"),
                      (["planner.nope=1"], "[planner] unknown key"), (["seed=4"], "--seeds"),
                      (["rigid_groups"], "expected NAME=VALUE")):
        assert main(["bench", "assembly", "--seeds", "1", "--out", str(tmp_path / "bad"),
                     *[x for b in bad for x in ("--set", b)]]) == 2
        err = capsys.readouterr().err.strip()
        assert said in err and len(err.splitlines()) == 1 and "Traceback" not in err
        assert not (tmp_path / "bad").exists()
