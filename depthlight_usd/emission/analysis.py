"""Scene analysis: what the emitter models as a mesh, what at infinity.

Near and far field (parallax)
    A surface point at depth ``D`` from the camera ``c`` is seen from a point
    ``o`` a distance ``r = |o - c|`` away in a direction that differs from
    the camera's by at most ``asin(r / D)`` (the law of sines in the
    triangle c, o, p; the bound is reached when ``o - c`` is perpendicular
    to the ray). ``r_max`` is the largest ``r`` over the focus points (the
    objects' bases and a point :data:`OBJECT_REACH_M` above each, where the
    objects and their catchers are; the camera's own neighbourhood of that
    radius when there are none), so every texel at least

    .. math:: D_{far} = r_{max} / \\sin(\\text{parallax\\_deg})

    away is seen from anywhere among the objects within ``parallax_deg``
    (0.5 degrees) of where the camera sees it: it is the **far field**, light
    at infinity (a ``UsdLux.DomeLight``); the rest is the **near field**,
    the emissive mesh, open where the far field is.
The sun
    A small, very bright cluster in the upper hemisphere: the texels of
    luminance at least :data:`SUN_MIN_RATIO` times the upper hemisphere's
    median, connected (8-neighbours, joined across u = 0/1); the most
    powerful cluster is the sun when its solid angle is at most that of a
    disc of :data:`SUN_MAX_DIAMETER_DEG`, its centroid above the horizon, its
    power at least :data:`SUN_MIN_SHARE` of the panorama's and its median
    depth at least :data:`SUN_MIN_DEPTH_M` (a small bright lamp on the
    ceiling passes every other test; a depth that puts a sun seen through a
    window on the wall, as the room prior does, hides it too). Its texels
    (dilated by one, the halo) are replaced by the median of the sky around
    them (a ring two texels wide) where they exceed it; what was removed,
    ``dL_t = max(L_t - L_fill, 0)``, becomes a ``UsdLux.DistantLight``
    toward the luminance-weighted centroid ``d_s = normalise(sum_t Y(dL_t)
    Omega_t d_t)`` with irradiance on a plane facing it

    .. math:: E_c = \\sum_t dL_{t,c}\\, \\Omega_t\\, (d_t \\cdot d_s)

    (so that on any plane of normal ``n`` the light gives ``E (d_s . n)``,
    the removed texels' ``sum_t dL_t Omega_t (d_t . n)`` to second order in
    the cluster's radius) and angular diameter that of the disc of the
    cluster's solid angle, ``2 acos(1 - Omega / 2 pi)``.

Reference: P. Debevec, "Rendering synthetic objects into real scenes",
SIGGRAPH 1998 (doi:10.1145/280814.280864): the distant scene as light at
infinity, the local scene as geometry; J. Stumpfel et al., "Direct HDR
capture of the sun and sky", AFRIGRAPH 2004 (doi:10.1145/1029949.1029970):
the sun as a separate light of measured energy.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import colour, conventions

PARALLAX_DEG = 0.5
#: height above each object's base (and radius around the camera without objects) where the objects are
OBJECT_REACH_M = 1.0
SUN_MIN_RATIO = 50.0
SUN_MAX_DIAMETER_DEG = 6.0
SUN_MIN_SHARE = 0.05
#: a cluster nearer than this (its median depth) is a lamp, not the sun
SUN_MIN_DEPTH_M = 20.0


def focus_points_m(camera_height_m: float, objects_at_m=(), reach_m: float = OBJECT_REACH_M) -> np.ndarray:
    """``(N, 3)``: each object's base and the point ``reach_m`` above it; without objects, the six
    points ``reach_m`` from the camera along the axes."""
    at = np.asarray(list(objects_at_m), np.float64).reshape(-1, 3)
    if len(at):
        return np.concatenate([at, at + np.array([0.0, reach_m, 0.0])])
    return conventions.camera_position_m(camera_height_m) + reach_m * np.concatenate([np.eye(3), -np.eye(3)])


def far_depth_m(camera_height_m: float, focus_m: np.ndarray, parallax_deg: float = PARALLAX_DEG) -> float:
    """``D_far = r_max / sin(parallax_deg)`` (module docstring)."""
    r_max = float(np.max(np.linalg.norm(np.asarray(focus_m) - conventions.camera_position_m(camera_height_m),
                                        axis=-1)))
    return max(r_max, 1e-3) / np.sin(np.radians(parallax_deg))


def parallax_deg(depth_m, camera_height_m: float, focus_m: np.ndarray):
    """The largest parallax ``asin(min(1, r_max / D))`` in degrees of points at ``depth_m``."""
    r_max = float(np.max(np.linalg.norm(np.asarray(focus_m) - conventions.camera_position_m(camera_height_m),
                                        axis=-1)))
    return np.degrees(np.arcsin(np.minimum(1.0, r_max / np.maximum(np.asarray(depth_m, np.float64), 1e-9))))


def find_sun(radiance_acescg: np.ndarray, depth_m: np.ndarray | None = None, *, min_ratio: float = SUN_MIN_RATIO,
             max_diameter_deg: float = SUN_MAX_DIAMETER_DEG, min_share: float = SUN_MIN_SHARE,
             min_depth_m: float = SUN_MIN_DEPTH_M) -> dict | None:
    """The sun cluster (module docstring), or None; ``depth_m`` (any lat-long size) for the depth
    test, skipped when None. Returns ``mask`` (H, W) of the texels it takes,
    ``fill_acescg`` (3,), ``direction`` (3,) unit world vector toward it, ``irradiance_acescg`` (3,)
    on a plane facing it (W m^-2 in the panorama's units), ``angle_deg``, ``share`` of the
    panorama's power, ``azimuth_deg`` (``atan2(x, z)``: 0 along +Z, 90 along +X) and ``elevation_deg``."""
    from scipy import ndimage

    from depthlight_usd.core.sampling import label_wrapped

    radiance = np.asarray(radiance_acescg, np.float64)[..., :3]
    height, width = radiance.shape[:2]
    lum = np.maximum(colour.luminance_acescg(radiance), 0.0)
    omega = np.broadcast_to(conventions.pixel_solid_angle_sr(width, height), (height, width))
    upper = np.broadcast_to((np.arange(height) < height // 2)[:, None], (height, width))
    median = float(np.median(lum[upper]))
    total = float((lum * omega).sum())
    if total <= 0:
        return None
    candidates = upper & (lum > max(min_ratio * median, 1e-12))
    labels, count = label_wrapped(candidates)
    if count == 0:
        return None
    power = ndimage.sum_labels(lum * omega, labels, index=np.arange(1, count + 1))
    best = int(np.argmax(power)) + 1
    core = labels == best
    core_sr = float(omega[core].sum())
    max_sr = 2.0 * np.pi * (1.0 - np.cos(np.radians(max_diameter_deg) / 2.0))
    if core_sr > max_sr or power[best - 1] < min_share * total:
        return None
    if depth_m is not None:
        from depthlight_usd.core import image_io

        depth = np.asarray(depth_m, np.float32)
        if depth.shape != (height, width):
            depth = image_io.resize_area(depth[:, :, None], width, height)[:, :, 0]
        if float(np.median(depth[core])) < min_depth_m:
            return None
    mask = _dilate_wrapped(core, 1)
    ring = _dilate_wrapped(mask, 2) & ~mask
    fill = np.median(radiance[ring], axis=0) if ring.any() else np.zeros(3)
    removed = np.where(mask[..., None], np.maximum(radiance - fill, 0.0), 0.0)
    dirs = conventions.panorama_directions(width, height)
    weight = colour.luminance_acescg(removed) * omega
    centroid = (weight[..., None] * dirs).sum(axis=(0, 1))
    if np.linalg.norm(centroid) <= 0:
        return None
    direction = centroid / np.linalg.norm(centroid)
    if direction[1] <= 0:
        return None
    cosine = (dirs * direction).sum(axis=-1)
    irradiance = (removed * (omega * cosine)[..., None]).sum(axis=(0, 1))
    return {"mask": mask, "fill_acescg": fill, "removed_acescg": removed, "direction": direction,
            "irradiance_acescg": irradiance, "angle_deg": float(np.degrees(2.0 * np.arccos(1.0 - core_sr / (2 * np.pi)))),
            "share": float(power[best - 1] / total), "texels": int(mask.sum()),
            "azimuth_deg": float(np.degrees(np.arctan2(direction[0], direction[2]))),
            "elevation_deg": float(np.degrees(np.arcsin(direction[1])))}


def _dilate_wrapped(mask: np.ndarray, texels: int) -> np.ndarray:
    """8-neighbour dilation by ``texels``, columns wrapping round the panorama."""
    from scipy import ndimage

    padded = np.pad(mask, ((0, 0), (texels, texels)), mode="wrap")
    grown = ndimage.binary_dilation(padded, structure=np.ones((3, 3)), iterations=texels)
    return grown[:, texels:-texels]


def remove_sun(radiance_acescg: np.ndarray, sun: dict) -> np.ndarray:
    """The panorama with the sun's removed radiance taken out (its texels at the sky around it)."""
    return (np.asarray(radiance_acescg, np.float64)[..., :3] - sun["removed_acescg"]).astype(np.float32)


def summary_line(record: dict) -> str:
    """One line of the representation for notes and the contact sheet."""
    if record["representation"] == "mesh":
        return f"all mesh: {record['faces']} faces ({record['method']})"
    text = (f"near field: {100 * record['near_share']:.0f} % of the sphere as a {record['faces'] / 1000:.1f}k-face "
            f"mesh ({record['method']}); far field: {100 * record['far_share']:.0f} % as a dome, parallax < "
            f"{record['parallax_deg']:g} deg at the objects (beyond {record['far_depth_m']:.0f} m)")
    sun = record.get("sun")
    if sun:
        text += (f"; sun: distant light, {sun['angle_deg']:.2f} deg, az {sun['azimuth_deg']:.1f} / el "
                 f"{sun['elevation_deg']:.1f} deg, {100 * sun['share']:.0f} % of the power")
    else:
        text += "; no sun"
    return text
