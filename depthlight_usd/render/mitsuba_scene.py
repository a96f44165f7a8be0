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
Objects
    The ``UsdPreviewSurface`` as a Principled-style layered BSDF (the
    UsdPreviewSurface specification's diffuse + one GGX lobe, as Blender's
    importer makes of it): metallic continuous, the specular workflow's F0,
    ``ior``, see :func:`bsdf_dict`; wrapped in ``twosided`` (assets often
    have inconsistent winding), ``mask`` for opacity < 1.
Catchers
    In the shadow passes: Lambertian receivers of ``depthlight:albedo``
    (:func:`catcher_shapes`). Where objects are lit: the real surface itself,
    black and emitting what the camera sees on it
    (:func:`catcher_surface_shapes`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from depthlight_usd.core import colour, conventions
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


def _factor_texture(value):
    """A texture of any non-negative RGB values: ``rgb`` textures in a reflectance slot refuse
    values above 1, so constants become a raw 1x1 bitmap; arrays go through :func:`_texture`."""
    import mitsuba as mi

    array = np.asarray(value, dtype=np.float32)
    if array.ndim == 3:
        return _texture(array)
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(array.reshape(1, 1, 3))), "raw": True,
            "filter_type": "nearest"}


#: conductor F0 kept below 1 so that its Fresnel index stays finite (eta = 1999)
MAX_CONDUCTOR_F0 = 0.998
#: share of a layered BSDF's samples never below this for either component
MIN_COMPONENT_SHARE = 0.02


#: Gauss-Legendre nodes over cos(theta_o) and midpoint cells per axis of the half-vector grid of
#: :func:`dielectric_specular_albedo`: 0.1 % agreement with Mitsuba's own sampling of the lobe (a test)
ALBEDO_MU_NODES = 32
ALBEDO_GRID = 96


@lru_cache(maxsize=256)
def dielectric_specular_albedo(alpha: float, ior: float) -> float:
    r"""Hemispherical albedo of a GGX dielectric reflection lobe, cosine-weighted over view directions.

    .. math::

        E(\mu_o) = \int_{H^2} \frac{F(\omega_o \cdot h)\, D(h)\, G_1(\omega_i) G_1(\omega_o)}{4 \mu_o}
                   \, d\omega_i, \qquad \bar E = 2 \int_0^1 E(\mu)\, \mu\, d\mu

    with Trowbridge-Reitz (GGX) ``D`` of ``alpha``, the separable Smith
    ``G1(w) = 2 / (1 + sqrt(1 + alpha^2 tan^2 theta))`` and the unpolarised
    Fresnel reflectance ``F`` of a dielectric of relative index ``ior``: the
    lobe Mitsuba's ``roughconductor`` with ``eta = ior, k = 0`` evaluates
    (Walter et al. 2007, "Microfacet models for refraction through rough
    surfaces", EGSR, doi:10.2312/EGWR/EGSR07/195-206). ``E(mu_o)`` is
    integrated over half vectors drawn from ``D(h) cos(theta_h)`` on a
    midpoint grid (estimator ``F G |w_o.h| / (mu_o mu_h)``), the mean over
    ``mu`` by Gauss-Legendre quadrature.
    """
    mu_nodes, mu_weights = np.polynomial.legendre.leggauss(ALBEDO_MU_NODES)
    mu_o = 0.5 * (mu_nodes + 1.0)                                  # (M,) in (0, 1)
    cells = (np.arange(ALBEDO_GRID) + 0.5) / ALBEDO_GRID
    u1, u2 = np.meshgrid(cells, cells, indexing="ij")
    tan2_h = alpha * alpha * u1 / (1.0 - u1)                       # D(h) cos(theta_h) sampling
    cos_h = 1.0 / np.sqrt(1.0 + tan2_h)
    sin_h = np.sqrt(1.0 - cos_h ** 2)
    phi = 2.0 * np.pi * u2
    h = np.stack([sin_h * np.cos(phi), sin_h * np.sin(phi), cos_h], axis=-1).reshape(-1, 3)
    w_o = np.stack([np.sqrt(1.0 - mu_o ** 2), np.zeros_like(mu_o), mu_o], axis=-1)   # (M, 3)
    o_dot_h = w_o @ h.T                                            # (M, N)
    w_i_z = 2.0 * o_dot_h * h[:, 2][None, :] - mu_o[:, None]       # reflect w_o about h

    def smith_g1(cos_theta):
        cos2 = np.clip(cos_theta, 1e-12, 1.0) ** 2
        return 2.0 / (1.0 + np.sqrt(1.0 + alpha * alpha * (1.0 - cos2) / cos2))

    c = np.abs(o_dot_h)                                            # Fresnel of a dielectric, eta = ior
    g = np.sqrt(np.maximum(ior * ior - 1.0 + c * c, 0.0))
    fresnel = 0.5 * ((g - c) / (g + c)) ** 2 * (1.0 + ((c * (g + c) - 1.0) / (c * (g - c) + 1.0)) ** 2)
    valid = (o_dot_h > 0) & (w_i_z > 0)
    value = np.where(valid, fresnel * smith_g1(w_i_z) * smith_g1(mu_o[:, None]) * c
                     / (mu_o[:, None] * h[:, 2][None, :]), 0.0)
    albedo = value.mean(axis=1)                                    # E(mu_o)
    return float(np.sum(0.5 * mu_weights * albedo * 2.0 * mu_o))


