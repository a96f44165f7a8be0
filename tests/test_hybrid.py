"""The hybrid emitter: near field as mesh, far field as a dome, the sun as a
distant light; checked against the all-mesh shot and analytic irradiance."""

import numpy as np
import pytest

from depthlight_usd.core import colour, conventions
from depthlight_usd.emission import analysis
from depthlight_usd.stages import depth as depth_stage
from depthlight_usd.stages import emitter

from render_helpers import make_shot, render, sphere_pixels


def _room_with_window(width=256):
    """A 3 m room whose window (to the camera's left, +X) looks onto a sky 5 km away."""
    height = width // 2
    depth_m = depth_stage.layout_depth(np.full(width, 3.0), height, 1.2, 2.7, 100.0).astype(np.float32)
    radiance = np.full((height, width, 3), 0.4, np.float32)
    u, v = conventions.pixel_centres_uv(width, height)
    window = (np.abs(u - 0.4) < 0.06) & (v > 0.25) & (v < 0.42)
    depth_m[window] = 5000.0
    radiance[window] = (8.0, 9.0, 12.0)
    return depth_m, radiance, window


def _shot_of(folder, depth_m, radiance, representation):
    from pxr import Usd

    mesh, emission, sun, result = emitter.represent(depth_m, radiance, 1.2, 8000, representation=representation,
                                                    objects_at_m=[(0.0, 0.0, 1.5)])
    shot = make_shot(folder, radiance_acescg=emission, depth_m=depth_m, resolution=(48, 36), spp=64,
                     spheres=[{"centre": (0.0, 0.3, 1.5), "radius": 0.25}])
    stage = Usd.Stage.Open(str(shot))
    stage.RemovePrim("/World/DepthLight")  # make_shot's all-mesh emitter, replaced by the represented one
    emitter.author_emitter(stage, mesh, "./pano_hdr.exr", far_field=result["far_share"] > 0, sun=sun)
    stage.GetRootLayer().Save()
    return shot, mesh, result


def test_window_onto_a_distant_sky_goes_to_the_dome_with_the_same_energy(tmp_path):
    depth_m, radiance, window = _room_with_window()
    hybrid, mesh, result = _shot_of(tmp_path / "hybrid", depth_m, radiance, "hybrid")
    all_mesh, _, plain = _shot_of(tmp_path / "mesh", depth_m, radiance, "mesh")
    # the window's solid angle is the far field, less the faces along its border (one mesh cell, 2.9 deg,
    # of 43 x 30 deg: they have a vertex on the wall, or are the border's stretched faces put back behind it)
    omega = np.broadcast_to(conventions.pixel_solid_angle_sr(*window.shape[::-1]), window.shape)
    window_share = float(omega[window].sum() / (4 * np.pi))
    assert plain["far_share"] == 0 and 0.75 * window_share < result["far_share"] <= window_share
    centre = conventions.camera_position_m(1.2)
    rays = mesh["points"].astype(np.float64)[mesh["faces"]].mean(axis=1) - centre
    u, v = conventions.direction_to_uv(rays)
    cols, rows = (u * window.shape[1]).astype(int), (v * window.shape[0]).astype(int)
    # the window's interior (a mesh cell, 2 texels, and one more in from its border) holds no face centre
    from scipy import ndimage

    assert not ndimage.binary_erosion(window, iterations=3)[rows, cols].any()
    from pxr import Usd, UsdLux

    hybrid_stage = Usd.Stage.Open(str(hybrid))
    assert hybrid_stage.GetPrimAtPath("/World/DepthLight/FarField").IsA(UsdLux.DomeLight)
    # the same light reaches a white sphere among the objects: within 1 % (1024 spp: measured 0.3-0.4 %; at
    # 256 spp the two sampling schemes differ by up to 1.6 % in noise alone),
    # and from the same side (a dome turned the wrong way would move the window's light)
    means, sides = [], []
    for shot in (hybrid, all_mesh):
        result_render = render(shot, spp=1024)
        px = sphere_pixels(result_render)
        obj = result_render.aovs["objects"][..., :3]
        cols_px = np.nonzero(px.any(axis=0))[0]
        mid = (cols_px.min() + cols_px.max()) // 2
        means.append(obj[px].mean())
        sides.append(obj[:, :mid][px[:, :mid]].mean() / obj[:, mid:][px[:, mid:]].mean())
    assert means[0] == pytest.approx(means[1], rel=0.01)
    assert sides[0] == pytest.approx(sides[1], rel=0.03)


