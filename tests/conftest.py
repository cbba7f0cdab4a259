"""Shared fixtures and the one table of tolerances the suite uses."""

from __future__ import annotations

import numpy as np
import pytest

from acouman.array import TransducerArray

#: Every numerical tolerance of the suite, in one place (relative unless named otherwise).
TOL = {
    "model_vs_direct": 1e-12,  # vectorised piston model against a scalar direct summation
    "fd_first": 1e-6,  # central differences, first derivatives
    "fd_second": 1e-5,  # central differences of analytic first derivatives
    "appendix_b": 1e-12,  # real formulas of appendix B against complex evaluation
    "jacobian_fd": 1e-6,  # phase Jacobians against central differences
    "backend_equal": 1e-12,  # generated Python against the CasADi function
    "lm_step": 1e-9,  # kernel-trick step against the dense normal equations
    "lm_step_qp": 1e-6,  # against CVXPY/OSQP solutions of the same subproblem
    "solve_residual": 1e-4,  # solver stopping tolerance on the dimensionless residuals
    "table_focus": 1e-4,  # interpolated directivity: focus amplitude
    "table_propagator": 3e-3,  # interpolated directivity: any single propagator
}


@pytest.fixture(scope="session")
def array16() -> TransducerArray:
    return TransducerArray.acouman16()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def random_plane_points(rng: np.random.Generator, n: int, half: float = 0.04, z: float = 0.075,
                        spacing: float = 0.015) -> np.ndarray:
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = np.array([*rng.uniform(-half, half, 2), z])
        if all(np.linalg.norm(p - q) >= spacing for q in pts):
            pts.append(p)
    return np.array(pts)
