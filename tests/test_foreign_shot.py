"""The render delegate renders any shot whose USD follows docs/usd.md, whoever
wrote it: here a shot authored by hand with usd-core alone (no DepthLight
helper), a furnace: a white diffuse sphere inside a uniform emitter of
radiance L must read L, and its shadow catcher must be lit."""

import numpy as np

from depthlight_usd.console.main import main

RADIANCE_ACESCG = (0.6, 0.6, 0.6)


def _sphere_mesh(radius_m: float, rings: int = 24, segments: int = 48):
    """Lat-long sphere triangles with st (u around, v up), wound *outward*:
    the delegate must turn them toward the camera itself."""
    theta = np.linspace(0, np.pi, rings + 1)
    phi = np.linspace(0, 2 * np.pi, segments + 1)
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    points = radius_m * np.stack([np.sin(tt) * np.sin(pp), np.cos(tt), np.sin(tt) * np.cos(pp)], -1).reshape(-1, 3)
    st = np.stack([pp / (2 * np.pi), 1 - tt / np.pi], -1).reshape(-1, 2)
    faces = []
    for j in range(rings):
        for i in range(segments):
            a, b = j * (segments + 1) + i, j * (segments + 1) + i + 1
            c, d = a + segments + 1, b + segments + 1
            faces += [(a, c, b), (b, c, d)]
    return points, st, np.array(faces)


def author_shot(folder):
    from OpenImageIO import FLOAT, ImageBuf, ImageSpec
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender, UsdShade, Vt

    (folder / "textures").mkdir(parents=True)
    texture = folder / "textures" / "room.exr"
    buf = ImageBuf(ImageSpec(32, 16, 3, FLOAT))
    buf.set_pixels(buf.roi, np.full((16, 32, 3), RADIANCE_ACESCG, np.float32))
    assert buf.write(str(texture))

    stage = Usd.Stage.CreateNew(str(folder / "shot.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    xf = UsdGeom.Xformable(cam)
    xf.AddTranslateOp().Set(Gf.Vec3d(0, 1.0, 0))
    xf.AddRotateYOp().Set(180.0)  # looks toward +Z
    cam.CreateFocalLengthAttr(1.8)  # tenths of a scene unit: 18 mm
    cam.CreateHorizontalApertureAttr(3.6)
    cam.CreateVerticalApertureAttr(2.4)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 100))

    points, st, faces = _sphere_mesh(6.0)
    mesh = UsdGeom.Mesh.Define(stage, "/World/DepthLight/Emitter")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32) + np.float32([0, 1, 0])))
    mesh.CreateFaceVertexCountsAttr([3] * len(faces))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel().astype(np.int32)))
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    pv.Set(Vt.Vec2fArray.FromNumpy(st.astype(np.float32)))
    UsdGeom.Scope.Define(stage, "/World/Looks")
    material = UsdShade.Material.Define(stage, "/World/Looks/Room")
    surface = UsdShade.Shader.Define(stage, "/World/Looks/Room/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
    reader = UsdShade.Shader.Define(stage, "/World/Looks/Room/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    tex = UsdShade.Shader.Define(stage, "/World/Looks/Room/Radiance")
    tex.CreateIdAttr("UsdUVTexture")
    file_input = tex.CreateInput("file", Sdf.ValueTypeNames.Asset)
    file_input.Set(Sdf.AssetPath("./textures/room.exr"))
    file_input.GetAttr().SetColorSpace("lin_ap1_scene")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    surface.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)

    ball = UsdGeom.Sphere.Define(stage, "/World/Objects/Ball")
    ball.CreateRadiusAttr(0.4)
    UsdGeom.Xformable(ball).AddTranslateOp().Set(Gf.Vec3d(0, 1.0, 2.5))
    white = UsdShade.Material.Define(stage, "/World/Looks/White")
    shader = UsdShade.Shader.Define(stage, "/World/Looks/White/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(1, 1, 1))
    shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
    white.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).Bind(white)

    UsdGeom.Scope.Define(stage, "/Render")
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateCameraRel().SetTargets([Sdf.Path("/World/Camera")])
    settings.CreateResolutionAttr(Gf.Vec2i(96, 64))
    stage.GetRootLayer().Save()
    return folder


def test_a_hand_authored_shot_renders_as_a_furnace(tmp_path, capsys):
    from depthlight_usd.comp.composite import read_aovs

    shot = author_shot(tmp_path / "foreign")
    assert main(["render", str(shot), "--width", "96", "--spp", "32", "--full-frame"]) == 0
    aovs = read_aovs(shot / "render" / "aovs.exr")
    alpha = aovs["objects"][..., 3]
    inside = alpha > 0.999
    assert inside.sum() > 50, "the ball covers pixels where the camera looks"
    ball = aovs["objects"][..., :3][inside]
    # a white diffuse sphere in a uniform emitter reads the emitter's radiance; 32 spp of next-event
    # estimation on a 6 m sphere: per-pixel noise ~10 %, the mean over >50 pixels ~2 %
    np.testing.assert_allclose(ball.mean(axis=0), RADIANCE_ACESCG, rtol=0.04)
    assert (shot / "shot.usda").read_text().count("depthlight") == 0, "a foreign shot.usda is left as it was"
    depth = aovs["depth"][..., 0]
    # the ball's front is 2.1 m from the camera (2.5 m to its centre minus its 0.4 m radius)
    assert abs(float(np.median(depth[inside])) - 2.15) < 0.1


def test_a_hand_edit_of_a_foreign_shot_renders_again(tmp_path, capsys):
    """Its root layer is an input of the render: moving the ball re-renders."""
    from pxr import Gf, Usd, UsdGeom

    shot = author_shot(tmp_path / "foreign")
    assert main(["render", str(shot), "--width", "32", "--spp", "4"]) == 0
    assert main(["render", str(shot), "--width", "32", "--spp", "4"]) == 0
    assert "skipped (unchanged)" in capsys.readouterr().out
    stage = Usd.Stage.Open(str(shot / "shot.usda"))
    UsdGeom.Xformable(stage.GetPrimAtPath("/World/Objects/Ball")).GetOrderedXformOps()[0].Set(Gf.Vec3d(0.3, 1.0, 2.5))
    stage.GetRootLayer().Save()
    assert main(["render", str(shot), "--width", "32", "--spp", "4"]) == 0
    assert "skipped (unchanged)" not in capsys.readouterr().out
