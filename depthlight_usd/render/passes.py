"""The render passes and the AOVs they make.

Passes (Mitsuba ``path`` integrator, box filter, the same seeds where two
passes are compared, so their noise is correlated):

``lighting``
    Objects lit by the real scene: the emitter (the room, its light) and the
    catchers as the real surfaces the objects rest on
    (:func:`~depthlight_usd.render.mitsuba_scene.catcher_surface_shapes`: a
    table blocks the light from below it and sends the objects the radiance
    the camera sees on it). Both are black emitters, held out from camera
    rays (:class:`ObjectsOnlyIntegrator`: a camera sample whose first hit is
    not an object is 0), so real geometry in front of an object hides it. Gives ``objects.rgb`` (premultiplied: a pixel half
    covered by an object holds half its radiance).
``coverage``
    The same camera samples (same seeds: the same sub-pixel positions) with
    the objects emitting exactly 1 and the room and catchers black, path
    depth 1: the pixel value is the fraction of the pixel's samples whose
    first hit is an object, i.e. ``objects.A = mask.A``, coverage after
    occlusion by real geometry.
``without`` / ``with``
    Catchers and emitter, without and with the objects. In ``with`` camera
    rays start just in front of the first surface of the *without* scene
    (:class:`HoldoutIntegrator`): objects cast shadows and bounce light onto
    the catcher but never hide it from the camera. ``shadow = with /
    without`` per ACEScg channel where ``without`` is well above noise (see
    :func:`shadow_ratio`), 1 elsewhere; ``catcher = with - without``.
``depth``
    ``aov`` integrator ``dd.y:depth``: distance along the camera ray to the
    first surface (objects, catchers or emitter), metres.

The far field (the hybrid emitter's dome, drawn as emissive geometry by
:func:`~depthlight_usd.render.mitsuba_scene.far_shell` so the objects'
light samples it with the rest of the room) is the dome's ``envmap`` in
the two shadow passes: their ratio comes from correlated samples, so the
envmap's extra noise mostly cancels, and the shell's long shadow rays made
those passes 2x slower (the sunlit courtyard, adaptive hybrid, 320 px, 128
spp: without + with 13.5 s against 6.4 s; shadow RMSE 0.0075 against
0.0080, the uniform mesh's 0.19).

``representation="envmap"`` replaces the emissive mesh by the same HDR
panorama as an infinitely distant ``envmap`` (the regular HDRI approach the
DepthLight paper compares against): light without position, and no room
geometry to occlude.

Only what the shot needs is rendered: without objects no pass but depth
runs; lighting and coverage run inside the window where the objects
project, the catcher passes (only when there are catchers) inside the
window where the catchers project (:func:`crop_window`); outside them
``objects`` is 0, ``shadow`` 1, ``catcher`` 0. Depth covers the whole frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from depthlight_usd.core import colour, interrupts, logs
from depthlight_usd.errors import RenderError
from depthlight_usd.render import lights, mitsuba_scene
from depthlight_usd.usd.scene import ShotScene

#: spp per mi.render call at least (and on the scalar variant, always): paces progress lines
CHUNK_SPP = 16
#: pixels x spp of one mi.render call on a JIT variant (llvm, cuda), where each call has a fixed cost
#: (tracing the integrator and launching its kernels: 0.01-0.05 s here) and its wavefront takes memory:
#: a window small enough renders its spp in fewer, larger calls (the demo's lighting pass, 75 x 74 px at
#: 256 spp, kernels cached: 16 calls 1.3-1.4 s, one call 1.1 s); a full 1920 x 1280 frame stays at
#: CHUNK_SPP (39M lanes, what every call was before)
LANES_PER_CALL = 8_000_000
DEPTH_SPP = 4
CROP_PAD_PX = 8
#: ``without`` counts as "well above noise" above this fraction of its mean over catcher pixels
SHADOW_FLOOR_REL = 1e-3
#: ray origin of the ``with`` pass moved to this fraction of the first hit distance (just in front)
HOLDOUT_BACKOFF = 1e-4
#: a camera ray's object hit counts as first when nearer than the real geometry's by this fraction
#: (the same triangles in two scenes' BVHs give the same distance to float rounding, ~1e-7 relative)
OBJECT_FIRST_REL = 1e-5

_registered = {}


def register_holdout():
    """Register the ``depthlight_holdout`` integrator (once per variant)."""
    import mitsuba as mi

    if _registered.get(mi.variant()):
        return

    class HoldoutIntegrator(mi.SamplingIntegrator):
        """Wraps a ``path`` integrator: each camera ray first meets
        ``self.primary`` (a scene without the objects); its origin moves to
        just in front of that hit before the wrapped integrator runs, so
        objects never hide what is behind them from the camera but still
        cast shadows and bounce light."""

        def __init__(self, props):
            super().__init__(props)
            self.inner = props["inner"]
            self.primary = None

        def sample(self, scene, sampler, ray, medium=None, active=True):
            import drjit as dr

            si = self.primary.ray_intersect(mi.Ray3f(ray), active)
            t = dr.select(si.is_valid(), si.t * (1.0 - HOLDOUT_BACKOFF), 0.0)
            moved = mi.RayDifferential3f(ray)
            moved.o = ray(t)
            return self.inner.sample(scene, sampler, moved, medium, active)

        def aov_names(self):
            return []

        def to_string(self):
            return "DepthLightHoldout[]"

    class ObjectsOnlyIntegrator(mi.SamplingIntegrator):
        """Wraps a ``path`` integrator: a camera ray whose first hit in the
        scene is nearer than its first hit in ``self.room`` (the real
        geometry alone: the emitter mesh and the catchers' surfaces) is an
        object's and is traced; any other gives 0. Mitsuba's ``hide_emitters``
        alone lets camera rays pass *through* the emitters they hide (objects
        behind real geometry would show); the real geometry stays in the
        scene, so it still lights, shadows and reflects into the objects."""

        def __init__(self, props):
            super().__init__(props)
            self.inner = props["inner"]
            self.room = None

        def sample(self, scene, sampler, ray, medium=None, active=True):
            import drjit as dr

            first = scene.ray_intersect(mi.Ray3f(ray), active)
            room = self.room.ray_intersect(mi.Ray3f(ray), active)
            # dr.select, not ~: in scalar variants the masks are Python bools
            on_object = first.is_valid() & dr.select(room.is_valid(), first.t < room.t * (1.0 - OBJECT_FIRST_REL), True)
            spec, valid, aovs = self.inner.sample(scene, sampler, ray, medium, active & on_object)
            return dr.select(on_object, spec, 0.0), valid, aovs

        def aov_names(self):
            return []

        def to_string(self):
            return "DepthLightObjectsOnly[]"

    mi.register_integrator("depthlight_holdout", lambda props: HoldoutIntegrator(props))
    mi.register_integrator("depthlight_objects_only", lambda props: ObjectsOnlyIntegrator(props))
    _registered[mi.variant()] = True


@dataclass
class RenderResult:
    """AOVs (full frame, ACEScg / metres) and how they were made."""

    aovs: dict
    crop: tuple | None
    #: the pixel window each group of passes ran in, set by the passes themselves (``objects``: lighting and
    #: coverage; ``catchers``: the shadow passes), None for a group that did not run
    windows: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    sampling: str = ""
    sampler: str = ""
    variant: str = ""
    notes: list = field(default_factory=list)


def project_points(camera, points_world, resolution):
    """Pixel coordinates ``(N, 2)`` (x right, y down, pixel units) and
    ``in_front`` flags of world points, through ``worldToNDC``."""
    width, height = resolution
    h = np.concatenate([points_world, np.ones((len(points_world), 1))], axis=1) @ camera.world_to_ndc
    w = h[:, 3]
    in_front = w > 1e-9
    ndc = h[:, :2] / np.where(in_front, w, 1.0)[:, None]
    px = np.stack([(ndc[:, 0] + 1.0) * 0.5 * width, (1.0 - ndc[:, 1]) * 0.5 * height], axis=1)
    return px, in_front


def crop_window(shot: ShotScene, pad_px: int = CROP_PAD_PX, parts=("objects", "catchers")):
    """``(x0, y0, x1, y1)`` pixel window holding every object and catcher
    (bounding-box corners projected, padded), the full frame when a corner is
    behind the camera, or None when nothing is in view or there is no object.
    ``parts`` chooses the boxes: ``("objects",)`` is where the lighting and
    coverage passes can be non-zero, ``("catchers",)`` where the shadow passes
    can differ from 1 and 0."""
    width, height = shot.resolution
    corners = []
    bounds = shot.object_bounds()
    if bounds is None:
        return None
    boxes = ([bounds] if "objects" in parts else []) + (
        [np.array([c.points.min(axis=0), c.points.max(axis=0)]) for c in shot.catchers] if "catchers" in parts else [])
    if not boxes:
        return None
    for box in boxes:
        corners += [[box[i][0], box[j][1], box[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    px, in_front = project_points(shot.camera, np.array(corners, dtype=np.float64), shot.resolution)
    if not in_front.all():
        return (0, 0, width, height)
    x0, y0 = np.floor(px.min(axis=0)) - pad_px
    x1, y1 = np.ceil(px.max(axis=0)) + pad_px
    x0, y0 = int(max(0, x0)), int(max(0, y0))
    x1, y1 = int(min(width, x1)), int(min(height, y1))
    return None if x1 <= x0 or y1 <= y0 else (x0, y0, x1, y1)


def chunk_spp(window, spp: int, jit: bool) -> int:
    """spp per ``mi.render`` call in ``window`` ``(x0, y0, x1, y1)``:
    ``CHUNK_SPP`` on the scalar variant, else as many as fit
    ``LANES_PER_CALL`` lanes, never fewer than ``CHUNK_SPP`` nor more than
    ``spp``."""
    x0, y0, x1, y1 = window
    lanes = LANES_PER_CALL // max((x1 - x0) * (y1 - y0), 1) if jit else CHUNK_SPP
    return int(min(spp, max(CHUNK_SPP, lanes)))


def _render_chunks(scene, integrator, spp: int, seed: int, label: str, log, chunk_spp: int):
    import mitsuba as mi

    total, done, start = None, 0, time.perf_counter()
    chunk_index = 0
    while done < spp:
        n = min(chunk_spp, spp - done)
        img = np.array(mi.render(scene, integrator=integrator, spp=n, seed=seed * 100003 + chunk_index),
                       dtype=np.float64)[..., :3]
        total = img * n if total is None else total + img * n
        done += n
        chunk_index += 1
        if spp > chunk_spp:
            log(f"[   render] {label}: {done}/{spp} spp ({time.perf_counter() - start:.1f} s)")
    return total / spp, time.perf_counter() - start


def shadow_ratio(with_acescg, without_acescg, floor_rel: float = SHADOW_FLOOR_REL):
    """``with / without`` per channel where ``without`` exceeds
    ``floor_rel`` x its mean over the pixels that see a catcher; else the
    luminance ratio where luminance does; else 1. Never NaN."""
    y_without = colour.luminance_acescg(without_acescg)
    seen = y_without > 0
    if not seen.any():
        return np.ones_like(with_acescg)
    floor_y = floor_rel * float(y_without[seen].mean())
    floor_c = floor_rel * np.maximum(without_acescg[seen].mean(axis=0), 1e-30)
    y_with = colour.luminance_acescg(with_acescg)
    lum_ratio = np.where(y_without > floor_y, y_with / np.where(y_without > floor_y, y_without, 1.0), 1.0)
    ok = without_acescg > floor_c
    ratio = np.where(ok, with_acescg / np.where(ok, without_acescg, 1.0), lum_ratio[..., None])
    return np.nan_to_num(ratio, nan=1.0, posinf=1.0, neginf=1.0)


def _check_choices(shot: ShotScene, sampling, sampler, representation, result: RenderResult) -> None:
    """Resolve the light-sampling method, pixel sampler and light
    representation into ``result`` (unknown names: RenderError)."""
    result.sampling, note = lights.resolve(sampling)
    if note:
        result.notes.append(note)
    if sampler is not None and sampler not in mitsuba_scene.PIXEL_SAMPLERS:
        raise RenderError(f"unknown pixel sampler {sampler!r}: use one of {', '.join(mitsuba_scene.PIXEL_SAMPLERS)}")
    result.sampler = sampler or mitsuba_scene.PIXEL_SAMPLERS[0]
    if representation not in mitsuba_scene.LIGHT_REPRESENTATIONS:
        raise RenderError(f"unknown light representation {representation!r}: use one of "
                          f"{', '.join(mitsuba_scene.LIGHT_REPRESENTATIONS)}")
    if representation == "envmap":
        result.notes.append("light: the HDR panorama as an infinitely distant environment (baseline)")
    if not shot.objects:
        result.notes.append("no objects under /World/Objects: objects.A = 0, shadow = 1 everywhere")


def _object_passes(shapes: dict, sensor: dict, spp: int, seed: int, path, log, aovs: dict, window, result,
                   chunk: int) -> None:
    """Lighting (objects lit by the room and the catchers' surfaces) and coverage
    (first hits on the objects, radiance 1) into ``aovs`` inside ``window``."""
    import mitsuba as mi

    x0, y0, x1, y1 = result.windows["objects"] = window
    lit = mitsuba_scene.build_scene(sensor, {**shapes["emitters"], **shapes["surfaces"], **shapes["objects"]})
    integrator = path
    real = {**shapes["occluders"], **shapes["surfaces"]}
    if real:  # camera samples that meet the room or a catcher first are 0 (and hide what is behind)
        integrator = mi.load_dict({"type": "depthlight_objects_only", "inner": path})
        integrator.room = mitsuba_scene.build_scene(sensor, real)
    rgb, result.seconds["lighting"] = _render_chunks(lit, integrator, spp, seed, "lighting", log, chunk)
    cover_scene = mitsuba_scene.build_scene(sensor, {**shapes["occluders"], **shapes["catchers"],
                                                     **shapes["coverage"]})
    first_hit = mi.load_dict({"type": "path", "max_depth": 1, "hide_emitters": False})
    cover, result.seconds["coverage"] = _render_chunks(cover_scene, first_hit, spp, seed, "coverage", log, chunk)
    alpha = np.clip(cover[..., 0], 0.0, 1.0)
    aovs["objects"][y0:y1, x0:x1, :3] = colour.rec709_to_acescg(rgb)
    aovs["objects"][y0:y1, x0:x1, 3] = alpha
    aovs["mask"][y0:y1, x0:x1, 0] = alpha


def _catcher_passes(shapes: dict, sensor: dict, spp: int, seed: int, path, log, aovs: dict, window, result,
                    chunk: int) -> None:
    """The catchers rendered without and with the objects (the "with" pass
    through the holdout integrator, so the objects themselves are not in it):
    ``shadow = with / without`` and ``catcher = with - without``."""
    import mitsuba as mi

    x0, y0, x1, y1 = result.windows["catchers"] = window
    room = {**shapes["shadow_emitters"], **shapes["catchers"]}
    without_scene = mitsuba_scene.build_scene(sensor, room)
    without, result.seconds["without"] = _render_chunks(without_scene, path, spp, seed, "shadow without", log, chunk)
    with_scene = mitsuba_scene.build_scene(sensor, {**room, **shapes["objects"]})
    holdout = mi.load_dict({"type": "depthlight_holdout", "inner": path})
    holdout.primary = without_scene
    with_, result.seconds["with"] = _render_chunks(with_scene, holdout, spp, seed, "shadow with", log, chunk)
    with_ap1, without_ap1 = colour.rec709_to_acescg(with_), colour.rec709_to_acescg(without)
    aovs["shadow"][y0:y1, x0:x1] = shadow_ratio(with_ap1, without_ap1)
    aovs["catcher"][y0:y1, x0:x1] = with_ap1 - without_ap1


def _depth_pass(shot: ShotScene, shapes: dict, seed: int) -> np.ndarray:
    """Distance from the camera of the first hit (objects, catchers, room), metres."""
    import mitsuba as mi

    depth_sensor = mitsuba_scene.sensor_dict(shot.camera, shot.resolution, DEPTH_SPP)
    depth_scene = mitsuba_scene.build_scene(depth_sensor, {**shapes["occluders"], **shapes["objects"],
                                                           **shapes["catchers"]})
    depth_integrator = mi.load_dict({"type": "aov", "aovs": "dd.y:depth"})
    depth_img = np.array(mi.render(depth_scene, integrator=depth_integrator, spp=DEPTH_SPP, seed=seed), dtype=np.float64)
    return depth_img[..., -1:]


def render_passes(shot: ShotScene, *, spp: int | None = None, max_depth: int | None = None,
                  sampling: str | None = None, sampler: str | None = None, seed: int = 0, crop: bool = True,
                  representation: str = "mesh", log=logs.info) -> RenderResult:
    """Render every pass of a described shot; see the module docstring. The
    process's signal actions are as before afterwards (Mitsuba changes
    SIGINT's flags: :func:`~depthlight_usd.core.interrupts.signal_actions_kept`)."""
    with interrupts.signal_actions_kept():
        return _render_passes(shot, spp=spp, max_depth=max_depth, sampling=sampling, sampler=sampler, seed=seed,
                              crop=crop, representation=representation, log=log)


def _render_passes(shot, *, spp, max_depth, sampling, sampler, seed, crop, representation, log) -> RenderResult:
    import mitsuba as mi

    register_holdout()
    spp = int(spp or shot.spp)
    max_depth = int(max_depth or shot.max_depth)
    if spp < 1 or max_depth < 1:
        raise RenderError(f"spp ({spp}) and max depth ({max_depth}) must be at least 1")
    width, height = shot.resolution
    result = RenderResult(aovs={}, crop=None, variant=mi.variant(), notes=list(shot.notes))
    t0 = time.perf_counter()
    _check_choices(shot, sampling, sampler, representation, result)
    full = (0, 0, width, height) if shot.objects else None
    window = crop_window(shot) if crop else full
    result.crop = window
    # each pass only where its AOVs can differ from their fill: objects 0, shadow 1, catcher 0
    object_window = crop_window(shot, parts=("objects",)) if crop else full
    catcher_window = None if not shot.catchers else crop_window(shot, parts=("catchers",)) if crop else full
    result.windows = {"objects": None, "catchers": None}
    occluders = mitsuba_scene.occluder_shapes(shot, representation)  # the room's mesh, built once
    shapes = {"objects": mitsuba_scene.object_shapes(shot), "coverage": mitsuba_scene.object_shapes(shot, coverage=True),
              "catchers": mitsuba_scene.catcher_shapes(shot), "surfaces": mitsuba_scene.catcher_surface_shapes(shot, representation),
              "occluders": occluders,
              "emitters": mitsuba_scene.emitter_shapes(shot, occluders, sampling, representation=representation)}
    shapes["shadow_emitters"] = shapes["emitters"]
    if shot.catchers and representation == "mesh" and shot.emitter is not None and mitsuba_scene.far_shell(shot) is not None:
        # the shadow passes light the catchers with the far field as the dome's envmap (module docstring)
        shapes["shadow_emitters"] = mitsuba_scene.emitter_shapes(
            shot, mitsuba_scene.occluder_shapes(shot, representation, shell=False), sampling,
            representation=representation, shell=False)
    result.seconds["scene"] = time.perf_counter() - t0
    aovs = {
        "objects": np.zeros((height, width, 4)),
        "shadow": np.ones((height, width, 3)),
        "catcher": np.zeros((height, width, 3)),
        "mask": np.zeros((height, width, 1)),
    }
    path = mi.load_dict({"type": "path", "max_depth": max_depth, "hide_emitters": True})
    jit = not mi.variant().startswith("scalar")

    def sensor_and_chunk(window):
        chunk = chunk_spp(window, spp, jit)
        return mitsuba_scene.sensor_dict(shot.camera, shot.resolution, chunk, crop=window, sampler=sampler), chunk

    if object_window is not None:
        sensor, chunk = sensor_and_chunk(object_window)
        _object_passes(shapes, sensor, spp, seed, path, log, aovs, object_window, result, chunk)
    if shot.objects and not shot.catchers:
        result.notes.append("no shadow catchers: shadow = 1, catcher = 0")
    if catcher_window is not None:
        sensor, chunk = sensor_and_chunk(catcher_window)
        _catcher_passes(shapes, sensor, spp, seed, path, log, aovs, catcher_window, result, chunk)
    t = time.perf_counter()
    aovs["depth"] = _depth_pass(shot, shapes, seed)
    result.seconds["depth"] = time.perf_counter() - t
    for name, arr in aovs.items():
        if not np.isfinite(arr).all():
            raise RenderError(f"the {name} AOV has NaN/Inf values ({mi.variant()}); report this shot")
    result.aovs = {k: v.astype(np.float32) for k, v in aovs.items()}
    result.seconds["total"] = time.perf_counter() - t0
    return result
