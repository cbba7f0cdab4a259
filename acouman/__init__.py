"""acouman: contactless acoustic manipulation with a phased ultrasonic array.

The field model (:mod:`acouman.field`), the field-shaping criteria declared in CasADi
(:mod:`acouman.problems`), the solvers (:mod:`acouman.solvers`), code generation
(:mod:`acouman.codegen`) and the rig runtime (:mod:`acouman.runtime`).
"""

from __future__ import annotations

from .array import AMPLITUDE_CAP, GRADIENT_CAP, AcousticConstants, TransducerArray
from .errors import AcoumanError
from .shaping import shape_field

__version__ = "0.1.0"

__all__ = [
    "AMPLITUDE_CAP",
    "GRADIENT_CAP",
    "AcousticConstants",
    "AcoumanError",
    "TransducerArray",
    "shape_field",
    "__version__",
]
