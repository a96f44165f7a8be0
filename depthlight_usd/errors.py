"""Every failure a user can cause, one class each, each saying what to do.

The CLI prints ``str(error)`` as one line and exits with status 1; the Python
API raises these so a pipeline hook can catch :class:`DepthLightError`.
"""

from __future__ import annotations


class DepthLightError(Exception):
    """Base class: a problem with the user's input or environment, never a bug."""


class InputFileError(DepthLightError):
    """An input file is missing, unreadable or of the wrong kind."""


class InvalidParameterError(DepthLightError):
    """A parameter is outside the range where it makes sense."""


class NonFiniteImageError(InputFileError):
    """An image holds NaN or infinite pixels."""


class OutputPathError(DepthLightError):
    """The output location cannot be written as asked."""


class UnknownMethodError(DepthLightError):
    """A stage was asked for a method that is not registered."""


class ShotStateError(DepthLightError):
    """A shot folder lacks what a stage needs (run the earlier stages first)."""


class SchemaError(DepthLightError):
    """The DepthLight USD schema plugin could not be registered."""


class RenderError(DepthLightError):
    """The render delegate cannot render this shot as asked."""
