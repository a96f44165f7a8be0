"""Procedural rooms with exact ground truth, rendered with Mitsuba 3.

A room is a box (floor at y = 0, the camera at ``(0, h, 0)`` looking along
+Z, world +X on the image's left: the project's conventions) with diffuse
walls, a floor and a ceiling of their own colours, a window (an emissive
rectangle in the front wall, seen by the camera as the paper's inputs see
their light), a ceiling lamp ahead (a small emissive rectangle), a table (a
box), and walls textured like plaster with panel lines (:func:`wall_texture`). ``room(seed)`` draws their sizes, colours and places.

From it this module renders what the evaluation needs: the **plate** (the
camera's HDR view, then a phone's LDR: auto exposure, clipping, sRGB,
8 bits), the **true panorama** (HDR radiance) and **true depth** (metres)
at the camera, by tracing camera rays in every panorama direction, and the
**true insertion** of objects (the room with them, same camera, same seed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Room:
    """Sizes in metres (camera-relative in x/z, floor at y = 0)."""

    seed: int
    half_width_m: float
    back_m: float
    front_m: float
    height_m: float
    camera_height_m: float
    colours: dict
    window: dict
    lamp: dict
    table: dict
    feature: str = "standard"
    extra: dict | None = None

    @property
    def unseen_light(self) -> bool:
        """Whether light the camera never sees matters here: the photo cannot know it."""
        return self.feature in UNSEEN_FEATURES


#: the hard rooms (seeds 7 and up, in turn): a window onto a sky 100-1000x the walls, a skylight over the
#: objects the camera never sees, a lamp behind the camera, a sun patch on the floor (a spot light through
#: the window: the patch is seen, the sun is not)
HARD_FEATURES = ("bright-window", "skylight", "lamp-behind", "sunlit")
UNSEEN_FEATURES = ("skylight", "lamp-behind", "sunlit")


def feature_of(seed: int) -> str:
    return "standard" if seed < 7 else HARD_FEATURES[(seed - 7) % len(HARD_FEATURES)]


def room(seed: int) -> Room:
    rng = np.random.default_rng(seed)
    half_w, back, front, height = rng.uniform(2.0, 3.0), rng.uniform(1.5, 3.0), rng.uniform(4.0, 6.0), rng.uniform(2.5, 3.0)
    side = float(rng.choice([-1.0, 1.0]))
    colours = {"floor": rng.uniform(0.15, 0.35, 3), "ceiling": np.full(3, rng.uniform(0.6, 0.8)),
               "walls": rng.uniform(0.4, 0.7, 3)}
    # the light is in the photo (as in the paper's inputs): a window in the front wall to one side,
    # a ceiling lamp ahead
    window = {"side": side, "x_m": side * rng.uniform(0.6, 1.2), "y_m": rng.uniform(1.3, 1.7),
              "half_size_m": (rng.uniform(0.35, 0.6), rng.uniform(0.3, 0.5)),
              "radiance": rng.uniform(15.0, 30.0) * np.array([1.0, 0.97, 0.9])}
    lamp = {"x_m": -side * rng.uniform(0.3, 1.0), "z_m": rng.uniform(2.5, 3.5), "half_size_m": 0.2,
            "radiance": rng.uniform(30.0, 60.0) * np.array([1.0, 0.85, 0.65])}
    table = {"x_m": side * rng.uniform(0.8, half_w - 0.6), "z_m": rng.uniform(2.0, front - 1.0),
             "half_size_m": (0.5, 0.37, 0.35), "colour": rng.uniform(0.3, 0.6, 3)}
    feature = feature_of(seed)
    extra = None
    if feature == "bright-window":
        window["radiance"] = window["radiance"] * 12.0  # a sky 200-400, the walls ~0.3-1: 300-1000x
    elif feature == "skylight":
        # over the floor between the camera and the objects (z 0.85-1.55 m: above 40 deg elevation, out of view)
        extra = {"centre_m": (0.0, height - 1e-3, 1.2), "half_size_m": 0.35, "radiance": np.array([40.0, 42.0, 46.0])}
    elif feature == "lamp-behind":
        extra = {"centre_m": (0.0, height - 1e-3, -0.9 * back), "half_size_m": 0.25,
                 "radiance": np.array([60.0, 50.0, 38.0])}
    elif feature == "sunlit":
        target = (window["x_m"] * 0.4, 0.0, 2.4)
        extra = {"origin_m": (window["x_m"], window["y_m"], front - 0.05), "target_m": target,
                 "intensity": np.array([300.0, 285.0, 250.0])}
    return Room(seed, half_w, back, front, height, rng.uniform(1.2, 1.6), colours, window, lamp, table, feature,
                extra)


def _rect(centre, u_half, v_half, normal, bsdf=None, radiance=None):
    """A Mitsuba rectangle spanning ``centre +- u_half +- v_half`` facing ``normal``."""
    import mitsuba as mi

    u, v, n = (np.asarray(a, float) for a in (u_half, v_half, normal))
    if np.dot(np.cross(u, v), n) < 0:
        v = -v
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = u, v, n / np.linalg.norm(n), centre
    shape = {"type": "rectangle", "to_world": mi.ScalarTransform4f(matrix.tolist())}
    if bsdf is not None:
        shape["bsdf"] = bsdf
    if radiance is not None:
        shape["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": [float(x) for x in radiance]}}
        shape.setdefault("bsdf", {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}})
    return shape


def _diffuse(colour, texture=None):
    """Two-sided diffuse of ``colour``, modulated by a ``(H, W)`` texture in (0, 1] if given."""
    import mitsuba as mi

    if texture is None:
        reflectance = {"type": "rgb", "value": [float(c) for c in colour]}
    else:
        image = np.asarray(texture, np.float32)[:, :, None] * np.asarray(colour, np.float32)[None, None, :]
        reflectance = {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(image)), "raw": True}
    return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": reflectance}}


def wall_texture(seed: int, size_px: int = 128) -> np.ndarray:
    """A plaster-like texture in [0.75, 1]: smoothed noise plus faint panel lines."""
    from scipy import ndimage

    rng = np.random.default_rng(seed + 1000)
    noise = ndimage.gaussian_filter(rng.normal(size=(size_px, size_px)), 3.0, mode="wrap")
    noise = (noise - noise.min()) / max(np.ptp(noise), 1e-9)
    lines = np.ones((size_px, size_px))
    lines[:, :: size_px // 4] = 0.85
    return (0.75 + 0.25 * noise) * lines


def room_shapes(r: Room) -> dict:
    """The room's Mitsuba shapes (dicts) in world metres."""
    import mitsuba as mi

    from depthlight_usd.render.variant import choose_variant

    choose_variant(log=lambda *_: None)
    w, b, f, h = r.half_width_m, r.back_m, r.front_m, r.height_m
    cz = (f - b) / 2
    half_d = (f + b) / 2
    walls = _diffuse(r.colours["walls"], wall_texture(r.seed))
    shapes = {
        "floor": _rect([0, 0, cz], [w, 0, 0], [0, 0, half_d], [0, 1, 0], _diffuse(r.colours["floor"])),
        "ceiling": _rect([0, h, cz], [w, 0, 0], [0, 0, half_d], [0, -1, 0], _diffuse(r.colours["ceiling"])),
        "wall_front": _rect([0, h / 2, f], [w, 0, 0], [0, h / 2, 0], [0, 0, -1], walls),
        "wall_back": _rect([0, h / 2, -b], [w, 0, 0], [0, h / 2, 0], [0, 0, 1], walls),
        "wall_left": _rect([w, h / 2, cz], [0, 0, half_d], [0, h / 2, 0], [-1, 0, 0], walls),
        "wall_right": _rect([-w, h / 2, cz], [0, 0, half_d], [0, h / 2, 0], [1, 0, 0], walls),
    }
    win = r.window
    hw, hh = win["half_size_m"]
    shapes["window"] = _rect([win["x_m"], win["y_m"], f - 1e-3], [hw, 0, 0], [0, hh, 0], [0, 0, -1],
                             radiance=win["radiance"])
    lamp = r.lamp
    s = lamp["half_size_m"]
    shapes["lamp"] = _rect([lamp["x_m"], h - 1e-3, lamp["z_m"]], [s, 0, 0], [0, 0, s], [0, -1, 0],
                           radiance=lamp["radiance"])
    if r.feature in ("skylight", "lamp-behind"):
        e = r.extra
        s = e["half_size_m"]
        shapes["extra_light"] = _rect(list(e["centre_m"]), [s, 0, 0], [0, 0, s], [0, -1, 0], radiance=e["radiance"])
    elif r.feature == "sunlit":
        e = r.extra
        shapes["sun"] = {"type": "spot", "cutoff_angle": 9.0, "beam_width": 7.0,
                         "intensity": {"type": "rgb", "value": [float(x) for x in e["intensity"]]},
                         "to_world": mi.ScalarTransform4f().look_at(origin=list(e["origin_m"]),
                                                                    target=list(e["target_m"]), up=[0, 1, 0])}
    t = r.table
    tx, ty, tz = t["half_size_m"]
    shapes["table"] = {"type": "cube", "bsdf": _diffuse(t["colour"]),
                       "to_world": mi.ScalarTransform4f().translate([t["x_m"], ty, t["z_m"]]).scale([tx, ty, tz])}
    return shapes


