"""Light transport on the reconstructed room: the irradiance that each
emitting texel of the panorama sends to a surface point the photo saw.

The room is the depth panorama: texel ``t`` (lat-long pixel) is a small
patch at ``p_t = c + d_t D_t`` (``c`` the camera, ``d_t`` its direction,
``D_t`` its depth) with the unit normal ``n_t`` of the depth surface, facing
the camera, and the area it covers

    A_t = D_t^2 dOmega_t / max(|n_t . d_t|, COS_FLOOR)

(``dOmega_t`` the texel's solid angle seen from the camera). The
irradiance at a receiver ``(p_i, n_i)`` from radiance ``L_t`` on every texel
is the discretised form factor of the radiosity equation (Cohen & Wallace,
"Radiosity and Realistic Image Synthesis", 1993, ch. 4)::

    E_i = sum_t L_t  cos(theta_i) cos(theta_t) A_t / (r^2 + A_t / pi)  V(i, t)

with ``r = |p_t - p_i|`` and the cosines clamped at 0. The ``A_t / pi`` in
the denominator is the exact on-axis irradiance of a disc of area ``A_t``
(``pi R^2 / (r^2 + R^2)``), which keeps a texel next to the receiver finite.

Visibility ``V(i, t)`` is exact for the room as the depth panorama models
it, a surface star-shaped around the camera: a point ``q`` is inside the
room when ``|q - c| <= D(dir(q - c))``, so the segment between two surface
points is unoccluded when every sample along it is inside (``SEGMENT_STEPS``
samples, a relative tolerance ``INSIDE_TOLERANCE`` for the depth's own
discretisation). This is the same geometry the emissive mesh is built from,
with no Monte Carlo noise, so the light fit's least squares sees the same
transport matrix every run (a test compares it with a Mitsuba render of the
mesh).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from depthlight_usd.core import conventions
from depthlight_usd.core.cpus import cpu_threads
from depthlight_usd.core.sampling import point_cloud

#: floor on |n . d| in the texel-area formula: a wall seen at grazing angle
#: covers at most 10x the area it would face-on (its depth is unreliable there)
COS_FLOOR = 0.1
#: samples along each receiver -> texel segment for the visibility test
SEGMENT_STEPS = 10
#: a segment sample counts as inside the room up to this fraction beyond the
#: depth (the depth panorama is piecewise bilinear; the segment ends sit on it)
INSIDE_TOLERANCE = 0.03


def latlong_block_mean(pano: np.ndarray, factor: int) -> np.ndarray:
    """Radiance mean over ``factor x factor`` texel blocks, weighted by solid
    angle, so the downsampled map carries the same power per block
    (``sum L dOmega`` is kept). The weight depends on the row only: each
    row's ``factor`` texels are summed first, then the rows weighted."""
    height, width = pano.shape[:2]
    if height % factor or width % factor:
        raise ValueError(f"panorama {width}x{height} is not divisible by {factor}")
    return _block_mean_rows(pano, factor, conventions.pixel_solid_angle_sr(width, height).reshape(height))


