"""Control-oriented models of floating objects (thesis 4.1, 4.3.1, 5.1).

Each axis is a two-state system ``[v, x]`` with ``A = [[-d, 0], [1, 0]]``, ``B = [g, 0]'``,
``C = [0, 1]`` (4.17), discretised with a zero-order hold. Everything is in SI units: the
thesis's identified values in mm, kPa and kPa^2/m are converted where they are defined.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import ConfigError

__all__ = [
    "AxisModel",
    "SPHERE_AMPLITUDE",
    "SPHERE_GRADIENT",
    "CONTROL_PERIOD",
    "DEAD_ZONE",
]

#: Control period, s (25 Hz, thesis 4.2).
CONTROL_PERIOD = 0.040
#: Amplitude below which a high-pressure point exerts no force, Pa (4.3).
DEAD_ZONE = 800.0


@dataclass(frozen=True)
class AxisModel:
    """``v' = -d v + g u``, ``x' = v`` on one axis.

    Parameters
    ----------
    d : float
        Drag rate, 1/s.
    g : float
        Input gain, m/s^2 per unit of input (per Pa in amplitude mode, per Pa^2/m in gradient
        mode).
    Ts : float
        Sampling period for the discretisation, s.
    name : str
        Label.
    """

    d: float
    g: float
    Ts: float = CONTROL_PERIOD
    name: str = "axis"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.d) and self.d > 0):
            raise ConfigError(f"{self.name}: drag d must be positive, got {self.d}")
        if not (np.isfinite(self.g) and self.g != 0):
            raise ConfigError(f"{self.name}: gain g must be finite and non-zero, got {self.g}")
        if not (np.isfinite(self.Ts) and self.Ts > 0):
            raise ConfigError(f"{self.name}: period Ts must be positive, got {self.Ts}")

    @property
    def A(self) -> np.ndarray:
        return np.array([[-self.d, 0.0], [1.0, 0.0]])

    @property
    def B(self) -> np.ndarray:
        return np.array([[self.g], [0.0]])

    @property
    def C(self) -> np.ndarray:
        return np.array([[0.0, 1.0]])

    @cached_property
    def discrete(self) -> tuple[np.ndarray, np.ndarray]:
        """(Ad, Bd) by zero-order hold at ``Ts``: the exponential of ``[[A, B], [0, 0]] Ts``,
        what python-control's ``sample_system(..., method="zoh")`` computes (the tests compare
        the two); without importing python-control, whose import (SciPy's signal and stats
        modules, Matplotlib) took about 2.5 s of every process's start."""
        from scipy.linalg import expm

        M = np.zeros((3, 3))
        M[:2, :2] = self.A * self.Ts
        M[:2, 2:] = self.B * self.Ts
        E = expm(M)
        return E[:2, :2].copy(), E[:2, 2:].copy()

    def with_params(self, d: float | None = None, g: float | None = None) -> "AxisModel":
        return AxisModel(self.d if d is None else d, self.g if g is None else g, self.Ts, self.name)

    def as_dict(self) -> dict[str, float | str]:
        return {"name": self.name, "d": self.d, "g": self.g, "Ts": self.Ts}


# Thesis 4.3.1: dp = 2.48 1/s, gp = 134 mm/s^2 per kPa; dg = 2.20 1/s, gg = -0.122 mm/s^2 per kPa^2/m.
#: Sphere, amplitude fitting (4.5): u = -max(P - 800 Pa, 0) cos(alpha), Pa.
SPHERE_AMPLITUDE = AxisModel(2.48, 134e-3 / 1e3, name="sphere-amplitude")
#: Sphere, gradient fitting (4.7): u = d|P|^2/dx at the ball, Pa^2/m.
SPHERE_GRADIENT = AxisModel(2.20, -0.122e-3 / 1e6, name="sphere-gradient")

# The same models identified on acouman's simulated rig (field physics) by the thesis's own
# procedure, `acouman identify --iterate --model sphere-amplitude|sphere-gradient` (up to 5 runs
# of 60 s from the thesis's values; the mean of the runs designed from identified parameters;
# 2026-12-12, docs/identification.md). The simulated plant is not the thesis's rig: its
# footprint-mean force has no dead zone and varies with the ball's offset from the commanded
# point, which the identified d absorbs.
#: Sphere, amplitude fitting, identified on the simulated rig.
SIM_RIG_AMPLITUDE = AxisModel(1.947, 8.94e-5, name="sphere-amplitude (simulated rig)")
#: Sphere, gradient fitting, identified on the simulated rig.
SIM_RIG_GRADIENT = AxisModel(1.628, -1.198e-10, name="sphere-gradient (simulated rig)")
#: parameter sets for the sphere controller: name -> (amplitude model, gradient model)
SPHERE_PARAMETERS = {"thesis": (SPHERE_AMPLITUDE, SPHERE_GRADIENT), "simulated-rig": (SIM_RIG_AMPLITUDE, SIM_RIG_GRADIENT)}
