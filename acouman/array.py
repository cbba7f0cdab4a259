"""Transducer arrays and the acoustic constants of the piston model."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ConfigError

__all__ = [
    "AcousticConstants",
    "TransducerArray",
    "DEFAULT_OBJECT_PLANE_Z",
    "DEFAULT_PITCH",
    "AMPLITUDE_CAP",
    "GRADIENT_CAP",
]

#: Height of the object plane above the transducers, m (thesis figures 3.1-3.3: z = 75 mm).
DEFAULT_OBJECT_PLANE_Z = 0.075
#: Centre-to-centre spacing of the transducers, m (AA4CC 2019 rig: 10 mm).
DEFAULT_PITCH = 0.010
#: Largest amplitude the rig may produce, Pa: above it the water surface forms bubbles (thesis 3.4).
AMPLITUDE_CAP = 2500.0
#: Largest achievable spatial gradient of |P|^2 in the object plane, Pa^2/m (thesis 3.19).
GRADIENT_CAP = 1.0e9


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ConfigError(f"{name} must be a positive finite number, got {value!r}")
    return value


@dataclass(frozen=True)
class AcousticConstants:
    """Constants of the piston model (thesis 3.3-3.4).

    Parameters
    ----------
    P0 : float
        Nominal pressure amplitude of one transducer at 1 m on its axis, Pa*m.
        Default 5 Pa*m (AA4CC 2019 rig; peers use 1.98 to 8.02).
    radius : float
        Radius of the vibrating piston, m. Default 5 mm (MA40S4S).
    frequency : float
        Drive frequency, Hz. Default 40 kHz.
    speed_of_sound : float
        Speed of sound in air, m/s. Default 343 m/s.
    """

    P0: float = 5.0
    radius: float = 0.005
    frequency: float = 40_000.0
    speed_of_sound: float = 343.0

    def __post_init__(self) -> None:
        for name in ("P0", "radius", "frequency", "speed_of_sound"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))

    @property
    def wavenumber(self) -> float:
        """k = 2*pi*f/c, rad/m."""
        return 2.0 * math.pi * self.frequency / self.speed_of_sound

    @property
    def wavelength(self) -> float:
        """lambda = c/f, m."""
        return self.speed_of_sound / self.frequency

    def as_dict(self) -> dict[str, float]:
        """The constants as a plain dictionary (SI units)."""
        return {
            "P0": self.P0,
            "radius": self.radius,
            "frequency": self.frequency,
            "speed_of_sound": self.speed_of_sound,
        }


@dataclass(frozen=True, eq=False)
class TransducerArray:
    """Positions, normals and enable mask of the transducers, with the model constants.

    Parameters
    ----------
    positions : array_like, shape (N, 3)
        Centre of each transducer's face, m.
    normals : array_like, shape (N, 3), optional
        Unit vector along each transducer's axis, pointing into the field. Default +z.
        Non-unit vectors are normalised.
    enabled : array_like of bool, shape (N,), optional
        Transducers that are driven. Disabled ones get duty 0 and take no part in any solve.
    constants : AcousticConstants, optional
        Constants of the piston model.
    name : str
        A label for logs and plots.
    """

    positions: np.ndarray
    normals: np.ndarray | None = None
    enabled: np.ndarray | None = None
    constants: AcousticConstants = field(default_factory=AcousticConstants)
    name: str = "custom"

    def __post_init__(self) -> None:
        pos = np.array(self.positions, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
            raise ConfigError(f"transducer positions must have shape (N, 3), got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ConfigError("transducer positions contain NaN or infinity")
        n = pos.shape[0]
        if self.normals is None:
            nrm = np.tile([0.0, 0.0, 1.0], (n, 1))
        else:
            nrm = np.array(self.normals, dtype=float)
            if nrm.shape == (3,):
                nrm = np.tile(nrm, (n, 1))
            if nrm.shape != (n, 3) or not np.all(np.isfinite(nrm)):
                raise ConfigError(f"transducer normals must have shape ({n}, 3) and be finite")
            length = np.linalg.norm(nrm, axis=1)
            if np.any(length < 1e-12):
                raise ConfigError("a transducer normal has zero length")
            nrm = nrm / length[:, None]
        if self.enabled is None:
            en = np.ones(n, dtype=bool)
        else:
            en = np.array(self.enabled, dtype=bool).reshape(-1)
            if en.shape != (n,):
                raise ConfigError(f"enable mask must have {n} entries, got {en.shape[0]}")
        if not en.any():
            raise ConfigError("every transducer is disabled")
        if not isinstance(self.constants, AcousticConstants):
            raise ConfigError("constants must be an AcousticConstants instance")
        for a in (pos, nrm, en):
            a.setflags(write=False)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "normals", nrm)
        object.__setattr__(self, "enabled", en)

    # ----------------------------------------------------------------- presets
    @classmethod
    def grid(
        cls,
        nx: int = 16,
        ny: int = 16,
        pitch: float = DEFAULT_PITCH,
        constants: AcousticConstants | None = None,
        name: str | None = None,
    ) -> "TransducerArray":
        """A flat rectangular grid in the plane z = 0, centred at the origin, facing +z.

        Transducer ``i`` sits at ``x = x0 + pitch * (i // ny)``, ``y = y0 + pitch * (i % ny)``,
        the order of the 2019 AA4CC rig (``rig-protocols.md`` section 4).
        """
        if nx < 1 or ny < 1:
            raise ConfigError("a grid needs at least one transducer in each direction")
        pitch = _positive("pitch", pitch)
        i = np.arange(nx * ny)
        x = (i // ny - (nx - 1) / 2.0) * pitch
        y = (i % ny - (ny - 1) / 2.0) * pitch
        pos = np.column_stack([x, y, np.zeros_like(x)])
        return cls(pos, constants=constants or AcousticConstants(), name=name or f"grid{nx}x{ny}")

    @classmethod
    def acouman16(cls, constants: AcousticConstants | None = None) -> "TransducerArray":
        """The AcouMan rig: 16 x 16 transducers at 10 mm pitch (the default array)."""
        return cls.grid(16, 16, DEFAULT_PITCH, constants, name="acouman16x16")

    @classmethod
    def aa4cc2019(cls, constants: AcousticConstants | None = None) -> "TransducerArray":
        """The 2019 AA4CC platform: 8 x 8 transducers at 10 mm pitch."""
        return cls.grid(8, 8, DEFAULT_PITCH, constants, name="aa4cc2019-8x8")

    @classmethod
    def preset(cls, name: str, constants: AcousticConstants | None = None) -> "TransducerArray":
        """An array by preset name: ``acouman16`` (default rig) or ``aa4cc2019``."""
        presets = {"acouman16": cls.acouman16, "aa4cc2019": cls.aa4cc2019}
        if name not in presets:
            raise ConfigError(f"unknown array preset {name!r}; choose one of {sorted(presets)}")
        return presets[name](constants)

    # -------------------------------------------------------------- properties
    @property
    def n(self) -> int:
        """Number of transducers, enabled or not."""
        return int(self.positions.shape[0])

    @property
    def n_enabled(self) -> int:
        """Number of driven transducers."""
        return int(self.enabled.sum())

    def with_enabled(self, enabled: Any) -> "TransducerArray":
        """A copy with another enable mask."""
        return TransducerArray(self.positions, self.normals, enabled, self.constants, self.name)

    def with_constants(self, constants: AcousticConstants) -> "TransducerArray":
        """A copy with other model constants."""
        return TransducerArray(self.positions, self.normals, self.enabled, constants, self.name)

    def describe(self) -> dict[str, Any]:
        """A JSON-friendly description (positions in m)."""
        return {
            "name": self.name,
            "n": self.n,
            "n_enabled": self.n_enabled,
            "constants": self.constants.as_dict(),
        }