def _f0_to_eta(f0):
    """Relative index of a dielectric whose normal-incidence Fresnel reflectance is ``f0``:
    ``eta = (1 + sqrt(F0)) / (1 - sqrt(F0))`` (inverse of ``F0 = ((eta - 1) / (eta + 1))^2``)."""
    root = np.sqrt(np.clip(np.asarray(f0, dtype=np.float64), 0.0, MAX_CONDUCTOR_F0))
    return (1.0 + root) / (1.0 - root)


def _coat_over_diffuse(base, eta_rgb, alpha: float) -> dict:
    """A GGX dielectric reflection of relative index ``eta_rgb`` (per channel) over a Lambertian ``base``
    that gets the light the coat does not reflect: ``f = f_spec + base (1 - E_spec) / pi``, ``E_spec``
    the coat's cosine-weighted albedo per channel (:func:`dielectric_specular_albedo`), so a white base
    conserves energy. Mitsuba has no sum of BSDFs: ``blendbsdf`` mixes ``(1 - w) f_0 + w f_1``, so the
    components carry ``1 / (1 - w)`` and ``1 / w``; ``w`` is the coat's share of the albedo (the share
    of samples it gets)."""
    eta_rgb = np.broadcast_to(np.asarray(eta_rgb, dtype=np.float64), (3,))
    spec_albedo = np.array([dielectric_specular_albedo(round(alpha, 4), round(float(e), 4)) for e in eta_rgb])
    base_mean = np.asarray(base, dtype=np.float64).reshape(-1, 3).mean(axis=0)
    diffuse_albedo = float(np.mean(base_mean * (1.0 - spec_albedo)))
    w = float(np.clip(np.mean(spec_albedo) / max(np.mean(spec_albedo) + diffuse_albedo, 1e-12), MIN_COMPONENT_SHARE,
                      1.0 - MIN_COMPONENT_SHARE))
    return {"type": "blendbsdf", "weight": w,
            "bsdf_0": {"type": "diffuse", "reflectance": _factor_texture(base * ((1.0 - spec_albedo) / (1.0 - w)))},
            "bsdf_1": {"type": "roughconductor", "distribution": "ggx", "alpha": alpha,
                       "eta": _factor_texture(eta_rgb) if np.ptp(eta_rgb) > 0 else float(eta_rgb[0]), "k": 0.0,
                       "specular_reflectance": _factor_texture(np.full(3, 1.0 / w))}}


