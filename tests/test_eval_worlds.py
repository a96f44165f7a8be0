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
    for name, (x, y, z) in world.positions.items():
        centre = np.array([x, y + radius, z])
        dx = max(table["x_m"] - table["half_size_m"][0] - x, 0.0, x - table["x_m"] - table["half_size_m"][0])
        dz = max(table["z_m"] - table["half_size_m"][2] - z, 0.0, z - table["z_m"] - table["half_size_m"][2])
        if name == "table":
            # it rests on the top: the room's own scene has a surface right under its base, 0.74 m up
            assert y == pytest.approx(2.0 * table["half_size_m"][1]) and np.hypot(dx, dz) == 0.0, (name, centre)
            down = scene.ray_intersect(mi.Ray3f(mi.Point3f(x, y + 0.01, z), mi.Vector3f(0.0, -1.0, 0.0)))
            assert bool(down.is_valid()) and float(down.t[0]) == pytest.approx(0.01, abs=1e-3)
        else:
            # on the floor, off the table's footprint
            assert y == 0.0 and np.hypot(dx, dz) > radius, (name, centre)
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


def _hall_xml(path):
    """A floor at y = 0 under a camera 1.6 m up looking along -Z, and a platform 0.6 m high on the
    image's right (world +X: the camera looks along -Z, so its right is +X; the project's +X is the
    image's left)."""
    path.write_text("""<scene version="3.0.0">
    <sensor type="perspective"><float name="fov" value="70"/>
        <transform name="to_world"><lookat origin="0, 1.6, 0" target="0, 1.6, -1" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="48"/></film>
    </sensor>
    <emitter type="constant"/>
    <shape type="rectangle"><transform name="to_world"><scale value="20"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"/></shape>
    <shape type="cube"><transform name="to_world"><scale x="2.85" y="0.3" z="5"/><translate x="3.15" y="0.3" z="-7"/>
        </transform><bsdf type="diffuse"/></shape>
</scene>""")
    return path


def test_xml_positions_stand_on_their_floor_and_the_camera_on_its_own(tmp_path):
    """The camera's height is over the floor below it, not the median of the floors the objects land
    on (one of them a platform); each position keeps its own floor's height."""
    world = worlds.from_xml(_hall_xml(tmp_path / "hall.xml"))
    assert world.frame.camera_height_m == pytest.approx(1.6, abs=1e-3)
    assert world.positions["left"][1] == pytest.approx(0.0, abs=1e-3)
    assert world.positions["right"][1] == pytest.approx(0.6, abs=1e-3)


def test_a_sphere_behind_a_screen_or_against_a_wall_is_not_a_position():
    """A floor spot the camera sees under a hanging screen hides a sphere resting there; a spot at a
    wall's foot puts the sphere into the wall: neither is a position. The open floor is."""
    import mitsuba as mi

    from depthlight_usd.render.variant import choose_variant

    choose_variant(log=lambda *_: None)

    def cube(centre, half):
        return {"type": "cube", "to_world": mi.ScalarTransform4f().translate(centre).scale(half)}

    scene = mi.load_dict({"type": "scene",
                          "screen": cube([0.0, 1.56, -4.0], [1.0, 1.44, 0.02]),   # from 0.12 m up to 3 m, 4 m ahead
                          "wall": cube([0.0, 1.5, -9.0], [5.0, 1.5, 0.05])})      # a wall 8.95 m ahead
    camera = np.array([0.0, 1.6, 0.0])
    assert worlds._sphere_in_sight(scene, camera, [0.0, 0.0, -3.0])        # in front of the screen
    assert not worlds._sphere_in_sight(scene, camera, [0.0, 0.0, -4.4])    # just behind it: hidden
    assert not worlds._sphere_in_sight(scene, camera, [3.0, 0.0, -8.8])    # in the wall (and hidden)
    assert worlds._sphere_in_sight(scene, camera, [3.0, 0.0, -3.0])        # beside the screen, open floor
