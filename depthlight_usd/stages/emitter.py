"""Stage ``emitter``: the depth panorama as an emissive, textured mesh.

Writes ``layers/emitter.usda`` with ``/World/DepthLight/Emitter`` (a
``UsdGeom.Mesh``) bound to ``/World/DepthLight/Looks/EmitterMaterial``: a
``UsdPreviewSurface`` with black diffuse, no specular, and ``emissiveColor``
from a ``UsdUVTexture`` of ``textures/pano_hdr.exr`` (ACEScg) read through
``primvars:st``. Every face radiates the light the photo saw in its
direction, from where it is.

Tessellation
    A lat-long grid of ``W_m = 2 H_m`` columns and ``H_m - 1`` vertex rings
    (ring j at ``v = j / H_m``), plus one vertex at each pole joined to the
    nearest ring by triangles (no collapsed quads), gives
    ``F = 2 W_m (H_m - 1)`` triangles; ``H_m`` is chosen as
    ``round((1 + sqrt(1 + F_budget)) / 2)`` so F lands within 1 % of the
    preset's budget (``draft`` 20k, ``preview`` 100k, ``final`` 400k): the mesh
    is built at the right resolution, never decimated. Columns wrap, so the
    u = 0/1 seam shares its vertices (welded); ``primvars:st`` is
    face-varying so the texture still runs from u = 0 to 1 across it.
    Vertex i of ring j sits at ``camera + depth(u, v) * d(u, v)``, depth
    sampled bilinearly; pole vertices take the mean depth of the polar row.
    Triangles face the camera (their normals point inward).
Discontinuity culling and hole filling
    A triangle stretched across a depth discontinuity (say a table edge in
    front of a far wall) is seen almost edge-on from the camera. Triangles
    whose normal makes more than ``max_incidence_deg`` (default 85) degrees
    with the ray to their centroid are dropped, except horizontal ones
    (normal within 5 degrees of vertical: a floor seen at grazing angles is
    real, not a discontinuity). Each dropped triangle leaves a hole through
    which nothing emits; it is filled by the same triangle pushed back along
    its rays to its farthest vertex, ``q_k = c + d_k * max_k r_k`` (c the
    camera, d_k and r_k the direction and depth of vertex k): it covers the
    same solid angle with the same texture coordinates, on the surface
    behind the edge, and faces the camera like the rest (scaling about c
    keeps the winding seen from c). The vertex already at that depth is
    reused; the others are new points, one per (vertex, depth) pair.
Normals
    Per face (``uniform``), the unit normal of each triangle, pointing at the
    camera: the emitter is flat-shaded, its normals are its geometry.
Layers
    ``layers/emitter.usda`` holds the prim, its material and the record; the
    mesh arrays (points, face lists, normals, st) are in the crate layer
    ``layers/emitter_geometry.usdc`` it sublayers.
Colour
    The texture's ``inputs:file`` says ``colorSpace = "lin_ap1_scene"`` and
    the material applies ``ColorSpaceAPI`` with ``colorSpace:name =
    "lin_ap1_scene"``; ``sourceColorSpace`` is left unauthored (its fallback,
    ``auto``): authored ``raw`` makes Blender read the EXR as Non-Color and
    authored ``auto`` as sRGB, while unauthored it reads the EXR's own
    chromaticities (AP1) and imports it as ACEScg (docs/usd.md).
MeshLightAPI
    Not applied by default: under UsdLux a mesh light's emission is its
    ``inputs:color`` x ``inputs:intensity``, uniform over the mesh; the
    material's emissive texture is only honoured with
    ``light:materialSyncMode = "materialGlowTintsLight"``, which Storm and
    Hydra delegates without mesh-light support ignore, so the texture would be
    dropped. Path tracers (Karma, RenderMan, Cycles, our Mitsuba delegate)
    light the scene from emissive geometry without it. ``mesh_light=True``
    applies it with that sync mode for renderers that need it;
    ``dome=True`` adds a ``UsdLux.DomeLight`` of the same texture (the
    infinitely distant HDRI), for comparisons.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import conventions, image_io, layout
from depthlight_usd.errors import InvalidParameterError
from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.usd.authoring import add_crate_sublayer, relative_asset

MATERIAL_PATH = layout.EMITTER_MATERIAL_PATH
HORIZONTAL_KEEP_DEG = 5.0
#: the emission texture's colour space (docs/conventions.md), as OpenUSD names it
ACESCG_SPACE = "lin_ap1_scene"


def grid_rings_for_budget(face_budget: int) -> int:
    """``H_m`` such that ``2 * (2 H_m) * (H_m - 1)`` is closest to the budget."""
    if face_budget < 16:
        raise InvalidParameterError(f"emitter face budget must be at least 16, got {face_budget}")
    return max(2, int(round((1.0 + np.sqrt(1.0 + face_budget)) / 2.0)))


def build_mesh(depth_m: np.ndarray, camera_height_m: float, face_budget: int, *, max_incidence_deg: float = 85.0):
    """Triangulate a depth panorama.

    Returns
    -------
    dict with ``points`` (V, 3) metres, ``faces`` (F, 3) vertex indices,
    ``st`` (F, 3, 2) face-varying texture coordinates (USD: t = 1 - v),
    ``normals`` (F, 3) unit face normals toward the camera, ``culled``
    number of triangles dropped at depth edges, ``filled`` how many of them
    were put back behind the edge (all of them), ``grid`` (W_m, H_m).
    """
    if not (0.0 < max_incidence_deg <= 90.0):
        raise InvalidParameterError(f"max_incidence_deg must be in (0, 90], got {max_incidence_deg}")
    from depthlight_usd.core.sampling import sample_panorama

    rings = grid_rings_for_budget(face_budget)
    cols = 2 * rings
    u = np.arange(cols) / cols
    v = np.arange(1, rings) / rings
    uu, vv = np.meshgrid(u, v)
    dirs = conventions.uv_to_direction(uu, vv)
    depth = sample_panorama(depth_m[:, :, None].astype(np.float32), uu, vv)[..., 0].astype(np.float64)
    centre = conventions.camera_position_m(camera_height_m)
    ring_points = centre + dirs * depth[..., None]
    north = centre + np.array([0.0, 1.0, 0.0]) * float(depth_m[0].mean())
    south = centre + np.array([0.0, -1.0, 0.0]) * float(depth_m[-1].mean())
    points = np.concatenate([ring_points.reshape(-1, 3), north[None], south[None]])
    n_ring = rings - 1
    north_i, south_i = n_ring * cols, n_ring * cols + 1

    def vid(j, i):
        return j * cols + np.mod(i, cols)

    def ring_st_index(j, i):
        # st values: ring j, column i (i = cols is the seam copy at u = 1), then pole values per column
        return j * (cols + 1) + i

    st_values = [np.stack(np.meshgrid(np.arange(cols + 1) / cols, 1.0 - v), axis=-1).reshape(-1, 2)]
    pole_u = (np.arange(cols) + 0.5) / cols
    north_st0 = n_ring * (cols + 1)
    south_st0 = north_st0 + cols
    st_values.append(np.stack([pole_u, np.ones(cols)], axis=-1))
    st_values.append(np.stack([pole_u, np.zeros(cols)], axis=-1))
    st_values = np.concatenate(st_values)

    i = np.arange(cols)
    faces, st_idx = [], []
    # winding chosen so that every normal points at the camera (tests/test_emitter.py pins it)
    faces.append(np.stack([np.full(cols, north_i), vid(0, i), vid(0, i + 1)], axis=1))
    st_idx.append(np.stack([north_st0 + i, ring_st_index(0, i), ring_st_index(0, i + 1)], axis=1))
    jj, ii = np.meshgrid(np.arange(n_ring - 1), i, indexing="ij")
    jj, ii = jj.ravel(), ii.ravel()
    a, b, c, d = vid(jj, ii), vid(jj, ii + 1), vid(jj + 1, ii + 1), vid(jj + 1, ii)
    sa, sb, sc, sd = (ring_st_index(jj, ii), ring_st_index(jj, ii + 1), ring_st_index(jj + 1, ii + 1),
                      ring_st_index(jj + 1, ii))
    faces += [np.stack([a, d, b], axis=1), np.stack([b, d, c], axis=1)]
    st_idx += [np.stack([sa, sd, sb], axis=1), np.stack([sb, sd, sc], axis=1)]
    last = n_ring - 1
    faces.append(np.stack([np.full(cols, south_i), vid(last, i + 1), vid(last, i)], axis=1))
    st_idx.append(np.stack([south_st0 + i, ring_st_index(last, i + 1), ring_st_index(last, i)], axis=1))
    faces = np.concatenate(faces)
    st_idx = np.concatenate(st_idx)

    tri = points[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(normal, axis=1)
    ray = tri.mean(axis=1) - centre
    ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
    unit_n = normal / np.maximum(area2[:, None], 1e-30)
    facing = np.abs((unit_n * ray).sum(axis=1))
    horizontal = np.abs(unit_n[:, 1]) > np.cos(np.radians(HORIZONTAL_KEEP_DEG))
    keep = (area2 > 1e-12) & (horizontal | (facing >= np.cos(np.radians(max_incidence_deg))))
    culled = (area2 > 1e-12) & ~keep
    fill_faces, fill_points = _fill_holes(points, faces[culled], centre, len(points))
    points = np.concatenate([points, fill_points])
    faces = np.concatenate([faces[keep], fill_faces])
    st_idx = np.concatenate([st_idx[keep], st_idx[culled]])
    tri = points[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return {
        "points": points.astype(np.float32),
        "faces": faces.astype(np.int32),
        "normals": normal.astype(np.float32),
        "st": st_values[st_idx].astype(np.float32),
        "st_values": st_values.astype(np.float32),
        "st_indices": st_idx.astype(np.int32),
        "culled": int((~keep).sum()),
        "filled": int(culled.sum()),
        "grid": (cols, rings),
    }


def _fill_holes(points, culled_faces, centre, first_index):
    """The culled triangles pushed back along their rays to their farthest
    vertex (module docstring): ``(faces (K, 3) indices into points + new
    points, new points (N, 3))``; new points are numbered from
    ``first_index``."""
    if len(culled_faces) == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3), points.dtype)
    rays = points[culled_faces] - centre
    depth = np.linalg.norm(rays, axis=2)
    far = depth.max(axis=1, keepdims=True)
    pushed = depth < far  # the farthest vertex keeps its own index
    keys = np.stack([culled_faces[pushed], np.broadcast_to(far, depth.shape)[pushed]], axis=1)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    vertex = unique[:, 0].astype(np.int64)
    ray = points[vertex] - centre
    new_points = centre + ray / np.linalg.norm(ray, axis=1, keepdims=True) * unique[:, 1:2]
    faces = culled_faces.astype(np.int64).copy()
    faces[pushed] = first_index + inverse.ravel()
    return faces, new_points


def author_emitter(stage, mesh: dict, texture_asset: str, *, geometry_layer=None, mesh_light: bool = False,
                   dome: bool = False):
    """Author the emitter mesh, its material and (optionally) a dome light;
    the mesh arrays go to ``geometry_layer`` (a crate sublayer of ``stage``,
    see :func:`depthlight_usd.usd.authoring.add_crate_sublayer`) when given."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

    UsdGeom.Scope.Define(stage, "/World/DepthLight")
    geom = UsdGeom.Mesh.Define(stage, layout.EMITTER_PATH)
    geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    geom.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    geom.CreateDoubleSidedAttr(False)
    points = mesh["points"]
    lo, hi = points.min(axis=0), points.max(axis=0)
    geom.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    with Usd.EditContext(stage, geometry_layer or stage.GetRootLayer()):
        geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(mesh["faces"]), 3, np.int32)))
        geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh["faces"].ravel()))
        geom.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(mesh["normals"]))
        geom.SetNormalsInterpolation(UsdGeom.Tokens.uniform)
        st = UsdGeom.PrimvarsAPI(geom).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                     UsdGeom.Tokens.faceVarying)
        st.Set(Vt.Vec2fArray.FromNumpy(mesh["st_values"]))
        st.SetIndices(Vt.IntArray.FromNumpy(mesh["st_indices"].ravel()))
    prim = geom.GetPrim()
    prim.SetCustomDataByKey("depthlight:role", "emitter")

    UsdGeom.Scope.Define(stage, layout.LOOKS_PATH)
    material = UsdShade.Material.Define(stage, MATERIAL_PATH)
    Usd.ColorSpaceAPI.Apply(material.GetPrim()).CreateColorSpaceNameAttr(ACESCG_SPACE)
    surface = UsdShade.Shader.Define(stage, f"{MATERIAL_PATH}/PreviewSurface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    surface.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    reader = UsdShade.Shader.Define(stage, f"{MATERIAL_PATH}/StReader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    texture = UsdShade.Shader.Define(stage, f"{MATERIAL_PATH}/RadianceTexture")
    texture.CreateIdAttr("UsdUVTexture")
    file_input = texture.CreateInput("file", Sdf.ValueTypeNames.Asset)
    file_input.Set(Sdf.AssetPath(texture_asset))
    file_input.GetAttr().SetColorSpace(ACESCG_SPACE)
    texture.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("repeat")
    texture.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    rgb = texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surface.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)

    if mesh_light:
        light = UsdLux.MeshLightAPI.Apply(prim)
        light.CreateMaterialSyncModeAttr("materialGlowTintsLight")
    if dome:
        dome_light = UsdLux.DomeLight.Define(stage, "/World/DepthLight/Dome")
        dome_light.CreateTextureFileAttr(Sdf.AssetPath(texture_asset)).SetColorSpace(ACESCG_SPACE)
        dome_light.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    return geom


