"""The procedural worlds' object positions: every sphere the scenes suite
inserts is clear of the table and seen whole by the camera, checked by
tracing the room's own Mitsuba scene (independent of the slab test that
placed them)."""

import numpy as np
import pytest

from depthlight_usd.eval import scenes, suite, worlds


def test_segment_box_slab_test():
    lo, hi = np.zeros(3), np.ones(3)
    assert worlds._segment_meets_box(np.array([-1.0, 0.5, 0.5]), np.array([2.0, 0.5, 0.5]), lo, hi)
    assert not worlds._segment_meets_box(np.array([-1.0, 1.5, 0.5]), np.array([2.0, 1.5, 0.5]), lo, hi)
    assert not worlds._segment_meets_box(np.array([-1.0, 0.5, 0.5]), np.array([-0.1, 0.5, 0.5]), lo, hi)  # stops short
    assert worlds._segment_meets_box(np.array([0.5, 0.5, 0.5]), np.array([0.6, 0.6, 0.6]), lo, hi)  # inside


@pytest.mark.parametrize("seed", range(1, 11))
def test_every_object_is_seen_whole_and_clear_of_the_table(seed):
    import mitsuba as mi

    from depthlight_usd.render.variant import choose_variant

    choose_variant(log=lambda *_: None)
    world = worlds.procedural(seed, suite.SIZES["small"]["fov_deg"])
    scene = mi.load_dict({"type": "scene", **world.shapes})
    r = scenes.room(seed)
    table = r.table
    camera = np.array([0.0, r.camera_height_m, 0.0])
    radius = worlds.EVAL_OBJECT_RADIUS_M
    for name, (x, _y, z) in world.positions.items():
        centre = np.array([x, radius, z])
        # the sphere stays off the table's footprint
        dx = max(table["x_m"] - table["half_size_m"][0] - x, 0.0, x - table["x_m"] - table["half_size_m"][0])
        dz = max(table["z_m"] - table["half_size_m"][2] - z, 0.0, z - table["z_m"] - table["half_size_m"][2])
        assert np.hypot(dx, dz) > radius, (name, centre)
        # points of the sphere's half facing the camera: nothing of the room stands between
        to_camera = (camera - centre) / np.linalg.norm(camera - centre)
        rng = np.random.default_rng(seed)
        normals = rng.normal(size=(400, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        normals = normals[normals @ to_camera > 0.2]
        points = centre + radius * normals
        dirs = points - camera
        dist = np.linalg.norm(dirs, axis=1)
        dirs /= dist[:, None]
        rays = mi.Ray3f(mi.Point3f(*[np.full(len(dirs), c, np.float32) for c in camera]),
                        mi.Vector3f(*[dirs[:, k].astype(np.float32) for k in range(3)]))
        hit = scene.ray_intersect(rays)
        t = np.where(np.array(hit.is_valid()), np.array(hit.t), np.inf)
        # a position where the table was was moved toward the camera (rooms 1, 2, 5-8), so every point is seen
        assert (t >= dist - 1e-3).all(), (name, centre, int((t < dist - 1e-3).sum()))
