"""Code generation for the real-time path (``acouman codegen``).

Stages, each callable on its own: :func:`describe` (what a problem is and its hash),
:func:`validate` (consistent sizes), :func:`generate` (CasADi C for the criterion plus the
Levenberg-Marquardt driver rendered around it), :func:`build` (the system C compiler, for
``native`` or ``aarch64``), :func:`load` (ctypes), and :func:`compare` (the compiled functions
against their CasADi source). :func:`codegen` runs them in order.
"""

from __future__ import annotations

from .compare import compare
from .library import LM_STATUS, CompiledCriterion, CompiledLibrary, load
from .pipeline import (
    TARGETS,
    CodegenError,
    CodegenReport,
    build,
    build_dir,
    codegen,
    default_out_dir,
    describe,
    ensure_built,
    generate,
    machine_key,
    read_manifest,
    sources_dir,
    validate,
)

__all__ = [
    "LM_STATUS",
    "ensure_built",
    "machine_key",
    "TARGETS",
    "CodegenError",
    "CodegenReport",
    "CompiledCriterion",
    "CompiledLibrary",
    "build",
    "build_dir",
    "codegen",
    "compare",
    "default_out_dir",
    "describe",
    "generate",
    "load",
    "read_manifest",
    "sources_dir",
    "validate",
]