def _metal(base, alpha: float) -> dict:
    r"""GGX reflection of F0 = ``base`` per channel, with the light single scattering loses put back.

    The Fresnel curve is a dielectric's of ``eta = (1 + sqrt F0) / (1 - sqrt F0)`` (``roughconductor``,
    k = 0), rising to 1 at grazing like Principled's metallic (Schlick) curve. A single-scattering
    microfacet lobe loses the light that bounces between microfacets before it leaves (12 % of a white
    metal's at roughness 0.5, 20 % at 0.6); Cycles' Principled, as Blender's importer makes it, uses
    multiscatter GGX, which keeps it. The lobe is scaled as in Turquin's compensation,

    .. math:: f = f_{ss} \left(1 + F_0 \frac{1 - \bar E}{\bar E}\right),

    with :math:`\bar E` the cosine-weighted albedo of the lobe at F = 1
    (:func:`dielectric_specular_albedo` at the largest index), so a white metal reflects all the light
    it gets (E. Turquin, "Practical multiple scattering compensation for microfacet models", ILM
    technical report, 2019; Kulla and Conty, "Revisiting physically based shading at Imageworks",
    SIGGRAPH course, 2017). The mean albedo stands for the per-direction one, as in
    :func:`_coat_over_diffuse`.
    """
    white = dielectric_specular_albedo(round(alpha, 4), round(float(_f0_to_eta(MAX_CONDUCTOR_F0)), 4))
    return {"type": "roughconductor", "distribution": "ggx", "alpha": alpha, "eta": _factor_texture(_f0_to_eta(base)),
            "k": 0.0, "specular_reflectance": _factor_texture(1.0 + np.asarray(base) * (1.0 / white - 1.0))}


def bsdf_dict(material) -> dict:
    """The Mitsuba BSDF of a :class:`~depthlight_usd.usd.scene.Material`.

    The UsdPreviewSurface specification's model (OpenUSD, "UsdPreviewSurface
    Specification": a Lambertian diffuse under one GGX specular lobe whose
    Fresnel runs from F0 at normal incidence to F90 at grazing), as far as
    Mitsuba's plugins express it and as Blender's importer reads it (a
    Principled BSDF; B. Burley, "Physically based shading at Disney", 2012,
    and the energy-conserving layering of Blender 4's Principled BSDF), with
    ``alpha = roughness^2`` (floored at 1e-3) and GGX microfacets throughout.
    The specular lobe is ``roughconductor`` with a real index ``eta`` (k = 0):
    the unpolarised dielectric Fresnel of ``eta``, F0 = ((eta - 1) /
    (eta + 1))^2, rising to 1 at grazing.

    Lambertian (specular workflow, ``specularColor`` black)
        ``diffuse`` of ``base``.
    Specular workflow, ``specularColor`` = F0 (edge white)
        The coat of ``eta = (1 + sqrt F0) / (1 - sqrt F0)`` per channel over
        ``base`` (:func:`_coat_over_diffuse`).
    Metallic workflow, ``metallic`` = m
        ``(1 - m) f_dielectric + m f_metal`` (``blendbsdf`` of weight m; the
        specification interpolates F0, F90 and the diffuse, and a Fresnel
        linear in them makes that this mix): ``f_dielectric`` the coat of
        ``eta = ior`` (F0 = 0.04 at 1.5) over ``base``; ``f_metal`` GGX
        reflection of F0 = ``base`` per channel rising to 1 at grazing, like
        Principled's metallic F82 curve (the specification keeps F90 = base),
        the light lost to single scattering put back (:func:`_metal`).
    ``opacity`` < 1
        ``mask`` of that opacity around the whole (Principled's Alpha).
    """
    alpha = max(material.roughness ** 2, MIN_ALPHA)
    base = material.base if isinstance(material.base, np.ndarray) else np.asarray(material.base, dtype=np.float64)
    if material.is_lambertian:
        inner = {"type": "diffuse", "reflectance": _texture(material.base)}
    elif material.specular_f0 is not None:
        inner = _coat_over_diffuse(base, _f0_to_eta(np.asarray(material.specular_f0, dtype=np.float64)), alpha)
    else:
        metal = _metal(base, alpha)
        dielectric = _coat_over_diffuse(base, float(material.ior), alpha)
        m = float(material.metallic)
        inner = dielectric if m <= 0.0 else metal if m >= 1.0 else {
            "type": "blendbsdf", "weight": m, "bsdf_0": dielectric, "bsdf_1": metal}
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
    """The catchers as Lambertian receivers of their albedo (the shadow passes)."""
    return {f"catcher_{i}": make_mesh(f"catcher_{i}", c.points, c.faces, None, None,
                                      bsdf={"type": "diffuse", "reflectance": _texture(c.material.base)})
            for i, c in enumerate(shot.catchers)}


