"""The package's own exception family: every error acouman raises on purpose is one of these."""

from __future__ import annotations

__all__ = [
    "AcoumanError",
    "ConfigError",
    "InputError",
    "AmplitudeCapError",
    "UnreachableTargetError",
    "UnknownCriterionError",
    "CriterionDefinitionError",
    "SolverError",
    "GeneratorError",
    "BoardLostError",
    "VisionError",
    "PositionSourceError",
    "IdentificationError",
    "CodegenError",
]


class AcoumanError(Exception):
    """Base class of every error raised by acouman.

    The message is one line that says what was wrong and, where it helps, what to do.
    """


class ConfigError(AcoumanError):
    """A configuration value or file is invalid."""


class InputError(AcoumanError, ValueError):
    """A user-supplied value is malformed: NaN, wrong shape, out of range."""


class AmplitudeCapError(InputError):
    """A requested amplitude or gradient exceeds what the rig may safely produce."""


class UnreachableTargetError(InputError):
    """A target cannot be produced by the array at that point, whatever the phases."""


class UnknownCriterionError(AcoumanError, KeyError):
    """A criterion name is not registered."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0]) if self.args else ""


class CriterionDefinitionError(AcoumanError):
    """A criterion declaration is inconsistent (sizes, names, non-finite defaults)."""


class SolverError(AcoumanError):
    """A solver failed in a way that is not an ordinary non-convergence."""


class GeneratorError(AcoumanError):
    """A generator port cannot be opened or a board does not answer."""


class BoardLostError(GeneratorError):
    """A generator board's port went away mid-run (cable pulled, pseudo-terminal closed)."""


class VisionError(AcoumanError):
    """An image cannot be calibrated from or an object cannot be found in it."""


class PositionSourceError(AcoumanError):
    """The position service cannot be reached or returned malformed data."""


class IdentificationError(AcoumanError):
    """The data cannot identify the model: too short, no excitation, missing arrays."""


class CodegenError(AcoumanError):
    """A stage of code generation failed: inconsistent problem, compiler error, stale build."""
