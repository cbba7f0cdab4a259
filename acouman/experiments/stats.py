"""How far a success rate over seeds can be trusted, and whether two sweeps differ.

A simulated assembly run is chaotic in its seed: a change that acts only within millimetres
of the goals flips many seeds both ways. A sweep's success count is then best read as a draw
of the variant's success rate, and two sweeps on the same seeds are compared through the
seeds on which they disagree (McNemar's exact test), not through their counts alone.
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

from ..errors import InputError

__all__ = ["wilson_interval", "mcnemar_exact", "compare_sweeps"]


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success rate (scipy's ``binomtest(...).proportion_ci``).

    Returns (low, high) in [0, 1]; (0, 1) for no trials.
    """
    if trials < 0 or not 0 <= successes <= max(trials, 0):
        raise InputError(f"need 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return 0.0, 1.0
    from scipy.stats import binomtest

    ci = binomtest(successes, trials).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided p-value of McNemar's exact test: the probability, were both variants equally
    good, of a split of the discordant seeds at least as uneven as ``only_a`` against
    ``only_b`` (scipy's binomial test of one count at one half)."""
    if only_a < 0 or only_b < 0:
        raise InputError("the counts of discordant seeds must be non-negative")
    if only_a + only_b == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(only_a, only_a + only_b, 0.5).pvalue)


def compare_sweeps(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Two ``bench assembly`` results on their common seeds: each one's successes with their
    Wilson intervals, the seeds only one of them won, McNemar's exact p-value and the medians
    of the times of the seeds both won.

    Raises
    ------
    InputError
        If either is not an assembly sweep, they differ in formation, deadline or duration,
        or they share no seed.
    """
    runs = []
    for name, r in (("first", a), ("second", b)):
        if not isinstance(r, dict) or r.get("benchmark") != "assembly" or not isinstance(r.get("runs"), list):
            raise InputError(f"the {name} file is not a bench assembly result (its JSON)")
        try:
            runs.append({int(x["seed"]): (bool(x["success"]), x["time_s"]) for x in r["runs"]})
        except (KeyError, TypeError, ValueError):
            raise InputError(f"the {name} file's runs lack a seed, success or time_s") from None
    for key in ("formation", "deadline", "duration"):
        va, vb = (r.get("settings", {}).get(key) for r in (a, b))
        if key == "formation" and va is not None and vb is not None:
            va, vb = Path(str(va)).name, Path(str(vb)).name
        if va != vb:
            raise InputError(f"the sweeps differ in their {key} ({va} against {vb}): compare like with like")
    ra, rb = runs
    seeds = sorted(set(ra) & set(rb))
    if not seeds:
        raise InputError("the two sweeps share no seed")
    both = [s for s in seeds if ra[s][0] and rb[s][0]]
    only_a = [s for s in seeds if ra[s][0] and not rb[s][0]]
    only_b = [s for s in seeds if rb[s][0] and not ra[s][0]]
    n = len(seeds)
    ka, kb = len(both) + len(only_a), len(both) + len(only_b)
    med = (lambda r: float(statistics.median(r[s][1] for s in both)) if both else None)
    return {"seeds": n, "first": {"successes": ka, "interval": wilson_interval(ka, n), "median_both_s": med(ra)},
            "second": {"successes": kb, "interval": wilson_interval(kb, n), "median_both_s": med(rb)},
            "both": len(both), "only_first": only_a, "only_second": only_b,
            "p_value": mcnemar_exact(len(only_a), len(only_b))}
