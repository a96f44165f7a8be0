"""Packaging a shot as one ``.usdz`` file (``depthlight package SHOT``).

``UsdUtils.CreateNewUsdzPackage`` copies ``shot.usda`` and everything it
depends on (sublayers, the crate layers, referenced assets, textures, the
plate: what ``UsdUtils.ComputeAllDependencies`` finds) into an uncompressed,
64-byte aligned zip, rewriting the asset paths to point inside it. EXR
textures stay EXR: the ARKit variant (``CreateNewARKitUsdzPackage``) is
meant for AR Quick Look, which reads PNG and JPEG only, so it is not used.
The package is written beside its target under a temporary name and renamed
into place, so a failure leaves no half-written file and an existing
package is only replaced whole. The shot's writer lock is held while it is
read (a run or render committing meanwhile swaps the whole folder), except
where the shot's parent is read-only: no writer can change that shot.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from depthlight_usd.core import layout, logs
from depthlight_usd.core.commit import check_output_file
from depthlight_usd.core.files import absolute_path, check_path_name, check_shot_files, special_kind
from depthlight_usd.core.lock import ShotLock
from depthlight_usd.core.stderr import native_stderr_silenced
from depthlight_usd.usd.layers import composition_problem, open_shot_layer
from depthlight_usd.errors import OutputPathError, ShotStateError


def shot_usda(shot) -> Path:
    """``shot.usda`` of a shot folder (or the file itself when given)."""
    path = absolute_path(shot)
    check_path_name(path, "shot")
    path = path / layout.SHOT if path.is_dir() else path
    if path.name != layout.SHOT or not path.is_file():  # layers/camera.usda has a camera but is no shot
        raise ShotStateError(f"no shot at {shot}: give a shot folder made by 'depthlight run' (or its {layout.SHOT})")
    return path


def _check_is_shot(root: Path) -> None:
    """A shot has the camera the render delegate reads (docs/usd.md: the
    ``/Render/Settings`` camera, else ``/World/Camera``); any other USD file
    is refused rather than packaged as if it were one."""
    from pxr import UsdGeom

    from depthlight_usd.usd.scene import CAMERA_PATH, authored_render_settings, open_shot

    stage = open_shot(root)
    camera_path = authored_render_settings(stage).get("camera", CAMERA_PATH)
    if not UsdGeom.Camera(stage.GetPrimAtPath(camera_path)):
        raise ShotStateError(f"{root} is not a shot: it has no camera at {camera_path} (docs/usd.md, 'What the "
                             f"render delegate reads'); give a shot folder made by 'depthlight run' (or its shot.usda)")


def package_shot(shot, out=None, *, force: bool = False) -> Path:
    """Write the shot as one ``.usdz`` (default ``SHOT/shot.usdz``); returns its path.

    Parameters
    ----------
    shot : path
        The shot folder or its ``shot.usda``.
    out : path, optional
        Where to write the package; must end in ``.usdz``, in a folder that exists.
    force : bool
        Replace an existing package (otherwise refused).
    """
    from pxr import Sdf, UsdUtils

    root = shot_usda(shot)
    check_shot_files(root.parent)
    open_shot_layer(root)
    problem = composition_problem(root)  # a damaged sublayer, a cycle: one line, as render and comp say it
    if problem:
        raise ShotStateError(f"{root} does not compose ({problem}); fix the layer it names, or re-run the stage "
                             f"that writes it with --force-overwrite")
    _check_is_shot(root)
    target = Path(out).expanduser() if out is not None else root.parent / layout.USDZ
    check_output_file(target, force=force, suffix=".usdz")
    shot_dir = root.parent.resolve()
    lock = ShotLock(shot_dir, log=logs.info) if os.access(shot_dir.parent, os.W_OK) else contextlib.nullcontext()
    with lock:
        with native_stderr_silenced():  # USD warns on stderr of each unresolved file: they are said below
            _layers, _assets, unresolved = UsdUtils.ComputeAllDependencies(str(root))
        if unresolved:
            missing = ", ".join(sorted(str(p) for p in unresolved)[:3])
            raise ShotStateError(f"{root} names files that do not exist ({missing}); re-run the stages that write them")
        for path in [layer.realPath for layer in _layers if layer.realPath] + [str(a) for a in _assets]:
            kind = special_kind(path)  # a folder or a FIFO where a texture should be: zip cannot take it, or blocks
            if kind is not None:
                raise ShotStateError(f"{root} names {path}, which is {kind}, not a file; point the asset at a file "
                                     f"or re-run the stage that writes it")
        temporary = target.with_name(f".{target.stem}.{os.getpid()}.partial.usdz")
        try:
            with native_stderr_silenced():
                packaged = UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(root)), str(temporary))
            if not packaged:
                raise OutputPathError(f"{target} could not be written (USD refused to package {root})")
            os.replace(temporary, target)
        finally:
            temporary.unlink(missing_ok=True)
    return target