#: the sunlit courtyard (:func:`courtyard_shapes`): sun direction (azimuth from +Z toward +X, elevation), its
#: angular diameter and radiance (Rec.709), the sky's radiance, the low wall to the camera's left that shades a
#: strip of ground in view. ``sun_distance_m``: the real sun is at infinity for the objects; a sun sphere
#: ``D`` away lights a point ``r`` nearer to it by ``(D / (D - r))^2 ~ 1 + 2 r / D`` more than the camera's
#: panorama says, which the emitter can only get right by putting the sun at that finite distance: at 990 m
#: the courtyard's objects, about 3 m nearer the sun than the camera, got 0.6-0.7 % more sun than at infinity
#: (measured: the sun alone on the sphere's upper half, as mesh at 990 m against 9.9 km), an error that no
#: real sun has and that a sun at infinity (the hybrid representation's distant light) was charged with; at
#: 100 km it is 6e-5, and float32 still places the sphere (873 m radius) to a centimetre
COURTYARD = {"sun_azimuth_deg": 60.0, "sun_elevation_deg": 35.0, "sun_diameter_deg": 1.0,
             "sun_radiance": (7.0e4, 6.6e4, 5.9e4), "sky_radiance": (0.35, 0.5, 0.8), "sun_distance_m": 1.0e5,
             "wall_x_m": 3.0, "wall_height_m": 1.2, "camera_height_m": 1.5}


