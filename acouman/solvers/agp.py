"""Accelerated gradient projection for box-constrained QPs (thesis 5.32-5.34)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..problems.mpc import DP_MAX


@dataclass
class AGPResult:
    x: np.ndarray
    iterations: int
    step: float


def power_step(Hs: np.ndarray, iterations: int = 30) -> float:
    """``1 / (1.001 lambda_max)`` by power iteration from a uniform start, as the generated C
    computes it (an upper bound on lambda_max within 1e-3 on these QPs)."""
    v = np.ones(Hs.shape[0]) / np.sqrt(Hs.shape[0])
    for _ in range(iterations):
        v = Hs @ v
        v = v / np.linalg.norm(v)
    return 1.0 / (1.001 * float(v @ Hs @ v))


def agp(H: np.ndarray, F: np.ndarray, lb: float = 0.0, ub: float = DP_MAX, iterations: int = 35,
        x0: np.ndarray | None = None, scale: bool = True, tol: float = 0.0, step: str = "eig") -> AGPResult:
    """Accelerated gradient projection for ``min 0.5 x'Hx + F'x`` on a box (5.32-5.34).

    ``s = x_k + beta_k (x_k - x_{k-1})``, ``beta_k = (k - 1)/(k + 2)``,
    ``x_{k+1} = clip(s - lambda (H s + F), lb, ub)`` with ``lambda = 1/lambda_max(H)``.
    With ``scale`` the variables are first scaled by ``diag(H)^-1/2`` (a box stays a box),
    which lowers the condition number the method sees. Stops early when the projected
    gradient step falls below ``tol`` (0: run all iterations). ``step="power"`` takes the
    step size from 30 power iterations, exactly as the generated C does.
    """
    n = H.shape[0]
    d = 1.0 / np.sqrt(np.maximum(np.diag(H), 1e-300)) if scale else np.ones(n)
    Hs = H * d[:, None] * d[None, :]
    Fs = F * d
    lo, hi = lb / d, ub / d
    lam = 1.0 / float(np.linalg.eigvalsh(Hs)[-1]) if step == "eig" else power_step(Hs)
    x = np.clip((x0 if x0 is not None else np.zeros(n)) / d, lo, hi)
    prev = x.copy()
    k = 0
    for k in range(iterations):
        beta = 0.0 if k == 0 else (k - 1) / (k + 2)
        s = x + beta * (x - prev)
        prev = x
        x = np.clip(s - lam * (Hs @ s + Fs), lo, hi)
        if tol > 0 and np.max(np.abs(x - prev) * d) <= tol:
            break
    return AGPResult(np.clip(x * d, lb, ub), k + 1, lam)  # the scaling round-trip stays in the box


