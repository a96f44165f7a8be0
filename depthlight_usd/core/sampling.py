"""Sampling images and panoramas, and the geometry of a depth panorama.

Pixel centres sit at integer coordinates; panoramas follow
:mod:`depthlight_usd.core.conventions` (u wraps at 0/1, v clamps at the
poles). A depth panorama's pixel (u, v) is the world point
``p = camera + d(u, v) * depth`` (``d`` the panorama direction).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from depthlight_usd.core import conventions


def sample_bilinear(image: np.ndarray, col_px, row_px) -> np.ndarray:
    """Bilinear samples of ``image (H, W, C)`` at continuous pixel coordinates
    (pixel centres at integers), clamped at the border."""
    out = np.empty(np.shape(col_px) + (image.shape[2],), dtype=np.float32)
    coords = np.stack([np.asarray(row_px, np.float64), np.asarray(col_px, np.float64)])
    for ch in range(image.shape[2]):
        out[..., ch] = ndimage.map_coordinates(image[:, :, ch], coords, order=1, mode="nearest")
    return out


def sample_panorama(pano: np.ndarray, u, v) -> np.ndarray:
    """Bilinear samples of an equirectangular ``pano (H, W, C)`` at (u, v),
    wrapping at u = 0/1."""
    height, width = pano.shape[:2]
    padded = np.concatenate([pano[:, -1:], pano, pano[:, :1]], axis=1)
    col = np.mod(np.asarray(u), 1.0) * width - 0.5 + 1.0
    row = np.clip(np.asarray(v) * height - 0.5, 0.0, height - 1.0)
    return sample_bilinear(padded, col, row)


def camera_ray_directions(fov_deg: float, tilt_deg: float, width_px: int, height_px: int) -> np.ndarray:
    """``(H, W, 3)`` world directions through the pixel centres of the camera."""
    tx, ty = conventions.tan_half_fov(fov_deg, width_px, height_px)
    x = ((np.arange(width_px) + 0.5) / width_px * 2.0 - 1.0) * tx
    y = (1.0 - (np.arange(height_px) + 0.5) / height_px * 2.0) * ty
    xx, yy = np.meshgrid(x, y)
    cam = np.stack([xx, yy, -np.ones_like(xx)], axis=-1)
    world = cam @ conventions.camera_rotation(tilt_deg).T
    return world / np.linalg.norm(world, axis=-1, keepdims=True)


def sample_panorama_for_camera(pano, fov_deg, tilt_deg, width_px, height_px) -> np.ndarray:
    """What the camera (fov, tilt) sees of a panorama: a perspective view."""
    u, v = conventions.direction_to_uv(camera_ray_directions(fov_deg, tilt_deg, width_px, height_px))
    return sample_panorama(pano, u, v)


def photo_coordinates(dirs_world: np.ndarray, fov_deg: float, tilt_deg: float, width_px: int, height_px: int,
                      camera_to_world: np.ndarray | None = None):
    """Photo pixel coordinates (col, row) of world directions and whether each
    is seen (in front of the camera and inside the frame). ``camera_to_world``
    (3x3) replaces the shot camera's rotation ``camera_rotation(tilt_deg)``
    (a tracked frame of a sequence)."""
    rotation = conventions.camera_rotation(tilt_deg) if camera_to_world is None else np.asarray(camera_to_world)
    cam = dirs_world @ rotation  # R^T d, row vectors
    forward = -cam[..., 2]
    tx, ty = conventions.tan_half_fov(fov_deg, width_px, height_px)
    safe = np.where(forward > 1e-9, forward, 1.0)
    x_ndc = cam[..., 0] / (safe * tx)
    y_ndc = cam[..., 1] / (safe * ty)
    edge = 1.0 + 1e-9  # a ray exactly on the frame edge counts as seen despite rounding
    seen = (forward > 1e-9) & (np.abs(x_ndc) <= edge) & (np.abs(y_ndc) <= edge)
    col = (x_ndc + 1.0) * 0.5 * width_px - 0.5
    row = (1.0 - y_ndc) * 0.5 * height_px - 0.5
    return col, row, seen


def point_cloud(depth_m: np.ndarray, camera_height_m: float):
    """World points ``(H, W, 3)`` and unit normals of a depth panorama."""
    height, width = depth_m.shape
    dirs = conventions.panorama_directions(width, height)
    pts = conventions.camera_position_m(camera_height_m) + dirs * depth_m[..., None]
    du = np.roll(pts, -1, axis=1) - np.roll(pts, 1, axis=1)
    dv = np.vstack([pts[1:2] - pts[0:1], pts[2:] - pts[:-2], pts[-1:] - pts[-2:-1]])
    n = np.cross(du, dv)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    # orient every normal toward the camera (the side the photo saw)
    n *= np.where((n * dirs).sum(axis=-1, keepdims=True) > 0, -1.0, 1.0)
    return pts, n


def label_wrapped(mask: np.ndarray):
    """8-connected labels of a lat-long mask, joining regions across u = 0/1."""
    labels, count = ndimage.label(mask, structure=np.ones((3, 3)))
    if count == 0:
        return labels, 0
    parent = np.arange(count + 1)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    left, right = labels[:, 0], labels[:, -1]
    for dr in (-1, 0, 1):
        a = left
        b = np.roll(right, dr)
        if dr == -1:
            b[-1] = 0
        if dr == 1:
            b[0] = 0
        for x, y in zip(a[(a > 0) & (b > 0)], b[(a > 0) & (b > 0)]):
            rx, ry = find(x), find(y)
            if rx != ry:
                parent[max(rx, ry)] = min(rx, ry)
    roots = np.array([find(i) for i in range(count + 1)])
    uniq, relabel = np.unique(roots, return_inverse=True)
    return relabel.reshape(-1)[labels], len(uniq) - 1


def sphere_mean_radiance(pano: np.ndarray) -> float:
    """Mean radiance of a lat-long panorama over the sphere, channel mean:
    ``sum L dOmega / 4 pi`` (``dOmega`` from
    :func:`~depthlight_usd.core.conventions.pixel_solid_angle_sr`)."""
    pano = np.asarray(pano, np.float64)
    radiance = pano.mean(axis=-1) if pano.ndim == 3 else pano
    height, width = radiance.shape
    return float((radiance * conventions.pixel_solid_angle_sr(width, height)).sum() / (4.0 * np.pi))
