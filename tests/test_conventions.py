"""DESIGN.md conventions: panorama mapping, DomeLight orientation, camera."""

import numpy as np
import pytest

from depthlight_usd.core import conventions, sampling


def test_domelight_convention_pinned():
    # u = 0.5 looks along +Z, u = 0.25 along +X, v = 0 is +Y, v = 1 is -Y
    np.testing.assert_allclose(conventions.uv_to_direction(0.5, 0.5), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(conventions.uv_to_direction(0.25, 0.5), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(conventions.uv_to_direction(0.75, 0.5), [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(conventions.uv_to_direction(0.3, 0.0), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(conventions.uv_to_direction(0.0, 0.5), [0, 0, -1], atol=1e-12)


def test_pixel_direction_pixel_round_trip():
    width, height = 64, 32
    dirs = conventions.panorama_directions(width, height)
    u, v = conventions.direction_to_uv(dirs)
    col = u * width - 0.5
    row = v * height - 0.5
    cols, rows = np.meshgrid(np.arange(width), np.arange(height))
    np.testing.assert_allclose(col, cols, atol=1e-9)
    np.testing.assert_allclose(row, rows, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0, atol=1e-12)


def test_solid_angles_sum_to_sphere():
    assert conventions.pixel_solid_angle_sr(40, 20).sum() * 40 == pytest.approx(4 * np.pi, rel=1e-12)


@pytest.mark.parametrize("tilt", [0.0, 30.0, -45.0])
def test_camera_looks_toward_plus_z_pitched_by_tilt(tilt):
    rot = conventions.camera_rotation(tilt)
    forward = rot @ np.array([0, 0, -1.0])
    t = np.radians(tilt)
    np.testing.assert_allclose(forward, [0, np.sin(t), np.cos(t)], atol=1e-12)
    # image right is world -X (u = 0.25, +X, is the camera's left)
    np.testing.assert_allclose(rot @ np.array([1.0, 0, 0]), [-1, 0, 0], atol=1e-12)


@pytest.mark.parametrize("fov,tilt", [(90.0, 0.0), (60.0, 20.0), (120.0, -30.0)])
def test_photo_corner_lands_on_frustum_corner(fov, tilt):
    width, height = 300, 200
    tx, ty = conventions.tan_half_fov(fov, width, height)
    # top-left frustum corner in camera space (x right, y up, -z forward)
    corner_world = conventions.camera_rotation(tilt) @ np.array([-tx, ty, -1.0])
    col, row, seen = sampling.photo_coordinates(corner_world[None] / np.linalg.norm(corner_world), fov, tilt, width, height)
    assert seen[0]
    # the corner of the image is the outer edge of pixel (0, 0): (-0.5, -0.5) in centre coordinates
    assert col[0] == pytest.approx(-0.5, abs=1e-9)
    assert row[0] == pytest.approx(-0.5, abs=1e-9)


def test_usd_camera_transform_matches_convention(sample_shot):
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    m = cam.ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    eye = m.Transform(Gf.Vec3d(0, 0, 0))
    ahead = m.Transform(Gf.Vec3d(0, 0, -1)) - eye
    np.testing.assert_allclose(list(eye), [0, 1.2, 0], atol=1e-9)
    np.testing.assert_allclose(list(ahead), [0, 0, 1], atol=1e-9)
    gf_cam = cam.GetCamera(Usd.TimeCode.Default())
    assert gf_cam.GetFieldOfView(Gf.Camera.FOVHorizontal) == pytest.approx(90.0, abs=1e-4)
    width, height = stage.GetPrimAtPath("/World/Camera").GetAttribute("depthlight:plateResolution").Get()
    assert gf_cam.verticalAperture / gf_cam.horizontalAperture == pytest.approx(height / width)
