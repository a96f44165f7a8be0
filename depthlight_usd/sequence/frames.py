"""Frame patterns and frame ranges of a plate sequence.

A pattern names every frame of a sequence with a run of ``#`` (one per
digit, zero-padded: ``plate.####.exr`` -> ``plate.1001.exr``) or a printf
``%0Nd`` (``plate.%04d.exr``), the conventions of Nuke and most renderers.
A range is ``FIRST-LAST`` (inclusive) or a single frame ``FIRST``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from depthlight_usd.errors import InputFileError, InvalidParameterError

_HASHES = re.compile(r"#+")
_PRINTF = re.compile(r"%0?(\d*)d")
_RANGE = re.compile(r"^\s*(-?\d+)\s*(?:-\s*(-?\d+)\s*)?$")


@dataclass(frozen=True)
class FrameRange:
    """Frames ``first .. last`` inclusive."""

    first: int
    last: int

    @property
    def frames(self) -> list:
        return list(range(self.first, self.last + 1))

    def __len__(self) -> int:
        return self.last - self.first + 1

    def text(self) -> str:
        return f"{self.first}-{self.last}"


def parse_frame_range(text: str) -> FrameRange:
    """``"1001-1096"`` -> ``FrameRange(1001, 1096)``; ``"1001"`` is one frame.

    Raises :class:`InvalidParameterError` for anything else, or a last frame
    before the first."""
    match = _RANGE.match(str(text))
    if not match:
        raise InvalidParameterError(f"--frames {text!r} is not a frame range; give FIRST-LAST, e.g. --frames 1001-1096")
    first = int(match.group(1))
    last = int(match.group(2)) if match.group(2) is not None else first
    if last < first:
        raise InvalidParameterError(f"--frames {text}: the last frame {last} is before the first {first}; "
                                    f"give FIRST-LAST, e.g. --frames {last}-{first}")
    return FrameRange(first, last)


def is_pattern(path) -> bool:
    """Whether ``path`` names a sequence (``####`` or ``%0Nd`` in its file name)."""
    name = Path(str(path)).name
    return bool(_HASHES.search(name) or _PRINTF.search(name))


def frame_path(pattern, frame: int) -> Path:
    """The file of ``frame`` in ``pattern`` (see the module docstring)."""
    pattern = Path(str(pattern))
    name = pattern.name
    if _HASHES.search(name):
        name = _HASHES.sub(lambda m: f"{frame:0{len(m.group(0))}d}", name, count=1)
    elif _PRINTF.search(name):
        name = _PRINTF.sub(lambda m: f"{frame:0{int(m.group(1) or 0)}d}", name, count=1)
    else:
        raise InvalidParameterError(f"{pattern} is not a frame pattern; name the frames with #### or %04d, "
                                    f"e.g. plate.####.exr")
    return pattern.with_name(name)


def sequence_files(pattern, frame_range: FrameRange) -> list:
    """Every frame's file, checked: a missing one is one line naming it.

    Returns
    -------
    list of Path
        Absolute paths, one per frame of ``frame_range``.
    """
    files = []
    for frame in frame_range.frames:
        path = frame_path(pattern, frame).expanduser()
        if not path.is_file():
            raise InputFileError(f"frame {frame} of {pattern} is missing: {path} (render or copy it, or narrow "
                                 f"--frames to the frames that exist)")
        files.append(path.resolve())
    return files


def plate_aspect(path) -> float:
    """Width over height of an image file (the plate's)."""
    from depthlight_usd.core.image_io import image_size

    width, height = image_size(path)
    return width / height