def courtyard_sun(c: dict = COURTYARD) -> tuple:
    """``(unit direction toward the sun, its solid angle in sr, its radiance)`` of the courtyard."""
    az, el = np.radians(c["sun_azimuth_deg"]), np.radians(c["sun_elevation_deg"])
    toward = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    omega = 2 * np.pi * (1 - np.cos(np.radians(c["sun_diameter_deg"]) / 2))
    return toward, omega, np.asarray(c["sun_radiance"], dtype=np.float64)


def courtyard_shapes(c: dict = COURTYARD) -> dict:
    """An open courtyard in sunlight: a ground plane 200 m wide (grey-brown), a low wall on the
    camera's left (+X) whose shadow falls on the ground in view, a wall across the back of the
    view 9 m ahead, a uniform sky (``constant`` emitter) and the sun, an emissive sphere of the
    sun's angular diameter ``sun_distance_m`` away (so the camera's panorama sees it)."""
    import mitsuba as mi

    from depthlight_usd.render.variant import choose_variant

    choose_variant(log=lambda *_: None)
    toward, _omega, radiance = courtyard_sun(c)
    distance = c["sun_distance_m"]
    radius = distance * np.tan(np.radians(c["sun_diameter_deg"]) / 2)
    h, x = c["wall_height_m"], c["wall_x_m"]
    centre = np.array([0.0, c["camera_height_m"], 0.0]) + toward * distance
    return {
        "ground": _rect([0, 0, 0], [100, 0, 0], [0, 0, 100], [0, 1, 0], _diffuse((0.32, 0.28, 0.24),
                                                                               wall_texture(5))),
        "wall_left": _rect([x, h / 2, 4.0], [0, 0, 6.0], [0, h / 2, 0], [-1, 0, 0], _diffuse((0.55, 0.5, 0.45))),
        "wall_back": _rect([0, 1.5, 9.0], [5.0, 0, 0], [0, 1.5, 0], [0, 0, -1], _diffuse((0.6, 0.55, 0.5),
                                                                                       wall_texture(6))),
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [float(v) for v in c["sky_radiance"]]}},
        "sun": {"type": "sphere", "center": [float(v) for v in centre], "radius": float(radius),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [float(v) for v in radiance]}}},
    }


