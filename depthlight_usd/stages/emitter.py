"""Stage ``emitter``: the depth panorama as an emissive, textured mesh (and,
in the ``hybrid`` representation, a dome and a sun at infinity).

Writes ``layers/emitter.usda`` with ``/World/DepthLight/Emitter`` (a
``UsdGeom.Mesh``) bound to ``/World/DepthLight/Looks/EmitterMaterial``: a
``UsdPreviewSurface`` with black diffuse, no specular, and ``emissiveColor``
from a ``UsdUVTexture`` of ``textures/pano_emission.exr`` (ACEScg) read through
``primvars:st``. Every face radiates the light the photo saw in its
direction, from where it is.

Representation (option ``representation``)
    ``mesh``: the whole panorama as the mesh (the paper's form). ``hybrid``
    (:mod:`depthlight_usd.emission.analysis`): the sun, when the panorama has
    one, becomes a ``UsdLux.DistantLight`` at ``/World/DepthLight/Sun`` and
    is taken out of the texture; faces whose three vertices are all beyond
    ``D_far = r_max / sin(parallax_deg)`` (seen from anywhere among the
    objects within ``parallax_deg`` of the camera's direction) are left out,
    and a ``UsdLux.DomeLight`` at ``/World/DepthLight/FarField`` of the same
    texture is seen through the opening: the mesh occludes the dome
    everywhere else, so nothing is counted twice. The emission texture is
    ``textures/pano_emission.exr``: ``pano_hdr.exr`` less the sun, or (no
    sun taken out) ``pano_hdr.exr`` itself, hard-linked. The
    analysis (shares of the sphere, the far depth, the sun) is the record's
    ``result``.
Methods
    ``uniform`` (default): the lat-long grid below. ``adaptive``: a
    restricted quadtree on a finer lat-long grid
    (:mod:`depthlight_usd.emission.adaptive`) within ``budget_share`` (0.1)
    of the face budget.
Tessellation (``uniform``)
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
    Triangles stretched across a depth edge (more than ``max_incidence_deg``,
    85, off the ray to their centroid; horizontal ones kept) are dropped and
    each is put back behind the edge, pushed along its rays to its farthest
    vertex (:mod:`depthlight_usd.emission.mesh`), for every method.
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
    ``dome=True`` adds an *inactive* ``UsdLux.DomeLight`` of the same
    texture at ``/World/DepthLight/Dome`` (the infinitely distant HDRI), for
    comparisons: activate it (and deactivate the emitter) in a DCC.
DomeLight and DistantLight orientation
    UsdLux's DomeLight (not DomeLight_1) maps its latlong texture the
    OpenEXR way on a Y-up stage, which is this project's panorama mapping
    (docs/conventions.md): its transform is the identity. A DistantLight
    shines along its local -Z: its transform turns +Z to the direction
    toward the sun. It is authored with ``inputs:normalize = true``, so its
    irradiance on a surface facing it is ``intensity * color``
    (``2^exposure`` = 1): ``intensity`` is the ACEScg luminance of the
    irradiance, ``color = E / intensity`` (ACEScg), ``inputs:angle`` its
    angular diameter in degrees.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import conventions, layout
from depthlight_usd.core.colour import acescg_to_rec709, luminance_acescg
from depthlight_usd.core.registry import Registry
from depthlight_usd.emission import adaptive as adaptive_mesh
from depthlight_usd.emission import analysis
from depthlight_usd.emission.mesh import finish
from depthlight_usd.errors import InvalidParameterError
from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.usd.authoring import add_crate_sublayer, relative_asset

METHODS = Registry("emitter", default="uniform")
REPRESENTATIONS = ("mesh", "hybrid")
DEFAULT_REPRESENTATION = "mesh"
MATERIAL_PATH = layout.EMITTER_MATERIAL_PATH
#: the emission texture's colour space (docs/conventions.md), as OpenUSD names it
ACESCG_SPACE = "lin_ap1_scene"
#: a light's colour attribute's: what importers that ignore ``colorSpace`` assume (:func:`author_sun`)
REC709_SPACE = "lin_rec709_scene"


def grid_rings_for_budget(face_budget: int) -> int:
    """``H_m`` such that ``2 * (2 H_m) * (H_m - 1)`` is closest to the budget."""
    if face_budget < 16:
        raise InvalidParameterError(f"emitter face budget must be at least 16, got {face_budget}")
    return max(2, int(round((1.0 + np.sqrt(1.0 + face_budget)) / 2.0)))


def build_mesh(depth_m: np.ndarray, camera_height_m: float, face_budget: int, *, max_incidence_deg: float = 85.0,
               far_depth_m: float = np.inf):
    """Triangulate a depth panorama on the uniform grid (module docstring).

    Faces whose three vertices are all at least ``far_depth_m`` away are
    left out (the hybrid representation's far field).

    Returns
    -------
    dict with ``points`` (V, 3) metres, ``faces`` (F, 3) vertex indices,
    ``st`` (F, 3, 2) face-varying texture coordinates (USD: t = 1 - v),
    ``normals`` (F, 3) unit face normals toward the camera, ``culled``
    number of triangles dropped at depth edges, ``filled`` how many of them
    were put back behind the edge (all of them), ``far_faces`` the faces
    left out as far field, ``grid`` (W_m, H_m).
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
    faces, st_idx, far = _drop_far(points, np.concatenate(faces), np.concatenate(st_idx), centre, far_depth_m)
    return finish(points, faces, st_values, st_idx, centre, max_incidence_deg, (cols, rings), far_faces=far)


def _drop_far(points, faces, st_idx, centre_m, far_depth_m):
    """Faces and st indices without the faces whose three vertices are all at least ``far_depth_m``
    from the camera, and their count."""
    far = (np.linalg.norm(points[faces] - centre_m, axis=2) >= far_depth_m).all(axis=1)
    return faces[~far], st_idx[~far], int(far.sum())


@METHODS.register("uniform", "a uniform lat-long grid at the preset's face budget (default)")
def uniform(depth_m, camera_height_m, face_budget, radiance_acescg, focus_m, far_depth_m, *,
            max_incidence_deg: float = 85.0):
    return build_mesh(depth_m, camera_height_m, face_budget, max_incidence_deg=max_incidence_deg,
                      far_depth_m=far_depth_m)


@METHODS.register("adaptive", "a quadtree with faces at depth edges, bright texels and near the objects, "
                              "within a tenth of the budget")
def adaptive(depth_m, camera_height_m, face_budget, radiance_acescg, focus_m, far_depth_m, *,
             max_incidence_deg: float = 85.0, budget_share: float = 0.1,
             geometry_tolerance_deg: float = adaptive_mesh.GEOMETRY_TOLERANCE_DEG,
             radiance_tolerance: float = adaptive_mesh.RADIANCE_TOLERANCE):
    """The adaptive quadtree of :mod:`depthlight_usd.emission.adaptive` with at most
    ``budget_share * face_budget`` faces on a fine grid as fine as the uniform grid of the
    whole budget (the next power of two)."""
    if not (0.0 < max_incidence_deg <= 90.0):
        raise InvalidParameterError(f"max_incidence_deg must be in (0, 90], got {max_incidence_deg}")
    if not (0.0 < budget_share <= 1.0):
        raise InvalidParameterError(f"budget_share must be in (0, 1], got {budget_share}")
    rows = adaptive_mesh.fine_rings(face_budget)
    tree = adaptive_mesh.build(depth_m, camera_height_m, max(16, int(budget_share * face_budget)),
                               radiance_acescg=radiance_acescg, focus_m=focus_m, rows=rows,
                               geometry_tolerance_deg=geometry_tolerance_deg, radiance_tolerance=radiance_tolerance)
    centre = conventions.camera_position_m(camera_height_m)
    faces, st_idx, far = _drop_far(tree["points"], tree["faces"], tree["st_idx"], centre, far_depth_m)
    return finish(tree["points"], faces, tree["st_values"], st_idx, centre, max_incidence_deg, (2 * rows, rows),
                  far_faces=far, tolerance_scale=tree["sigma"])


def author_emitter(stage, mesh: dict, texture_asset: str, *, geometry_layer=None, mesh_light: bool = False,
                   dome: bool = False, far_field: bool = False, sun: dict | None = None):
    """Author the emitter mesh, its material, the hybrid representation's
    lights (``far_field``: a DomeLight of the texture; ``sun``: a
    DistantLight, :func:`author_sun`) and (``dome``) an inactive comparison
    dome; the mesh arrays go to ``geometry_layer`` (a crate sublayer of
    ``stage``, see :func:`depthlight_usd.usd.authoring.add_crate_sublayer`)
    when given."""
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
        _author_dome(stage, "/World/DepthLight/Dome", texture_asset).GetPrim().SetActive(False)
    if far_field:
        far = _author_dome(stage, layout.FAR_FIELD_PATH, texture_asset)
        far.GetPrim().SetCustomDataByKey("depthlight:role", "far-field")
    if sun is not None:
        author_sun(stage, sun)
    return geom


def _author_dome(stage, path: str, texture_asset: str):
    """A UsdLux.DomeLight of the lat-long texture, identity transform (module docstring)."""
    from pxr import Sdf, UsdLux

    light = UsdLux.DomeLight.Define(stage, path)
    light.CreateTextureFileAttr(Sdf.AssetPath(texture_asset)).SetColorSpace(ACESCG_SPACE)
    light.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    light.CreateIntensityAttr(1.0)
    light.CreateExposureAttr(0.0)
    return light


def sun_transform(direction) -> np.ndarray:
    """4x4 USD (row-vector) local-to-world matrix whose local +Z is ``direction`` (a DistantLight
    shines along its -Z); its rows are the images of the local axes."""
    z = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    matrix = np.eye(4)
    matrix[0, :3], matrix[1, :3], matrix[2, :3] = x, np.cross(z, x), z
    return matrix


def author_sun(stage, sun: dict):
    """The sun as a ``UsdLux.DistantLight``: ``inputs:normalize = true``, so its irradiance on a
    surface facing it is ``intensity * color``; ``intensity`` = the luminance of
    ``sun["irradiance_acescg"]``, ``color`` = irradiance / intensity in **linear Rec.709**
    (``colorSpace = "lin_rec709_scene"``), ``inputs:angle`` = ``sun["angle_deg"]``.

    The colour is authored in Rec.709, not the shot's ACEScg, because importers that ignore an
    attribute's ``colorSpace`` take a light's colour as linear Rec.709: Blender 5.0.1 read an
    ACEScg (1.52, 0.84, 0.34) as that Rec.709 colour, red against green 0.67x the sun's
    (Rec.709 (2.04, 0.76, 0.24)); ``tests/test_interop_blender.py``. The delegate reads the
    metadata either way."""
    from pxr import Gf, UsdGeom, UsdLux

    light = UsdLux.DistantLight.Define(stage, layout.SUN_PATH)
    irradiance = np.asarray(sun["irradiance_acescg"], np.float64)
    intensity = float(max(luminance_acescg(irradiance), 1e-30))
    light.CreateIntensityAttr(intensity)
    light.CreateExposureAttr(0.0)
    light.CreateNormalizeAttr(True)
    colour_rec709 = acescg_to_rec709(irradiance) / intensity
    light.CreateColorAttr(Gf.Vec3f(*map(float, colour_rec709))).SetColorSpace(REC709_SPACE)
    light.CreateAngleAttr(float(sun["angle_deg"]))
    UsdGeom.Xformable(light).AddTransformOp().Set(Gf.Matrix4d(sun_transform(sun["direction"]).tolist()))
    light.GetPrim().SetCustomDataByKey("depthlight:role", "sun")
    return light


def _inputs(params, shot_dir):
    return [layout.DEPTH, layout.PANO_HDR]


def _parameters(params, preset):
    return {"mesh_faces": preset.mesh_faces, "camera_height_m": params.camera_height_m,
            "objects_at_m": [list(map(float, o.at_m)) for o in params.objects],
            "options": params.stage_options("emitter")}


#: options the stage reads itself (the methods take the others)
STAGE_OPTIONS = {"representation": str, "parallax_deg": float, "sun": bool, "mesh_light": bool, "dome": bool,
                 "face_budget": int}


def _solid_angle_sr(rays: np.ndarray) -> np.ndarray:
    """Solid angle of triangles seen from their apex, rows ``(F, 3, 3)`` of vectors from it (Van
    Oosterom and Strackee 1983, doi:10.1109/TBME.1983.325207):
    ``tan(omega / 2) = |a . (b x c)| / (abc + (a.b)c + (a.c)b + (b.c)a)``."""
    a, b, c = rays[:, 0], rays[:, 1], rays[:, 2]
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c)))
    den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", a, c) * lb
           + np.einsum("ij,ij->i", b, c) * la)
    return 2.0 * np.arctan2(num, den)