#: rows of sub-triangles (n^2 each) tried in turn for a catcher's triangles: the panorama's uv is
#: interpolated linearly inside a sub-triangle, the projection from the camera is not, so each catcher
#: is split by the first n whose uv stays within CATCHER_UV_TOLERANCE_TEXELS of every point's own direction
#: (1 for the catcher stage's own grids, which meet it already)
CATCHER_SUBDIVISIONS = (1, 2, 4, 8, 16, 32)
CATCHER_UV_TOLERANCE_TEXELS = 0.1
#: no finer split once a catcher has this many sub-triangles (a catcher holding the panorama's pole,
#: straight below the camera, where the lat-long map is singular, never meets the tolerance)
CATCHER_MAX_TRIANGLES = 1 << 16
#: share of light samples each catcher surface gets (the room's mesh has 1); a surface under an object
#: fills much of its lower hemisphere, where BSDF samples find it too
CATCHER_SAMPLING_WEIGHT = 0.25


def subdivide_triangles(tri_points: np.ndarray, n: int) -> np.ndarray:
    """``(T, 3, 3)`` triangles split into ``(T n^2, 3, 3)`` (barycentric grid of ``n`` rows), same winding."""
    a, b, c = (tri_points[:, k, None, None, :] for k in range(3))      # (T, 1, 1, 3)
    corners = []
    for i in range(n):
        for j in range(n - i):
            corners.append(((i, j), (i + 1, j), (i, j + 1)))          # upright
            if j < n - i - 1:
                corners.append(((i + 1, j), (i + 1, j + 1), (i, j + 1)))  # inverted
    ij = np.array(corners, dtype=np.float64) / n                     # (n^2, 3, 2): weights of b and c
    return (a + ij[None, ..., 0:1] * (b - a) + ij[None, ..., 1:2] * (c - a)).reshape(-1, 3, 3)


def seen_from(point_m: np.ndarray, targets_m: np.ndarray, occluder) -> np.ndarray:
    """Whether each of ``targets_m`` ``(N, 3)`` is seen from ``point_m`` past the mesh ``occluder``
    (a shadow ray stopping just short of its target, as :func:`~depthlight_usd.render.lights.emitter_visibility`)."""
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "room": occluder})
    offset = targets_m - point_m
    dist = np.linalg.norm(offset, axis=1)
    dirs = offset / np.maximum(dist, 1e-12)[:, None]
    maxt = np.maximum(dist * (1 - 1e-3) - 1e-4, 0.0)
    if mi.variant().startswith("scalar"):  # one ray at a time
        return np.array([not scene.ray_test(mi.Ray3f(mi.Point3f(*point_m), mi.Vector3f(*d), float(t)))
                         for d, t in zip(dirs, maxt)], dtype=bool)
    ray = mi.Ray3f(mi.Point3f(*[np.full(len(dirs), c) for c in point_m]), mi.Vector3f(dirs[:, 0], dirs[:, 1], dirs[:, 2]))
    ray.maxt = mi.Float(maxt)
    return ~np.array(scene.ray_test(ray), dtype=bool)


