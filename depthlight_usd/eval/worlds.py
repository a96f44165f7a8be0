"""The scenes the synthetic suite evaluates in: procedural rooms and Mitsuba
XML scenes passed by path (e.g. ``../shared/data/scenes/cornell-box``).

A :class:`World` holds the scene's Mitsuba shapes, the :class:`~depthlight_usd.eval.scenes.Frame`
that puts the project's camera frame into it, the photo's field of view,
and named floor positions for the objects (the project's coordinates: the
camera at ``(0, h, 0)`` looking along +Z).

An XML scene's camera is its first sensor, levelled: its forward direction
projected on the horizontal plane (+Y up), its field of view the sensor's.
Object positions are where camera rays through NDC ``x = +-0.3`` (left and
right) and the highest ``y`` in ``-0.45 .. -0.95`` that does meet an
upward-facing surface (the floor) land, where a sphere resting there is free
of the scene's geometry and in the camera's sight (:func:`_sphere_in_sight`);
the camera's height ``h`` is its height above the floor straight below it
(or, where there is none, the median of those the positions land on), the
plate's aspect the sensor film's. A position on a raised floor (the modern
hall's platform) keeps its height: the object rests there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from depthlight_usd.errors import InputFileError

#: the eval spheres' radius (``scenes.sphere_usd``) and the gap kept between an object and the table
EVAL_OBJECT_RADIUS_M = 0.25
OBJECT_CLEARANCE_M = EVAL_OBJECT_RADIUS_M + 0.1


@dataclass
class World:
    name: str
    shapes: dict
    frame: object
    fov_deg: float
    positions: dict
    seed: int = 0
    aspect: float = 0.75  # plate height / width
    #: light the camera never sees matters (a skylight, a lamp behind it, a sun): the photo cannot know it
    unseen_light: bool = False


def object_positions(r, fov_deg: float, aspect: float) -> dict:
    """Positions in view: on the floor ``near`` the window's side, ``far`` on
    the other, and ``shadowed``: on the camera's side of the table, in the
    shadow it casts from the window and the lamp beyond it, when that spot is
    in view; and ``table``: on the table top's centre (the issue's "objects on
    the floor and on the table"; the room prior's depth has no table, so the
    pipeline's catcher there is a ``placed`` one at the object's base), when
    the sphere there is inside the frame's middle 80 % (``aspect``: plate
    height / width).

    ``near`` and ``far`` sit 2.8 m ahead, or nearer along the same camera ray
    (so at the same place in the image) where the table would hold or hide
    them: an object inside the table or behind it is no test of lighting (the
    truth renders the table over it; the composite cannot know the table).
    Rooms 1, 5, 6, 7 and 8 put a sphere there at 2.8 m."""
    tan = np.tan(np.radians(fov_deg) / 2)
    side = r.window["side"]
    table = r.table
    camera = np.array([0.0, r.camera_height_m, 0.0])
    lo = np.array([table["x_m"] - table["half_size_m"][0], 0.0, table["z_m"] - table["half_size_m"][2]])
    hi = np.array([table["x_m"] + table["half_size_m"][0], 2.0 * table["half_size_m"][1],
                   table["z_m"] + table["half_size_m"][2]])

    def clear(x, z):
        footprint = np.hypot(max(lo[0] - x, 0.0, x - hi[0]), max(lo[2] - z, 0.0, z - hi[2]))
        if footprint < OBJECT_CLEARANCE_M:
            return False
        sights = [np.array([x + dx, y, z]) for dx in (-EVAL_OBJECT_RADIUS_M, 0.0, EVAL_OBJECT_RADIUS_M)
                  for y in (EVAL_OBJECT_RADIUS_M, 2.0 * EVAL_OBJECT_RADIUS_M)]
        return not any(_segment_meets_box(camera, p, lo, hi) for p in sights)

    positions = {}
    for name, sign in (("near", side), ("far", -side)):
        for z in np.arange(2.8, 1.55, -0.1):
            if clear(sign * 0.45 * z * tan, z):
                break
        positions[name] = (float(sign * 0.45 * z * tan), 0.0, float(round(z, 2)))
    sz = table["z_m"] - table["half_size_m"][2] - 0.35
    if sz > 2.3 and abs(table["x_m"]) < 0.7 * sz * tan:
        positions["shadowed"] = (float(table["x_m"]), 0.0, float(sz))
    top_m = 2.0 * table["half_size_m"][1]
    centre_below_camera_m = r.camera_height_m - top_m - EVAL_OBJECT_RADIUS_M
    if (abs(table["x_m"]) < 0.8 * table["z_m"] * tan
            and abs(centre_below_camera_m) < 0.8 * table["z_m"] * tan * aspect):
        positions["table"] = (float(table["x_m"]), float(top_m), float(table["z_m"]))
    return positions


def _segment_meets_box(a, b, lo, hi) -> bool:
    """Whether the segment ``a -> b`` passes through the axis-aligned box
    ``[lo, hi]`` (the slab method: Kay and Kajiya 1986)."""
    d = b - a
    t_near, t_far = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-12:
            if not lo[k] <= a[k] <= hi[k]:
                return False
            continue
        t0, t1 = sorted(((lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]))
        t_near, t_far = max(t_near, t0), min(t_far, t1)
        if t_near > t_far:
            return False
    return True


def procedural(seed: int, fov_deg: float) -> World:
    from depthlight_usd.eval import scenes

    r = scenes.room(seed)
    name = f"room{seed}" if r.feature == "standard" else f"room{seed}-{r.feature}"
    return World(name, scenes.room_shapes(r), scenes.Frame.level(r.camera_height_m), fov_deg,
                 object_positions(r, fov_deg, World.aspect), seed, unseen_light=r.unseen_light)


def courtyard(fov_deg: float) -> World:
    """The sunlit courtyard (:func:`~depthlight_usd.eval.scenes.courtyard_shapes`): objects on the
    sunlit ground, ``near`` the wall's shadow and ``far`` from it."""
    from depthlight_usd.eval import scenes

    c = scenes.COURTYARD
    tan = np.tan(np.radians(fov_deg) / 2)
    z = 2.8
    positions = {"near": (0.45 * z * tan, 0.0, z), "far": (-0.45 * z * tan, 0.0, z)}
    return World("courtyard-sunlit", scenes.courtyard_shapes(c), scenes.Frame.level(c["camera_height_m"]), fov_deg,
                 positions, seed=0, unseen_light=False)


