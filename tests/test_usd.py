"""The composed shot: validation, dependencies, schema, relocation, records."""

import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdUtils, UsdValidation

import depthlight_usd
from depthlight_usd.core.layout import ORDER


def test_shot_passes_every_usd_validator(sample_shot):
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) > 10
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert [e.GetMessage() for e in errors] == []


def test_shot_metadata_and_layer_order(sample_shot):
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    assert list(stage.GetRootLayer().subLayerPaths) == [
        "./layers/render.usda", "./layers/objects.usda", "./layers/catcher.usda", "./layers/emitter.usda",
        "./layers/camera.usda"]


def test_all_dependencies_resolve_and_are_relative(sample_shot):
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(str(sample_shot / "shot.usda"))
    assert unresolved == []
    assert any(str(a).endswith("pano_emission.exr") for a in assets)
    # every asset path authored in the shot's own layers is relative (@./...@ or @../...@)
    import re

    for layer_file in sample_shot.rglob("*.usda"):
        for asset in re.findall(r"@([^@]+)@", layer_file.read_text()):
            assert asset.startswith(".") or asset.startswith("usd/"), (layer_file, asset)


def test_shot_opens_after_the_folder_is_moved(sample_shot, tmp_path):
    moved = tmp_path / "elsewhere" / "moved_shot"
    shutil.copytree(sample_shot, moved)
    stage = Usd.Stage.Open(str(moved / "shot.usda"))
    _, _, unresolved = UsdUtils.ComputeAllDependencies(str(moved / "shot.usda"))
    assert unresolved == []
    bunny = stage.GetPrimAtPath("/World/Objects/bunny")
    assert bunny.IsValid() and any(p.IsA(UsdGeom.Mesh) for p in Usd.PrimRange(bunny))


def test_emitter_material_follows_design(sample_shot):
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    mesh = stage.GetPrimAtPath("/World/DepthLight/Emitter")
    material, _ = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    assert tuple(surface.GetInput("diffuseColor").Get()) == (0, 0, 0)
    source = surface.GetInput("emissiveColor").GetConnectedSources()[0][0].source
    texture = UsdShade.Shader(source.GetPrim())
    assert texture.GetIdAttr().Get() == "UsdUVTexture"
    file_input = texture.GetInput("file")
    assert file_input.Get().path == "../textures/pano_emission.exr"
    assert file_input.GetAttr().GetColorSpace() == "lin_ap1_scene"
    # unauthored (fallback "auto"): Blender 5.0 then imports the EXR as ACEScg from its chromaticities;
    # authored "raw" it reads Non-Color, authored "auto" sRGB (measured, docs/usd.md)
    assert not texture.GetInput("sourceColorSpace")
    assert Usd.ColorSpaceAPI(material.GetPrim()).GetColorSpaceNameAttr().Get() == "lin_ap1_scene"
    assert (texture.GetInput("wrapS").Get(), texture.GetInput("wrapT").Get()) == ("repeat", "clamp")
    reader = UsdShade.Shader(texture.GetInput("st").GetConnectedSources()[0][0].source.GetPrim())
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2"
    assert reader.GetInput("varname").GetTypeName() == Sdf.ValueTypeNames.String
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == "faceVarying"
    values = np.array(st.ComputeFlattened())
    assert values.min() >= 0 and values.max() <= 1


def test_shadow_catcher_schema_applies(sample_shot):
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    catchers = stage.GetPrimAtPath("/World/DepthLight/ShadowCatchers").GetChildren()
    meshes = [c for c in catchers if c.IsA(UsdGeom.Mesh)]
    assert meshes
    for prim in meshes:
        assert prim.HasAPI("DepthLightShadowCatcherAPI")
        albedo = np.array(prim.GetAttribute("depthlight:albedo").Get())
        assert ((albedo >= 0.02) & (albedo <= 0.95)).all()
        assert prim.GetAttribute("depthlight:support").Get() in ("floor", "surface", "placed")
        assert prim.GetRelationship("depthlight:objects").GetTargets()
    # the bunny sits at y = 0.76 on a table the room prior does not know: a catcher at its base
    ys = [np.array(UsdGeom.Mesh(p).GetPointsAttr().Get())[:, 1].mean() for p in meshes]
    assert any(abs(y - 0.76) < 0.01 for y in ys)