@dataclass
class Frame:
    """Where the project's camera frame lies in a scene's world:
    ``p_scene = origin_m + R (p_ours - (0, h, 0))``; ours has the camera at
    ``(0, h, 0)`` looking along +Z with +Y up (a procedural room: ``R = I``)."""

    origin_m: np.ndarray
    rotation: np.ndarray
    camera_height_m: float

    @classmethod
    def level(cls, camera_height_m: float) -> "Frame":
        return cls(np.array([0.0, camera_height_m, 0.0]), np.eye(3), float(camera_height_m))

    def points_to_scene(self, points_ours) -> np.ndarray:
        offset = np.asarray(points_ours, dtype=np.float64) - np.array([0.0, self.camera_height_m, 0.0])
        return self.origin_m + offset @ self.rotation.T

    def directions_to_scene(self, dirs_ours) -> np.ndarray:
        return np.asarray(dirs_ours, dtype=np.float64) @ self.rotation.T


def camera_sensor(frame: Frame, fov_deg: float, resolution, spp: int) -> dict:
    import mitsuba as mi

    width, height = resolution
    origin = frame.origin_m
    return {"type": "perspective", "fov_axis": "x", "fov": float(fov_deg), "near_clip": 0.01, "far_clip": 1000.0,
            "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(),
                                                       target=(origin + frame.rotation[:, 2]).tolist(),
                                                       up=frame.rotation[:, 1].tolist()),
            "film": {"type": "hdrfilm", "width": int(width), "height": int(height), "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": "multijitter", "sample_count": int(spp)}}


def render_view(shapes: dict, frame: Frame, fov_deg: float, resolution, spp: int, seed: int = 0,
                max_depth: int = 6) -> np.ndarray:
    """HDR linear Rec.709 ``(H, W, 3)`` of the camera's view of ``shapes``."""
    import mitsuba as mi

    from depthlight_usd.render.variant import choose_variant

    choose_variant(log=lambda *_: None)
    scene = mi.load_dict({"type": "scene", "sensor": camera_sensor(frame, fov_deg, resolution, spp),
                          **shapes, "integrator": {"type": "path", "max_depth": max_depth}})
    return np.array(mi.render(scene, spp=spp, seed=seed), dtype=np.float64)[..., :3]


#: a render counts as sharing ``reference``'s random numbers when its pixels' median relative difference
#: from the reference is below this (the paths that never meet what was added are the same paths).
#: Measured, eval room 1 with its sphere, 160 px, 64 spp: 0.25 % where they share them (19 % of the pixels
#: bitwise equal), 5.1 % where they do not (2 % equal), the noise level; at 256 spp that is about 2.5 %
SAME_STREAM_REL = 0.01
SAME_STREAM_TRIES = 8


def render_view_like(shapes: dict, frame: Frame, fov_deg: float, resolution, spp: int, reference: np.ndarray,
                     seed: int = 0, max_depth: int = 6) -> tuple:
    """:func:`render_view` of ``shapes`` (the reference's scene with something added: the objects) whose
    noise is the reference's, so their ratio is the added thing's shadow and not noise: ``(image,
    tries)``.

    Why: Mitsuba 3.9.1's ``llvm_ad_rgb`` (Dr.Jit 1.5.0, this AMD EPYC) gives one scene, rendered again
    with the same seed in the same process, other random numbers in about a third of the renders
    (98.6 % of the pixels differ, by the noise level); the suite's true shadow is the ratio of two
    renders, and there it was noise. So the render is repeated (at most ``SAME_STREAM_TRIES``) until
    the median of ``|image - reference| / reference`` (channel mean) is below ``SAME_STREAM_REL``; the
    try nearest the reference is returned otherwise."""
    best = None
    for tries in range(1, SAME_STREAM_TRIES + 1):
        image = render_view(shapes, frame, fov_deg, resolution, spp, seed=seed, max_depth=max_depth)
        difference = float(np.median(np.abs(image - reference).mean(axis=-1)
                                     / np.maximum(np.asarray(reference).mean(axis=-1), 1e-6)))
        if best is None or difference < best[0]:
            best = (difference, image, tries)
        if difference < SAME_STREAM_REL:
            break
    return best[1], best[2]