def check_representation(representation) -> None:
    """One line when ``representation`` is not one of :data:`REPRESENTATIONS`."""
    if representation not in REPRESENTATIONS:
        raise InvalidParameterError(f"unknown emitter representation {representation!r}; use one of "
                                    f"{', '.join(REPRESENTATIONS)}")


def represent(depth_m, radiance_acescg, camera_height_m: float, face_budget: int, *, method: str | None = None,
              representation: str = DEFAULT_REPRESENTATION, objects_at_m=(), parallax_deg: float = analysis.PARALLAX_DEG,
              sun: bool = True, **method_options) -> tuple:
    """The emitter of a depth and an HDR panorama: ``(mesh, emission_acescg, sun or None, result)``;
    ``result`` is the analysis the record keeps (:func:`analysis.summary_line` reads it)."""
    check_representation(representation)
    if not (0.0 < parallax_deg < 90.0):
        raise InvalidParameterError(f"emitter parallax_deg must be in (0, 90), got {parallax_deg}")
    chosen = METHODS.get(method)
    radiance = np.asarray(radiance_acescg, np.float32)[..., :3]
    focus = analysis.focus_points_m(camera_height_m, objects_at_m)
    far_m, found = np.inf, None
    if representation == "hybrid":
        far_m = analysis.far_depth_m(camera_height_m, focus, parallax_deg)
        found = analysis.find_sun(radiance, depth_m) if sun else None
        if found is not None:
            radiance = analysis.remove_sun(radiance, found)
    mesh = chosen.function(depth_m, camera_height_m, face_budget, radiance, focus, far_m, **method_options)
    rays = mesh["points"].astype(np.float64)[mesh["faces"]] - conventions.camera_position_m(camera_height_m)
    near_share = float(min(1.0, _solid_angle_sr(rays).sum() / (4.0 * np.pi)))
    result = {"representation": representation, "method": chosen.name, "faces": int(len(mesh["faces"])),
              "near_share": near_share, "far_share": 1.0 - near_share if mesh["far_faces"] else 0.0,
              "far_depth_m": float(far_m) if np.isfinite(far_m) else None, "parallax_deg": float(parallax_deg),
              "sun": None if found is None else {k: (np.asarray(v).tolist() if k in ("direction", "irradiance_acescg")
                                                     else v) for k, v in found.items()
                                                 if k not in ("mask", "removed_acescg", "fill_acescg")}}
    return mesh, radiance, found, result


