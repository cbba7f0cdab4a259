"""Seed sweeps on every core, or on a cluster, through joblib.

A sweep is a list of independent, seeded simulated runs. :func:`sweep` runs them through
``joblib.Parallel``: on this machine in worker processes (joblib's ``loky`` backend, one per
core by default); elsewhere on whatever backend the caller's ``joblib.parallel_config``
names (``dask`` with a ``dask.distributed.Client``, ``ray`` after
``ray.util.joblib.register_ray()``), without any change to acouman. Each run is a pure
function of its arguments, so a seed gives the same result whichever worker runs it.
"""

from __future__ import annotations

import os
import re
from typing import Any, Callable, Iterable, Sequence

from ..errors import InputError

__all__ = ["parse_seeds", "sweep", "default_jobs", "parallel_backend"]


def default_jobs() -> int:
    """Every core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def parse_seeds(text: str | int, what: str = "--seeds") -> list[int]:
    """Seeds from ``N`` (0 to N-1), ``A-B`` (A to B inclusive) or ``A,B,C``; a clear error otherwise.

    Examples
    --------
    >>> parse_seeds("3"), parse_seeds("1000-1002"), parse_seeds("4,7")
    ([0, 1, 2], [1000, 1001, 1002], [4, 7])
    """
    s = str(text).strip()
    if re.fullmatch(r"\d+", s):
        n = int(s)
        if n < 1:
            raise InputError(f"{what} {s}: give at least one seed")
        return list(range(n))
    m = re.fullmatch(r"(\d+)\s*-\s*(\d+)", s)
    if m:
        a, b = int(m.group(1)), int(m.group(2))
        if b < a:
            raise InputError(f"{what} {s}: the range ends before it starts")
        return list(range(a, b + 1))
    if re.fullmatch(r"\d+(\s*,\s*\d+)+", s):
        seeds = [int(v) for v in s.split(",")]
        if len(set(seeds)) != len(seeds):
            raise InputError(f"{what} {s}: a seed is repeated")
        return seeds
    raise InputError(f"{what} {s!r}: use N (seeds 0..N-1), A-B (A to B inclusive) or A,B,C")


def parallel_backend(name: str | None, scheduler: str | None = None) -> dict[str, Any]:
    """Keyword arguments of ``joblib.parallel_config`` for a backend named on the command line.

    ``loky`` (processes on this machine, the default), ``threading``, ``dask`` (with
    ``scheduler``, the address of a ``dask.distributed`` scheduler) or ``ray`` (connects to
    the Ray cluster ``RAY_ADDRESS`` names, else starts a local one).
    """
    if name in (None, "loky", "threading", "multiprocessing"):
        if scheduler:
            raise InputError("--scheduler goes with --parallel-backend dask")
        return {"backend": name or "loky"}
    if name == "dask":
        try:
            from dask.distributed import Client
        except ImportError:
            raise InputError("--parallel-backend dask needs dask.distributed (pip install 'dask[distributed]')") from None
        client = Client(scheduler) if scheduler else Client(processes=True)
        return {"backend": "dask", "_client": client}
    if name == "ray":
        try:
            from ray.util.joblib import register_ray
        except ImportError:
            raise InputError("--parallel-backend ray needs ray (pip install 'ray[default]')") from None
        register_ray()
        return {"backend": "ray"}
    raise InputError(f"unknown --parallel-backend {name!r}; use loky, threading, dask or ray")


def sweep(fn: Callable[..., dict[str, Any]], jobs: Iterable[Sequence[Any]], n_jobs: int | None = None,
          backend: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """``[fn(*job) for job in jobs]``, in parallel; results in the order of ``jobs``.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled to the workers).
    jobs : iterable of argument tuples
    n_jobs : int, optional
        Workers; default every core (:func:`default_jobs`). 1 runs in this process.
    backend : dict, optional
        From :func:`parallel_backend`; default: the caller's ``joblib.parallel_config``, else loky.
    """
    jobs = [tuple(j) for j in jobs]
    n = default_jobs() if n_jobs is None else int(n_jobs)
    if n < 1:
        raise InputError(f"--jobs must be at least 1, got {n}")
    if n == 1 or len(jobs) <= 1:
        return [fn(*j) for j in jobs]
    from joblib import Parallel, delayed, parallel_config

    cfg = {k: v for k, v in (backend or {}).items() if not k.startswith("_")}
    with parallel_config(**cfg):
        return list(Parallel(n_jobs=min(n, len(jobs)) if cfg.get("backend", "loky") == "loky" else n)(
            delayed(fn)(*j) for j in jobs))