def catcher_surface_shapes(shot: ShotScene, representation: str = "mesh") -> dict:
    """The catchers as the real surfaces they stand for, where objects are lit.

    A catcher is the table top or floor under the objects. It **blocks** the
    light from below it (the emitter mesh, built from one viewpoint, may
    hold the floor where the camera saw the table) and sends the objects the
    light the real surface does: its outgoing radiance is what the camera
    sees on it, the emission panorama in the direction of each of its
    points from the panorama's centre (the camera), so the photo's where it
    is seen (a Lambertian surface sends the same radiance every way). So it
    is built like the emitter: a black surface (what it reflects is in its
    radiance already) with an ``area`` emitter of the panorama's texture,
    its triangles split (:data:`CATCHER_SUBDIVISIONS`, until the uv is
    within :data:`CATCHER_UV_TOLERANCE_TEXELS`) and given the panorama's uv
    of their corners (u unwrapped across the seam), turned to
    face the camera, sampled by area. Where a catcher lies on the emitter
    mesh (the floor) it sends what the mesh there does. Its parts the camera
    does not see past the room's mesh (the floor under a real table) are
    left out: the panorama there shows the occluder, and the room's mesh
    holds what is known there. None for ``envmap`` (no room geometry) or without an emitter."""
    import mitsuba as mi

    if shot.emitter is None or representation == "envmap" or not shot.catchers:
        return {}
    centre_m = shot.camera.to_world_usd[3, :3]
    # its own copy of the room's mesh: a mesh that was in a scene since freed breaks Mitsuba's
    # eval_parameterization of it (the light sampling's), so the shared occluder is not used here
    room = make_mesh("catcher_visibility", shot.emitter.mesh.points, shot.emitter.mesh.faces)
    bitmap = mi.load_dict({**_texture(shot.emitter.radiance_rec709), "wrap_mode": "repeat"})
    area_sampled = lights.radiance_texture(bitmap, shot, None, "uniform")
    height_px = shot.emitter.radiance_rec709.shape[0]
    shapes = {}
    for i, catcher in enumerate(shot.catchers):
        for n in CATCHER_SUBDIVISIONS:
            tri = subdivide_triangles(catcher.points[catcher.faces], n)
            error = conventions.uv_interpolation_error_texels(tri, centre_m, height_px).max()
            if error <= CATCHER_UV_TOLERANCE_TEXELS or 4 * len(tri) > CATCHER_MAX_TRIANGLES:
                break
        tri = tri[seen_from(centre_m, tri.mean(axis=1), room)]
        if len(tri) == 0:
            continue
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        away = (normal * (centre_m - tri.mean(axis=1))).sum(axis=1) < 0
        tri[away] = tri[away][:, [0, 2, 1]]
        u, v = conventions.triangle_uv(tri, centre_m)  # u unwrapped across u = 0/1
        points = tri.reshape(-1, 3)
        faces = np.arange(len(points)).reshape(-1, 3)
        emitter = mi.load_dict({"type": "area", "radiance": area_sampled, "sampling_weight": CATCHER_SAMPLING_WEIGHT})
        shapes[f"surface_{i}"] = make_mesh(f"surface_{i}", points, faces, np.stack([u, v], axis=-1).reshape(-1, 2),
                                           emitter=emitter)
    return shapes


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


#: distance from the camera of the far field's shell (the hybrid emitter's dome as geometry): 10 km is at
#: infinity for objects metres away (0.02 degrees of parallax 3 m from the camera)
FAR_SHELL_M = 1.0e4
#: lat-long cells (rows; twice as many columns) of the far field's shell: 1.4 degrees, at most 33k triangles for a
#: hemisphere (256 rows made the shell 4x the adaptive mesh and its render slower than the uniform one)
FAR_SHELL_ROWS = 128


