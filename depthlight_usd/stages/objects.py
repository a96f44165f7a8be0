"""Stage ``objects``: the user's virtual objects placed in the shot.

Writes ``layers/objects.usda`` with one ``/World/Objects/<name>`` Xform per
``--object``, referencing the asset's defaultPrim, and the assets under
``assets/<name>/`` so the shot stays self-contained:

- USD files are copied with their dependencies (``UsdUtils.LocalizeAsset``);
- PLY / OBJ meshes (read by pymeshlab) become a USD mesh layer
  ``assets/<name>/<name>.usda`` with a grey (0.8) UsdPreviewSurface; the
  mesh arrays (points, face lists, normals) are in the crate layer
  ``assets/<name>/<name>_geometry.usdc`` that it sublayers, so the text
  layer stays small.

Placement: ``--at`` is where the object's base (the bottom centre of its
bounding box) rests, in metres in the world frame. The transform is
``translate(at) . rotateY(rotate_y_deg) . scale(scale * asset_metres_per_unit)
. [rotateX(-90) for Z-up assets] . translate(-pivot)``, with ``pivot`` the
asset's bottom centre.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from depthlight_usd.core import layout
from depthlight_usd.errors import InputFileError
from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.usd.authoring import add_crate_sublayer, new_stage, relative_asset

MESH_EXTENSIONS = (".ply", ".obj")
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _ply_positions_finite(src: Path) -> bool | None:
    """Whether every vertex x, y, z in a PLY file is finite; None when the
    file's layout is not one this small reader follows (pymeshlab read it)."""
    import itertools

    with open(src, "rb") as f:
        if f.readline().strip() != b"ply":
            return None
        fmt, elements = None, []  # elements: [name, count, [(type or None for a list, name)]]
        for line in f:
            tok = line.split()
            if not tok:
                continue
            if tok[0] == b"format":
                fmt = tok[1].decode()
            elif tok[0] == b"element":
                elements.append([tok[1].decode(), int(tok[2]), []])
            elif tok[0] == b"property" and elements:
                is_list = tok[1] == b"list"
                elements[-1][2].append((None if is_list else _PLY_TYPES[tok[1].decode()], tok[-1].decode()))
            elif tok[0] == b"end_header":
                break
        else:
            return None
        names = [e[0] for e in elements]
        if "vertex" not in names:
            return None
        at = names.index("vertex")
        count, props = elements[at][1], elements[at][2]
        prop_names = [p[1] for p in props]
        if any(p[0] is None for p in props) or not {"x", "y", "z"} <= set(prop_names):
            return None
        cols = [prop_names.index(c) for c in ("x", "y", "z")]
        if fmt == "ascii":
            skip = sum(e[1] for e in elements[:at])  # one line per element instance
            lines = itertools.islice(f, skip, skip + count)
            xyz = np.loadtxt((ln.decode("ascii") for ln in lines), dtype=np.float64, usecols=cols, ndmin=2)
            return len(xyz) == count and bool(np.isfinite(xyz.astype(np.float32)).all())
        if fmt not in ("binary_little_endian", "binary_big_endian"):
            return None
        endian = "<" if fmt == "binary_little_endian" else ">"
        skip = 0
        for _, n, eprops in elements[:at]:
            if any(p[0] is None for p in eprops):
                return None  # a list property before the vertices: sizes vary per instance
            skip += n * sum(np.dtype(p[0]).itemsize for p in eprops)
        dtype = np.dtype([(f"p{i}", endian + p[0]) for i, p in enumerate(props)])
        f.seek(skip, 1)
        data = np.frombuffer(f.read(dtype.itemsize * count), dtype=dtype, count=count)
        xyz = np.stack([data[f"p{c}"].astype(np.float64) for c in cols], axis=1)
        return bool(np.isfinite(xyz.astype(np.float32)).all())


def _obj_positions_finite(src: Path) -> bool | None:
    """Whether every ``v x y z`` of an OBJ file is finite (None: unparsable)."""
    values = []
    with open(src, "rb") as f:
        for line in f:
            if line[:2] in (b"v ", b"v\t"):
                values.append(line.split()[1:4])
    xyz = np.array([[float(v) for v in row] for row in values if len(row) == 3], np.float64).reshape(-1, 3)
    return bool(np.isfinite(xyz.astype(np.float32)).all())


