"""The fixed conventions (docs/conventions.md): world axes, panorama mapping, camera.

World: Y up, metres, floor at y = 0, camera at (0, h, 0) looking toward +Z.
Panorama (equirectangular, latitude-longitude, as UsdLux DomeLight reads it)::

    lon = pi * (1 - 2 u)        u in [0, 1], u = 0.5 looks along +Z, u = 0.25 along +X
    lat = pi * (0.5 - v)        v in [0, 1], v = 0 is +Y (top row)
    d   = (sin lon cos lat, sin lat, cos lon cos lat)

Pixel (column i, row j) of a W x H panorama has its centre at
``u = (i + 0.5) / W``, ``v = (j + 0.5) / H``.

Camera: a USD camera looks down its local -Z with +Y up. Its local-to-world
rotation is ``R = Ry(180 deg) @ Rx(tilt)``, so with tilt t the camera looks
along ``(0, sin t, cos t)`` and its image-right is world -X.
"""

from __future__ import annotations

import numpy as np

UP_AXIS = "Y"
METERS_PER_UNIT = 1.0


def uv_to_direction(u, v):
    """Unit world directions of panorama coordinates.

    Parameters
    ----------
    u, v : array_like
        Panorama coordinates in [0, 1] (any matching shapes).

    Returns
    -------
    numpy.ndarray
        ``(..., 3)`` unit vectors, ``d = (sin lon cos lat, sin lat, cos lon cos lat)``
        with ``lon = pi (1 - 2u)`` and ``lat = pi (0.5 - v)``.
    """
    lon = np.pi * (1.0 - 2.0 * np.asarray(u, dtype=np.float64))
    lat = np.pi * (0.5 - np.asarray(v, dtype=np.float64))
    cos_lat = np.cos(lat)
    return np.stack([np.sin(lon) * cos_lat, np.sin(lat), np.cos(lon) * cos_lat], axis=-1)


def direction_to_uv(dirs, dtype=np.float64):
    """Panorama coordinates of world directions (inverse of :func:`uv_to_direction`).

    ``lon = atan2(x, z)``, ``lat = asin(y / |d|)``, ``u = (1 - lon / pi) / 2``,
    ``v = 0.5 - lat / pi``. Directions need not be normalised; u is in [0, 1).
    ``dtype`` is the arithmetic's: ``float32`` for the light fit's millions
    of visibility lookups (2-3x faster; u, v to 1e-7, a 2e-4 texel of a
    2048-wide panorama).
    """
    d = np.asarray(dirs, dtype=dtype)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    norm = np.sqrt(x * x + y * y + z * z)  # not .sum(axis=-1): a reduce over 3 is 10x slower
    norm = np.where(norm > 0.0, norm, 1.0)
    lon = np.arctan2(x, z)
    lat = np.arcsin(np.clip(y / norm, -1.0, 1.0))
    u = 0.5 * (1.0 - lon / np.pi)           # in [0, 1]: only lon = -pi gives 1, which is u = 0
    u = np.where(u >= 1.0, u - 1.0, u)
    v = 0.5 - lat / np.pi
    return u, v


def pixel_centres_uv(width_px: int, height_px: int):
    """(u, v) grids of the pixel centres of a ``height_px x width_px`` panorama."""
    u = (np.arange(width_px) + 0.5) / width_px
    v = (np.arange(height_px) + 0.5) / height_px
    return np.meshgrid(u, v)


def panorama_directions(width_px: int, height_px: int):
    """``(H, W, 3)`` world directions of a panorama's pixel centres."""
    u, v = pixel_centres_uv(width_px, height_px)
    return uv_to_direction(u, v)


def pixel_solid_angle_sr(width_px: int, height_px: int):
    """``(H, 1)`` solid angle of each pixel row: ``cos(lat) * (2 pi / W) * (pi / H)``.

    The exact value ``(2 pi / W) (sin lat_top - sin lat_bottom)`` is used so the
    rows sum to 4 pi exactly.
    """
    edges = np.pi * (0.5 - np.arange(height_px + 1) / height_px)
    band = np.sin(edges[:-1]) - np.sin(edges[1:])
    return (band * (2.0 * np.pi / width_px))[:, None]


