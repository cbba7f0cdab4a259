"""Inputs and outputs of the generated stand-alone driver (``driver.c``), for cross-checks.

The driver reads one problem from a binary file and prints the point function's outputs and
the LM result; running it natively and under ``qemu-aarch64`` on the same file checks that
the Raspberry Pi build computes what the native build computes.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..problems.field_problem import FieldProblem

__all__ = ["write_driver_input", "parse_driver_output"]


def write_driver_input(path: str | Path, problem: FieldProblem, phi0: np.ndarray, z: np.ndarray,
                       zt: np.ndarray, max_iterations: int = 100, tolerance: float = 1e-4) -> None:
    """Write the driver's input file (layout documented in ``driver.c``)."""
    c = problem.criterion
    name = c.name.encode()
    rre, rim, tg, op = problem.packed(np.float64)
    head = struct.pack("<i", len(name)) + name + struct.pack(
        "<7i", problem.n_points, problem.n_phases, c.n_features, c.n_targets, len(c.options),
        c.n_residuals, max_iterations)
    body = np.concatenate([
        rre.ravel(), rim.ravel(), problem.targets.ravel(), problem.options.ravel(),
        [problem.array.constants.wavenumber], np.asarray(phi0, float).ravel(), [tolerance],
        np.asarray(z, float).ravel(), np.asarray(zt, float).ravel(),
        problem.points.ravel(), problem.array.positions.ravel(), problem.array.normals.ravel(),
        problem.array.enabled.astype(float), [problem.array.constants.wavenumber * problem.array.constants.radius,
                                               problem.array.constants.P0],
    ]).astype("<f8")
    Path(path).write_bytes(head + body.tobytes())


def parse_driver_output(text: str) -> dict[str, np.ndarray | int]:
    """Parse the driver's ``key value`` lines into arrays (repeated keys) and integers."""
    vals: dict[str, list[float]] = {}
    for line in text.strip().splitlines():
        key, value = line.split()
        vals.setdefault(key, []).append(float(value))
    out: dict[str, np.ndarray | int] = {}
    for key, v in vals.items():
        out[key] = int(v[0]) if key in ("status", "iterations", "evaluations", "shape_status",
                                        "shape_iterations") else np.array(v)
    return out