def _raw_positions_finite(src: Path) -> bool | None:
    """pymeshlab silently drops NaN vertices (and the faces using them) when it
    loads a mesh, so the finite check reads the positions from the file."""
    reader = {".ply": _ply_positions_finite, ".obj": _obj_positions_finite}.get(src.suffix.lower())
    if reader is None:
        return None
    try:
        with np.errstate(all="ignore"):
            return reader(src)
    except (OSError, ValueError, KeyError, IndexError, UnicodeDecodeError):
        return None


def _clean_mesh(ms) -> dict:
    """Clean the MeshSet's current mesh in place with pymeshlab filters (no
    simplification: points move nowhere, only duplicates, null faces and
    unused points go, and non-manifold edges / vertices are split apart).
    Returns what each step changed, for ``customData["depthlight:cleaning"]``."""
    def counts():
        mesh = ms.current_mesh()
        return mesh.vertex_number(), mesh.face_number()

    def step(*filters):
        """Run the filters; (points, faces) the mesh lost (negative: gained)."""
        before_v, before_f = counts()
        for filter_name, kwargs in filters:
            getattr(ms, filter_name)(**kwargs)
        after_v, after_f = counts()
        return before_v - after_v, before_f - after_f

    record = {}
    record["pointsIn"], record["facesIn"] = counts()
    record["duplicatePointsMerged"] = step(("meshing_remove_duplicate_vertices", {}))[0]
    record["duplicateFacesRemoved"] = step(("meshing_remove_duplicate_faces", {}))[1]
    record["nullFacesRemoved"] = step(("meshing_remove_null_faces", {}))[1]
    record["unreferencedPointsRemoved"] = step(("meshing_remove_unreferenced_vertices", {}))[0]
    # Splitting leaves the replaced points unreferenced; the second filter drops them.
    record["nonManifoldEdgePointsAdded"] = -step(
        ("meshing_repair_non_manifold_edges", {"method": "Split Vertices"}),
        ("meshing_remove_unreferenced_vertices", {}))[0]
    record["nonManifoldVertexPointsAdded"] = -step(
        ("meshing_repair_non_manifold_vertices", {"vertdispratio": 0.0}),
        ("meshing_remove_unreferenced_vertices", {}))[0]
    record["pointsOut"], record["facesOut"] = counts()
    topo = ms.get_topological_measures()
    record["nonManifoldEdgesLeft"] = int(topo["non_two_manifold_edges"])
    record["nonManifoldVerticesLeft"] = int(topo["non_two_manifold_vertices"])
    return record


def _unit_vertex_normals(points: np.ndarray, faces: np.ndarray, normals: np.ndarray):
    """Per-vertex normals scaled to unit length. A vertex whose computed normal
    is zero or not finite (its faces' normals cancel) takes the normal of its
    largest face; returns (normals or None if some are still degenerate, fixed count)."""
    n = np.asarray(normals, np.float64)
    if n.shape != points.shape:
        return None, 0
    length = np.linalg.norm(n, axis=1)
    bad = ~np.isfinite(length) | (length < 1e-12)
    fixed = int(bad.sum())
    if fixed:
        p = points.astype(np.float64)
        cross = np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]])
        area = np.linalg.norm(cross, axis=1)
        corner_vertex = faces.ravel()
        corner_face = np.repeat(np.arange(len(faces)), 3)
        order = np.lexsort((area[corner_face], corner_vertex))  # by vertex, then area ascending
        last = np.r_[corner_vertex[order][1:] != corner_vertex[order][:-1], True]
        best_face = np.full(len(points), -1)
        best_face[corner_vertex[order][last]] = corner_face[order][last]
        idx = np.nonzero(bad & (best_face >= 0))[0]
        n[idx] = cross[best_face[idx]]
        length = np.linalg.norm(n, axis=1)
        bad = ~np.isfinite(length) | (length < 1e-12)
        if bad.any():
            return None, fixed
    return (n / length[:, None]).astype(np.float32), fixed


