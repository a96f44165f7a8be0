"""Numerical stability at the extremes: every output finite, or a clear error."""

import numpy as np
import pytest
from helpers import synthetic_photo, write_photo

import depthlight_usd
from depthlight_usd.core import image_io

OUTPUTS = ("textures/pano_ldr.exr", "textures/pano_mask.exr", "textures/pano_hdr.exr", "textures/depth.exr")


def _check_finite_shot(out):
    from pxr import Usd, UsdGeom

    for rel in OUTPUTS:
        assert np.isfinite(image_io.read_image(out / rel)).all(), rel
    stage = Usd.Stage.Open(str(out / "shot.usda"))
    points = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/World/DepthLight/Emitter")).GetPointsAttr().Get())
    assert np.isfinite(points).all() and len(points) > 100
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).GetCamera(Usd.TimeCode.Default())
    assert np.isfinite(cam.focalLength) and cam.focalLength > 0


def _run(tmp_path, photo, **kw):
    out = tmp_path / "shot"
    params = dict(camera_height_m=1.2, fov_deg=90.0, quality="draft", log=lambda *_: None)
    params.update(kw)
    depthlight_usd.run_shot(photo, out=out, **params)
    return out


@pytest.mark.parametrize("kw", [
    {"fov_deg": 1.0}, {"fov_deg": 179.0}, {"tilt_deg": 89.0}, {"tilt_deg": -89.0},
    {"camera_height_m": 0.05}, {"camera_height_m": 50.0},
], ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()))
def test_extreme_parameters_stay_finite(tmp_path, photo_file, kw):
    _check_finite_shot(_run(tmp_path, photo_file, **kw))


@pytest.mark.parametrize("kind", ["black", "white", "tiny", "huge"])
def test_extreme_photos_stay_finite(tmp_path, kind):
    if kind == "black":
        pixels = np.zeros((60, 90, 3), np.float32)
    elif kind == "white":
        pixels = np.ones((60, 90, 3), np.float32)
    elif kind == "tiny":
        pixels = synthetic_photo(8, 6)
    else:
        pixels = np.tile(synthetic_photo(400, 300), (20, 20, 1))  # 8000 x 6000
    photo = write_photo(tmp_path / f"{kind}.png", pixels)
    out = _run(tmp_path, photo)
    _check_finite_shot(out)
    if kind == "white":
        assert image_io.read_image(out / "textures/pano_hdr.exr").max() >= 1.0