def _first_hit(scene, origin, direction, max_m: float = float("inf")):
    """``(point, normal)`` where the ray from ``origin`` along the unit ``direction`` first meets
    the Mitsuba scene within ``max_m``, or None."""
    import mitsuba as mi

    ray = mi.Ray3f(mi.Point3f(*map(float, origin)), mi.Vector3f(*map(float, direction)))
    if np.isfinite(max_m):
        ray.maxt = float(max_m)
    hit = scene.ray_intersect(ray)
    if not bool(np.array(hit.is_valid()).ravel()[0]):
        return None
    return np.array(hit.p, dtype=np.float64).ravel(), np.array(hit.n, dtype=np.float64).ravel()


#: the share of the sphere's sight lines (centre, top, left, right) that must reach it from the camera
SIGHT_SHARE = 0.75


def _sphere_in_sight(scene, origin, floor_point) -> bool:
    """Whether an eval sphere resting at ``floor_point`` (scene coordinates, +Y up) is free of the
    scene's geometry (no surface within its radius from its centre along +-X, +-Z and +Y; below is
    the floor it rests on) and seen by the camera at ``origin``: the lines of sight to its centre,
    its top and its sides at half the radius are unblocked in at least ``SIGHT_SHARE`` of them. A
    spot the floor ray reaches may still hide the sphere (under a stair, behind a low rail), and a
    sphere at a wall's foot would stand in the wall: either truth says nothing of the lighting."""
    radius = EVAL_OBJECT_RADIUS_M
    centre = np.asarray(floor_point, np.float64) + np.array([0.0, radius, 0.0])
    for axis in ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)):
        if _first_hit(scene, centre, np.array(axis), radius) is not None:
            return False
    to_centre = centre - origin
    side = np.cross(to_centre, [0.0, 1.0, 0.0])
    side /= max(np.linalg.norm(side), 1e-12)
    targets = [centre, centre + [0.0, 0.5 * radius, 0.0], centre + 0.5 * radius * side, centre - 0.5 * radius * side]
    seen = 0
    for target in targets:
        gap = target - origin
        length = float(np.linalg.norm(gap))
        # blocked when the scene meets the line well before the sphere's surface near the target
        seen += _first_hit(scene, origin, gap / length, length - radius) is None
    return seen >= SIGHT_SHARE * len(targets)


