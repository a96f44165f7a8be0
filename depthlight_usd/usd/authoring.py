"""Small helpers for authoring the shot's layers with the World conventions."""

from __future__ import annotations

import os
from pathlib import Path

from depthlight_usd.core.conventions import METERS_PER_UNIT


def _cleared_path(path) -> Path:
    """``path`` made ready for a new layer: its folder exists, no file is
    there, and a layer USD still holds open under that name is emptied (else
    ``CreateNew`` would hand back its old content)."""
    from pxr import Sdf

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    existing = Sdf.Layer.Find(str(path))
    if existing is not None:
        existing.Clear()
    if path.exists():
        path.unlink()
    return path


def new_stage(path: Path):
    """Create (overwriting) a layer at ``path`` with upAxis Y, metres and
    ``defaultPrim = World``; the /World Xform is defined."""
    from pxr import Usd, UsdGeom

    path = _cleared_path(path)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, METERS_PER_UNIT)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    return stage


def add_crate_sublayer(stage, crate_path: Path):
    """A new binary (crate, ``.usdc``) layer at ``crate_path`` (overwritten),
    appended to the sublayers of ``stage``'s root layer by a relative path.

    The heavy arrays of a mesh (points, face lists, normals, texture
    coordinates) go there, under an ``Usd.EditContext(stage, layer)``, so the
    text layer keeps the prims, materials and records readable and small; the
    composed stage is the same. Save it with ``layer.Save()``."""
    from pxr import Sdf

    crate_path = _cleared_path(crate_path)
    layer = Sdf.Layer.CreateNew(str(crate_path))
    root = stage.GetRootLayer()
    root.subLayerPaths.append(relative_asset(crate_path, Path(root.realPath)))
    return layer


def lens_units_from_mm(length_mm: float, meters_per_unit: float = METERS_PER_UNIT) -> float:
    """A lens or filmback length (``focalLength``, the apertures) in USD's unit
    for them: tenths of a scene unit (UsdGeomCamera, "Units of Measure for
    Camera Properties"). One tenth of a unit is ``100 * metersPerUnit`` mm, so
    ``value = length_mm / (100 * metersPerUnit)``: 18 mm is 0.18 on a metres
    stage, 1.8 on a decimetre one and 18 on a centimetre one."""
    return float(length_mm) / (100.0 * float(meters_per_unit))


def lens_units_to_mm(value: float, meters_per_unit: float = METERS_PER_UNIT) -> float:
    """Inverse of :func:`lens_units_from_mm`: ``length_mm = value * 100 * metersPerUnit``."""
    return float(value) * 100.0 * float(meters_per_unit)


def relative_asset(target: Path, layer_path: Path) -> str:
    """``target`` as a path relative to the folder of ``layer_path`` (with ./
    or ../ so USD anchors it to the layer)."""
    rel = os.path.relpath(Path(target), Path(layer_path).parent).replace(os.sep, "/")
    return rel if rel.startswith(".") else f"./{rel}"


def set_frame_range(stage, sequence: dict) -> None:
    """A plate sequence's ``timeCodesPerSecond`` and ``framesPerSecond``
    (``sequence["fps"]``) and frame range (``startTimeCode`` /
    ``endTimeCode``: ``first`` / ``last``; time code = frame number) on
    ``stage``'s root layer."""
    stage.SetTimeCodesPerSecond(float(sequence["fps"]))
    stage.SetFramesPerSecond(float(sequence["fps"]))
    stage.SetStartTimeCode(float(sequence["first"]))
    stage.SetEndTimeCode(float(sequence["last"]))