def test_object_base_rests_at_the_given_point(sample_shot):
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), ["default", "render"])
    box = cache.ComputeWorldBound(stage.GetPrimAtPath("/World/Objects/bunny")).ComputeAlignedRange()
    lo, hi = np.array(box.GetMin()), np.array(box.GetMax())
    assert lo[1] == pytest.approx(0.76, abs=1e-4)
    assert (lo[0] + hi[0]) / 2 == pytest.approx(0.4, abs=1e-4)
    assert (lo[2] + hi[2]) / 2 == pytest.approx(2.2, abs=1e-4)


def test_every_stage_records_its_hash(sample_shot):
    from depthlight_usd.framework.stage import stored_record
    from depthlight_usd.pipeline import STAGES

    for name in ORDER:
        record = stored_record(sample_shot, STAGES[name])
        assert record is not None and record["stage"] == name and len(record["hash"]) == 64


def test_rerun_skips_unchanged_stages_and_redoes_changed_ones(shot_copy):
    from helpers import SAMPLES

    objects = [depthlight_usd.ObjectSpec(str(SAMPLES / "bunny.ply"), (0.4, 0.76, 2.2), 1.5)]
    same = depthlight_usd.run_shot(SAMPLES / "classroom.jpg", out=shot_copy, camera_height_m=1.2, fov_deg=90.0,
                                   quality="draft", objects=objects, force=True, log=lambda *_: None)
    assert all(s["skipped"] for s in same["stages"])
    changed = depthlight_usd.run_shot(SAMPLES / "classroom.jpg", out=shot_copy, camera_height_m=1.5, fov_deg=90.0,
                                      quality="draft", objects=objects, force=True, log=lambda *_: None)
    redone = {s["stage"] for s in changed["stages"] if not s["skipped"]}
    assert {"camera", "depth", "emitter", "catcher", "shot"} <= redone
    assert "panorama" not in redone and "hdr" not in redone and "objects" not in redone


def test_one_stage_alone_records_the_change(shot_copy):
    lines = []
    result = depthlight_usd.run_stage("depth", shot_copy, options={"ceiling_height_m": 3.5},
                                      log=lambda *a: lines.append(" ".join(map(str, a))))
    assert result["stages"][0]["stage"] == "depth" and not result["stages"][0]["skipped"]
    assert any("ceiling 3.50 m above the floor" in line for line in lines), lines  # the default method says it
    assert "emitter" in result["stale"]
    from depthlight_usd.pipeline import load_params

    assert load_params(shot_copy).options["depth"]["ceiling_height_m"] == 3.5


def test_camera_lens_is_authored_in_tenths_of_a_scene_unit(sample_shot):
    # UsdGeomCamera: focalLength and apertures are in tenths of a scene unit; this stage is in metres,
    # so a tenth is 100 mm. --fov 90 on a 36 mm back is f = 18 / tan(45 deg) = 18 mm -> 0.18.
    from depthlight_usd.usd.scene import describe_camera

    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    # float32 attributes: 0.18 is stored to ~1e-8
    assert camera.GetFocalLengthAttr().Get() == pytest.approx(0.18, rel=1e-6)
    assert camera.GetHorizontalApertureAttr().Get() == pytest.approx(0.36, rel=1e-6)
    described = describe_camera(stage, "/World/Camera", (960, 640))
    assert described.focal_length_mm == pytest.approx(18.0, rel=1e-6)
    assert described.aperture_mm[0] == pytest.approx(36.0, rel=1e-6)
    assert described.fov_x_deg == pytest.approx(90.0, abs=1e-4)  # float32 lens values: 1e-5 deg


