"""Run logs: one self-describing ``.npz`` per run in one schema for every task, rewritten
atomically during the run so that an interrupted run leaves a complete log up to the
interruption; :func:`load_log` is the one reader.

Every period records ``t`` (s), ``phases`` (rad, as sent), ``phases_deg`` (whole degrees),
``duties``, ``points`` (n, 3), ``amplitudes`` (n,), ``gradients`` (n, 2), ``reference``,
``measured``, ``true`` and ``estimate`` (n, 2 for balls, n, 3 x y theta for planar objects;
``true`` NaN on a real rig), ``poses`` (n, 3: the measured poses with their angle, NaN where
the source gives none), ``u`` (the controller's inputs), ``compute_s``, ``solve_ok``,
``solve_iterations``, ``generator_ok``, ``stage_s`` (the time of each of
:data:`acouman.runtime.loop.STAGES`), and a task's own values (assembly: ``goal``,
``slot``, ``stage``). Once per run: ``transducers``, ``config`` (JSON, with ``task``),
``schema_version``, ``periods``, ``complete`` and ``outputs_off_at_exit`` (as measured).
"""

from __future__ import annotations

import json
import os
import signal
import time
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["RunLog", "load_log", "sigterm_as_interrupt", "SCHEMA_VERSION"]

#: Version of the log layout above; :func:`load_log` refuses logs of another.
SCHEMA_VERSION = 1


class RunLog:
    """Collects per-period records and writes them to ``path``.

    Parameters
    ----------
    path : path
        The ``.npz`` file.
    static : dict of arrays
        Arrays written once (``transducers``...).
    config : dict
        The configuration of the run, stored as JSON text under ``config``.
    flush_every : float
        Seconds of wall time between rewrites of the file during the run.
    """

    def __init__(self, path: str | Path, static: dict[str, np.ndarray], config: dict[str, Any],
                 flush_every: float = 2.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.static = {k: np.asarray(v) for k, v in static.items()}
        self.config = config
        self.flush_every = float(flush_every)
        self.records: dict[str, list[np.ndarray]] = {}
        self._last_flush = time.monotonic()
        self.complete = False

    def __len__(self) -> int:
        return len(next(iter(self.records.values()), []))

    def record(self, **values: Any) -> None:
        """Append one period; every period must give the same keys. Arrays are kept as given
        (not copied): a caller may complete a row after recording it."""
        if self.records and set(values) != set(self.records):
            missing = set(self.records) ^ set(values)
            raise ValueError(f"log record keys differ from earlier periods: {sorted(missing)}")
        for k, v in values.items():
            self.records.setdefault(k, []).append(np.asarray(v))
        if time.monotonic() - self._last_flush >= self.flush_every:
            self.flush()

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.stack(v) if v else np.zeros(0) for k, v in self.records.items()}
        out.update(self.static)
        return out

    def flush(self, complete: bool = False) -> Path:
        """Write everything recorded so far (atomically: a reader never sees half a file)."""
        self.complete = complete or self.complete
        arrays = self.arrays()
        arrays["config"] = np.array(json.dumps(self.config, default=_jsonable))
        arrays["complete"] = np.array(self.complete)
        arrays["periods"] = np.array(len(self))
        arrays["schema_version"] = np.array(SCHEMA_VERSION)
        tmp = self.path.with_name(self.path.name + ".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, self.path)
        self._last_flush = time.monotonic()
        return self.path


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def load_log(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays of a run log and its configuration, for every task.

    Raises
    ------
    InputError
        If the file is missing, not a run log, or of another schema version.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"run log {str(p)!r} does not exist")
    try:
        with np.load(p, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{p}: not a readable run log ({type(exc).__name__}: {exc})") from None
    if "config" not in arrays or "t" not in arrays:
        raise InputError(f"{p}: not a run log (no config or t)")
    version = int(arrays.pop("schema_version", 0))
    if version != SCHEMA_VERSION:
        raise InputError(f"{p}: log schema version {version}, this acouman reads version {SCHEMA_VERSION}")
    try:
        config = json.loads(str(arrays.pop("config")))
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: the log's configuration is not JSON: {exc}") from None
    return arrays, config


@contextmanager
def sigterm_as_interrupt():
    """Within the block SIGTERM raises KeyboardInterrupt("SIGTERM"), so that every ``finally``
    (outputs off, log written) runs as on Ctrl-C; the previous handler is restored after."""
    previous = signal.getsignal(signal.SIGTERM)

    def on_term(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
