"""The shot description as Mitsuba 3 scenes, one per render pass.

Built as Python dicts and ``mi.Mesh`` objects (no XML). Call only after
:func:`depthlight_usd.render.variant.choose_variant`.

Camera
    ``perspective`` sensor, ``fov_axis = "x"`` from the USD horizontal
    aperture and focal length, clipping range as near/far clip, box pixel
    filter (so premultiplied colour and coverage use the same footprint).
    Mitsuba's camera looks down its local +Z with local +X to the image's
    left; USD's looks down -Z with +X to the right, hence
    ``to_world = M_usd^T @ diag(-1, 1, -1, 1)``.
Emitter
    One mesh with a black diffuse BSDF (it absorbs: the real scene's
    reflection is already in its radiance) and an ``area`` emitter whose
    radiance is the bitmap texture (linear Rec.709, ``raw``, bilinear,
    clamped), sampled as :mod:`~depthlight_usd.render.lights` says. Area
    lights emit on the front side: the emitter's faces point at the camera.
Objects / catchers
    ``diffuse``, ``roughplastic`` or ``roughconductor`` (``alpha =
    roughness^2``, floored at 1e-3) wrapped in ``twosided`` (assets often have
    inconsistent winding), ``mask`` for opacity < 1.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.render import lights
from depthlight_usd.usd.scene import MeshData, ShotScene, SphereData

MIN_ALPHA = 1e-3
#: Mitsuba pixel samplers offered. ``multijitter`` (default): correlated multi-jittered
#: samples, stratified in every 2-D dimension pair (Kensler 2013, "Correlated
#: Multi-Jittered Sampling", Pixar TM 13-01), which lowers the noise of smooth,
#: well importance-sampled integrands at equal spp; ``independent``: i.i.d. uniform samples.
PIXEL_SAMPLERS = ("multijitter", "independent")
FLIP_XZ = np.diag([-1.0, 1.0, -1.0, 1.0])


def sensor_to_world(camera) -> np.ndarray:
    """4x4 column-vector Mitsuba ``to_world`` of a USD camera."""
    return camera.to_world_usd.T @ FLIP_XZ


def sensor_dict(camera, resolution, spp: int, crop=None, sampler: str | None = None) -> dict:
    import mitsuba as mi

    width, height = resolution
    film = {"type": "hdrfilm", "width": int(width), "height": int(height), "rfilter": {"type": "box"},
            "pixel_format": "rgb", "component_format": "float32"}
    if crop is not None:
        x0, y0, x1, y1 = crop
        film.update(crop_offset_x=int(x0), crop_offset_y=int(y0), crop_width=int(x1 - x0), crop_height=int(y1 - y0))
    return {"type": "perspective", "fov_axis": "x", "fov": float(camera.fov_x_deg),
            "near_clip": float(camera.near_m), "far_clip": float(camera.far_m),
            "to_world": mi.ScalarTransform4f(sensor_to_world(camera).tolist()),
            "film": film, "sampler": {"type": sampler or PIXEL_SAMPLERS[0], "sample_count": int(spp)}}


def _texture(value):
    import mitsuba as mi

    if isinstance(value, np.ndarray) and value.ndim == 3:
        return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(value, dtype=np.float32)), "raw": True,
                "filter_type": "bilinear", "wrap_mode": "repeat"}
    return {"type": "rgb", "value": [float(x) for x in np.asarray(value, dtype=float).reshape(3)]}


def bsdf_dict(material) -> dict:
    """The Mitsuba BSDF of a :class:`~depthlight_usd.render.scene.Material`."""
    alpha = max(material.roughness ** 2, MIN_ALPHA)
    if material.kind == "conductor":
        inner = {"type": "roughconductor", "material": "none", "alpha": alpha,
                 "specular_reflectance": _texture(material.base)}
    elif material.kind == "plastic":
        inner = {"type": "roughplastic", "alpha": alpha, "int_ior": float(material.ior), "nonlinear": False,
                 "diffuse_reflectance": _texture(material.base)}
    else:
        inner = {"type": "diffuse", "reflectance": _texture(material.base)}
    bsdf = {"type": "twosided", "bsdf": inner}
    if material.opacity < 1.0:
        bsdf = {"type": "mask", "opacity": {"type": "rgb", "value": [material.opacity] * 3}, "bsdf": bsdf}
    return bsdf


BLACK = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}


def make_mesh(name: str, points, faces, uv=None, normals=None, *, bsdf=None, emitter=None):
    """An ``mi.Mesh`` from numpy arrays (only the vertices ``faces`` use)."""
    import mitsuba as mi

    used, local = np.unique(np.asarray(faces, dtype=np.int64), return_inverse=True)
    local = local.reshape(-1, 3)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf or BLACK)
    if emitter is not None:
        props["emitter"] = emitter if not isinstance(emitter, dict) else mi.load_dict(emitter)
    mesh = mi.Mesh(name, len(used), len(local), props, has_vertex_normals=normals is not None,
                   has_vertex_texcoords=uv is not None)
    params = mi.traverse(mesh)

    def buffer(key, values):  # the buffer type of this variant (dynamic arrays also in scalar_rgb)
        params[key] = type(params[key])(np.ascontiguousarray(values).ravel())

    buffer("vertex_positions", np.asarray(points, np.float32)[used])
    buffer("faces", local.astype(np.uint32))
    if uv is not None:
        buffer("vertex_texcoords", np.asarray(uv, np.float32)[used])
    if normals is not None:
        buffer("vertex_normals", np.asarray(normals, np.float32)[used])
    params.update()
    return mesh


def object_shapes(shot: ShotScene, *, coverage: bool = False) -> dict:
    """Mitsuba shapes of the objects; ``coverage``: black, emitting radiance 1
    (the coverage pass: a first hit on an object returns exactly 1)."""
    shapes = {}
    for i, obj in enumerate(shot.objects):
        bsdf = BLACK if coverage else bsdf_dict(obj.material)
        emission = (1.0, 1.0, 1.0) if coverage else obj.material.emission
        emitter = None if emission is None else {"type": "area", "radiance": _texture(emission)}
        if isinstance(obj, SphereData):
            shape = {"type": "sphere", "center": [float(x) for x in obj.centre], "radius": float(obj.radius),
                     "bsdf": bsdf}
            if emitter is not None:
                shape["emitter"] = emitter
            shapes[f"object_{i}"] = shape
        else:
            shapes[f"object_{i}"] = make_mesh(f"object_{i}", obj.points, obj.faces, obj.uv, obj.normals, bsdf=bsdf,
                                              emitter=emitter)
    return shapes


def catcher_shapes(shot: ShotScene) -> dict:
    return {f"catcher_{i}": make_mesh(f"catcher_{i}", c.points, c.faces, None, None,
                                      bsdf={"type": "diffuse", "reflectance": _texture(c.material.base)})
            for i, c in enumerate(shot.catchers)}


#: how the room's light is represented: ``mesh`` (DepthLight: the emissive mesh at its depth, and the same
#: panorama at infinity behind it, seen only through the mesh's holes), ``mesh-only`` (the mesh alone: a
#: hole is black, the paper's representation), ``envmap`` (the same HDR panorama infinitely far: the
#: regular HDRI approach, a baseline)
LIGHT_REPRESENTATIONS = ("mesh", "mesh-only", "envmap")
#: share of light samples the far field behind the mesh's holes gets (the mesh takes the rest): a
#: one-viewpoint mesh seen from the objects has holes where the camera saw past a depth edge (15-35 %
#: of the sphere from objects 5-10 m into the modern-hall scene); light through them is mostly
#: occluded from the samples' point of view, so it gets few samples
FAR_FIELD_SAMPLING_WEIGHT = 0.15


def occluder_shapes(shot: ShotScene, representation: str = "mesh") -> dict:
    """The emitter mesh as a black occluder with its uv (the room's geometry
    without its light; also the uv parameterization light sampling needs).
    None for ``envmap``: there is no room geometry."""
    if shot.emitter is None or representation == "envmap":
        return {}
    mesh: MeshData = shot.emitter.mesh
    return {"emitter_occluder": make_mesh("emitter_occluder", mesh.points, mesh.faces, mesh.uv)}


def emitter_shapes(shot: ShotScene, occluders: dict, sampling: str | None = None, *,
                   representation: str = "mesh") -> dict:
    """The emitter mesh with its area light (radiance texture sampled as
    ``sampling`` says, see :mod:`depthlight_usd.render.lights`, which reads the
    geometry of ``occluders``, from :func:`occluder_shapes`).
    ``representation="mesh"`` adds the same panorama at infinity, which only
    rays leaving through the mesh's holes reach; ``"mesh-only"`` leaves the
    holes black; ``"envmap"``: the HDR panorama as an infinitely distant
    ``envmap`` instead (nothing occludes: there is no room geometry)."""
    import mitsuba as mi

    if shot.emitter is None:
        return {}
    # Mitsuba's envmap lat-long mapping is ours (docs/conventions.md) with the identity to_world:
    # checked against the emissive mesh 1 km away (tests/test_render_physics.py)
    environment = {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(shot.emitter.radiance_rec709,
                                                                              dtype=np.float32))}
    if representation == "envmap":
        return {"environment": environment}
    mesh: MeshData = shot.emitter.mesh
    bitmap = mi.load_dict({**_texture(shot.emitter.radiance_rec709), "wrap_mode": "clamp"})
    radiance = lights.radiance_texture(bitmap, shot, occluders["emitter_occluder"], sampling)
    emitter = mi.load_dict({"type": "area", "radiance": radiance})
    shapes = {"emitter": make_mesh("emitter", mesh.points, mesh.faces, mesh.uv, emitter=emitter)}
    if representation == "mesh":
        shapes["far_field"] = {**environment, "sampling_weight": FAR_FIELD_SAMPLING_WEIGHT}
    return shapes


def build_scene(sensor: dict, shapes: dict):
    """A Mitsuba scene of a sensor dict and shapes (shape objects may be shared between scenes)."""
    import mitsuba as mi

    return mi.load_dict({"type": "scene", "sensor": sensor, **shapes})
