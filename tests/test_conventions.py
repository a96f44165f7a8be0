"""The conventions of docs/conventions.md: panorama mapping, DomeLight orientation, camera."""

import numpy as np
import pytest

from depthlight_usd.core import conventions, sampling

# The UsdLux DomeLight documentation (https://openusd.org/release/user_guides/schemas/usdLux/DomeLight.html):
# "The dome's default orientation is such that its top pole is aligned with the world's +Y axis.
# This adheres to the OpenEXR specification for latitude-longitude maps": "Pixel (dataWindow.min.x,
# dataWindow.min.y) has latitude +pi/2 and longitude +pi; pixel (dataWindow.max.x, dataWindow.max.y)
# has latitude -pi/2 and longitude -pi. [...] latitudes -pi/2 and +pi/2 correspond to the negative
# and positive y direction. Latitude 0, longitude 0 points into positive z direction; and latitude 0,
# longitude pi/2 points into positive x direction."
# So across the image (continuous u, v in [0, 1], left/top edge 0) longitude runs from +pi at u = 0
# to -pi at u = 1 (0 in the middle, pi/2 a quarter of the way in), latitude from +pi/2 at v = 0 to
# -pi/2 at v = 1. The directions below are worked out by hand from those sentences (s = sqrt(1/2)).
S = np.sqrt(0.5)
DOME_DIRECTIONS = [
    # (u, v), direction                  longitude, latitude
    ((0.5, 0.5), (0.0, 0.0, 1.0)),     # 0, 0: "points into positive z"
    ((0.25, 0.5), (1.0, 0.0, 0.0)),    # pi/2, 0: "points into positive x"
    ((0.75, 0.5), (-1.0, 0.0, 0.0)),   # -pi/2, 0: opposite of +x
    ((0.0, 0.5), (0.0, 0.0, -1.0)),    # +pi, 0: the left edge, behind
    ((1.0, 0.5), (0.0, 0.0, -1.0)),    # -pi, 0: the right edge, the same direction
    ((0.3, 0.0), (0.0, 1.0, 0.0)),     # any, +pi/2: "positive y" (top pole, +Y)
    ((0.7, 1.0), (0.0, -1.0, 0.0)),    # any, -pi/2: "negative y"
    ((0.5, 0.25), (0.0, S, S)),        # 0, pi/4: halfway from +z up to +y
    ((0.375, 0.5), (S, 0.0, S)),       # pi/4, 0: halfway from +z to +x
    ((0.125, 0.75), (0.5, -S, -0.5)),  # 3pi/4, -pi/4: behind-left, below the horizon
]


@pytest.mark.parametrize("uv, expected", DOME_DIRECTIONS)
def test_panorama_mapping_is_usdlux_domelight_orientation(uv, expected):
    # exact trigonometry of multiples of pi/4 in float64: 1e-12 is rounding noise
    np.testing.assert_allclose(conventions.uv_to_direction(*uv), expected, atol=1e-12)
    if abs(expected[1]) < 1.0 and uv[0] < 1.0:  # away from the poles (u undefined) and the u = 1 seam copy
        u, v = conventions.direction_to_uv(np.array(expected))
        np.testing.assert_allclose([u, v], uv, atol=1e-12)


