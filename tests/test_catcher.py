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


def _bounds(base, size_m, floating):
    base = np.asarray(base, np.float64)
    half = np.array([size_m / 2, 0.0, size_m / 2])
    return (base - half, base + half + np.array([0.0, size_m, 0.0]), floating)


def test_a_floating_object_gets_no_catcher_of_its_own_but_the_table_below_catches_its_shadow():
    pts, n = _cloud_with_table()
    bounds = {"/World/Objects/Held": _bounds((0.0, 0.75, 2.0), 0.2, False),
              "/World/Objects/Drone": _bounds((0.1, 1.0, 2.1), 0.2, True)}
    groups, unreached = catcher.plan_catchers(bounds, pts, n, support_gap_m=0.05, min_half_size_m=1.0)
    assert unreached == []
    assert [(g["kind"], [o[0].split("/")[-1] for o in g["objects"]]) for g in groups] == [
        ("surface", ["Held", "Drone"])]                       # one catcher: the table, no placed one at 1.0 m
    assert groups[0]["height_m"] == pytest.approx(0.75, abs=0.01)
    # the table's catcher reaches as far as the drone's top is above it (0.45 m), not its own height (0.2 m)
    assert groups[0]["half_size_m"] >= 0.45
    # the same object not marked floating is put on a catcher at its base
    bounds["/World/Objects/Drone"] = bounds["/World/Objects/Drone"][:2] + (False,)
    kinds = sorted(g["kind"] for g in catcher.plan_catchers(bounds, pts, n, support_gap_m=0.05,
                                                            min_half_size_m=1.0)[0])
    assert kinds == ["placed", "surface"]


def test_a_floating_object_beyond_its_shadows_reach_has_no_catcher():
    pts, n = _cloud_with_table()
    size = 0.1                                   # bounding radius 0.087 m: reach 0.87 m above the floor
    radius = 0.5 * size * np.sqrt(3.0)
    reach = catcher.FLOATING_REACH_RADII * radius
    near = {"/World/Objects/Low": _bounds((1.5, reach - size / 2 - 0.02, 2.0), size, True)}
    far = {"/World/Objects/High": _bounds((1.5, reach - size / 2 + 0.02, 2.0), size, True)}
    groups, unreached = catcher.plan_catchers(near, pts, n, support_gap_m=0.05, min_half_size_m=1.0)
    assert [g["kind"] for g in groups] == ["floor"] and unreached == []
    groups, unreached = catcher.plan_catchers(far, pts, n, support_gap_m=0.05, min_half_size_m=1.0)
    assert groups == [] and [u[0] for u in unreached] == ["/World/Objects/High"]
    assert unreached[0][2] == pytest.approx(reach)


def test_the_floating_attribute_is_read_from_the_object_prim(tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "objects.usda"))
    for name, floating in (("A", None), ("B", True), ("C", False)):
        xform = UsdGeom.Xform.Define(stage, f"/World/Objects/{name}")
        UsdGeom.Cube.Define(stage, f"/World/Objects/{name}/Cube").CreateSizeAttr(0.2)
        if floating is not None:
            xform.GetPrim().CreateAttribute(catcher.FLOATING_ATTR, Sdf.ValueTypeNames.Bool, custom=True).Set(floating)
    stage.GetRootLayer().Save()
    bounds = catcher.object_bounds(tmp_path / "objects.usda")
    assert {path.split("/")[-1]: b[2] for path, b in bounds.items()} == {"A": False, "B": True, "C": False}
