"""Stage ``objects``: the user's virtual objects placed in the shot.

Writes ``layers/objects.usda`` with one ``/World/Objects/<name>`` Xform per
``--object``, referencing the asset's defaultPrim, and the assets under
``assets/<name>/`` so the shot stays self-contained:

- USD files are copied with their dependencies (``UsdUtils.LocalizeAsset``);
- PLY / OBJ meshes (read by pymeshlab) become a USD mesh layer
  ``assets/<name>/<name>.usda`` with a grey (0.8) UsdPreviewSurface.

Placement: ``--at`` is where the object's base (the bottom centre of its
bounding box) rests, in metres in the world frame. The transform is
``translate(at) . rotateY(rotate_y_deg) . scale(scale * asset_metres_per_unit)
. [rotateX(-90) for Z-up assets] . translate(-pivot)``, with ``pivot`` the
asset's bottom centre.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.errors import InputFileError
from depthlight_usd.usd.authoring import new_stage, relative_asset
from depthlight_usd.core import layout

MESH_EXTENSIONS = (".ply", ".obj")
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)


def mesh_to_usd(src: Path, dst: Path, name: str) -> Path:
    """Convert a PLY/OBJ mesh into a USD layer with defaultPrim ``name``."""
    import pymeshlab
    from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

    ms = pymeshlab.MeshSet()
    try:
        ms.load_new_mesh(str(src))
    except Exception as exc:  # pymeshlab raises its own PyMeshLabException
        raise InputFileError(f"object {src} cannot be read as a mesh: {exc}") from None
    mesh = ms.current_mesh()
    points = np.asarray(mesh.vertex_matrix(), np.float32)
    faces = np.asarray(mesh.face_matrix(), np.int32)
    if len(points) == 0 or len(faces) == 0:
        raise InputFileError(f"object {src} has no faces")
    if not np.isfinite(points).all():
        raise InputFileError(f"object {src} has NaN/Inf vertex positions")
    normals = np.asarray(mesh.vertex_normal_matrix(), np.float32)
    stage = new_stage(dst)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.RemovePrim("/World")
    root = UsdGeom.Xform.Define(stage, f"/{name}")
    stage.SetDefaultPrim(root.GetPrim())
    geom = UsdGeom.Mesh.Define(stage, f"/{name}/Geom")
    geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
    geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if normals.shape == points.shape and np.isfinite(normals).all():
        geom.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals))
        geom.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    lo, hi = points.min(axis=0), points.max(axis=0)
    geom.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    geom.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*DEFAULT_ALBEDO)]))
    material = UsdShade.Material.Define(stage, f"/{name}/Looks/Default")
    shader = UsdShade.Shader.Define(stage, f"/{name}/Looks/Default/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*DEFAULT_ALBEDO))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(geom.GetPrim()).Bind(material)
    stage.GetRootLayer().Save()
    return dst


def ingest_asset(src: Path, asset_dir: Path, name: str) -> Path:
    """Bring an object file into the shot; returns the root layer to reference."""
    asset_dir.mkdir(parents=True, exist_ok=True)
    if src.suffix.lower() in MESH_EXTENSIONS:
        return mesh_to_usd(src, asset_dir / f"{name}.usda", name)
    from pxr import UsdUtils

    if not UsdUtils.LocalizeAsset(str(src), str(asset_dir)):
        raise InputFileError(f"USD object {src} could not be localized (are all its dependencies present?)")
    root = asset_dir / src.name
    if not root.exists():  # LocalizeAsset keeps the root file name; fall back to copying it
        shutil.copyfile(src, root)
    return root


def asset_frame(root: Path):
    """(pivot_raw, unit_scale, z_up) of an asset: its bottom centre in its own
    coordinates, its metres per unit, and whether it is Z-up."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(root))
    if stage is None:
        raise InputFileError(f"USD object {root} cannot be opened")
    prim = stage.GetDefaultPrim()
    if not prim:
        raise InputFileError(f"USD object {root.name} has no defaultPrim; set one so it can be referenced")
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
    box = cache.ComputeUntransformedBound(prim).ComputeAlignedRange()
    if box.IsEmpty():
        raise InputFileError(f"USD object {root.name} has no geometry with an extent under its defaultPrim")
    lo, hi = np.array(box.GetMin()), np.array(box.GetMax())
    z_up = UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    unit = float(UsdGeom.GetStageMetersPerUnit(stage))
    centre = 0.5 * (lo + hi)
    pivot = np.array([centre[0], centre[1], lo[2]]) if z_up else np.array([centre[0], lo[1], centre[2]])
    return pivot, unit, z_up


def _inputs(params, shot_dir):
    return [o.path for o in params.objects]


def _parameters(params, preset):
    return {"objects": [{"name": o.name, "at_m": list(o.at_m), "scale": o.scale, "rotate_y_deg": o.rotate_y_deg,
                         "file": Path(o.path).name} for o in params.objects]}


def _compute(ctx):
    from pxr import Gf, UsdGeom

    assets = ctx.path("assets")
    if assets.exists():
        shutil.rmtree(assets)
    stage = ctx.new_layer(layout.OBJECTS_LAYER)
    UsdGeom.Scope.Define(stage, layout.OBJECTS_PATH)
    notes = []
    for obj in ctx.params.objects:
        root = ingest_asset(Path(obj.path), assets / obj.name, obj.name)
        pivot, unit, z_up = asset_frame(root)
        xform = UsdGeom.Xform.Define(stage, f"{layout.OBJECTS_PATH}/{obj.name}")
        xform.GetPrim().GetReferences().AddReference(relative_asset(root, ctx.path(layout.OBJECTS_LAYER)))
        xf = UsdGeom.Xformable(xform)
        xf.AddTranslateOp().Set(Gf.Vec3d(*obj.at_m))
        xf.AddRotateYOp().Set(float(obj.rotate_y_deg))
        xf.AddScaleOp().Set(Gf.Vec3f(*([float(obj.scale * unit)] * 3)))
        if z_up:
            xf.AddRotateXOp(opSuffix="zUpToYUp").Set(-90.0)
        xf.AddTranslateOp(opSuffix="pivot").Set(Gf.Vec3d(*(-pivot)))
        xform.GetPrim().SetCustomDataByKey("depthlight:source", obj.path)
        notes.append(f"{obj.name} at {tuple(round(x, 3) for x in obj.at_m)} m, scale {obj.scale:g}")
    ctx.save_stage(stage, layout.OBJECTS_LAYER)
    return notes


SPEC = StageSpec(
    name="objects",
    version=1,
    outputs=(layout.OBJECTS_LAYER,),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    description="virtual objects referenced and placed in the shot",
)
