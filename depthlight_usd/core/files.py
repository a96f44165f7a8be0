"""What a path the tool is about to read is: a regular file, or not.

A FIFO, a socket or a device given where a file is read blocks ``open()``
(a FIFO until a writer comes, ``/dev/zero`` forever) inside a library that
holds Python's GIL, so not even an interrupt can end the process; they are
refused before anything opens them.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from depthlight_usd.errors import InputFileError


def special_kind(path) -> str | None:
    """``"a FIFO"``, ``"a socket"``, ``"a device"`` or ``"a folder"`` when
    ``path`` (links followed) is one, else None (a regular file, or nothing
    there: the caller's own not-found line says so)."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return None
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a device"


def require_regular_file(path, what: str = "file") -> Path:
    """``path`` when it is a regular file (or absent: reading it then says
    so); :class:`InputFileError` in one line when it is a FIFO, socket,
    device or folder."""
    kind = special_kind(path)
    if kind is not None:
        fix = "give a file" if kind == "a folder" else "give a file (a copy of what it streams)"
        raise InputFileError(f"{what} {path} is {kind}, not a regular file: {fix}")
    return Path(path)


def check_path_name(path, what: str = "path") -> None:
    """A path whose name holds a control character (a newline, a tab) is
    refused in one line: USD asset paths cannot hold one, so a shot there
    could be written but never opened."""
    text = str(path)
    bad = sorted({c for c in text if ord(c) < 0x20 or ord(c) == 0x7F})
    if bad:
        shown = ", ".join(repr(c) for c in bad)
        raise InputFileError(f"{what} {text!r} has a control character ({shown}) in its name, which USD asset paths "
                             f"cannot hold: rename it")


def absolute_path(path) -> Path:
    """``path`` made absolute and normalised (``..`` and ``.`` taken out, as the
    shell's own ``cd`` does; links kept). A current folder that no longer
    exists (a run or render replaced the shot it was, by a rename) is said in one line."""
    path = Path(path).expanduser()
    try:
        cwd = os.getcwd()
    except FileNotFoundError:
        if path.is_absolute():
            return Path(os.path.normpath(path))
        where = os.environ.get("PWD", "")
        raise InputFileError(f"the current folder {where or ''} no longer exists (a run or render replaces a shot's "
                             f"folder when it commits): cd into it again{f' (cd {where})' if where else ''}, or give "
                             f"the shot's full path") from None
    return Path(os.path.normpath(os.path.join(cwd, path)))


#: entries of a shot folder :func:`check_shot_files` looks at (a shot of a 1000-frame sequence holds about 3000)
MAX_SHOT_ENTRIES = 20000


def check_shot_files(shot_dir) -> None:
    """Every entry of a shot folder is a file or a folder: a FIFO, socket or
    device put in a texture's or layer's place would block the library that
    reads it (USD composing a sublayer, Mitsuba a texture), so it is refused
    in one line before anything reads the shot. The walk stops after
    ``MAX_SHOT_ENTRIES`` entries (a foreign ``shot.usda`` may sit in a large folder)."""
    seen = 0
    for root, dirs, names in os.walk(shot_dir):
        seen += len(dirs) + len(names)
        if seen > MAX_SHOT_ENTRIES:
            return
        for name in names:
            path = Path(root) / name
            kind = special_kind(path)
            if kind is not None and kind != "a folder":
                raise InputFileError(f"{path} is {kind}, not a regular file: a shot holds files only; remove it (and "
                                     f"re-run the stage that writes it, if one does: see 'depthlight status')")
