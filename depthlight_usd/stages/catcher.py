"""Stage ``catcher``: shadow-catcher prims for the surfaces the objects rest on.

Writes ``layers/catcher.usda`` with ``/World/DepthLight/ShadowCatchers/<Name>``
meshes carrying the ``DepthLightShadowCatcherAPI`` schema.

Support search. The depth panorama gives a point per pixel
(``camera + depth * d``) and a normal (cross product of its neighbours'
differences). Under each object (points within its footprint radius of its
base, no higher than its base + 2 cm, normal within 15 degrees of +Y) the
highest such surface is the support: the floor when it is at y = 0, else a
``surface`` (a table top). When the object's base is more than
``support_gap_m`` (5 cm) above any found support, the user put it on
something the depth does not know: a ``placed`` catcher is made at the base.
Objects on the same support height (within 2 cm) share one catcher: a
horizontal quad around them, half-size ``max(min_half_size_m, footprint +
2 x object height)`` on the floor (long shadows), ``footprint + object
height`` on surfaces.

Floating objects. An object whose prim says ``bool depthlight:floating =
true`` (``--floating`` after its ``--object``, ``ObjectSpec(floating=True)``,
or authored in any DCC) rests on nothing: it gets no catcher at its base.
Its shadow falls on the real surface below it (the same support search, any
gap allowed) when that is within :data:`FLOATING_REACH_RADII` of the
object's bounding radius ``r`` below the object's centre: there a sphere of
radius ``r`` takes ``(r / h)^2`` of the irradiance of a uniform sky from the
point under it, 1 % at ``h = 10 r``, the plate's own noise; the object then
joins that surface's catcher, its height above the surface counted from the
surface to the object's top (its shadow reaches that much farther). Farther
up, no catcher catches its shadow, and a note says so.

Albedo. Seen panorama pixels whose ray meets the catcher's quad give the
plate's outgoing radiance ``L`` (median, linear ACEScg). The irradiance from
the HDR panorama, taken as distant, is ``E = sum L_hdr(d) max(d_y, 0) dOmega``.
A Lambertian surface has ``L = albedo E / pi``, so ``albedo = pi L / E``,
clipped to [0.02, 0.95]. With no seen pixel or no light the albedo is 0.5.

Tessellation and st. A catcher is the real surface, and its look in any
renderer is what the plate shows there: the emission panorama looked up
from the camera toward each of its points (docs/render.md, "The catcher is
the real surface"). Renderers interpolate texture coordinates linearly
inside a triangle while the lat-long projection is not linear, so the quad
is a grid of ``rows x rows`` squares, two triangles each, with ``rows`` the
first of :data:`GRID_ROWS` whose interpolated st stays within
:data:`ST_TOLERANCE_TEXELS` of each point's own direction
(:func:`~depthlight_usd.core.conventions.uv_interpolation_error_texels`);
``primvars:st`` is face-varying, ``(u, 1 - v)`` of
:func:`~depthlight_usd.core.conventions.triangle_uv` (u unwrapped across the
u = 0/1 seam per triangle, the texture repeats in s). The arrays live in the
crate layer ``layers/catcher_geometry.usdc`` that ``layers/catcher.usda``
sublayers.

What other renderers read. The schema (``schemas/schema.usda``) is the
source of truth: ``depthlight:albedo`` in ACEScg. Each catcher carries a
variant set ``catcherLook`` choosing its bound material: ``plate`` (the
default) binds the emitter's own material (``layout.EMITTER_MATERIAL_PATH``,
in ``layers/emitter.usda``): black, emitting ``textures/pano_emission.exr``
through the bound mesh's st, here the catcher's, so a plain import
(Blender, Karma, any UsdPreviewSurface reader) renders the catcher as what
the camera sees there, the way the Mitsuba delegate does in the objects
pass; ``albedo`` binds a Lambertian ``UsdPreviewSurface`` of the albedo in
linear Rec.709 (``diffuseColor`` with ``colorSpace = "lin_rec709_scene"``:
what Blender's importer and most DCCs take a colour value to be), for a
shadow-pass setup or a card. Both also carry the per-renderer hints of
:data:`RENDERER_HINTS` (Karma's holdout mode "Background", the Cycles Hydra
delegate's ``is_shadow_catcher``), constant primvars those renderers read;
docs/usd.md lists who honours which.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import conventions, layout
from depthlight_usd.core.sampling import point_cloud
from depthlight_usd.errors import InvalidParameterError
from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.usd.authoring import add_crate_sublayer

#: constant primvars that make a catcher a shadow catcher in renderers that define one:
#: Karma's holdout mode 2 = "Background" (receives shadows and reflections, is the plate
#: where nothing falls on it: what Houdini's Background Plate LOP sets), and the Cycles Hydra
#: delegate's per-object settings ("cycles:object:<socket>", the socket is_shadow_catcher)
RENDERER_HINTS = (
    ("karma:object:holdoutmode", "Int", 2),
    ("cycles:object:is_shadow_catcher", "Bool", True),
)
SAME_HEIGHT_M = 0.02
UP_NORMAL_DEG = 15.0
DEFAULT_ALBEDO = 0.5
ALBEDO_RANGE = (0.02, 0.95)
#: how far, in texels of the emission texture, the st a renderer interpolates inside a catcher triangle
#: may look from the point's own direction: well under a texel
ST_TOLERANCE_TEXELS = 0.1
#: a floating object's shadow is caught by the surface below when its centre is at most this many bounding
#: radii above it: a sphere of radius r at height h takes (r / h)^2 of a uniform sky's irradiance from the point
#: under it, 1 % at 10 radii (module docstring)
FLOATING_REACH_RADII = 10.0
#: the USD attribute (bool, on the object's prim under /World/Objects) that marks an object as floating
FLOATING_ATTR = "depthlight:floating"
#: grid rows per side tried in turn for a catcher; past the last (a catcher holding the panorama's pole,
#: straight below the camera, where the lat-long map is singular) a note says how far st is off
GRID_ROWS = (4, 8, 16, 32, 64)
#: the variant set choosing a catcher's material, and its variants (the first is the default)
LOOK_VARIANT_SET = "catcherLook"
LOOKS = ("plate", "albedo")


def find_support(points, normals, base_m, footprint_m: float, support_gap_m: float = 0.05):
    """Height and kind (``floor``, ``surface``, ``placed``) of what an object
    with bottom centre ``base_m`` rests on; ``support_gap_m = inf`` finds the
    surface below at any distance (never ``placed``)."""
    horizontal = np.hypot(points[..., 0] - base_m[0], points[..., 2] - base_m[2])
    up = normals[..., 1] > np.cos(np.radians(UP_NORMAL_DEG))
    cand = (horizontal <= max(footprint_m, 0.1)) & up & (points[..., 1] <= base_m[1] + SAME_HEIGHT_M)
    support = float(np.percentile(points[..., 1][cand], 95)) if cand.sum() >= 3 else 0.0
    if base_m[1] - support > support_gap_m:
        return float(base_m[1]), "placed"
    if abs(support) <= SAME_HEIGHT_M:
        return 0.0, "floor"
    return support, "surface"


def irradiance_up(radiance: np.ndarray) -> np.ndarray:
    """``E = sum L(d) max(d_y, 0) dOmega`` over a lat-long radiance map (RGB)."""
    height, width = radiance.shape[:2]
    dirs = conventions.panorama_directions(width, height)
    weight = np.maximum(dirs[..., 1], 0.0) * conventions.pixel_solid_angle_sr(width, height)
    return (radiance * weight[..., None]).sum(axis=(0, 1))


def estimate_albedo(height_m, centre_xz, half_size_m, camera_height_m, pano_ldr, mask, radiance):
    """pi L / E over the plate pixels that see the catcher quad (see module doc)."""
    height, width = mask.shape
    dirs = conventions.panorama_directions(width, height)
    dy = dirs[..., 1]
    drop = height_m - camera_height_m
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dy * drop > 0, drop / dy, -1.0)
    hit = conventions.camera_position_m(camera_height_m) + dirs * t[..., None]
    inside = (t > 0) & (np.abs(hit[..., 0] - centre_xz[0]) <= half_size_m) & (np.abs(hit[..., 2] - centre_xz[1]) <= half_size_m)
    seen = inside & (mask > 0.5)
    if not seen.any():
        return np.full(3, DEFAULT_ALBEDO), "not seen in the photo"
    outgoing = np.median(pano_ldr[seen], axis=0)
    e = irradiance_up(radiance)
    if not (e > 1e-8).all():
        return np.full(3, DEFAULT_ALBEDO), "no light in the panorama"
    return np.clip(np.pi * outgoing / e, *ALBEDO_RANGE), f"from {int(seen.sum())} plate pixels"


def object_bounds(objects_layer):
    """``{prim path: (min, max, floating)}``: world bounds of every /World/Objects child and its
    :data:`FLOATING_ATTR` (False when unauthored)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(objects_layer))
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
    out = {}
    root = stage.GetPrimAtPath("/World/Objects")
    for prim in root.GetChildren() if root else []:
        box = cache.ComputeWorldBound(prim).ComputeAlignedRange()
        if not box.IsEmpty():
            attr = prim.GetAttribute(FLOATING_ATTR)
            out[str(prim.GetPath())] = (np.array(box.GetMin()), np.array(box.GetMax()),
                                        bool(attr.Get()) if attr and attr.HasAuthoredValue() else False)
    return out