def _write_emission(ctx, emission_acescg) -> None:
    """``textures/pano_emission.exr``: the texture with the sun taken out, or (None: nothing was
    taken out) a copy of ``textures/pano_hdr.exr``. A copy, not a hard link: an edit of
    ``pano_hdr.exr`` in place would also edit the emitter's output, and ``depthlight status``
    would call both edited."""
    import shutil

    if emission_acescg is not None:
        ctx.write_exr(layout.PANO_EMISSION, emission_acescg, force_float=True)
        return
    target = ctx.path(layout.PANO_EMISSION)
    target.unlink(missing_ok=True)
    shutil.copyfile(ctx.path(layout.PANO_HDR), target)


def _compute(ctx):
    options = ctx.params.stage_options("emitter")
    radiance = ctx.read_texture(layout.PANO_HDR, 3)
    depth = ctx.read_texture(layout.DEPTH, 1)[:, :, 0]
    budget = int(options.get("face_budget", ctx.preset.mesh_faces))
    method_options = {k: v for k, v in options.items() if k not in STAGE_OPTIONS}
    mesh, emission, sun, result = represent(
        depth, radiance, ctx.params.camera_height_m, budget, method=ctx.params.method("emitter"),
        representation=str(options.get("representation", DEFAULT_REPRESENTATION)),
        objects_at_m=[o.at_m for o in ctx.params.objects],
        parallax_deg=float(options.get("parallax_deg", analysis.PARALLAX_DEG)), sun=bool(options.get("sun", True)),
        **method_options)
    _write_emission(ctx, emission if sun is not None else None)
    stage = ctx.new_layer(layout.EMITTER_LAYER)
    geometry = add_crate_sublayer(stage, ctx.path(layout.EMITTER_GEOMETRY))
    author_emitter(stage, mesh, relative_asset(ctx.path(layout.PANO_EMISSION), ctx.path(layout.EMITTER_LAYER)),
                   geometry_layer=geometry, mesh_light=bool(options.get("mesh_light", False)),
                   dome=bool(options.get("dome", False)), far_field=result["far_share"] > 0, sun=sun)
    geometry.Save()
    ctx.record["result"] = result
    ctx.save_stage(stage, layout.EMITTER_LAYER)
    return [f"{len(mesh['faces'])} triangles ({result['method']}, {mesh['grid'][0]}x{mesh['grid'][1]} grid; "
            f"{mesh['culled']} at depth edges moved behind the edge)", analysis.summary_line(result)]


SPEC = StageSpec(
    name="emitter",
    version=4,
    outputs=(layout.EMITTER_LAYER, layout.EMITTER_GEOMETRY, layout.PANO_EMISSION),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    methods=METHODS,
    method_of=lambda params: params.method("emitter"),
    options=STAGE_OPTIONS,
    description="emissive textured mesh from depth + HDR panorama (and, hybrid, a dome and a sun at infinity)",
)
