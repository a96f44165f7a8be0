"""A studio's own outpainter, run as a command.

The command is an argument list (a TOML array, or a string split like a
POSIX shell would, ``shlex.split``) run *without* a shell, with these
placeholders replaced in every argument:

``{input}``  the panorama to fill: 8-bit sRGB PNG, equirectangular (u = 0 at
             the left, +Y up at the top), the unseen part black;
``{mask}``   8-bit PNG of the same size, 255 = fill, 0 = keep;
``{output}`` where the command writes the filled panorama (PNG, TIFF or
             EXR; same size; display-referred sRGB values in [0, 1]);
``{fov}``    the photo's horizontal field of view in degrees;
``{width}``, ``{height}`` the panorama size in pixels.

It runs in a fresh temporary folder (its working directory) with a
``timeout_s`` limit (default 600 s), in a session (and process group) of its
own: on a timeout, and when depthlight is interrupted, the whole group is
killed, so a wrapper script's children or a ``sh -c`` pipeline do not stay
behind; so are any processes of the group still running after the command
exits. It starts with no signal blocked (the ``depthlight`` command blocks
its interrupt signals, :mod:`depthlight_usd.core.interrupts`, and a child
would inherit that). A missing program, a non-zero exit
status, a timeout, or an output that is missing, of another size, not
finite or outside [0, 1] (1 % slack) stops the stage with one line saying
which. Seen pixels stay the photo exactly.
"""

from __future__ import annotations

import os
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

from depthlight_usd.core import interrupts
from depthlight_usd.errors import InputFileError, ModelError

PLACEHOLDERS = ("input", "mask", "output", "fov", "width", "height")
#: run before the command when this thread blocks signals: unblock them, restore the default SIGPIPE, exec
_UNBLOCK_AND_EXEC = ("import os, signal, sys; signal.pthread_sigmask(signal.SIG_SETMASK, []); "
                     "signal.signal(signal.SIGPIPE, signal.SIG_DFL); os.execvp(sys.argv[1], sys.argv[1:])")


def _fail(problem, fix):
    return ModelError("panorama", "command", problem, fix)


def parse_command(command) -> list:
    """The argument list of a command given as a list or a string."""
    if not command:
        raise _fail("no command given", "give --panorama-command 'PROGRAM ... {input} {mask} {output}' "
                    "(or command = [...] under [panorama] in the config)")
    if not (isinstance(command, str) or (isinstance(command, (list, tuple)) and all(isinstance(a, str) for a in command))):
        raise _fail(f"the command must be a string or a list of strings, got {command!r}",
                    "give it as 'PROGRAM ARG ...' or [\"PROGRAM\", \"ARG\", ...]")
    args = shlex.split(command) if isinstance(command, str) else list(command)
    text = " ".join(args)
    if "{output}" not in text:
        raise _fail("the command has no {output} placeholder", "say where it writes the panorama: {output}")
    return args


def _substitute(args, values):
    out = []
    for arg in args:
        for key, value in values.items():
            arg = arg.replace("{" + key + "}", str(value))
        out.append(arg)
    return out


def _check_program(program: str) -> None:
    """A missing or non-executable program, said before it is started."""
    found = shutil.which(program) if os.sep not in program else (program if os.path.exists(program) else None)
    if found is None:
        raise _fail(f"program not found: {program}", "give the full path of the outpainter")
    if os.path.isdir(found) or not os.access(found, os.X_OK):
        raise _fail(f"program is not executable: {program}", "chmod +x it or give its interpreter first")


