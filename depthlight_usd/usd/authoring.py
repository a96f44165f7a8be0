"""Small helpers for authoring the shot's layers with the World conventions."""

from __future__ import annotations

import os
from pathlib import Path

from depthlight_usd.core.conventions import METERS_PER_UNIT


def new_stage(path: Path):
    """Create (overwriting) a layer at ``path`` with upAxis Y, metres and
    ``defaultPrim = World``; the /World Xform is defined."""
    from pxr import Sdf, Usd, UsdGeom

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    existing = Sdf.Layer.Find(str(path))
    if existing is not None:
        existing.Clear()
    if path.exists():
        path.unlink()
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, METERS_PER_UNIT)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    return stage


def relative_asset(target: Path, layer_path: Path) -> str:
    """``target`` as a path relative to the folder of ``layer_path`` (with ./
    or ../ so USD anchors it to the layer)."""
    rel = os.path.relpath(Path(target), Path(layer_path).parent).replace(os.sep, "/")
    return rel if rel.startswith(".") else f"./{rel}"
