"""Catcher stage: support search and the albedo estimate."""

import numpy as np
import pytest

from depthlight_usd.core import conventions, sampling
from depthlight_usd.stages import catcher, depth


def _cloud_with_table(h=1.2, table_y=0.75):
    width, height = 512, 256
    d = depth.layout_depth(np.full(width, 4.0), height, h, 2.7, 100.0)
    dirs = conventions.panorama_directions(width, height)
    # a table top 1.5 .. 2.5 m in front of the camera, |x| < 0.5 m, at table_y
    t = (table_y - h) / np.minimum(dirs[..., 1], -1e-9)
    hit = conventions.camera_position_m(h) + dirs * t[..., None]
    on_table = (dirs[..., 1] < 0) & (np.abs(hit[..., 0]) < 0.5) & (hit[..., 2] > 1.5) & (hit[..., 2] < 2.5)
    d = np.where(on_table, t, d)
    return sampling.point_cloud(d, h)


def test_table_top_is_found_under_an_object_on_it():
    pts, n = _cloud_with_table()
    height, kind = catcher.find_support(pts, n, np.array([0.0, 0.75, 2.0]), 0.1)
    assert kind == "surface" and height == pytest.approx(0.75, abs=0.01)


def test_floor_beside_the_table_and_placed_in_mid_air():
    pts, n = _cloud_with_table()
    assert catcher.find_support(pts, n, np.array([1.5, 0.0, 2.0]), 0.1) == (0.0, "floor")
    height, kind = catcher.find_support(pts, n, np.array([1.5, 0.4, 2.0]), 0.1)
    assert kind == "placed" and height == pytest.approx(0.4)


def test_albedo_of_a_lambertian_floor_under_uniform_light_is_recovered():
    # a furnace-like case: uniform sky radiance L_sky above, the floor reflects albedo * E / pi
    width, height, h, albedo = 256, 128, 1.2, 0.3
    dirs = conventions.panorama_directions(width, height)
    radiance = np.where((dirs[..., 1] > 0)[..., None], 2.0, 0.0) * np.ones(3)
    e = catcher.irradiance_up(radiance)
    np.testing.assert_allclose(e, 2.0 * np.pi, rtol=1e-3)  # E = pi L for a uniform hemisphere
    ldr = np.where((dirs[..., 1] < 0)[..., None], albedo * e / np.pi, 0.0)
    mask = np.ones((height, width))
    est, how = catcher.estimate_albedo(0.0, np.array([0.0, 2.0]), 1.0, h, ldr, mask, radiance)
    np.testing.assert_allclose(est, albedo, rtol=1e-3)
    black, _ = catcher.estimate_albedo(0.0, np.array([0.0, 2.0]), 1.0, h, ldr, mask, radiance * 0)
    np.testing.assert_allclose(black, catcher.DEFAULT_ALBEDO)


def test_catcher_grid_across_the_seam_behind_the_camera_reads_the_right_texels():
    """A catcher behind the camera (world -Z, the lat-long seam u = 0/1): no triangle's st runs
    the long way round, and st interpolated at each triangle's centroid is the centroid's own
    direction to a tenth of a texel (checked against docs/conventions.md's d(u, v))."""
    camera = conventions.camera_position_m(1.2)
    points, triangles, st, rows, error = catcher.tessellate_catcher(np.array([0.0, -1.5]), 0.5, 0.0, camera, 1024)
    assert error <= catcher.ST_TOLERANCE_TEXELS and rows >= 8
    st = st.reshape(-1, 3, 2)
    straddle = np.ptp(np.mod(st[..., 0], 1.0), axis=1) > 0.5   # corners on both sides of u = 0/1
    assert straddle.any()                                      # the grid does cross the seam
    assert (np.ptp(st[..., 0], axis=1) < 0.5).all()            # but st is unwrapped there
    centroid_st = st.mean(axis=1)
    looked_up = conventions.uv_to_direction(np.mod(centroid_st[:, 0], 1.0), 1.0 - centroid_st[:, 1])
    own = points[triangles].mean(axis=1) - camera
    own /= np.linalg.norm(own, axis=1, keepdims=True)
    angle_texels = np.arccos(np.clip((looked_up * own).sum(axis=1), -1, 1)) * 1024 / np.pi
    assert angle_texels.max() < catcher.ST_TOLERANCE_TEXELS


def test_catcher_grid_is_as_coarse_as_the_tolerance_allows():
    camera = conventions.camera_position_m(1.2)
    coarse = catcher.tessellate_catcher(np.array([0.4, 2.2]), 0.4, 0.76, camera, 256)
    fine = catcher.tessellate_catcher(np.array([0.4, 2.2]), 0.4, 0.76, camera, 1024)
    assert coarse[3] < fine[3]                       # a finer panorama needs a finer grid
    assert coarse[4] <= catcher.ST_TOLERANCE_TEXELS and fine[4] <= catcher.ST_TOLERANCE_TEXELS
    half = catcher.catcher_grid(np.array([0.4, 2.2]), 0.4, 0.76, fine[3] // 2)
    halved = conventions.uv_interpolation_error_texels(half[0][half[1]], camera, 1024).max()
    assert halved > catcher.ST_TOLERANCE_TEXELS       # and half as many rows would not do
    # counter-clockwise seen from +Y: every normal points up
    tri = fine[0][fine[1]]
    assert (np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 1] > 0).all()
