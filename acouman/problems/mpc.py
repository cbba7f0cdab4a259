"""The MPC problem of planar objects (thesis 5.2.2): models, weights and the condensed QP in the
amplitudes for a fixed sequence of lookup-table entries (5.25-5.31, B.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..models import AxisModel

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


# (5.36) in the thesis's units (mm, kPa): dt = 0.814, gt = 5.99 mm/s^2 per kPa of f dP;
# dr = 1.16, gr = 0.0243 rad/s^2 per kPa mm of tau dP. In SI: gt = 5.99e-6 m/s^2 per Pa,
# gr = 0.0243 rad/s^2 per Pa m.
TRIANGLE_TRANSLATION = AxisModel(0.814, 5.99e-6, name="triangle-translation")


TRIANGLE_ROTATION = AxisModel(1.16, 0.0243, name="triangle-rotation")


# The same identified on acouman's simulated rig (field physics, sub-aperture foci) by the
# thesis's procedure, `acouman identify --iterate --model triangle` (docs/identification.md).
TRIANGLE_SIM_RIG_TRANSLATION = AxisModel(0.797, 3.85e-6, name="triangle-translation (simulated rig)")


TRIANGLE_SIM_RIG_ROTATION = AxisModel(1.201, 0.0191, name="triangle-rotation (simulated rig)")


#: (5.38): Qt = diag(1, 10), Qr = 100 diag(1, 10), R = 1 (kPa^2), hc = 5, hp = 10.
MPC_WEIGHTS = MPCWeights(Qt=np.diag([1.0, 10.0]) * 1e6, Qr=100 * np.diag([1.0, 10.0]), R=1e-6, hp=10, hc=5)




#: PSO's inertia weight, from its first to its last iteration (:func:`acouman.solvers.pso.pso_indices`).
PSO_INERTIA = (0.9, 0.4)

#: What the compiled MPC step takes at run time, in this order (``mpc_parameters``).
MPC_PARAMETER_NAMES = ("d_t", "g_t", "Ts_t", "d_r", "g_r", "Ts_r", "Qt_00", "Qt_01", "Qt_10", "Qt_11",
                       "Qr_00", "Qr_01", "Qr_10", "Qr_11", "qr_scale", "R")


def mpc_structure(weights: MPCWeights, m: int, particles: int, iterations: int, agp_iterations: int,
                  power_iterations: int = 30) -> dict:
    """What a compiled MPC step is generated for, and must match to serve a planner: the
    horizons, the table's size, the swarm's size and iterations, the solver's iteration
    counts, the amplitude bound and PSO's inertia schedule. The models, weights and table
    values are run-time inputs (:func:`mpc_parameters`) and not part of it. Its
    :func:`structure_hash` names it in the MPC manifest."""
    return {"hp": int(weights.hp), "hc": int(weights.hc), "m": int(m), "particles": int(particles),
            "iterations": int(iterations), "agp_iterations": int(agp_iterations),
            "power_iterations": int(power_iterations), "dp_max": DP_MAX,
            "w_start": PSO_INERTIA[0], "w_end": PSO_INERTIA[1]}


def structure_hash(structure: dict) -> str:
    """SHA-256 of an :func:`mpc_structure` description (keys sorted, numbers as written by JSON)."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(structure, sort_keys=True).encode()).hexdigest()


def mpc_parameters(translation: AxisModel, rotation: AxisModel, weights: MPCWeights,
                   qr_scale: float = 1.0) -> np.ndarray:
    """The run-time parameter vector of the compiled MPC step (:data:`MPC_PARAMETER_NAMES`):
    drag, gain and period of both subsystems, Q_t and Q_r (row-major), the factor on Q_r (the
    step uses ``qr_scale * Q_r``) and R."""
    Qt, Qr = np.asarray(weights.Qt, float), np.asarray(weights.Qr, float)
    if Qt.shape != (2, 2) or Qr.shape != (2, 2):
        raise ConfigError("Q_t and Q_r must be 2 x 2")
    return np.array([translation.d, translation.g, translation.Ts, rotation.d, rotation.g, rotation.Ts,
                     *Qt.ravel(), *Qr.ravel(), float(qr_scale), float(weights.R)], float)