def plan_catchers(bounds: dict, points, normals, *, support_gap_m: float, min_half_size_m: float):
    """Group objects by support (module docstring); returns ``(catcher dicts, floating objects no
    catcher catches: (prim path, height of its centre above the surface below, metres, reach, metres))``."""
    groups, unreached = [], []
    for path, (lo, hi, floating) in bounds.items():
        base = np.array([(lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2])
        footprint = 0.5 * float(np.hypot(hi[0] - lo[0], hi[2] - lo[2]))
        height, kind = find_support(points, normals, base, footprint, np.inf if floating else support_gap_m)
        rise = float(hi[1] - lo[1])
        if floating:
            radius_m = 0.5 * float(np.linalg.norm(hi - lo))
            centre_above_m = 0.5 * float(lo[1] + hi[1]) - height
            if centre_above_m > FLOATING_REACH_RADII * radius_m:
                unreached.append((path, centre_above_m, FLOATING_REACH_RADII * radius_m))
                continue
            rise = float(hi[1]) - height  # the shadow reaches as far as the object's top is above the surface
        entry = (path, base, footprint, rise)
        for g in groups:
            if abs(g["height_m"] - height) <= SAME_HEIGHT_M and g["kind"] == kind:
                g["objects"].append(entry)
                break
        else:
            groups.append({"height_m": height, "kind": kind, "objects": [entry]})
    for g in groups:
        bases = np.array([o[1] for o in g["objects"]])
        centre = bases[:, [0, 2]].mean(axis=0)
        reach = max(np.hypot(*(o[1][[0, 2]] - centre)) + o[2] + (2.0 if g["kind"] == "floor" else 1.0) * o[3]
                    for o in g["objects"])
        g["centre_xz"] = centre
        g["half_size_m"] = float(max(min_half_size_m if g["kind"] == "floor" else 0.0, reach))
    return groups, unreached


def catcher_grid(centre_xz, half_size_m: float, height_m: float, rows: int):
    """A horizontal square of ``rows x rows`` cells, two triangles each.

    Returns ``points`` ``((rows + 1)^2, 3)`` metres and ``triangles``
    ``(2 rows^2, 3)`` vertex indices, counter-clockwise seen from +Y (normal
    up): the cell ``(i, j)`` (i along x, j along z) is ``(i, j), (i, j + 1),
    (i + 1, j + 1)`` and ``(i, j), (i + 1, j + 1), (i + 1, j)``."""
    cx, cz = float(centre_xz[0]), float(centre_xz[1])
    xs = np.linspace(cx - half_size_m, cx + half_size_m, rows + 1)
    zs = np.linspace(cz - half_size_m, cz + half_size_m, rows + 1)
    x, z = np.meshgrid(xs, zs, indexing="ij")
    points = np.stack([x, np.full_like(x, height_m), z], axis=-1).reshape(-1, 3)
    index = np.arange((rows + 1) ** 2).reshape(rows + 1, rows + 1)
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, 1:], index[1:, :-1]
    triangles = np.concatenate([np.stack([a, b, c], axis=-1).reshape(-1, 3), np.stack([a, c, d], axis=-1).reshape(-1, 3)])
    return points, triangles


