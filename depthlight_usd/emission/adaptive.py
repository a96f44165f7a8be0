"""The adaptive emitter mesh: a restricted quadtree on the lat-long grid.

Faces go where they change the light: depth edges and curved surfaces,
bright or contrasted texels, surfaces near the objects; large planar dim
regions stay coarse.

Grid
    A fine lat-long grid of ``H_f`` cell rows and ``W_f = 2 H_f`` columns
    (``H_f`` a power of two), vertex row j at ``v = j / H_f`` (rows 0 and
    ``H_f`` are the poles: one vertex each) and column i at ``u = i / W_f``
    (columns wrap: the u = 0/1 seam shares its vertices). Vertex (j, i) sits
    at ``c + depth(u, v) d(u, v)``, depth sampled bilinearly, the poles at
    the polar row's mean depth (as the uniform grid).
Quadtree
    Square blocks of ``s = 2^k`` fine cells, from the coarsest level
    (``max_cell_deg``, 22.5 degrees: 8 x 16 root blocks) down to one fine
    cell. A block is split when either error exceeds its tolerance:

    * geometry and texture placement: a fine vertex at fraction (x, y)
      of the block keeps its texture coordinate (st is linear in the grid)
      but moves to the point with those barycentric coordinates on the
      block's two triangles, ``q = a + x (b - a) + y (d - a)`` (x + y <= 1,
      else from c); ``delta = |q - p|`` holds both the surface's departure
      from the triangles and the texture's slide along them (a planar
      floor seen at grazing angles is flat, but its texels move), taken as
      an angle seen from the nearest focus point ``o`` (the camera, the
      objects): ``e_geo = max delta / |p - o|`` (radians) against
      ``geometry_tolerance_deg``;
    * radiance: the power its contrast could misplace when the texture is
      stretched over fewer faces, ``e_rad = (Y_max - Y_min) Omega_block /
      sum(Y Omega)`` (``Y`` the luminance of the fine cells, ``Omega``
      solid angle from the camera) against ``radiance_tolerance``.

    Then the tree is balanced (2:1: neighbouring leaves differ by at most
    one level, splitting the coarser ones until none does), so that each
    leaf side has at most one extra vertex, its neighbours' midpoint.
Triangles
    A leaf with no finer neighbour is two triangles (the uniform grid's
    split); a leaf with one is a fan from its centre vertex through its
    corners and the midpoints its finer neighbours share: every edge is
    shared by the two faces beside it (no T-junction, no crack). Triangles
    with two pole corners (zero area) are dropped; a pole corner's s is the
    mean s of the triangle's other corners (as the uniform grid's fans).
Budget
    With both tolerances scaled by one factor ``sigma >= 1``, the smallest
    ``sigma`` (bisection in log space) whose mesh fits ``face_budget`` is
    used: the tolerances themselves when they already fit.

Reference: H. Samet, *The Design and Analysis of Spatial Data Structures*,
Addison-Wesley 1990 (restricted quadtrees); P. Lindstrom et al., "Real-time,
continuous level of detail rendering of height fields", SIGGRAPH 1996
(doi:10.1145/237170.237217), for crack-free triangulation of balanced
quadtrees by fans.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import colour, conventions
from depthlight_usd.errors import InvalidParameterError

#: the coarsest cell (degrees of latitude per root block row): 22.5 gives 8 x 16 root blocks
MAX_CELL_DEG = 22.5
#: tolerances at sigma = 1 (module docstring)
GEOMETRY_TOLERANCE_DEG = 0.25
RADIANCE_TOLERANCE = 2e-4
BISECTION_STEPS = 14


def fine_rings(face_budget_full: int) -> int:
    """``H_f``: the power of two at least the uniform grid's ring count for ``face_budget_full``
    (``H = round((1 + sqrt(1 + F)) / 2)``), at least 16."""
    rings = (1.0 + np.sqrt(1.0 + face_budget_full)) / 2.0
    return int(max(16, 2 ** int(np.ceil(np.log2(rings)))))


def vertex_grid(depth_m: np.ndarray, camera_height_m: float, rows: int) -> np.ndarray:
    """``(rows + 1, 2 rows + 1, 3)`` vertex positions of the fine grid (last column = first)."""
    from depthlight_usd.core.sampling import sample_panorama

    cols = 2 * rows
    u = np.arange(cols + 1) / cols
    v = np.arange(1, rows) / rows
    uu, vv = np.meshgrid(u, v)
    depth = sample_panorama(depth_m[:, :, None].astype(np.float32), np.mod(uu, 1.0), vv)[..., 0].astype(np.float64)
    centre = conventions.camera_position_m(camera_height_m)
    grid = np.empty((rows + 1, cols + 1, 3))
    grid[1:-1] = centre + conventions.uv_to_direction(uu, vv) * depth[..., None]
    grid[0] = centre + np.array([0.0, 1.0, 0.0]) * float(depth_m[0].mean())
    grid[-1] = centre + np.array([0.0, -1.0, 0.0]) * float(depth_m[-1].mean())
    return grid


def cell_luminance(radiance_acescg: np.ndarray, rows: int) -> np.ndarray:
    """Mean luminance of the panorama over each fine cell ``(rows, 2 rows)``, by area (power kept)."""
    from depthlight_usd.core import image_io

    lum = np.maximum(colour.luminance_acescg(np.asarray(radiance_acescg, np.float64)), 0.0).astype(np.float32)
    return image_io.resize_area(lum[:, :, None], 2 * rows, rows)[:, :, 0].astype(np.float64)


def level_errors(grid: np.ndarray, lum_cells: np.ndarray, focus_m: np.ndarray, levels: int) -> list:
    """Per level k (block size ``2^k``), ``(e_geo, e_rad)`` arrays of shape ``(rows / 2^k, cols / 2^k)``
    (module docstring)."""
    rows, cols = grid.shape[0] - 1, grid.shape[1] - 1
    inner = grid[:-1, :-1]
    dist = np.min(np.linalg.norm(inner[:, :, None, :] - focus_m[None, None], axis=-1), axis=-1)
    omega = np.broadcast_to(conventions.pixel_solid_angle_sr(cols, rows), (rows, cols))
    total = max(float((lum_cells * omega).sum()), 1e-30)
    out = []
    for k in range(levels + 1):
        s = 2 ** k
        nj, ni = rows // s, cols // s
        a, b = grid[0:-1:s, 0:-1:s], grid[0:-1:s, s::s]         # corners (j0, i0), (j0, i0 + s)
        d, c = grid[s::s, 0:-1:s], grid[s::s, s::s]             # (j0 + s, i0), (j0 + s, i0 + s)
        # axes (block row, row in block: y, block column, column in block: x, xyz)
        x = (np.arange(s) / s).reshape(1, 1, 1, s, 1)
        y = (np.arange(s) / s).reshape(1, s, 1, 1, 1)
        a, b, c, d = (q[:, None, :, None, :] for q in (a, b, c, d))
        linear = np.where(x + y <= 1.0, a + x * (b - a) + y * (d - a), c + (1.0 - x) * (d - c) + (1.0 - y) * (b - c))
        pts = inner.reshape(nj, s, ni, s, 3)
        moved = np.linalg.norm(linear - pts, axis=-1)
        e_geo = (moved / np.maximum(dist.reshape(nj, s, ni, s), 1e-6)).max(axis=(1, 3))
        block_lum = lum_cells.reshape(nj, s, ni, s)
        e_rad = (block_lum.max(axis=(1, 3)) - block_lum.min(axis=(1, 3))) * omega.reshape(nj, s, ni, s).sum(
            axis=(1, 3)) / total
        out.append((e_geo, e_rad))
    return out


def _expand(block: np.ndarray, s: int) -> np.ndarray:
    return np.repeat(np.repeat(block, s, axis=0), s, axis=1)


def leaf_levels(errors: list, geo_tol_rad: float, rad_tol: float) -> np.ndarray:
    """The balanced quadtree as a per-fine-cell leaf level ``k`` ``(rows, cols)`` (module docstring)."""
    top = len(errors) - 1
    rows, cols = errors[0][0].shape
    kmap = np.full((rows, cols), top, np.int64)
    for k in range(top, 0, -1):
        s = 2 ** k
        e_geo, e_rad = errors[k]
        split = (e_geo > geo_tol_rad) | (e_rad > rad_tol)
        at_k = kmap[::s, ::s] == k
        kmap[_expand(split & at_k, s)] = k - 1
    return balance(kmap)


def balance(kmap: np.ndarray) -> np.ndarray:
    """Split leaves until neighbouring leaves (4-neighbours; columns wrap, the pole rows have no
    neighbour beyond them) differ by at most one level."""
    kmap = kmap.copy()
    big = np.iinfo(np.int64).max // 2
    while True:
        finer = np.minimum(np.roll(kmap, 1, axis=1), np.roll(kmap, -1, axis=1))
        up = np.vstack([np.full((1, kmap.shape[1]), big), kmap[:-1]])
        down = np.vstack([kmap[1:], np.full((1, kmap.shape[1]), big)])
        finer = np.minimum(finer, np.minimum(up, down))
        violation = finer < kmap - 1
        if not violation.any():
            return kmap
        changed = False
        before = kmap.copy()  # each leaf splits once per round: the violations are those of this round's tree
        for k in range(int(kmap.max()), 1, -1):
            s = 2 ** k
            leaf = before[::s, ::s] == k
            bad = violation.reshape(kmap.shape[0] // s, s, kmap.shape[1] // s, s).any(axis=(1, 3)) & leaf
            if bad.any():
                kmap[_expand(bad, s)] = k - 1
                changed = True
        if not changed:
            return kmap


def triangulate(kmap: np.ndarray) -> tuple:
    """Triangles of a balanced quadtree (module docstring) as fine-grid vertex coordinates:
    ``(corners (F, 3, 2) of (j, i) with i unwrapped, leaf (F, 2) top-left (j0, i0) of each face's leaf)``."""
    rows, cols = kmap.shape
    tris, leaves = [], []
    for k in range(int(kmap.max()) + 1):
        s = 2 ** k
        jj, ii = np.nonzero((kmap.reshape(rows // s, s, cols // s, s) == k).all(axis=(1, 3)))
        if len(jj) == 0:
            continue
        j0, i0 = jj * s, ii * s
        a, b = np.stack([j0, i0], 1), np.stack([j0, i0 + s], 1)
        c, d = np.stack([j0 + s, i0 + s], 1), np.stack([j0 + s, i0], 1)
        if k == 0:
            flags = np.zeros((len(j0), 4), bool)
        else:
            top = np.where(j0 > 0, kmap[np.maximum(j0 - 1, 0), i0] < k, False)
            right = kmap[j0, (i0 + s) % cols] < k
            bottom = np.where(j0 + s < rows, kmap[np.minimum(j0 + s, rows - 1), i0] < k, False)
            left = kmap[j0, (i0 - 1) % cols] < k
            flags = np.stack([top, right, bottom, left], 1)
        plain = ~flags.any(axis=1)
        # the uniform grid's split (a, d, b), (b, d, c): faces the camera (tests/test_emitter.py)
        tris += [np.stack([a[plain], d[plain], b[plain]], 1), np.stack([b[plain], d[plain], c[plain]], 1)]
        leaves += [np.stack([j0[plain], i0[plain]], 1)] * 2
        fan = ~plain
        if fan.any():
            h = s // 2
            m = np.stack([j0 + h, i0 + h], 1)[fan]
            sides = [(a, b, np.stack([j0, i0 + h], 1)), (b, c, np.stack([j0 + h, i0 + s], 1)),
                     (c, d, np.stack([j0 + s, i0 + h], 1)), (d, a, np.stack([j0 + h, i0], 1))]
            for side, (start, end, mid) in enumerate(sides):
                start, end, mid, split = start[fan], end[fan], mid[fan], flags[fan, side]
                lo = np.stack([j0[fan], i0[fan]], 1)
                # the loop a -> b -> c -> d runs opposite to (a, d, b): each fan triangle is (m, end, start)
                tris.append(np.stack([m[~split], end[~split], start[~split]], 1))
                leaves.append(lo[~split])
                tris += [np.stack([m[split], mid[split], start[split]], 1), np.stack([m[split], end[split], mid[split]], 1)]
                leaves += [lo[split]] * 2
    return np.concatenate(tris), np.concatenate(leaves)


def vertex_ids(corners: np.ndarray, rows: int) -> np.ndarray:
    """Vertex index of fine-grid coordinates ``(..., 2)``: ring vertices ``(j - 1) W_f + i mod W_f``,
    then the north and the south pole."""
    cols = 2 * rows
    j, i = corners[..., 0], corners[..., 1]
    ids = (j - 1) * cols + np.mod(i, cols)
    ids = np.where(j == 0, (rows - 1) * cols, ids)
    return np.where(j == rows, (rows - 1) * cols + 1, ids)


def build(depth_m: np.ndarray, camera_height_m: float, face_budget: int, *, radiance_acescg=None,
          focus_m=None, rows: int = 256, geometry_tolerance_deg: float = GEOMETRY_TOLERANCE_DEG,
          radiance_tolerance: float = RADIANCE_TOLERANCE, max_cell_deg: float = MAX_CELL_DEG) -> dict:
    """The quadtree's triangles before culling: ``corners`` (F, 3, 2) fine-grid (j, i), ``leaf``
    (F, 2), ``kmap`` (rows, cols), ``grid`` (vertex positions), ``sigma`` (the tolerance factor
    used) and ``faces`` / ``points`` / ``st_values`` / ``st_idx`` (see :func:`mesh_arrays`)."""
    if face_budget < 16:
        raise InvalidParameterError(f"emitter face budget must be at least 16, got {face_budget}")
    if rows < 8 or rows & (rows - 1):
        raise InvalidParameterError(f"adaptive grid rows must be a power of two >= 8, got {rows}")
    top = int(np.log2(max(1, round(rows * max_cell_deg / 180.0))))
    grid = vertex_grid(depth_m, camera_height_m, rows)
    centre = conventions.camera_position_m(camera_height_m)
    focus = np.vstack([centre[None]] + ([np.asarray(focus_m, np.float64).reshape(-1, 3)] if focus_m is not None else []))
    lum = (cell_luminance(radiance_acescg, rows) if radiance_acescg is not None else np.zeros((rows, 2 * rows)))
    errors = level_errors(grid, lum, focus, top)
    geo_tol = np.radians(geometry_tolerance_deg)

    def attempt(sigma):
        kmap = leaf_levels(errors, geo_tol * sigma, radiance_tolerance * sigma)
        corners, leaf = triangulate(kmap)
        ids = vertex_ids(corners, rows)
        ok = (ids[:, 0] != ids[:, 1]) & (ids[:, 1] != ids[:, 2]) & (ids[:, 0] != ids[:, 2])
        return kmap, corners[ok], leaf[ok]

    sigma = 1.0
    kmap, corners, leaf = attempt(sigma)
    if len(corners) > face_budget:
        lo, hi = 0.0, 12.0  # log2 sigma
        best = None
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            trial = attempt(2.0 ** mid)
            if len(trial[1]) <= face_budget:
                hi, best = mid, (2.0 ** mid, trial)
            else:
                lo = mid
        if best is None:
            best = (2.0 ** hi, attempt(2.0 ** hi))
        sigma, (kmap, corners, leaf) = best
    return {"corners": corners, "leaf": leaf, "kmap": kmap, "grid": grid, "sigma": float(sigma), "rows": rows,
            **mesh_arrays(corners, grid, rows)}


def mesh_arrays(corners: np.ndarray, grid: np.ndarray, rows: int) -> dict:
    """``points`` (every ring vertex, then the poles), ``faces`` (F, 3), ``st_values`` (S, 2),
    ``st_idx`` (F, 3) of the triangles ``corners`` (fine-grid (j, i), i unwrapped)."""
    cols = 2 * rows
    points = np.concatenate([grid[1:-1, :-1].reshape(-1, 3), grid[0, :1], grid[-1, :1]])
    faces = vertex_ids(corners, rows)
    s = corners[..., 1] / cols
    t = 1.0 - corners[..., 0] / rows
    pole = (corners[..., 0] == 0) | (corners[..., 0] == rows)
    others = np.where(pole, 0.0, s).sum(axis=1, keepdims=True) / np.maximum((~pole).sum(axis=1, keepdims=True), 1)
    s = np.where(pole, others, s)
    st = np.stack([s, t], axis=-1).reshape(-1, 2)
    st_values, st_idx = np.unique(st, axis=0, return_inverse=True)
    return {"points": points, "faces": faces, "st_values": st_values, "st_idx": st_idx.reshape(-1, 3)}
