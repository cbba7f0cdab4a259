"""Model predictive control of planar objects (thesis 5.2.2): the condensed QP in the
amplitudes for a fixed sequence of lookup-table entries, accelerated gradient projection,
and particle swarm optimisation over the table indices.

State of one object ``[v_x, x, v_y, y, omega, theta]``; the three 2-state subsystems share
the amplitude ``dP(t)`` and are driven by ``nu(t) = (f_x, f_y, tau)`` of the chosen table
entry (5.19). For fixed nu the predicted states are ``X = A_hat x0 + C P`` (5.25-5.26) and the
amplitudes minimise ``0.5 P'HP + F'P`` under ``0 <= P <= 1700`` (5.28-5.29), with H and F
assembled from the small per-subsystem matrices (5.31, B.3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .models import AxisModel

__all__ = ["power_step", "MPCWeights", "prediction_matrices", "condensed_qp", "condensed_qp_dense", "agp", "AGPResult",
           "DP_MAX", "pso_indices"]

#: Amplitude above the dead zone, at most 2500 - 800 Pa (5.15c, 5.24c).
DP_MAX = 1700.0


@dataclass(frozen=True)
class MPCWeights:
    """Q_t, Q_r (2 x 2 each, SI states) and the amplitude weight R; horizons hc <= hp."""

    Qt: np.ndarray
    Qr: np.ndarray
    R: float
    hp: int = 10
    hc: int = 5

    def __post_init__(self) -> None:
        if not 1 <= self.hc <= self.hp:
            raise ConfigError(f"horizons must satisfy 1 <= hc <= hp, got hc={self.hc}, hp={self.hp}")
        if not self.R > 0:
            raise ConfigError("the amplitude weight R must be positive")


def prediction_matrices(model: AxisModel, hp: int) -> tuple[np.ndarray, np.ndarray]:
    """Powers ``A^k`` (hp + 1, 2, 2) and ``A^k B`` (hp, 2) of one discretised subsystem."""
    Ad, Bd = model.discrete
    powers = np.empty((hp + 1, 2, 2))
    powers[0] = np.eye(2)
    for k in range(1, hp + 1):
        powers[k] = Ad @ powers[k - 1]
    AB = np.einsum("kij,j->ki", powers[:hp], Bd[:, 0])
    return powers, AB


def _subsystem_blocks(powers: np.ndarray, AB: np.ndarray, drive: np.ndarray, x0: np.ndarray, xr: np.ndarray,
                      Q: np.ndarray, hp: int, hc: int) -> tuple[np.ndarray, np.ndarray]:
    """H and F contributions of one subsystem: C_s' Qbar C_s and (A_hat x0 - X_r)' Qbar C_s."""
    # C_s[i, j] (2-vector) = A^{i-j} B drive_j for j < hc, j <= i  (rows i = 0..hp-1 for x(t+i+1))
    lag = np.arange(hp)[:, None] - np.arange(hc)[None, :]
    Cs = np.where((lag >= 0)[..., None], AB[np.clip(lag, 0, hp - 1)], 0.0) * drive[None, :, None]
    free = np.einsum("kij,j->ki", powers[1:hp + 1], x0) - xr  # (hp, 2)
    QC = np.einsum("ab,ijb->ija", Q, Cs)  # (hp, hc, 2)
    H = np.einsum("ija,ika->jk", Cs, QC)
    F = np.einsum("ia,ija->j", free, QC)
    return H, F


def condensed_qp(trans: tuple[np.ndarray, np.ndarray], rot: tuple[np.ndarray, np.ndarray], nu: np.ndarray,
                 x0: np.ndarray, Xr: np.ndarray, w: MPCWeights) -> tuple[np.ndarray, np.ndarray]:
    """H (hc, hc) and F (hc,) by the block-structured formula (5.31).

    Parameters
    ----------
    trans, rot : (powers, AB) of the translational and rotational subsystems
    nu : (hc, 3) world-frame (f_x, f_y, tau) of the chosen table entries
    x0 : (6,) current state ``[v_x, x, v_y, y, omega, theta]``
    Xr : (hp, 6) references for t+1 .. t+hp
    """
    hp, hc = w.hp, w.hc
    H = w.R * np.eye(hc)
    F = np.zeros(hc)
    for s, (pw, ab, Q) in enumerate(((*trans, w.Qt), (*trans, w.Qt), (*rot, w.Qr))):
        h, f = _subsystem_blocks(pw, ab, nu[:, s], x0[2 * s:2 * s + 2], Xr[:, 2 * s:2 * s + 2], Q, hp, hc)
        H += h
        F += f
    return H, F


def condensed_qp_dense(trans_model: AxisModel, rot_model: AxisModel, nu: np.ndarray, x0: np.ndarray,
                       Xr: np.ndarray, w: MPCWeights) -> tuple[np.ndarray, np.ndarray]:
    """The naive construction (5.25-5.29) with the full 6-state matrices, for checking (5.31)."""
    hp, hc = w.hp, w.hc
    At, Bt = trans_model.discrete
    Ar, Br = rot_model.discrete
    A = np.zeros((6, 6))
    B = np.zeros((6, 3))
    A[0:2, 0:2], A[2:4, 2:4], A[4:6, 4:6] = At, At, Ar
    B[0:2, 0], B[2:4, 1], B[4:6, 2] = Bt[:, 0], Bt[:, 0], Br[:, 0]
    Q = np.zeros((6, 6))
    Q[0:2, 0:2], Q[2:4, 2:4], Q[4:6, 4:6] = w.Qt, w.Qt, w.Qr
    Ahat = np.vstack([np.linalg.matrix_power(A, k) for k in range(1, hp + 1)])
    C = np.zeros((6 * hp, hc))
    for i in range(hp):
        for j in range(min(i + 1, hc)):
            C[6 * i:6 * i + 6, j] = np.linalg.matrix_power(A, i - j) @ B @ nu[j]
    Qbar = np.kron(np.eye(hp), Q)
    H = C.T @ Qbar @ C + w.R * np.eye(hc)
    F = (Ahat @ x0 - Xr.reshape(-1)) @ Qbar @ C
    return H, F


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


def pso_indices(cost, m: int, hc: int, rng: np.random.Generator, particles: int = 5, iterations: int = 7,
                warm: np.ndarray | None = None, w_start: float = 0.9, w_end: float = 0.4,
                batch_cost=None):
    """Particle swarm over sequences of ``hc`` table indices in 0..m-1 (5.35), modulo m.

    ``cost(indices) -> float``; ``warm`` (hc,) seeds the first particle (the previous period's
    best shifted by one). ``batch_cost(indices (p, hc)) -> costs (p,)``, when given, scores a
    whole swarm at once instead. Returns (best indices, best cost, evaluations).
    """
    z = rng.uniform(0, m, (particles, hc))
    if warm is not None:
        z[0] = np.asarray(warm, float)
    v = rng.uniform(-m / 4, m / 4, (particles, hc))
    def score(idx: np.ndarray) -> np.ndarray:
        return np.asarray(batch_cost(idx), float) if batch_cost is not None else np.array([cost(i) for i in idx])

    idx = np.mod(np.rint(z), m).astype(int)
    costs = score(idx)
    best_z, best_c = z.copy(), costs.copy()
    g = int(np.argmin(costs))
    gz, gc = z[g].copy(), costs[g]
    evals = particles
    for it in range(1, iterations):
        wk = w_start + (w_end - w_start) * (it - 1) / max(iterations - 2, 1)
        r1, r2 = rng.uniform(0, 2, (2, particles, hc))
        # modulo arithmetic: move along the shorter way round the table
        db = (best_z - z + m / 2) % m - m / 2
        dg = (gz - z + m / 2) % m - m / 2
        v = wk * v + r1 * db + r2 * dg
        z = np.mod(z + v, m)
        idx = np.mod(np.rint(z), m).astype(int)
        costs = score(idx)
        evals += particles
        better = costs < best_c
        best_z[better], best_c[better] = z[better], costs[better]
        g = int(np.argmin(best_c))
        if best_c[g] < gc:
            gz, gc = best_z[g].copy(), best_c[g]
    return np.mod(np.rint(gz), m).astype(int), float(gc), evals
