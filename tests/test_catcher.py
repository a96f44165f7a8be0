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
