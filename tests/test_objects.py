"""Objects stage: USD assets (units, up axis, dependencies) placed by their base."""

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdUtils

import depthlight_usd
from tests.conftest import SHARED_DATA


def _zup_cm_cube(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    root = UsdGeom.Xform.Define(stage, "/Box")
    cube = UsdGeom.Cube.Define(stage, "/Box/Geom")
    cube.CreateSizeAttr(20.0)  # 20 cm
    UsdGeom.Xformable(cube).AddTranslateOp().Set(Gf.Vec3d(0, 0, 30))  # floating 20..40 cm above its origin
    cube.CreateExtentAttr([(-10, -10, -10), (10, 10, 10)])
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().Save()
    return path


def _bounds(shot, name):
    stage = Usd.Stage.Open(str(shot / "shot.usda"))
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), ["default", "render"])
    box = cache.ComputeWorldBound(stage.GetPrimAtPath(f"/World/Objects/{name}")).ComputeAlignedRange()
    return np.array(box.GetMin()), np.array(box.GetMax())


def test_zup_centimetre_asset_is_converted_and_rests_on_its_base(tmp_path, photo_file):
    asset = _zup_cm_cube(tmp_path / "box.usda")
    out = tmp_path / "shot"
    depthlight_usd.run_shot(photo_file, out=out, camera_height_m=1.2, quality="draft", log=lambda *_: None,
                            objects=[depthlight_usd.ObjectSpec(str(asset), (0.3, 0.0, 2.0), 2.0)])
    lo, hi = _bounds(out, "box")
    np.testing.assert_allclose(hi - lo, [0.4, 0.4, 0.4], atol=1e-6)  # 20 cm x scale 2, in metres
    np.testing.assert_allclose([(lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2], [0.3, 0.0, 2.0], atol=1e-6)


@pytest.mark.skipif(not (SHARED_DATA / "usd" / "Teapot" / "Teapot.usd").exists(), reason="../shared/data absent")
def test_multi_layer_usd_asset_is_localized(tmp_path, photo_file):
    out = tmp_path / "shot"
    depthlight_usd.run_shot(photo_file, out=out, camera_height_m=1.2, quality="draft", log=lambda *_: None,
                            objects=[depthlight_usd.ObjectSpec(str(SHARED_DATA / "usd/Teapot/Teapot.usd"),
                                                               (0.0, 0.0, 2.5), 1.0)])
    _, _, unresolved = UsdUtils.ComputeAllDependencies(str(out / "shot.usda"))
    assert unresolved == []
    lo, _ = _bounds(out, "Teapot")
    assert lo[1] == pytest.approx(0.0, abs=1e-4)