def render_panorama(shapes: dict, frame: Frame, width_px: int, spp: int, seed: int = 0,
                    max_depth: int = 6) -> tuple:
    """``(radiance (H, W, 3) linear Rec.709, distance_m (H, W))`` at the camera,
    in the project's lat-long mapping; one ray per pixel per sample, jittered
    inside the pixel."""
    import drjit as dr
    import mitsuba as mi

    from depthlight_usd.core import conventions
    from depthlight_usd.render.variant import choose_variant

    choose_variant(log=lambda *_: None)
    scene = mi.load_dict({"type": "scene", **shapes})
    integrator = mi.load_dict({"type": "path", "max_depth": max_depth})
    height_px = width_px // 2
    n = width_px * height_px
    cols, rows = np.meshgrid(np.arange(width_px), np.arange(height_px))
    origin = mi.Point3f(*[np.full(n, c) for c in frame.origin_m])
    rng = np.random.default_rng(seed)
    total = np.zeros((n, 3))
    for k in range(spp):
        u = (cols.ravel() + rng.random(n)) / width_px
        v = (rows.ravel() + rng.random(n)) / height_px
        d = frame.directions_to_scene(conventions.uv_to_direction(u, v))
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(seed * 1000 + k, n)
        ray = mi.Ray3f(origin, mi.Vector3f(d[:, 0], d[:, 1], d[:, 2]))
        value, _, _ = integrator.sample(scene, sampler, ray)
        total += np.array(value, dtype=np.float64).T
    u, v = conventions.pixel_centres_uv(width_px, height_px)
    d = frame.directions_to_scene(conventions.uv_to_direction(u, v).reshape(-1, 3))
    si = scene.ray_intersect(mi.Ray3f(origin, mi.Vector3f(d[:, 0], d[:, 1], d[:, 2])))
    distance = np.where(np.array(si.is_valid()), np.array(si.t), 1000.0)
    dr.eval()
    return (total / spp).reshape(height_px, width_px, 3), distance.reshape(height_px, width_px)


def phone_exposure(hdr_rec709: np.ndarray, key: float = 0.18) -> float:
    """Auto exposure: the image's geometric-mean luminance maps to ``key``
    (the photographic zone-V convention, Reinhard et al. 2002)."""
    from depthlight_usd.core.colour import luminance_rec709

    lum = luminance_rec709(hdr_rec709)
    return float(key / np.exp(np.mean(np.log(np.maximum(lum, 1e-6)))))


def phone_ldr(hdr_rec709: np.ndarray, exposure: float) -> np.ndarray:
    """What a phone stores: ``srgb(clip(exposure x HDR, 0, 1))`` quantised to 8 bits."""
    from depthlight_usd.core.colour import srgb_encode

    return np.round(srgb_encode(np.clip(exposure * hdr_rec709, 0.0, 1.0)) * 255.0) / 255.0


def sphere_usd(path, *, radius_m: float = 0.25, roughness: float = 1.0, diffuse: bool = True,
               colour=(0.8, 0.8, 0.8)):
    """A USD sphere with a UsdPreviewSurface: ``diffuse`` (no specular lobe) or
    glossy plastic of ``roughness``. Returns the path (an object file the
    pipeline inserts)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/probe")
    stage.SetDefaultPrim(root.GetPrim())
    sphere = UsdGeom.Sphere.Define(stage, "/probe/Geom")
    sphere.CreateRadiusAttr(float(radius_m))
    sphere.CreateExtentAttr([Gf.Vec3f(-radius_m), Gf.Vec3f(radius_m)])
    UsdGeom.Scope.Define(stage, "/probe/Looks")  # typed: an untyped parent is a validator failure
    material = UsdShade.Material.Define(stage, "/probe/Looks/Surface")
    shader = UsdShade.Shader.Define(stage, "/probe/Looks/Surface/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, colour)))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    if diffuse:
        shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
        shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(sphere.GetPrim()).Bind(material)
    stage.GetRootLayer().Save()
    return path


def evaluation_objects(folder) -> dict:
    """The inserted objects: name -> (file, scale). A diffuse and a glossy sphere,
    and the Stanford bunny of the samples when it is there."""
    from pathlib import Path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    objects = {"diffuse-sphere": (sphere_usd(folder / "diffuse_sphere.usda"), 1.0),
               "glossy-sphere": (sphere_usd(folder / "glossy_sphere.usda", roughness=0.15, diffuse=False), 1.0)}
    bunny = Path(__file__).resolve().parents[2] / "samples" / "bunny.ply"
    if bunny.is_file():
        objects["bunny"] = (bunny, 2.5)
    return objects