def _inputs(params, shot_dir):
    return [layout.DEPTH, layout.PANO_HDR]


def _parameters(params, preset):
    return {"mesh_faces": preset.mesh_faces, "camera_height_m": params.camera_height_m,
            "options": params.stage_options("emitter")}


def _compute(ctx):
    options = ctx.params.stage_options("emitter")
    depth = image_io.read_image(ctx.path(layout.DEPTH))[:, :, 0]
    budget = int(options.get("face_budget", ctx.preset.mesh_faces))
    mesh = build_mesh(depth, ctx.params.camera_height_m, budget,
                      max_incidence_deg=float(options.get("max_incidence_deg", 85.0)))
    stage = ctx.new_layer(layout.EMITTER_LAYER)
    geometry = add_crate_sublayer(stage, ctx.path(layout.EMITTER_GEOMETRY))
    author_emitter(stage, mesh, relative_asset(ctx.path(layout.PANO_HDR), ctx.path(layout.EMITTER_LAYER)),
                   geometry_layer=geometry, mesh_light=bool(options.get("mesh_light", False)),
                   dome=bool(options.get("dome", False)))
    geometry.Save()
    ctx.save_stage(stage, layout.EMITTER_LAYER)
    return [f"{len(mesh['faces'])} triangles ({mesh['grid'][0]}x{mesh['grid'][1]} grid; {mesh['culled']} at depth "
            f"edges moved behind the edge)"]


SPEC = StageSpec(
    name="emitter",
    version=2,
    outputs=(layout.EMITTER_LAYER, layout.EMITTER_GEOMETRY),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    options={"max_incidence_deg": float, "mesh_light": bool, "dome": bool, "face_budget": int},
    description="emissive textured mesh from depth + HDR panorama",
)