def test_pixel_centres_within_half_a_pixel_of_the_openexr_latlong_rule():
    # The OpenEXR rule quoted above, per pixel: x = min.x is longitude +pi, x = max.x is -pi, linear
    # in between (ImfEnvmap's LatLong::latLong); likewise latitude +pi/2 .. -pi/2 down the rows. Our
    # pixel centres sit at (i + 0.5) / W instead (the texture-lookup convention of Hydra, Mitsuba),
    # so the two differ by at most half a pixel: pi / W in longitude, pi / (2 H) in latitude. A
    # mirrored or rotated panorama would be off by up to pi.
    width, height = 64, 32
    i, j = np.meshgrid(np.arange(width), np.arange(height))
    lon_exr = np.pi - 2.0 * np.pi * i / (width - 1)
    lat_exr = np.pi / 2 - np.pi * j / (height - 1)
    exr_dirs = np.stack([np.sin(lon_exr) * np.cos(lat_exr), np.sin(lat_exr), np.cos(lon_exr) * np.cos(lat_exr)], -1)
    ours = conventions.panorama_directions(width, height)
    angle = np.arccos(np.clip((ours * exr_dirs).sum(-1), -1.0, 1.0))
    half_pixel = np.hypot(np.pi / width, np.pi / (2 * height))
    assert angle.max() <= half_pixel + 1e-9  # + float64 arccos rounding near 0
    # and the middle of the image (between columns W/2 - 1 and W/2) is +Z, as the doc says
    middle = 0.5 * (ours[height // 2, width // 2 - 1] + ours[height // 2, width // 2])
    np.testing.assert_allclose(middle / np.linalg.norm(middle), [0.0, 0.0, 1.0], atol=0.1)  # half a row of latitude


def test_authored_dome_light_uses_the_default_orientation():
    # the doc's orientation holds for a DomeLight (not DomeLight_1 with a poleAxis) with no
    # transform of its own, reading a latlong texture
    from pxr import Usd, UsdGeom, UsdLux

    from depthlight_usd.stages import depth, emitter

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    mesh = emitter.build_mesh(depth.layout_depth(np.full(64, 3.0), 32, 1.2, 2.7, 100.0), 1.2, 1000)
    emitter.author_emitter(stage, mesh, "textures/pano_emission.exr", dome=True)
    prim = stage.GetPrimAtPath("/World/DepthLight/Dome")
    assert prim.GetTypeName() == "DomeLight"
    dome = UsdLux.DomeLight(prim)
    assert dome.GetTextureFormatAttr().Get() == UsdLux.Tokens.latlong
    xform = dome.ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    np.testing.assert_array_equal(np.array(xform), np.eye(4))


def test_pixel_direction_pixel_round_trip():
    width, height = 64, 32
    dirs = conventions.panorama_directions(width, height)
    u, v = conventions.direction_to_uv(dirs)
    # float64 atan2 / asin round trip: 1e-9 pixel is rounding only (a half-pixel slip would be 0.5)
    col = u * width - 0.5
    row = v * height - 0.5
    cols, rows = np.meshgrid(np.arange(width), np.arange(height))
    np.testing.assert_allclose(col, cols, atol=1e-9)
    np.testing.assert_allclose(row, rows, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0, atol=1e-12)  # unit vectors, float64


def test_float32_mapping_agrees_with_float64_and_stays_in_range():
    """The light fit's visibility lookups run ``direction_to_uv`` in float32:
    within 1e-2 texel of the float64 mapping at 2048 x 1024 (float32 rounds
    y / |d| to 6e-8; asin's slope 1 / cos(lat) makes that up to 4e-3 texel
    a few rows from the poles, 1e-4 elsewhere), and u stays in [0, 1) where
    lon = -pi maps to 1."""
    rng = np.random.default_rng(3)
    dirs = np.concatenate([rng.normal(size=(10000, 3)) * rng.uniform(0.1, 50.0, size=(10000, 1)),
                           [[-1e-9, 0.2, -1.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]])
    u64, v64 = conventions.direction_to_uv(dirs)
    u32, v32 = conventions.direction_to_uv(dirs.astype(np.float32), dtype=np.float32)
    assert u32.dtype == np.float32 and v32.dtype == np.float32
    du = np.abs(u32 - u64)
    du = np.minimum(du, 1.0 - du)  # across the seam
    assert du.max() * 2048 < 1e-2 and np.abs(v32 - v64).max() * 1024 < 1e-2
    for u in (u64, u32):
        assert u.min() >= 0.0 and u.max() < 1.0


def test_solid_angles_sum_to_sphere():
    # the rows telescope (sin(pi/2) - sin(-pi/2)) * 2 pi: exact up to float64 rounding
    assert conventions.pixel_solid_angle_sr(40, 20).sum() * 40 == pytest.approx(4 * np.pi, rel=1e-12)


@pytest.mark.parametrize("tilt", [0.0, 30.0, -45.0])
def test_camera_looks_toward_plus_z_pitched_by_tilt(tilt):
    rot = conventions.camera_rotation(tilt)
    forward = rot @ np.array([0, 0, -1.0])
    t = np.radians(tilt)
    # 3x3 rotations of float64 sines and cosines: 1e-12 is rounding only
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
    # (float64 division by tan: 1e-9 pixel is rounding only)
    assert col[0] == pytest.approx(-0.5, abs=1e-9)
    assert row[0] == pytest.approx(-0.5, abs=1e-9)


def test_usd_camera_transform_matches_convention(sample_shot):
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.Open(str(sample_shot / "shot.usda"))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    m = cam.ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    eye = m.Transform(Gf.Vec3d(0, 0, 0))
    ahead = m.Transform(Gf.Vec3d(0, 0, -1)) - eye
    # USD composes the xformOps in double precision: 1e-9 is rounding only
    np.testing.assert_allclose(list(eye), [0, 1.2, 0], atol=1e-9)
    np.testing.assert_allclose(list(ahead), [0, 0, 1], atol=1e-9)
    gf_cam = cam.GetCamera(Usd.TimeCode.Default())
    # focalLength and apertures are stored as float32: ~1e-5 degree of rounding in the FOV
    assert gf_cam.GetFieldOfView(Gf.Camera.FOVHorizontal) == pytest.approx(90.0, abs=1e-4)
    width, height = stage.GetPrimAtPath("/World/Camera").GetAttribute("depthlight:plateResolution").Get()
    assert gf_cam.verticalAperture / gf_cam.horizontalAperture == pytest.approx(height / width)  # float32 apertures, rel 1e-6