def tessellate_catcher(centre_xz, half_size_m: float, height_m: float, camera_m, texture_height_px: int):
    """The coarsest :func:`catcher_grid` of :data:`GRID_ROWS` whose st, interpolated linearly inside
    each triangle, stays within :data:`ST_TOLERANCE_TEXELS` of each point's direction from
    ``camera_m`` in a panorama ``texture_height_px`` rows high; returns ``points, triangles, st,
    rows, error_texels`` (``st`` face-varying ``(3 T, 2)``: USD's ``(u, 1 - v)``, see module doc)."""
    for rows in GRID_ROWS:
        points, triangles = catcher_grid(centre_xz, half_size_m, height_m, rows)
        error = float(conventions.uv_interpolation_error_texels(points[triangles], camera_m, texture_height_px).max())
        if error <= ST_TOLERANCE_TEXELS:
            break
    u, v = conventions.triangle_uv(points[triangles], camera_m)
    st = np.stack([u, 1.0 - v], axis=-1).reshape(-1, 2)
    return points, triangles, st, rows, error


def _inputs(params, shot_dir):
    return [layout.DEPTH, layout.PANO_HDR, layout.PANO_LDR, layout.PANO_MASK, layout.OBJECTS_LAYER]


def _parameters(params, preset):
    return {"camera_height_m": params.camera_height_m, "options": params.stage_options("catcher")}


