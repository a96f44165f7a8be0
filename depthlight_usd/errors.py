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


class ModelError(DepthLightError):
    """A learned backend (ONNX model or external command) cannot be used as given.

    The message names the stage and the method, what is wrong and the fix:
    ``"depth onnx: model input 'x' is 1x1xHxW, expected 1x3xHxW (export the model with RGB input)"``.
    """

    def __init__(self, stage: str, method: str, problem: str, fix: str):
        super().__init__(f"{stage} {method}: {problem} ({fix})")
        self.stage, self.method = stage, method