def run_in_group(argv: list, cwd: Path, timeout_s: float) -> subprocess.CompletedProcess:
    """Run ``argv`` (no shell) in a new session with its output captured;
    its whole process group is killed on a timeout (then
    ``subprocess.TimeoutExpired``), on an interrupt of depthlight, and after
    it exits (what it left running)."""
    _check_program(argv[0])
    command = [sys.executable, "-c", _UNBLOCK_AND_EXEC, *argv] if interrupts.blocked() else argv
    proc = subprocess.Popen(command, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    interrupts.register_group(proc.pid)
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _kill_group(proc.pid)
        proc.communicate()
        raise
    finally:
        _kill_group(proc.pid)
        interrupts.unregister_group(proc.pid)
    return subprocess.CompletedProcess(argv, proc.returncode, stdout, stderr)


def _kill_group(pgid: int) -> None:
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass  # the group is gone


def run_outpainter(seen_pano_acescg: np.ndarray, mask_seen: np.ndarray, fov_deg: float, command, *,
                   timeout_s: float = 600.0) -> np.ndarray:
    """The panorama (ACEScg) filled by the command (module docstring)."""
    from depthlight_usd.core import image_io
    from depthlight_usd.core.colour import (
        acescg_to_rec709,
        rec709_to_acescg,
        srgb_decode,
        srgb_encode,
    )

    args = parse_command(command)
    if not (timeout_s and float(timeout_s) > 0):
        raise _fail(f"timeout_s must be a positive number of seconds, got {timeout_s}", "give e.g. timeout_s = 600")
    height, width = mask_seen.shape
    srgb = srgb_encode(np.clip(acescg_to_rec709(seen_pano_acescg), 0.0, 1.0)) * (mask_seen[:, :, None] > 0)
    with interrupts.temporary_folder(prefix="depthlight-outpaint-") as folder:
        inp, mask, out = folder / "input.png", folder / "mask.png", folder / "output.png"
        image_io.write_png(inp, srgb)
        image_io.write_png(mask, (mask_seen <= 0).astype(np.float32))
        values = {"input": inp, "mask": mask, "output": out, "fov": f"{fov_deg:g}", "width": width, "height": height}
        argv = _substitute(args, values)
        try:
            done = run_in_group(argv, folder, float(timeout_s))
        except FileNotFoundError:
            raise _fail(f"program not found: {argv[0]}", "give the full path of the outpainter") from None
        except PermissionError:
            raise _fail(f"program is not executable: {argv[0]}", "chmod +x it or give its interpreter first") from None
        except subprocess.TimeoutExpired:
            raise _fail(f"{Path(argv[0]).name} did not finish within {float(timeout_s):g} s",
                        "raise --set panorama.timeout_s=SECONDS or make the outpainter faster") from None
        if done.returncode != 0:
            tail = (done.stderr or done.stdout or "").strip().splitlines()
            said = f": {tail[-1][:200]}" if tail else ""
            raise _fail(f"{Path(argv[0]).name} exited with status {done.returncode}{said}",
                        "run the command by hand on the files it was given to see why")
        if not out.is_file():
            raise _fail(f"{Path(argv[0]).name} wrote no output at {{output}}", "make it write the filled panorama there")
        try:
            filled = image_io.read_image(out, what="outpainter output")
        except InputFileError as exc:
            raise _fail(f"its output cannot be read ({exc})", "write a PNG, TIFF or EXR") from None
    if filled.shape[:2] != (height, width):
        raise _fail(f"its output is {filled.shape[1]}x{filled.shape[0]}, the input {width}x{height}",
                    "return the panorama at the size it was given")
    filled = image_io.to_rgb(filled)
    if not np.isfinite(filled).all():
        raise _fail(f"its output has {int((~np.isfinite(filled)).sum())} NaN/Inf values", "fix the outpainter")
    lo, hi = float(filled.min()), float(filled.max())
    if lo < -0.01 or hi > 1.01:
        raise _fail(f"its output is outside [0, 1] ({lo:.3g} .. {hi:.3g})",
                    "return display-referred sRGB values in [0, 1]")
    fill_acescg = rec709_to_acescg(srgb_decode(np.clip(filled, 0.0, 1.0))).astype(np.float32)
    return np.where(mask_seen[:, :, None] > 0, seen_pano_acescg, fill_acescg).astype(np.float32)