def test_lens_units_follow_meters_per_unit(tmp_path):
    # the schema's own example: on the fallback centimetre stage (metersPerUnit 0.01) the tenths
    # are millimetres, so focalLength 50 is a 50 mm lens
    from depthlight_usd.usd.scene import describe_camera

    stage = Usd.Stage.CreateNew(str(tmp_path / "cm.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    camera = UsdGeom.Camera.Define(stage, "/Camera")
    camera.CreateFocalLengthAttr(50.0)
    camera.CreateHorizontalApertureAttr(36.0)
    described = describe_camera(stage, "/Camera", (300, 200))
    assert described.focal_length_mm == pytest.approx(50.0) and described.aperture_mm[0] == pytest.approx(36.0)


def test_every_prim_is_typed_and_every_looks_is_a_scope(sample_shot):
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    untyped = [str(p.GetPath()) for p in stage.Traverse() if not p.GetTypeName()]
    assert untyped == []
    looks = [p for p in stage.Traverse() if p.GetName() == "Looks"]
    assert len(looks) >= 3  # the emitter's, the catchers', the bunny's
    assert all(p.IsA(UsdGeom.Scope) for p in looks)


def test_heavy_arrays_live_in_crate_layers_and_text_layers_stay_small(sample_shot):
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    for path in ("/World/DepthLight/Emitter", "/World/Objects/bunny/Geom"):
        mesh = stage.GetPrimAtPath(path)
        for name in ("points", "faceVertexIndices", "normals"):
            layers = [spec.layer for spec in mesh.GetAttribute(name).GetPropertyStack()]
            assert len(layers) == 1 and Sdf.FileFormat.FindByExtension("usdc") == layers[0].GetFileFormat(), (path, name)
    # the draft emitter alone is 20k triangles (> 1 MB as text); every text layer now holds prims,
    # materials and records only
    sizes = {str(p.relative_to(sample_shot)): p.stat().st_size for p in sample_shot.rglob("*.usda")}
    assert max(sizes.values()) < 32_000, sizes
    assert (sample_shot / "layers/emitter_geometry.usdc").is_file()
    assert (sample_shot / "assets/bunny/bunny_geometry.usdc").is_file()


def test_emitter_normals_are_unit_face_normals_facing_the_camera(sample_shot):
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/DepthLight/Emitter"))
    normals = np.array(mesh.GetNormalsAttr().Get(), dtype=np.float64)
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    faces = np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.uniform and len(normals) == len(faces)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)  # float32 unit vectors
    tri = points[faces]
    camera = np.array([0.0, 1.2, 0.0])
    assert ((normals * (camera - tri.mean(axis=1))).sum(axis=1) > 0).all()
    assert mesh.GetDoubleSidedAttr().Get() is False


def _surface(prim):
    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    return material, material.ComputeSurfaceSource()[0]


def test_catchers_carry_renderer_hints_and_an_albedo_look(sample_shot):
    from depthlight_usd.core.colour import acescg_to_rec709

    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    catchers = [p for p in stage.Traverse() if p.HasAPI("DepthLightShadowCatcherAPI")]
    assert catchers
    for prim in catchers:
        primvars = UsdGeom.PrimvarsAPI(prim)
        karma = primvars.GetPrimvar("karma:object:holdoutmode")
        cycles = primvars.GetPrimvar("cycles:object:is_shadow_catcher")
        assert karma.Get() == 2 and karma.GetInterpolation() == UsdGeom.Tokens.constant  # Karma "Background"
        assert cycles.Get() is True and cycles.GetInterpolation() == UsdGeom.Tokens.constant
        looks = prim.GetVariantSets().GetVariantSet("catcherLook")
        assert looks.GetVariantNames() == ["albedo", "plate"] and looks.GetVariantSelection() == "plate"
        assert looks.SetVariantSelection("albedo")
        material, surface = _surface(prim)
        assert material.GetPath().name.endswith("Albedo")
        diffuse = surface.GetInput("diffuseColor")
        assert diffuse.GetAttr().GetColorSpace() == "lin_rec709_scene"
        albedo = np.array(prim.GetAttribute("depthlight:albedo").Get(), dtype=np.float64)
        expected = np.clip(acescg_to_rec709(albedo), 0.0, 1.0)
        np.testing.assert_allclose(np.array(diffuse.Get()), expected, atol=1e-6)  # float32 colour


def _latlong_st(directions):
    """USD st of world directions by docs/conventions.md, written out here: lon = atan2(x, z),
    lat = asin(y / |d|), s = (1 - lon / pi) / 2, t = 1 - v = 0.5 + lat / pi."""
    d = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    lon, lat = np.arctan2(d[..., 0], d[..., 2]), np.arcsin(d[..., 1])
    return np.stack([np.mod(0.5 * (1.0 - lon / np.pi), 1.0), 0.5 + lat / np.pi], axis=-1)


def test_catcher_default_look_emits_the_plate_through_its_own_st(sample_shot):
    """The catcher's default look is the emitter's own material, black and emitting the panorama,
    read through the catcher's st: the lat-long coordinate of the camera's ray to each point;
    interpolated inside any triangle it stays within a tenth of a texel (as an angle) of the
    point's own direction."""
    from depthlight_usd.core.image_io import read_image

    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    emitter_material, emitter_surface = _surface(stage.GetPrimAtPath("/World/DepthLight/Emitter"))
    emitter_file = emitter_surface.GetInput("emissiveColor").GetConnectedSources()[0][0].source.GetPrim()
    emitter_texture = UsdShade.Shader(emitter_file).GetInput("file").Get().resolvedPath
    height_px = read_image(emitter_texture).shape[0]
    camera = np.array([0.0, 1.2, 0.0])
    for prim in [p for p in stage.Traverse() if p.HasAPI("DepthLightShadowCatcherAPI")]:
        material, surface = _surface(prim)
        assert material.GetPath() == emitter_material.GetPath()
        assert np.array(surface.GetInput("diffuseColor").Get()).tolist() == [0, 0, 0]
        assert surface.GetInput("useSpecularWorkflow").Get() == 1
        assert np.array(surface.GetInput("specularColor").Get()).tolist() == [0, 0, 0]
        texture = UsdShade.Shader(surface.GetInput("emissiveColor").GetConnectedSources()[0][0].source.GetPrim())
        file_input = texture.GetInput("file")
        assert file_input.Get().resolvedPath == emitter_texture
        assert file_input.GetAttr().GetColorSpace() == "lin_ap1_scene" and not texture.GetInput("sourceColorSpace")
        assert Usd.ColorSpaceAPI(material.GetPrim()).GetColorSpaceNameAttr().Get() == "lin_ap1_scene"
        reader = UsdShade.Shader(texture.GetInput("st").GetConnectedSources()[0][0].source.GetPrim())
        assert reader.GetInput("varname").Get() == "st"
        mesh = UsdGeom.Mesh(prim)
        points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
        assert (np.array(mesh.GetFaceVertexCountsAttr().Get()) == 3).all()
        corners = points[np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)]
        st_pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
        assert st_pv.GetInterpolation() == UsdGeom.Tokens.faceVarying
        st = np.array(st_pv.ComputeFlattened(), dtype=np.float64).reshape(-1, 3, 2)
        assert len(corners) >= 128  # tessellated, not one quad
        # at the corners: the lat-long coordinate of the ray (s modulo 1: unwrapped across the seam)
        truth = _latlong_st(corners - camera)
        np.testing.assert_allclose(np.mod(st[..., 0], 1.0), truth[..., 0], atol=2e-6)  # float32
        np.testing.assert_allclose(st[..., 1], truth[..., 1], atol=2e-6)
        assert (np.ptp(st[..., 0], axis=1) < 0.5).all()  # no triangle spans the seam the long way round
        # inside: 6 barycentric points per triangle, the looked-up direction against the point's own
        w = np.array([[0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [1 / 3] * 3, [0.6, 0.2, 0.2], [0.2, 0.2, 0.6]])
        s_in, t_in = st[..., 0] @ w.T, st[..., 1] @ w.T
        lon, lat = np.pi * (1 - 2 * s_in), np.pi * (t_in - 0.5)
        looked_up = np.stack([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)], axis=-1)
        own = np.einsum("pk,tkc->tpc", w, corners) - camera
        own /= np.linalg.norm(own, axis=-1, keepdims=True)
        error_texels = np.arccos(np.clip((looked_up * own).sum(axis=-1), -1, 1)) / (np.pi / height_px)
        assert error_texels.max() < 0.1, error_texels.max()


