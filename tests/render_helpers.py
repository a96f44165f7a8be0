"""Small analytic shots for the render tests, authored straight into one
USD layer with the same authoring functions the stages use."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from depthlight_usd.core import conventions, image_io
from depthlight_usd.stages import camera as camera_stage
from depthlight_usd.stages import emitter as emitter_stage
from depthlight_usd.stages.shot import author_render_settings
from depthlight_usd.usd.authoring import lens_units_from_mm


def make_shot(folder: Path, *, radiance_acescg, depth_m=3.0, camera_height_m=1.2, fov_deg=90.0, tilt_deg=0.0,
              resolution=(48, 32), spp=16, max_depth=3, spheres=(), catchers=(), face_budget=8000,
              cube=None) -> Path:
    """A shot.usda in ``folder``.

    radiance_acescg : (H, W, 3) lat-long emitter texture (ACEScg)
    depth_m : float or (H, W) depth panorama (metres)
    spheres : dicts ``centre``, ``radius``, optional ``colour`` (ACEScg), ``roughness``, ``metallic``,
        ``diffuse`` (default True: specular workflow with black specular), ``specular`` (an RGB
        specularColor, ACEScg: the specular workflow with it), ``mesh`` (a tessellated
        ``UsdGeom.Mesh`` with vertex normals instead of a ``UsdGeom.Sphere``: what DCC importers bind
        materials to)
    catchers : dicts ``y``, ``centre_xz``, ``half_size``, ``albedo`` (ACEScg)
    """
    from pxr import Gf, Usd, UsdGeom

    from depthlight_usd.usd.schema import SHADOW_CATCHER_API

    folder.mkdir(parents=True, exist_ok=True)
    radiance = np.asarray(radiance_acescg, np.float32)
    image_io.write_exr(folder / "pano_hdr.exr", radiance, force_float=True)
    if np.isscalar(depth_m):
        depth_m = np.full(radiance.shape[:2], float(depth_m), np.float32)
    stage = Usd.Stage.CreateNew(str(folder / "shot.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    xf = UsdGeom.Xformable(cam)
    xf.AddTranslateOp().Set(Gf.Vec3d(*conventions.camera_position_m(camera_height_m)))
    xf.AddRotateYOp().Set(180.0)
    xf.AddRotateXOp().Set(float(tilt_deg))
    aperture_mm = camera_stage.HORIZONTAL_APERTURE_MM  # USD lens lengths: tenths of a scene unit
    cam.CreateHorizontalApertureAttr(lens_units_from_mm(aperture_mm))
    cam.CreateVerticalApertureAttr(lens_units_from_mm(aperture_mm * resolution[1] / resolution[0]))
    cam.CreateFocalLengthAttr(lens_units_from_mm(camera_stage.focal_length_mm(fov_deg)))
    cam.CreateClippingRangeAttr(Gf.Vec2f(*camera_stage.CLIPPING_RANGE_M))
    mesh = emitter_stage.build_mesh(depth_m, camera_height_m, face_budget)
    emitter_stage.author_emitter(stage, mesh, "./pano_hdr.exr")
    UsdGeom.Scope.Define(stage, "/World/Objects")
    for i, s in enumerate(spheres):
        if s.get("mesh"):
            sphere = _sphere_mesh(stage, f"/World/Objects/Sphere{i}", float(s["radius"]))
        else:
            sphere = UsdGeom.Sphere.Define(stage, f"/World/Objects/Sphere{i}")
            sphere.CreateRadiusAttr(float(s["radius"]))
        UsdGeom.Xformable(sphere).AddTranslateOp().Set(Gf.Vec3d(*map(float, s["centre"])))
        _bind(stage, sphere.GetPrim(), f"/World/Objects/Looks/M{i}", s.get("colour", (1.0, 1.0, 1.0)),
              s.get("roughness", 1.0), s.get("metallic", 0.0), diffuse_only=s.get("diffuse", True),
              specular=s.get("specular"))
    if cube is not None:
        geom = UsdGeom.Cube.Define(stage, "/World/Objects/Cube")
        geom.CreateSizeAttr(float(cube["size"]))
        UsdGeom.Xformable(geom).AddTranslateOp().Set(Gf.Vec3d(*map(float, cube["centre"])))
        _bind(stage, geom.GetPrim(), "/World/Objects/Looks/CubeMaterial", (0.8, 0.8, 0.8), 1.0, 0.0, True)
    for i, c in enumerate(catchers):
        cx, cz = c["centre_xz"]
        y, s = c["y"], c["half_size"]
        m = UsdGeom.Mesh.Define(stage, f"/World/DepthLight/ShadowCatchers/C{i}")
        m.CreatePointsAttr([Gf.Vec3f(cx - s, y, cz - s), Gf.Vec3f(cx - s, y, cz + s), Gf.Vec3f(cx + s, y, cz + s),
                            Gf.Vec3f(cx + s, y, cz - s)])
        m.CreateFaceVertexCountsAttr([4])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        m.GetPrim().ApplyAPI(SHADOW_CATCHER_API)
        m.GetPrim().GetAttribute("depthlight:albedo").Set(Gf.Vec3f(*c.get("albedo", (0.5, 0.5, 0.5))))
    author_render_settings(stage, resolution, SimpleNamespace(name="test", spp=spp, max_depth=max_depth))
    stage.GetRootLayer().Save()
    return folder / "shot.usda"


def _sphere_mesh(stage, path: str, radius: float, rings: int = 48):
    """A UV sphere ``UsdGeom.Mesh`` of ``radius`` at the origin: ``rings`` latitude bands,
    ``2 rings`` longitude segments, quads (triangles at the poles), outward vertex normals."""
    from pxr import UsdGeom

    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2 * np.pi, 2 * rings, endpoint=False)
    t, p = np.meshgrid(theta[1:-1], phi, indexing="ij")
    normals = np.concatenate([[[0.0, 1.0, 0.0]], np.stack([np.sin(t) * np.cos(p), np.cos(t), -np.sin(t) * np.sin(p)],
                                                          axis=-1).reshape(-1, 3), [[0.0, -1.0, 0.0]]])
    seg = 2 * rings

    def ring(k, j):  # vertex of latitude ring k, segment j
        return 1 + k * seg + j % seg

    counts, indices = [], []
    for j in range(seg):
        counts.append(3)
        indices += [0, ring(0, j), ring(0, j + 1)]
    for k in range(rings - 2):
        for j in range(seg):
            counts.append(4)
            indices += [ring(k, j), ring(k + 1, j), ring(k + 1, j + 1), ring(k, j + 1)]
    south = len(normals) - 1
    for j in range(seg):
        counts.append(3)
        indices += [ring(rings - 2, j), south, ring(rings - 2, j + 1)]
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr((normals * radius).astype(np.float32))
    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(indices)
    mesh.CreateNormalsAttr(normals.astype(np.float32))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return mesh


def _bind(stage, prim, path, colour, roughness, metallic, diffuse_only, colour_space=None, specular=None):
    from pxr import Gf, Sdf, UsdGeom, UsdShade

    UsdGeom.Scope.Define(stage, path.rsplit("/", 1)[0])  # Looks is a Scope: importers skip untyped parents
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    diffuse = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    diffuse.Set(Gf.Vec3f(*map(float, colour)))
    if colour_space:
        diffuse.GetAttr().SetColorSpace(colour_space)
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(float(metallic))
    if diffuse_only or specular is not None:
        shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
        shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(
            Gf.Vec3f(*map(float, specular)) if specular is not None else Gf.Vec3f(0, 0, 0))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)


def render(shot_usda: Path, variant=None, **kwargs):
    """Describe and render a test shot; returns the RenderResult."""
    from depthlight_usd.render.passes import render_passes
    from depthlight_usd.render.variant import choose_variant
    from depthlight_usd.usd.scene import describe_shot, open_shot

    choose_variant(variant, log=lambda *_: None)
    return render_passes(describe_shot(open_shot(shot_usda)), log=lambda *_: None, **kwargs)


def sphere_pixels(result, shrink=1.0):
    """Pixels fully covered by an object (coverage 1): interior of silhouettes."""
    return result.aovs["mask"][..., 0] >= shrink - 1e-6


def sphere_asset(path: Path, *, radius_m: float, colour=(0.5, 0.5, 0.5), roughness: float = 1.0,
                 diffuse: bool = True, metallic: float = 0.0, colour_space: str | None = None) -> Path:
    """A USD object file holding one ``Ball`` (defaultPrim): a tessellated
    sphere mesh of ``radius_m`` resting on its origin, bound to a
    UsdPreviewSurface of ``colour``, ``roughness`` and ``metallic``
    (``diffuse``: specular workflow with black specular, a pure Lambertian)
    under a ``Looks`` Scope; ``colour_space`` is authored as the
    ``colorSpace`` of ``diffuseColor`` (unauthored: the delegate reads ACEScg,
    docs/usd.md); for ``--object``."""
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Ball").GetPrim())
    mesh = _sphere_mesh(stage, "/Ball/Geom", radius_m)
    UsdGeom.Xformable(mesh).AddTranslateOp().Set(Gf.Vec3d(0.0, radius_m, 0.0))
    _bind(stage, mesh.GetPrim(), "/Ball/Looks/Surface", colour, roughness, metallic, diffuse, colour_space)
    stage.GetRootLayer().Save()
    return path