def _sky_with_sun(width=1024, sun_az_deg=40.0, sun_el_deg=35.0, diameter_deg=2.0, sun_radiance=2e4):
    height = width // 2
    dirs = conventions.panorama_directions(width, height)
    radiance = np.where(dirs[..., 1:2] > 0, np.array([0.6, 0.8, 1.2]), np.array([0.3, 0.3, 0.3])).astype(np.float64)
    az, el = np.radians(sun_az_deg), np.radians(sun_el_deg)
    toward = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    disc = (dirs @ toward) > np.cos(np.radians(diameter_deg) / 2)
    radiance[disc] = sun_radiance
    return radiance.astype(np.float32), toward, disc


def test_a_sun_cluster_becomes_one_distant_light_of_its_energy(tmp_path):
    radiance, toward, disc = _sky_with_sun()
    sun = analysis.find_sun(radiance)
    assert sun is not None
    omega = np.broadcast_to(conventions.pixel_solid_angle_sr(*radiance.shape[1::-1]), radiance.shape[:2])
    dirs = conventions.panorama_directions(*radiance.shape[1::-1])
    # the cluster's centroid: the radiance-weighted mean direction of its texels
    centroid = (omega[disc][:, None] * dirs[disc]).sum(axis=0)
    angle = np.degrees(np.arccos(np.clip(sun["direction"] @ (centroid / np.linalg.norm(centroid)), -1, 1)))
    assert angle < 0.5
    # irradiance on a ground plane (normal +Y) from the removed texels, sum dL Omega max(0, d_y), against
    # the distant light's E (d_s . y)
    removed = np.asarray(sun["removed_acescg"], np.float64)
    ground_texels = (removed * (omega * np.maximum(dirs[..., 1], 0))[..., None]).sum(axis=(0, 1))
    ground_light = np.asarray(sun["irradiance_acescg"]) * sun["direction"][1]
    np.testing.assert_allclose(ground_light, ground_texels, rtol=0.02)
    # and what was removed is the sun above the sky: (L_sun - L_sky) Omega_disc within 2 %
    truth = (2e4 - np.array([0.6, 0.8, 1.2])) * omega[disc].sum() * toward[1]
    np.testing.assert_allclose(ground_light, truth, rtol=0.02)
    assert sun["angle_deg"] == pytest.approx(2.0, rel=0.15)
    # the texture keeps the sky where the sun was
    np.testing.assert_allclose(analysis.remove_sun(radiance, sun)[disc], np.array([[0.6, 0.8, 1.2]]).repeat(
        disc.sum(), 0), rtol=1e-5)


