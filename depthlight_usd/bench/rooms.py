"""Analytic rooms with exact ground truth, for benchmarks and tests."""

from __future__ import annotations

import numpy as np


def box_room_distance(dirs, *, camera_height_m=1.5, ceiling_m=1.3, x_m=(-3.0, 2.5), z_m=(-4.0, 3.5)):
    """Distance along unit ``dirs (..., 3)`` from the camera to the inside of
    an axis-aligned box: floor ``camera_height_m`` below, ceiling ``ceiling_m``
    above, walls at ``x_m`` and ``z_m`` (camera-relative metres).

    For each axis the ray meets the wall it heads for at ``t = wall / d_axis``;
    the distance is the smallest such ``t``.
    """
    d = np.asarray(dirs, dtype=np.float64)
    hits = []
    for axis, (lo, hi) in ((0, x_m), (1, (-camera_height_m, ceiling_m)), (2, z_m)):
        comp = d[..., axis]
        safe = np.where(comp != 0, comp, 1.0)
        hits.append(np.where(comp > 0, hi / safe, np.where(comp < 0, lo / safe, np.inf)))
    return np.min(hits, axis=0)


def box_room_panorama(width_px: int, camera_height_m: float = 1.5):
    """``(pano_ldr_acescg, distance_m)`` of a box room whose sRGB red channel is
    ``1 / distance`` and green a smooth pattern: the input a disparity stand-in
    (``2 R`` + anything) turns into a known metric depth."""
    from depthlight_usd.core import conventions
    from depthlight_usd.core.colour import rec709_to_acescg, srgb_decode

    u, v = conventions.pixel_centres_uv(width_px, width_px // 2)
    r = box_room_distance(conventions.uv_to_direction(u, v), camera_height_m=camera_height_m)
    green = 0.5 + 0.3 * np.sin(6 * np.pi * u) * np.cos(2 * np.pi * v)
    srgb = np.stack([np.minimum(1.0 / r, 1.0), green, np.full_like(r, 0.5)], axis=-1)
    return rec709_to_acescg(srgb_decode(srgb)).astype(np.float32), r