def far_shell(shot: ShotScene, rows: int = FAR_SHELL_ROWS):
    """The dome as emissive geometry where the emitter mesh leaves the texture's uv free, when the
    dome is the emitter's own texture at infinity (DepthLight's hybrid far field): ``(points, faces,
    uv)`` of a lat-long shell :data:`FAR_SHELL_M` from the camera, one quad per free cell, or None.

    Why: Mitsuba's ``envmap`` samples its whole texture by luminance, the parts the mesh hides too
    (a sunlit ground under a sky), and takes one environment per scene: on the sunlit courtyard
    (preview, 160 px, 64 spp) the dome as an envmap made the objects' noise 1.8x the all-mesh
    shot's (RMS 0.020 against 0.011, means within 0.3 %). As part of the emitter mesh the far
    field is sampled like the rest of it (:mod:`~depthlight_usd.render.lights`). A cell is free
    when no mesh triangle's uv bounding box touches it (conservative, so the shell and the mesh
    never share a uv, which area-light sampling needs one-to-one), and none is kept around a
    distant light's direction (the shell would shadow it); what falls between them is the far
    field behind the holes (:func:`infinite_lights`)."""
    dome, emitter = shot.dome, shot.emitter
    if (dome is None or emitter is None or dome.radiance_rec709.shape != emitter.radiance_rec709.shape
            or not np.allclose(dome.rotation, np.eye(3))
            or not np.array_equal(dome.radiance_rec709, emitter.radiance_rec709)):
        return None
    cols = 2 * rows
    tri_uv = np.asarray(emitter.mesh.uv, np.float64)[emitter.mesh.faces]
    lo = np.floor(tri_uv.min(axis=1) * (cols, rows)).astype(int)
    hi = np.ceil(tri_uv.max(axis=1) * (cols, rows)).astype(int)
    lo = np.clip(lo, 0, (cols, rows))
    hi = np.clip(np.maximum(hi, lo + 1), 0, (cols, rows))
    count = np.zeros((rows + 1, cols + 1))
    for (dc, dr), sign in (((lo[:, 0], lo[:, 1]), 1), ((hi[:, 0], lo[:, 1]), -1), ((lo[:, 0], hi[:, 1]), -1),
                           ((hi[:, 0], hi[:, 1]), 1)):
        np.add.at(count, (dr, dc), sign)
    free = np.cumsum(np.cumsum(count, axis=0), axis=1)[:rows, :cols] <= 0.5
    # the shell would shadow the distant lights (at infinity, behind it): it is open around each, over its
    # angular radius and two cells more
    u, v = conventions.pixel_centres_uv(cols, rows)
    dirs = conventions.uv_to_direction(u, v)
    for light in shot.distant_lights:
        radius = np.radians(light.angle_deg / 2.0 + 2.0 * 180.0 / rows)
        free &= dirs @ light.direction < np.cos(radius)
    jj, ii = np.nonzero(free)
    if len(jj) == 0:
        return None
    corners = np.stack([np.stack([ii, jj], 1), np.stack([ii, jj + 1], 1), np.stack([ii + 1, jj], 1),
                        np.stack([ii + 1, jj + 1], 1)], 1) / np.array([cols, rows], np.float64)  # a, d, b, c
    tri = np.concatenate([corners[:, [0, 1, 2]], corners[:, [2, 1, 3]]])                    # (a, d, b), (b, d, c)
    centre = shot.camera.to_world_usd[3, :3]
    points = centre + FAR_SHELL_M * conventions.uv_to_direction(tri[..., 0], tri[..., 1])
    normal = np.cross(points[:, 1] - points[:, 0], points[:, 2] - points[:, 0])
    keep = np.linalg.norm(normal, axis=1) > 1e-6 * FAR_SHELL_M ** 2 / rows ** 2       # the poles' zero-area halves
    points, tri, normal = points[keep], tri[keep], normal[keep]
    away = (normal * (centre - points.mean(axis=1))).sum(axis=1) < 0                    # emit toward the camera
    points[away], tri[away] = points[away][:, [0, 2, 1]], tri[away][:, [0, 2, 1]]
    return points.reshape(-1, 3), np.arange(3 * len(points)).reshape(-1, 3), tri.reshape(-1, 2)