def test_the_authored_distant_light_lights_a_floor_with_its_irradiance(tmp_path):
    # UsdLux DistantLight with inputs:normalize: irradiance = intensity x color on a surface facing it;
    # read back by the delegate and rendered by Mitsuba on a white Lambertian floor: L = E cos(theta) / pi
    import mitsuba as mi
    from pxr import Usd, UsdGeom

    from depthlight_usd.render import mitsuba_scene
    from depthlight_usd.render.variant import choose_variant
    from depthlight_usd.usd.scene import ShotScene, describe_lights

    radiance, _toward, _disc = _sky_with_sun()
    sun = analysis.find_sun(radiance)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    emitter.author_sun(stage, sun)
    _dome, (light,) = describe_lights(stage, [])
    np.testing.assert_allclose(light.direction, sun["direction"], atol=1e-6)
    np.testing.assert_allclose(light.irradiance_rec709, colour.acescg_to_rec709(sun["irradiance_acescg"]), rtol=1e-5)
    choose_variant(None, log=lambda *_: None)
    shot = ShotScene(camera=None, resolution=(8, 8), spp=1, max_depth=2, emitter=None, objects=[], catchers=[],
                     distant_lights=[light])
    scene = mi.load_dict({"type": "scene", **mitsuba_scene.distant_light_shapes(shot),
                          "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90),
                                    "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [1, 1, 1]}}},
                          "sensor": {"type": "radiancemeter", "origin": [0, 1, 0], "direction": [0, -1, 0],
                                     "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}}}})
    value = np.array(mi.render(scene, integrator=mi.load_dict({"type": "path", "max_depth": 2}), spp=16)).reshape(-1)[:3]
    expected = light.irradiance_rec709 * light.direction[1] / np.pi
    np.testing.assert_allclose(value, expected, rtol=1e-3)  # a delta light and a point sensor: no noise


def test_no_sun_in_an_overcast_room():
    depth_m, radiance, _window = _room_with_window()
    assert analysis.find_sun(radiance) is None  # a window is bright but not small


def test_far_depth_is_the_parallax_bound():
    focus = analysis.focus_points_m(1.2, [(0.0, 0.0, 2.0)])
    far = analysis.far_depth_m(1.2, focus, 0.5)
    # a point at far along any ray is seen from the farthest focus point within 0.5 degrees
    assert analysis.parallax_deg(far, 1.2, focus) == pytest.approx(0.5, rel=1e-9)
    r = np.linalg.norm(focus - conventions.camera_position_m(1.2), axis=1).max()
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(2000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    points = conventions.camera_position_m(1.2) + dirs * far
    seen = points[None] - focus[:, None]
    seen /= np.linalg.norm(seen, axis=-1, keepdims=True)
    worst = np.degrees(np.arccos(np.clip((seen * dirs[None]).sum(-1), -1, 1))).max()
    assert worst <= 0.5 + 1e-9 and r / far == pytest.approx(np.sin(np.radians(0.5)))


def test_the_far_shell_fills_the_opening_without_sharing_uv_and_leaves_the_sun_open(tmp_path):
    from depthlight_usd.render import mitsuba_scene
    from depthlight_usd.usd.scene import describe_shot, open_shot

    depth_m, radiance, window = _room_with_window()
    shot_path, _mesh, result = _shot_of(tmp_path / "hybrid", depth_m, radiance, "hybrid")
    shot = describe_shot(open_shot(shot_path))
    points, faces, uv = mitsuba_scene.far_shell(shot)
    centre = conventions.camera_position_m(1.2)
    from test_emitter import _solid_angle_sr

    rays = points[faces] - centre
    shell_share = _solid_angle_sr(rays[:, 0], rays[:, 1], rays[:, 2]).sum() / (4 * np.pi)
    # the shell lies in the window's directions and fills most of the opening (a conservative band of
    # cells along the mesh's border is left to the panorama at infinity)
    u, v = conventions.direction_to_uv(rays.mean(axis=1))
    assert window[(v * window.shape[0]).astype(int), (u * window.shape[1]).astype(int)].all()
    assert 0.5 * result["far_share"] < shell_share <= result["far_share"]
    # no uv is the shell's and the mesh's: every shell triangle's uv lies outside every mesh triangle's uv box
    mesh_uv = shot.emitter.mesh.uv[shot.emitter.mesh.faces]
    lo, hi = mesh_uv.min(axis=1), mesh_uv.max(axis=1)
    centres = uv.reshape(-1, 3, 2).mean(axis=1)
    inside = ((centres[:, None] > lo[None]) & (centres[:, None] < hi[None])).all(axis=-1)
    assert not inside.any()
    # a distant light in the window's directions opens the shell around it
    toward = rays.mean(axis=(0, 1)) / np.linalg.norm(rays.mean(axis=(0, 1)))
    from depthlight_usd.usd.scene import DistantLight

    shot.distant_lights = [DistantLight("/sun", toward, np.ones(3), 0.53)]
    points, faces, _uv = mitsuba_scene.far_shell(shot)
    dirs = points[faces].mean(axis=1) - centre
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(dirs @ toward, -1, 1))).min() > 0.53 / 2 + 180.0 / mitsuba_scene.FAR_SHELL_ROWS


def test_the_summary_line_says_near_far_and_sun():
    radiance, _toward, _disc = _sky_with_sun(512)
    depth_m = np.full(radiance.shape[:2], 5000.0, np.float32)
    depth_m[radiance.shape[0] // 2:] = 3.0  # ground nearby, sky far away
    _mesh, _emission, sun, result = emitter.represent(depth_m, radiance, 1.2, 4000, representation="hybrid")
    line = analysis.summary_line(result)
    assert sun is not None and 0.4 < result["far_share"] < 0.55
    assert line.startswith("near field: ") and "as a dome" in line and "sun: distant light" in line
    assert f"az {sun['azimuth_deg']:.1f} / el {sun['elevation_deg']:.1f}" in line


def test_a_small_bright_light_nearby_is_a_lamp_not_the_sun():
    radiance, _toward, _disc = _sky_with_sun(512)
    assert analysis.find_sun(radiance, np.full(radiance.shape[:2], 500.0)) is not None
    # the same cluster 2.5 m away (a lamp on the ceiling) stays in the mesh
    assert analysis.find_sun(radiance, np.full((64, 128), 2.5)) is None
