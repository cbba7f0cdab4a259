"""Success rates over seeds: Wilson intervals and McNemar's exact test, against scipy, and
`acouman bench compare` on two sweeps' files."""

import json
import math

import pytest
from scipy.stats import binomtest

from acouman.errors import InputError
from acouman.experiments.stats import compare_sweeps, mcnemar_exact, wilson_interval


@pytest.mark.parametrize("k, n", [(0, 1), (1, 1), (38, 60), (58, 100), (99, 100), (0, 20), (7, 13)])
def test_wilson_interval_is_scipys(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12)
    assert lo <= k / n <= hi


@pytest.mark.parametrize("b, c", [(13, 7), (12, 23), (15, 6), (0, 5), (3, 3), (1, 0), (40, 2)])
def test_mcnemar_exact_is_a_binomial_test_of_the_discordant_seeds(b, c):
    assert mcnemar_exact(b, c) == pytest.approx(binomtest(min(b, c), b + c, 0.5).pvalue, rel=1e-12)
    assert mcnemar_exact(b, c) == mcnemar_exact(c, b)


def test_mcnemar_without_discordant_seeds_and_bad_counts():
    assert mcnemar_exact(0, 0) == 1.0
    with pytest.raises(InputError):
        mcnemar_exact(-1, 3)
    with pytest.raises(InputError):
        wilson_interval(5, 3)


def _sweep(outcomes: dict[int, float | None], formation: str = "examples/formations/four-triangles.toml") -> dict:
    return {"benchmark": "assembly", "settings": {"formation": formation, "deadline": 30.0, "duration": 40.0},
            "runs": [{"seed": s, "success": t is not None, "time_s": t} for s, t in outcomes.items()]}


def test_compare_counts_the_seeds_each_won_on_the_common_seeds():
    a = _sweep({0: 10.0, 1: 12.0, 2: None, 3: 20.0, 4: None, 9: 5.0})
    b = _sweep({0: 14.0, 1: None, 2: 11.0, 3: 22.0, 4: None, 5: 8.0})
    c = compare_sweeps(a, b)
    assert c["seeds"] == 5 and c["both"] == 2 and c["only_first"] == [1] and c["only_second"] == [2]
    assert c["first"]["successes"] == 3 and c["second"]["successes"] == 3
    assert c["first"]["median_both_s"] == 15.0 and c["second"]["median_both_s"] == 18.0
    assert c["p_value"] == 1.0


def test_compare_refuses_unlike_sweeps():
    a = _sweep({0: 10.0})
    with pytest.raises(InputError, match="share no seed"):
        compare_sweeps(a, _sweep({1: 10.0}))
    with pytest.raises(InputError, match="formation"):
        compare_sweeps(a, _sweep({0: 10.0}, "examples/formations/hexagon.toml"))
    with pytest.raises(InputError, match="not a bench assembly result"):
        compare_sweeps(a, {"benchmark": "triangles", "runs": []})


def test_cli_bench_compare(tmp_path, capsys):
    """Two files: both intervals, the seeds only one won, the test's p-value and verdict; a
    comparison file; bad files and levels give one line and exit 2."""
    from acouman.cli import main

    fa, fb = tmp_path / "a.json", tmp_path / "b.json"
    fa.write_text(json.dumps(_sweep({s: (10.0 if s < 30 else None) for s in range(40)})))
    fb.write_text(json.dumps(_sweep({s: (12.0 if s < 10 else None) for s in range(40)})))
    assert main(["bench", "compare", str(fa), str(fb), "--json", str(tmp_path / "c.json")]) == 0
    out = capsys.readouterr().out
    assert "30 of 40 seeds" in out and "10 of 40 seeds" in out and "only the second 0 []" in out
    p = 2 * 0.5 ** 20
    assert f"p = {p:.3g} (they differ at 0.05)" in out
    c = json.loads((tmp_path / "c.json").read_text())
    assert c["only_first"] == list(range(10, 30)) and math.isclose(c["p_value"], p)
    fb.write_text(json.dumps(_sweep({s: (10.0 if s < 28 or s == 35 else None) for s in range(40)})))
    assert main(["bench", "compare", str(fa), str(fb)]) == 0
    assert "(not told apart at 0.05)" in capsys.readouterr().out
    (tmp_path / "bad.json").write_text("{not json")
    for args, said in (([str(fa), str(tmp_path / "bad.json")], "not a JSON file"),
                       ([str(fa), str(tmp_path / "none.json")], "cannot read it"),
                       ([str(fa), str(fb), "--alpha", "1.5"], "--alpha must be between 0 and 1")):
        assert main(["bench", "compare", *args]) == 2
        err = capsys.readouterr().err.strip()
        assert said in err and len(err.splitlines()) == 1 and "Traceback" not in err
