"""A finished run's ``log.npz`` in the console: an overview for the timeline and its plots,
then one period at a time as the operator scrubs."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InputError
from ..runtime.log import load_log
from .state import finite_rows

__all__ = ["Replay"]


class Replay:
    """One run log, loaded once."""

    def __init__(self, arrays: dict[str, np.ndarray], config: dict[str, Any], path: str) -> None:
        self.a, self.config, self.path = arrays, config, path
        self.T = len(arrays["t"])

    @classmethod
    def open(cls, path: str) -> "Replay":
        arrays, config = load_log(path)
        if len(arrays["t"]) == 0:
            raise InputError(f"{path}: the log has no periods")
        return cls(arrays, config, path)

    def overview(self) -> dict[str, Any]:
        """The timeline: times, tracking error (mm, mean over objects) and compute (ms) per period."""
        a = self.a
        ref, est = a["reference"][..., :2], a["estimate"][..., :2]
        err = np.linalg.norm(est - ref, axis=-1)
        with np.errstate(invalid="ignore"):
            e = np.nanmean(np.where(np.isfinite(err), err, np.nan), axis=1) * 1e3 if err.ndim == 2 else err
        return {"path": self.path, "task": self.config.get("task"), "periods": self.T,
                "t": np.round(a["t"], 3).tolist(),
                "error_mm": [None if not np.isfinite(v) else round(float(v), 3) for v in e],
                "compute_ms": np.round(a["compute_s"] * 1e3, 3).tolist()}

    def frame(self, k: Any) -> dict[str, Any]:
        """Period ``k`` as the live view draws it."""
        if isinstance(k, bool) or not isinstance(k, (int, float)) or not np.isfinite(k):
            raise InputError(f"period must be a number, got {k!r}")
        i = int(min(max(int(k), 0), self.T - 1))
        a = self.a
        true = a["true"][i] if "true" in a else None
        return {"k": i, "t": float(a["t"][i]), "measured": finite_rows(a["measured"][i]),
                "estimate": finite_rows(a["estimate"][i]), "reference": finite_rows(a["reference"][i]),
                "truth": finite_rows(true), "points": finite_rows(a["points"][i][:, :2]),
                "amplitudes": [None if not np.isfinite(v) else round(float(v)) for v in a["amplitudes"][i]],
                "compute_ms": round(float(a["compute_s"][i]) * 1e3, 3),
                "duties_on": int(np.count_nonzero(a["duties"][i])), "acked": bool(a["generator_ok"][i]),
                "second": finite_rows(a["second_point"][i]) if "second_point" in a else None}