def mesh_to_usd(src: Path, dst: Path, name: str) -> Path:
    """Convert a PLY/OBJ mesh into a USD layer with defaultPrim ``name``.

    The mesh is cleaned with pymeshlab first (see :func:`_clean_mesh`), its
    per-vertex normals recomputed and written at unit length; what the
    cleaning did is recorded as ``customData["depthlight:cleaning"]`` on the
    Mesh prim. The arrays go to the crate layer ``<dst stem>_geometry.usdc``
    beside ``dst``, which ``dst`` sublayers (``core.layout.asset_layers``)."""
    from importlib.metadata import version

    import pymeshlab
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    ms = pymeshlab.MeshSet()
    cwd = os.getcwd()
    try:
        ms.load_new_mesh(str(src))
    except (pymeshlab.PyMeshLabException, RuntimeError, ValueError, OSError) as exc:
        detail = " ".join(str(exc).split())  # pymeshlab's messages span lines; the CLI prints one
        raise InputFileError(f"object {src} cannot be read as a mesh: {detail} (export it again from your DCC, "
                             f"as binary PLY, OBJ or USD)") from None
    finally:
        if os.getcwd() != cwd:  # pymeshlab changes into the file's folder and, when the load fails, stays there
            os.chdir(cwd)
    loaded = np.asarray(ms.current_mesh().vertex_matrix(), np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        finite = _raw_positions_finite(src) is not False and np.isfinite(loaded.astype(np.float32)).all()
    if not finite:
        raise InputFileError(f"object {src} has NaN/Inf vertex positions; fix or re-export the mesh")
    if ms.current_mesh().vertex_number() == 0 or ms.current_mesh().face_number() == 0:
        raise InputFileError(f"object {src} has no faces")
    cleaning = _clean_mesh(ms)
    if cleaning["facesOut"] == 0:
        raise InputFileError(f"object {src} has no faces with a non-zero area")
    ms.compute_normal_per_vertex(weightmode="By Angle")
    mesh = ms.current_mesh()
    points = np.asarray(mesh.vertex_matrix(), np.float32)
    faces = np.asarray(mesh.face_matrix(), np.int32)
    normals, fixed = _unit_vertex_normals(points, faces, mesh.vertex_normal_matrix())
    cleaning["degenerateNormalsFixed"] = fixed
    cleaning["normals"] = "vertex" if normals is not None else "none"
    cleaning["cleanedBy"] = f"pymeshlab {version('pymeshlab')}"
    stage = new_stage(dst)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.RemovePrim("/World")
    root = UsdGeom.Xform.Define(stage, f"/{name}")
    stage.SetDefaultPrim(root.GetPrim())
    geom = UsdGeom.Mesh.Define(stage, f"/{name}/Geom")
    geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    geometry = add_crate_sublayer(stage, dst.with_name(f"{dst.stem}_geometry.usdc"))
    with Usd.EditContext(stage, geometry):
        geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
        geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
        if normals is not None:
            geom.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals))
            geom.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    geom.GetPrim().SetCustomDataByKey("depthlight:cleaning", cleaning)
    lo, hi = points.min(axis=0), points.max(axis=0)
    geom.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    geom.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*DEFAULT_ALBEDO)]))
    UsdGeom.Scope.Define(stage, f"/{name}/Looks")
    material = UsdShade.Material.Define(stage, f"/{name}/Looks/Default")
    shader = UsdShade.Shader.Define(stage, f"/{name}/Looks/Default/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*DEFAULT_ALBEDO))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(geom.GetPrim()).Bind(material)
    geometry.Save()
    stage.GetRootLayer().Save()
    return dst


def ingest_asset(src: Path, asset_dir: Path, name: str) -> Path:
    """Bring an object file into the shot; returns the root layer to reference."""
    asset_dir.mkdir(parents=True, exist_ok=True)
    if src.suffix.lower() in MESH_EXTENSIONS:
        return mesh_to_usd(src, asset_dir / Path(layout.asset_layers(name)[0]).name, name)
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
                         "file": Path(o.path).name, **({"floating": True} if o.floating else {})}
                        for o in params.objects]}


def _compute(ctx):
    from pxr import Gf, Sdf, UsdGeom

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
        if obj.floating:  # read by the catcher stage (FLOATING_ATTR there): no catcher at its base
            xform.GetPrim().CreateAttribute("depthlight:floating", Sdf.ValueTypeNames.Bool, custom=True).Set(True)
        notes.append(f"{obj.name} at {tuple(round(x, 3) for x in obj.at_m)} m, scale {obj.scale:g}"
                     + (", floating" if obj.floating else ""))
    ctx.save_stage(stage, layout.OBJECTS_LAYER)
    return notes


SPEC = StageSpec(
    name="objects",
    version=2,
    outputs=(layout.OBJECTS_LAYER,),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    description="virtual objects referenced and placed in the shot",
)