def test_catcher_arrays_live_in_a_crate_layer(sample_shot):
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    for prim in [p for p in stage.Traverse() if p.HasAPI("DepthLightShadowCatcherAPI")]:
        for name in ("points", "faceVertexIndices", "normals", "primvars:st", "primvars:st:indices"):
            layers = [spec.layer for spec in prim.GetAttribute(name).GetPropertyStack()]
            assert [Path(layer.realPath).name for layer in layers] == ["catcher_geometry.usdc"], name


def test_emitter_records_its_representation_and_emits_the_hdr_as_it_is(sample_shot):
    # the default representation (all mesh): nothing taken out, so the emission texture is a copy of
    # pano_hdr.exr (its own file: an edit of one is not an edit of the other), and the record's result
    # says what was modelled
    import os

    from depthlight_usd.core.records import read_layer_record
    from depthlight_usd.emission.analysis import summary_line

    emission, hdr = sample_shot / "textures" / "pano_emission.exr", sample_shot / "textures" / "pano_hdr.exr"
    assert emission.read_bytes() == hdr.read_bytes() and not os.path.samefile(emission, hdr)
    result = read_layer_record(sample_shot / "layers" / "emitter.usda")["result"]
    assert result["representation"] == "mesh" and result["method"] == "uniform" and result["sun"] is None
    assert result["far_share"] == 0 and result["near_share"] == pytest.approx(1.0, abs=1e-6)
    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/DepthLight/Emitter"))
    assert result["faces"] == len(mesh.GetFaceVertexCountsAttr().Get())
    assert not stage.GetPrimAtPath("/World/DepthLight/FarField") and not stage.GetPrimAtPath("/World/DepthLight/Sun")
    assert summary_line(result).startswith("all mesh: ")
