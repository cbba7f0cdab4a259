"""Phases as the generators take them: whole degrees of delay and on/off duties.

A generator channel's phase register holds a delay ``p`` in whole degrees, 0..359 (360 is
the same as 0; above 360 forces the channel off), and its duty register 180 (on, 50 %) or 0
(off). In the field model's convention (pressure ``exp(+j k d)``, transducer ``exp(+j phi)``)
a delay of ``p`` degrees is ``phi = +p * pi / 180`` (``rig-protocols.md`` section 1).
"""

from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = ["DUTY_ON", "DUTY_OFF", "quantise_phases", "degrees_to_phases", "duties", "wrap"]

DUTY_ON = 180
DUTY_OFF = 0


def wrap(phases: np.ndarray) -> np.ndarray:
    """Phases wrapped to [0, 2*pi)."""
    return np.mod(np.asarray(phases, dtype=float), 2.0 * np.pi)


def quantise_phases(phases: np.ndarray) -> np.ndarray:
    """Phases in radians to whole degrees of delay, 0..359, rounded to the nearest degree.

    Raises
    ------
    InputError
        If a phase is NaN or infinite (a generator must never be sent such a value).
    """
    phi = np.asarray(phases, dtype=float)
    if not np.all(np.isfinite(phi)):
        raise InputError("cannot quantise a NaN or infinite phase")
    return (np.rint(np.degrees(wrap(phi))).astype(np.int64)) % 360


def degrees_to_phases(degrees: np.ndarray) -> np.ndarray:
    """Whole degrees of delay back to radians."""
    return np.radians(np.asarray(degrees, dtype=float) % 360.0)


def duties(enabled: np.ndarray) -> np.ndarray:
    """Duty register values: 180 for enabled channels, 0 for disabled ones."""
    return np.where(np.asarray(enabled, dtype=bool), DUTY_ON, DUTY_OFF).astype(np.int64)