def _emitter_arrays(shot: ShotScene, representation: str, shell: bool = True) -> tuple:
    """The emitter mesh's ``(points, faces, uv)``, with the far field's shell (:func:`far_shell`)
    for ``representation="mesh"`` unless ``shell`` is False."""
    mesh: MeshData = shot.emitter.mesh
    shell = far_shell(shot) if representation == "mesh" and shell else None
    if shell is None:
        return mesh.points, mesh.faces, mesh.uv
    points, faces, uv = shell
    return (np.concatenate([mesh.points, points]), np.concatenate([mesh.faces, faces + len(mesh.points)]),
            np.concatenate([mesh.uv, uv]))


def occluder_shapes(shot: ShotScene, representation: str = "mesh", shell: bool = True) -> dict:
    """The emitter mesh as a black occluder with its uv (the room's geometry
    without its light; also the uv parameterization light sampling needs),
    with the far field's shell unless ``shell`` is False.
    None for ``envmap``: there is no room geometry."""
    if shot.emitter is None or representation == "envmap":
        return {}
    return {"emitter_occluder": make_mesh("emitter_occluder", *_emitter_arrays(shot, representation, shell))}


def emitter_shapes(shot: ShotScene, occluders: dict, sampling: str | None = None, *,
                   representation: str = "mesh", shell: bool = True) -> dict:
    """The emitter mesh with its area light (radiance texture sampled as
    ``sampling`` says, see :mod:`depthlight_usd.render.lights`, which reads the
    geometry of ``occluders``, from :func:`occluder_shapes` with the same
    ``shell``), and the lights at infinity (:func:`infinite_lights`; the
    far field as :func:`far_shell`, or with ``shell=False`` as the dome's
    ``envmap``).
    ``representation="mesh"`` adds a panorama at infinity, which only rays
    leaving through the mesh's holes and openings reach; ``"mesh-only"``
    leaves them black; ``"envmap"``: the HDR panorama as an infinitely
    distant ``envmap`` instead (nothing occludes: there is no room
    geometry)."""
    import mitsuba as mi

    shapes = distant_light_shapes(shot)
    if shot.emitter is None:
        if shot.dome is not None and representation != "mesh-only":
            shapes["far_field"] = _envmap(shot.dome.radiance_rec709, shot.dome.rotation)
        return shapes
    if representation == "envmap":
        return {**shapes, "environment": _envmap(shot.emitter.radiance_rec709)}
    bitmap = mi.load_dict({**_texture(shot.emitter.radiance_rec709), "wrap_mode": "clamp"})
    radiance = lights.radiance_texture(bitmap, shot, occluders["emitter_occluder"], sampling)
    emitter = mi.load_dict({"type": "area", "radiance": radiance})
    shapes["emitter"] = make_mesh("emitter", *_emitter_arrays(shot, representation, shell), emitter=emitter)
    if representation == "mesh":
        shapes.update(infinite_lights(shot, shell))
    return shapes


def _envmap(radiance_rec709, rotation=None, sampling_weight: float | None = None) -> dict:
    """Mitsuba's ``envmap`` of a lat-long radiance. Its lat-long mapping is ours (docs/conventions.md)
    with the identity ``to_world``: checked against the emissive mesh 1 km away
    (tests/test_render_physics.py); ``rotation`` (3x3, dome-local to world) becomes its ``to_world``."""
    import mitsuba as mi

    env = {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(radiance_rec709, dtype=np.float32))}
    if rotation is not None and not np.allclose(rotation, np.eye(3)):
        matrix = np.eye(4)
        matrix[:3, :3] = rotation
        env["to_world"] = mi.ScalarTransform4f(matrix.tolist())
    if sampling_weight is not None:
        env["sampling_weight"] = float(sampling_weight)
    return env


def distant_light_shapes(shot: ShotScene) -> dict:
    """Each ``UsdLux.DistantLight`` as Mitsuba's ``directional`` emitter of its irradiance
    (propagating along ``-direction``). Mitsuba's is a delta light: the angular diameter is not
    rendered (a 0.53 degree sun's penumbra is 1 cm wide 1 m from the occluder)."""
    return {f"distant_{i}": {"type": "directional", "direction": [float(-x) for x in light.direction],
                             "irradiance": {"type": "rgb", "value": [float(x) for x in light.irradiance_rec709]}}
            for i, light in enumerate(shot.distant_lights)}


