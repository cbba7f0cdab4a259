"""Stage 6: compare compiled functions with their CasADi source at seeded random inputs."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..problems import get_criterion
from .library import CompiledLibrary

__all__ = ["compare"]


def compare(lib: CompiledLibrary, name: str, samples: int = 50, seed: int = 0) -> dict[str, Any]:
    """Largest relative difference between the compiled point function and CasADi's.

    Inputs: features normal with scale 1000 Pa, targets uniform in [1000, 2500] (gradient
    kinds in +-5e8), options at their defaults, k = 732.7 rad/m.
    """
    c = get_criterion(name)
    cc = lib.get(name)
    f = c.point_function()
    rng = np.random.default_rng(seed)
    worst_r = worst_j = 0.0
    finite = True
    for _ in range(samples):
        z = rng.normal(size=2 * c.n_features) * 1000.0
        t = np.array([rng.uniform(-5e8, 5e8) if s.kind.startswith("gradient") else rng.uniform(1000, 2500)
                      for s in c.targets])
        o = c.option_values()
        k = 732.7
        r_ref, j_ref = (np.asarray(v, dtype=float) for v in f(z, t, o, k))
        r, j = cc.point(z, t, o, k)
        if not (np.isfinite(r_ref).all() and np.isfinite(j_ref).all() and np.isfinite(r).all() and np.isfinite(j).all()):
            finite = False  # NaN compares as no difference: report it, not 0
            continue
        sr = max(np.abs(r_ref).max(), 1e-30)
        sj = max(np.abs(j_ref).max(), 1e-30)
        worst_r = max(worst_r, float(np.abs(r - r_ref[:, 0]).max() / sr))
        worst_j = max(worst_j, float(np.abs(j - j_ref).max() / sj))
    if not finite:
        worst_r = worst_j = float("nan")
    return {"criterion": name, "precision": lib.precision, "samples": samples, "finite": finite,
            "residual_rel_diff": worst_r, "jacobian_rel_diff": worst_j}