def _compute(ctx):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    from depthlight_usd.core.colour import acescg_to_rec709
    from depthlight_usd.usd.schema import SHADOW_CATCHER_API

    options = ctx.params.stage_options("catcher")
    support_gap_m = float(options.get("support_gap_m", 0.05))
    min_half_size_m = float(options.get("min_half_size_m", 1.0))
    if not 0 <= support_gap_m <= 10.0:
        raise InvalidParameterError(f"catcher.support_gap_m must be 0..10 metres (default 0.05), got {support_gap_m}")
    if not 0 < min_half_size_m <= 1000.0:
        raise InvalidParameterError(f"catcher.min_half_size_m must be positive metres up to 1000 (default 1.0), got "
                                    f"{min_half_size_m}")
    h = ctx.params.camera_height_m
    depth = ctx.read_texture(layout.DEPTH, 1)[:, :, 0]
    points, normals = point_cloud(depth, h)
    groups, unreached = plan_catchers(object_bounds(ctx.path(layout.OBJECTS_LAYER)), points, normals,
                           support_gap_m=support_gap_m, min_half_size_m=min_half_size_m)
    ldr = ctx.read_texture(layout.PANO_LDR, 3)
    mask = ctx.read_texture(layout.PANO_MASK, 1)[:, :, 0]
    radiance = ctx.read_texture(layout.PANO_HDR, 3)
    stage = ctx.new_layer(layout.CATCHER_LAYER)
    geometry = add_crate_sublayer(stage, ctx.path(layout.CATCHER_GEOMETRY))
    camera_m = conventions.camera_position_m(h)
    UsdGeom.Scope.Define(stage, "/World/DepthLight")
    UsdGeom.Scope.Define(stage, layout.CATCHERS_PATH)
    UsdGeom.Scope.Define(stage, f"{layout.CATCHERS_PATH}/Looks")
    notes = [f"{path.split('/')[-1]}: floating {above_m:.2f} m above the surface below it, beyond its shadow's "
             f"reach ({reach_m:.2f} m, {FLOATING_REACH_RADII:g} bounding radii); no catcher for its shadow"
             for path, above_m, reach_m in unreached]
    counts = {}
    for g in groups:
        counts[g["kind"]] = counts.get(g["kind"], 0) + 1
        name = "Floor" if g["kind"] == "floor" and counts["floor"] == 1 else f"{g['kind'].capitalize()}_{counts[g['kind']]:02d}"
        albedo, how = estimate_albedo(g["height_m"], g["centre_xz"], g["half_size_m"], h, ldr, mask, radiance)
        cx, cz, s, y = float(g["centre_xz"][0]), float(g["centre_xz"][1]), g["half_size_m"], g["height_m"]
        grid, triangles, st, rows, st_error = tessellate_catcher(g["centre_xz"], s, y, camera_m, radiance.shape[0])
        mesh = UsdGeom.Mesh.Define(stage, f"{layout.CATCHERS_PATH}/{name}")
        with Usd.EditContext(stage, geometry):
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(grid.astype(np.float32)))
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(triangles), 3, np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(triangles.astype(np.int32).ravel()))
            mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.tile(np.float32([0, 1, 0]), (len(grid), 1))))
            mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
            # indexed: a vertex's st repeats in each triangle around it, unless the seam unwraps it
            st_values, st_indices = np.unique(st.astype(np.float32), axis=0, return_inverse=True)
            st_pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                            UsdGeom.Tokens.faceVarying)
            st_pv.Set(Vt.Vec2fArray.FromNumpy(st_values))
            st_pv.SetIndices(Vt.IntArray.FromNumpy(st_indices.astype(np.int32).ravel()))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(cx - s, y, cz - s), Gf.Vec3f(cx + s, y, cz + s)]))
        colour = Gf.Vec3f(*map(float, albedo))
        # a reflectance: the Rec.709 value of a saturated ACEScg albedo can leave [0, 1]
        colour_rec709 = Gf.Vec3f(*map(float, np.clip(acescg_to_rec709(np.asarray(albedo, np.float64)), 0.0, 1.0)))
        display = mesh.CreateDisplayColorAttr(Vt.Vec3fArray([colour_rec709]))
        display.SetColorSpace("lin_rec709_scene")
        prim = mesh.GetPrim()
        prim.ApplyAPI(SHADOW_CATCHER_API)
        prim.GetAttribute("depthlight:albedo").Set(colour)
        prim.GetAttribute("depthlight:support").Set(g["kind"])
        prim.GetRelationship("depthlight:objects").SetTargets([Sdf.Path(o[0]) for o in g["objects"]])
        primvars = UsdGeom.PrimvarsAPI(prim)
        for hint, type_name, value in RENDERER_HINTS:
            primvars.CreatePrimvar(hint, getattr(Sdf.ValueTypeNames, type_name), UsdGeom.Tokens.constant).Set(value)
        card = UsdShade.Material.Define(stage, f"{layout.CATCHERS_PATH}/Looks/{name}Albedo")
        shader = UsdShade.Shader.Define(stage, f"{card.GetPath()}/PreviewSurface")
        shader.CreateIdAttr("UsdPreviewSurface")
        diffuse = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
        diffuse.Set(colour_rec709)
        diffuse.GetAttr().SetColorSpace("lin_rec709_scene")
        shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
        card.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        binding = UsdShade.MaterialBindingAPI.Apply(prim)
        looks = prim.GetVariantSets().AddVariantSet(LOOK_VARIANT_SET)
        for look, material in zip(LOOKS, (layout.EMITTER_MATERIAL_PATH, card.GetPath())):
            looks.AddVariant(look)
            looks.SetVariantSelection(look)
            with looks.GetVariantEditContext():
                binding.GetDirectBindingRel().SetTargets([Sdf.Path(str(material))])
        looks.SetVariantSelection(LOOKS[0])
        notes.append(f"{name}: {rows}x{rows} grid, st within {st_error:.3f} texels of each point's direction")
        if st_error > ST_TOLERANCE_TEXELS:
            notes.append(f"{name}: holds the panorama's pole (below the camera); its plate look is off by up to "
                         f"{st_error:.1f} texels there")
        notes.append(f"{name}: {g['kind']} at y = {y:.3f} m, half-size {s:.2f} m, albedo "
                     f"({albedo[0]:.2f}, {albedo[1]:.2f}, {albedo[2]:.2f}) {how}")
        if g["kind"] == "placed":
            notes.append(f"{name}: no surface in the depth under {', '.join(o[0].split('/')[-1] for o in g['objects'])}; "
                         "a catcher was placed at the object's base")
    geometry.Save()
    ctx.save_stage(stage, layout.CATCHER_LAYER)
    return notes


SPEC = StageSpec(
    name="catcher",
    version=3,
    outputs=(layout.CATCHER_LAYER, layout.CATCHER_GEOMETRY),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    options={"support_gap_m": float, "min_half_size_m": float},
    description="shadow-catcher surfaces under the objects, albedo from the plate",
)
