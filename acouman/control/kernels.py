"""The controllers' pairwise geometry in the generated library (``planner.c``): the triangle
controller's clearance test and the assembly planner's repulsion, for every pair at once.

The numpy code beside each caller (:meth:`TriangleController._clear_many_numpy`,
:meth:`AssemblySupervisor._pair_terms_numpy`) is the reference; the two agree bit for bit
(tested). A controller asks for the kernels with its ``geometry_backend``: ``auto`` takes them
where the library is built (building the committed sources on first use) and says so, once,
in the log when it cannot; ``c`` requires them; ``numpy`` takes the reference.
"""

from __future__ import annotations

import logging
from typing import Any

from ..errors import ConfigError

__all__ = ["GEOMETRY_BACKENDS", "geometry_kernels"]

GEOMETRY_BACKENDS = ("auto", "numpy", "c")

_log = logging.getLogger("acouman.control")


class _Kernels:
    tried = False
    lib: Any = None
    note = ""


def geometry_kernels(backend: str = "auto") -> tuple[Any, str]:
    """The compiled library with ``clearance`` and ``pair_terms`` (or None) for ``backend``,
    and a note: empty when compiled, else why not.

    Raises
    ------
    ConfigError
        For an unknown backend, or ``c`` where the kernels cannot be had.
    """
    if backend not in GEOMETRY_BACKENDS:
        raise ConfigError(f"geometry_backend must be one of {', '.join(GEOMETRY_BACKENDS)}, got {backend!r}")
    if backend == "numpy":
        return None, "numpy requested"
    if not _Kernels.tried:
        _Kernels.tried = True
        try:
            from ..codegen import CodegenError, load

            try:
                lib = load()
                if lib.clearance is None or lib.pair_terms is None:
                    _Kernels.note = "the build has no planner kernels; run `acouman codegen`"
                else:
                    _Kernels.lib = lib
            except CodegenError as exc:
                _Kernels.note = str(exc)
        except ImportError as exc:  # pragma: no cover - casadi is a dependency
            _Kernels.note = str(exc)
        if _Kernels.lib is None:
            _log.warning("controllers: pairwise geometry on the numpy path (%s)", _Kernels.note)
    if _Kernels.lib is None and backend == "c":
        raise ConfigError(f"geometry_backend c: no compiled kernels: {_Kernels.note}")
    return _Kernels.lib, ("" if _Kernels.lib is not None else _Kernels.note)
