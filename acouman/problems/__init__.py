"""Field-shaping problems declared symbolically in CasADi, and their registry.

Declaring a criterion (see ``examples/custom_criterion.py``)::

    from . import criterion, TargetSpec

    @criterion("my_criterion", features=("p",), targets=[TargetSpec("amplitude", "Pa", "amplitude")])
    def my_criterion(f, t, o):
        return (f.abs2 - t.amplitude**2) / t.amplitude**2

It then works with every solver, the CLI (``--criteria FILE``), the benchmark and codegen.
"""

from __future__ import annotations

from . import builtin as _builtin  # noqa: F401  (registers the built-in criteria)
from .field_problem import FieldProblem, load_criteria_file
from .registry import (
    Complex,
    Criterion,
    OptionSpec,
    PointFeatures,
    TargetSpec,
    criteria,
    criterion,
    get_criterion,
    register,
    unregister,
)

BUILTIN_CRITERIA: tuple[str, ...] = ("amplitude", "local_max", "gradient", "true_max")

__all__ = [
    "BUILTIN_CRITERIA",
    "Complex",
    "Criterion",
    "FieldProblem",
    "OptionSpec",
    "PointFeatures",
    "TargetSpec",
    "criteria",
    "criterion",
    "get_criterion",
    "load_criteria_file",
    "register",
    "unregister",
]