def camera_rotation(tilt_deg: float):
    """Camera-to-world rotation ``Ry(180) @ Rx(tilt)`` (3x3, column vectors).

    Columns are the camera's right, up and back (+Z local) axes in world space.
    """
    t = np.radians(tilt_deg)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(t), -np.sin(t)], [0.0, np.sin(t), np.cos(t)]])
    ry180 = np.diag([-1.0, 1.0, -1.0])
    return ry180 @ rx


def camera_position_m(camera_height_m: float):
    """World position of the camera: (0, h, 0)."""
    return np.array([0.0, float(camera_height_m), 0.0])


def tan_half_fov(fov_deg: float, width_px: int, height_px: int):
    """``(tan(hfov/2), tan(vfov/2))``; the vertical follows from the aspect ratio."""
    tx = np.tan(np.radians(fov_deg) / 2.0)
    return tx, tx * height_px / width_px


def triangle_uv(tri_m, centre_m):
    """Panorama coordinates of the corners of triangles seen from ``centre_m``.

    Parameters
    ----------
    tri_m : array_like
        ``(T, 3, 3)`` triangle corners, world metres.
    centre_m : array_like
        ``(3,)`` the panorama's centre (the camera).

    Returns
    -------
    u, v : numpy.ndarray
        ``(T, 3)`` each, :func:`direction_to_uv` of ``corner - centre``, with
        u *unwrapped* across the seam: a triangle whose corners span more than
        half the panorama's width straddles u = 0/1, and its corners below
        ``max(u) - 0.5`` get ``u + 1`` (so u is in [0, 1.5)). Interpolated
        inside the triangle these read the right texels from a texture that
        wraps (repeats) in u.
    """
    u, v = direction_to_uv(np.asarray(tri_m, dtype=np.float64) - np.asarray(centre_m, dtype=np.float64))
    u = np.where(u.max(axis=1, keepdims=True) - u > 0.5, u + 1.0, u)
    return u, v


#: barycentric weights where :func:`uv_interpolation_error_texels` compares: the order-4 grid of a
#: triangle without its corners (edge points and interior), where linear interpolation errs most
_BARYCENTRIC_PROBES = np.array([(i / 4, j / 4, 1 - (i + j) / 4) for i in range(5) for j in range(5 - i)
                                if max(i, j, 4 - i - j) < 4])


def uv_interpolation_error_texels(tri_m, centre_m, height_px: int) -> np.ndarray:
    r"""How far a renderer's linear interpolation of corner panorama coordinates
    inside each triangle lands from the direction the point really has, in
    texels of a panorama ``height_px`` rows high.

    For the points ``p = sum_k w_k c_k`` at the barycentric probes ``w`` (edges
    and interior of an order-4 grid), the texel looked up is at
    ``(u, v) = sum_k w_k (u_k, v_k)`` (corner coordinates of :func:`triangle_uv`,
    unwrapped across the seam) where the point's own direction is
    ``(p - centre) / |p - centre|``. The error is the angle between the two
    directions over a texel's angular height:

    .. math:: e = \max_w \arccos\big(d(\textstyle\sum_k w_k u_k, \sum_k w_k v_k) \cdot \hat p_w\big)\, H / \pi

    (an angle, not a distance in uv: near a pole the columns converge, so a
    u error there moves the lookup little). It falls as the square of the
    triangle's angular size (the error of linear interpolation, Burden and
    Faires, "Numerical Analysis", piecewise-linear interpolation), so halving
    the edges quarters it.

    Returns
    -------
    numpy.ndarray
        ``(T,)`` the largest error over each triangle's probes, texels.
    """
    tri = np.asarray(tri_m, dtype=np.float64)
    centre = np.asarray(centre_m, dtype=np.float64)
    u, v = triangle_uv(tri, centre)
    w = _BARYCENTRIC_PROBES                                    # (P, 3)
    looked_up = uv_to_direction(u @ w.T, v @ w.T)               # (T, P, 3)
    true = np.einsum("pk,tkc->tpc", w, tri) - centre
    true /= np.maximum(np.linalg.norm(true, axis=-1, keepdims=True), 1e-12)
    angle = np.arccos(np.clip((looked_up * true).sum(axis=-1), -1.0, 1.0))
    return angle.max(axis=1) * height_px / np.pi