#: directions per row of the grid on which the camera's rays find where the emitter mesh is open
OPENING_GRID_ROWS = 256
#: the far field's share of light samples is its power over the mesh's (seen from the camera), in these bounds
FAR_FIELD_WEIGHT_BOUNDS = (FAR_FIELD_SAMPLING_WEIGHT, 10.0)


def open_directions(shot: ShotScene, rows: int = OPENING_GRID_ROWS) -> np.ndarray:
    """``(rows, 2 rows)`` lat-long grid (pixel centres, world directions) of whether a ray from the
    camera leaves through the emitter mesh without meeting it: where the mesh is open."""
    import mitsuba as mi

    dirs = conventions.panorama_directions(2 * rows, rows).reshape(-1, 3)
    centre_m = shot.camera.to_world_usd[3, :3]
    room = make_mesh("opening_test", shot.emitter.mesh.points, shot.emitter.mesh.faces)
    scene = mi.load_dict({"type": "scene", "room": room})
    if mi.variant().startswith("scalar"):
        hit = np.array([scene.ray_test(mi.Ray3f(mi.Point3f(*centre_m), mi.Vector3f(*d))) for d in dirs], bool)
    else:
        ray = mi.Ray3f(mi.Point3f(*[np.full(len(dirs), c) for c in centre_m]),
                       mi.Vector3f(dirs[:, 0], dirs[:, 1], dirs[:, 2]))
        hit = np.array(scene.ray_test(ray), dtype=bool)
    return ~hit.reshape(rows, 2 * rows)


def infinite_lights(shot: ShotScene, shell: bool = True) -> dict:
    """The light behind the emitter mesh, reached only by rays that leave through it.

    Without a dome, or with DepthLight's own (the emitter's texture, drawn as the far
    field's shell, :func:`far_shell`, unless ``shell`` is False): the emitter's panorama at infinity with
    :data:`FAR_FIELD_SAMPLING_WEIGHT` of the light samples (the holes at
    depth edges). With a ``UsdLux.DomeLight`` (the hybrid representation's
    far field): the dome, with a share of the light samples set by the
    power seen through the mesh's opening from the camera
    (:func:`open_directions`) over the power seen on the mesh, within
    :data:`FAR_FIELD_WEIGHT_BOUNDS` (Mitsuba takes one environment emitter
    per scene, so the dome is not split: its samples toward directions the
    mesh covers are occluded, noise but no bias)."""
    if shot.dome is None or (shell and far_shell(shot) is not None):
        return {"far_field": _envmap(shot.emitter.radiance_rec709, sampling_weight=FAR_FIELD_SAMPLING_WEIGHT)}
    radiance = np.asarray(shot.dome.radiance_rec709, np.float64)
    height, width = radiance.shape[:2]
    opening = open_directions(shot)
    # the opening grid is in world directions; the dome texture's texel t looks along rotation @ d_t
    u, v = conventions.direction_to_uv(conventions.panorama_directions(width, height) @ shot.dome.rotation.T)
    rows = opening.shape[0]
    far = opening[np.minimum((v * rows).astype(int), rows - 1), np.minimum((u * 2 * rows).astype(int), 2 * rows - 1)]
    power = np.maximum(colour.luminance_rec709(radiance), 0.0) * conventions.pixel_solid_angle_sr(width, height)
    weight = float(np.clip(power[far].sum() / max(float(power[~far].sum()), 1e-30), *FAR_FIELD_WEIGHT_BOUNDS))
    return {"far_field": _envmap(radiance, shot.dome.rotation, sampling_weight=weight)}


def build_scene(sensor: dict, shapes: dict):
    """A Mitsuba scene of a sensor dict and shapes (shape objects may be shared between scenes)."""
    import mitsuba as mi

    return mi.load_dict({"type": "scene", "sensor": sensor, **shapes})