def from_xml(path) -> World:
    import mitsuba as mi

    from depthlight_usd.eval.scenes import Frame
    from depthlight_usd.render.variant import choose_variant

    path = Path(path).expanduser()
    if path.is_dir():
        path = path / "scene.xml"
    if not path.is_file():
        raise InputFileError(f"Mitsuba scene not found: {path} (give a scene .xml or its folder)")
    choose_variant(log=lambda *_: None)
    try:
        scene = mi.load_file(str(path))
    except Exception as exc:  # Mitsuba raises RuntimeError with its parser's message
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputFileError(f"Mitsuba scene {path} cannot be loaded: {first[:200]}") from None
    if not scene.sensors():
        raise InputFileError(f"Mitsuba scene {path} has no sensor to take the camera from")
    sensor = scene.sensors()[0]
    matrix = np.array(sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
    origin, forward = matrix[:3, 3], matrix[:3, 2]
    up = np.array([0.0, 1.0, 0.0])
    level = forward - up * float(forward @ up)
    if np.linalg.norm(level) < 1e-6:
        raise InputFileError(f"the camera of {path} looks straight up or down: no level view to take")
    level /= np.linalg.norm(level)
    rotation = np.column_stack([np.cross(up, level), up, level])
    params = mi.traverse(sensor)
    fov = float(np.array(params["x_fov"]).ravel()[0])
    film_w, film_h = (int(x) for x in np.array(params["film.size"]).ravel()[:2])
    aspect = film_h / film_w
    tan = np.tan(np.radians(fov) / 2)
    floor_hits = {}
    for name, x_ndc in (("left", 0.3), ("right", -0.3)):  # +X is the image's left
        for y_ndc in np.linspace(-0.45, -0.95, 11):  # the highest row below the centre that sees floor
            d_ours = np.array([x_ndc * tan, y_ndc * tan * aspect, 1.0])
            d = (d_ours / np.linalg.norm(d_ours)) @ rotation.T
            hit = _first_hit(scene, origin, d)
            if hit is not None and hit[1][1] > 0.8 and _sphere_in_sight(scene, origin, hit[0]):
                floor_hits[name] = hit[0]
                break
    if not floor_hits:
        raise InputFileError(f"no floor in view of the camera of {path} to put objects on")
    # the camera's height above the floor it stands on; where nothing is below it (it may stand outside
    # the room, as in the Cornell box), above the floor it sees. Not the floor the objects land on: in the
    # modern hall the right position is on a platform 0.61 m up, and the median of the two made the
    # camera 1.34 m high against its true 1.65 m (every estimated distance 0.81x its truth)
    below = _first_hit(scene, origin, -up)
    if below is not None and below[1][1] > 0.8:
        floor_y = float(below[0][1])
    else:
        floor_y = float(np.median([p[1] for p in floor_hits.values()]))
    height = float(origin[1] - floor_y)
    frame = Frame(origin, rotation, height)
    positions = {}
    for name, p_scene in floor_hits.items():
        p_ours = (p_scene - origin) @ rotation + np.array([0.0, height, 0.0])
        positions[name] = (float(p_ours[0]), float(p_ours[1]), float(p_ours[2]))
    shapes = {f"shape_{i}": shape for i, shape in enumerate(scene.shapes())}
    shapes.update({f"emitter_{i}": e for i, e in enumerate(scene.emitters()) if e.get_shape() is None})
    return World(path.parent.name, shapes, frame, fov, positions, aspect=aspect)