def latlong_block_mean_where(pano: np.ndarray, mask: np.ndarray, factor: int) -> np.ndarray:
    """:func:`latlong_block_mean` of ``pano`` where ``mask`` (``(H, W)``
    bool), 0 elsewhere, computed on the rows of blocks that ``mask`` touches
    only (a light cluster covers a few rows of the panorama: 18 clusters at
    2048 x 1024 took 0.7 s on the whole panorama)."""
    height, width = mask.shape
    if height % factor or width % factor:
        raise ValueError(f"panorama {width}x{height} is not divisible by {factor}")
    out = np.zeros((height // factor, width // factor) + pano.shape[2:])
    block_rows = np.flatnonzero(mask.reshape(height // factor, factor * width).any(axis=1))
    if len(block_rows) == 0:
        return out
    rows = slice(block_rows[0] * factor, (block_rows[-1] + 1) * factor)
    inside = mask[rows].reshape(mask[rows].shape + (1,) * (pano.ndim - 2))
    part = np.where(inside, np.asarray(pano)[rows], 0.0)
    row_weight = conventions.pixel_solid_angle_sr(width, height).reshape(height)[rows]
    out[block_rows[0]:block_rows[-1] + 1] = _block_mean_rows(part, factor, row_weight)
    return out


def _block_mean_rows(pano: np.ndarray, factor: int, row_weight: np.ndarray) -> np.ndarray:
    """The block means of :func:`latlong_block_mean` for rows of weights ``row_weight``."""
    height, width = pano.shape[:2]
    extra = pano.shape[2:]
    trailing = (1,) * (1 + len(extra))
    # summed in float64 without a float64 copy of the whole panorama (bool masks and float32 radiance alike)
    row_sums = np.asarray(pano).reshape(height, width // factor, factor, *extra).sum(axis=2, dtype=np.float64)
    blocks = (row_sums * row_weight.reshape(height, *trailing)).reshape(
        height // factor, factor, width // factor, *extra).sum(axis=1)
    block_weight = row_weight.reshape(height // factor, factor).sum(axis=1) * factor
    return blocks / block_weight.reshape(-1, *trailing)


class RoomGeometry:
    """The depth panorama as texel patches (module docstring).

    Parameters
    ----------
    depth_m : (H, W) array
        Distance from the camera along each ray, metres.
    camera_height_m : float
    lookup_only : bool
        Only :meth:`depth_along` (no points, normals, areas): the sun's
        occluders at the depth's own resolution.
    """

    def __init__(self, depth_m: np.ndarray, camera_height_m: float, lookup_only: bool = False):
        self.depth_m = np.asarray(depth_m, np.float64)
        height, width = self.depth_m.shape
        self.shape = (height, width)
        self.camera_m = conventions.camera_position_m(camera_height_m)
        # depth padded by one column each side for wrap-around bilinear lookups
        self._padded = np.concatenate([self.depth_m[:, -1:], self.depth_m, self.depth_m[:, :1]], axis=1)
        self._padded32 = self._padded.astype(np.float32)
        if lookup_only:  # only depth_along (an occluder test at full resolution): no texel patches
            return
        self.dirs = conventions.panorama_directions(width, height)
        self.points_m, self.normals = point_cloud(self.depth_m, camera_height_m)
        solid = np.broadcast_to(conventions.pixel_solid_angle_sr(width, height), (height, width))
        facing = np.maximum(np.abs((self.normals * self.dirs).sum(axis=-1)), COS_FLOOR)
        self.area_m2 = self.depth_m ** 2 * solid / facing

    def depth_along(self, dirs: np.ndarray) -> np.ndarray:
        """Bilinear depth of the panorama in world directions ``(..., 3)``
        (not necessarily unit), in the directions' precision (``float32``
        for the visibility tests, ``float64`` otherwise)."""
        height, width = self.shape
        dtype = np.float32 if np.asarray(dirs).dtype == np.float32 else np.float64
        u, v = conventions.direction_to_uv(dirs, dtype=dtype)
        col = u * width + 0.5                       # texel centres at +0.5, one padding column in front
        row = np.clip(v * height - 0.5, 0.0, height - 1.0)
        c0, r0 = col.astype(np.int64), row.astype(np.int64)   # floor: both are >= 0
        fc, fr = col - c0, row - r0
        flat = (self._padded32 if dtype == np.float32 else self._padded).ravel()
        i00 = r0 * (width + 2) + c0
        i10 = i00 + np.where(r0 < height - 1, width + 2, 0)   # the last row is its own neighbour below
        top = flat[i00] + (flat[i00 + 1] - flat[i00]) * fc
        bottom = flat[i10] + (flat[i10 + 1] - flat[i10]) * fc
        return top + (bottom - top) * fr

    def inside(self, rel_m: np.ndarray, tolerance: float = INSIDE_TOLERANCE) -> np.ndarray:
        """Whether points ``(..., 3)``, relative to the camera, are inside the
        room: ``|q| <= D(q / |q|) (1 + tolerance)`` (module docstring)."""
        x, y, z = rel_m[..., 0], rel_m[..., 1], rel_m[..., 2]
        dist = np.sqrt(x * x + y * y + z * z)
        return dist <= self.depth_along(rel_m) * (1 + tolerance)

    def visible(self, receivers_m: np.ndarray, targets_m: np.ndarray) -> np.ndarray:
        """``(R, T)`` bool: whether the segment from each receiver to each
        target stays inside the room (module docstring), in ``float32``."""
        steps = ((np.arange(SEGMENT_STEPS) + 0.5) / SEGMENT_STEPS * 0.9 + 0.05).astype(np.float32)
        start = (receivers_m - self.camera_m).astype(np.float32)                       # (R, 3)
        offset = (targets_m[None] - receivers_m[:, None]).astype(np.float32)            # (R, T, 3)
        rel = start[:, None, None, :] + offset[:, :, None, :] * steps[None, None, :, None]
        return self.inside(rel).all(axis=-1)

    def transport(self, receivers_m: np.ndarray, receiver_normals: np.ndarray, block_px: int = 4,
                  chunk: int = 32) -> np.ndarray:
        """Form-factor matrix ``G (R, H*W)``: ``E_i = sum_t G[i, t] L_t`` over
        every texel of the grid.

        Visibility is tested once per ``block_px x block_px`` block of texels
        (from the texel nearest the block's centre) and shared by the block:
        it changes slowly across a surface, and the test costs
        ``SEGMENT_STEPS`` depth lookups per pair.
        """
        height, width = self.shape
        pts = self.points_m.reshape(-1, 3)
        nrm = self.normals.reshape(-1, 3)
        area = self.area_m2.reshape(-1)
        b = max(1, int(block_px))
        while height % b or width % b:
            b -= 1
        rows, cols = np.arange(b // 2, height, b), np.arange(b // 2, width, b)
        centres = (rows[:, None] * width + cols[None, :]).ravel()
        block_of = ((np.arange(height)[:, None] // b) * (width // b) + np.arange(width)[None, :] // b).ravel()
        out = np.zeros((len(receivers_m), height * width), np.float32)
        pts_sq, pts_dot_nrm = (pts * pts).sum(axis=1), (pts * nrm).sum(axis=1)
        area32, disc32 = area.astype(np.float32), (area / np.pi).astype(np.float32)

        def rows_of(start):
            p_i = receivers_m[start:start + chunk]
            n_i = receiver_normals[start:start + chunk]
            # r^2 = |p_t - p_i|^2, (p_t - p_i) . n_i and (p_t - p_i) . n_t as matrix products in float64
            # (no cancellation for a texel next to the receiver: 1e-15 of 50 m^2), the rest in float32
            r2 = np.maximum(pts_sq[None] + (p_i * p_i).sum(axis=1)[:, None] - 2.0 * (p_i @ pts.T),
                            1e-18).astype(np.float32)
            along_i = np.maximum(n_i @ pts.T - (p_i * n_i).sum(axis=1)[:, None], 0.0).astype(np.float32)
            along_t = np.maximum(p_i @ nrm.T - pts_dot_nrm[None], 0.0).astype(np.float32)
            # cos_i cos_t = along_i along_t / r^2
            g = along_i * along_t * area32 / (r2 * (r2 + disc32))
            vis = self.visible(p_i, pts[centres])
            out[start:start + chunk] = g * vis[:, block_of]

        # chunks of receivers on every CPU: numpy's ufuncs release the GIL on arrays this size
        starts = range(0, len(receivers_m), chunk)
        with ThreadPoolExecutor(max_workers=min(cpu_threads(), len(starts)) or 1) as pool:
            list(pool.map(rows_of, starts))
        return out
