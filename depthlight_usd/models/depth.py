"""Depth from a monocular network on perspective tiles of the panorama.

Contract (Depth Anything V2, as exported to ONNX): input ``1x3xHxW``
float32, RGB, sRGB-encoded in [0, 1] then normalised with the ImageNet mean
``(0.485, 0.456, 0.406)`` and std ``(0.229, 0.224, 0.225)``, H and W
multiples of 14 (518 by default; a model with a fixed input size gets that
size); output relative, affine-invariant *disparity* ``1xHxW`` or
``1x1xHxW``. Input and output names are read from the model.

A panorama is not a perspective image, so the model runs on ``K``
perspective tiles (``tiles``: ``cube`` = 6 faces, ``dense`` = 18 views; each
``tile_fov_deg`` wide, so neighbours overlap) and the tiles are merged:

1. **Sampling.** Tile ``k`` looks along ``R_k`` (yaw, pitch); its pixel
   directions are sampled bilinearly from the panorama (u wraps). The tile's
   model output is resized to the tile (bilinear) if it differs.
2. **Alignment.** Each tile's disparity is known up to its own scale and
   shift. With ``v_k(w)`` tile ``k``'s disparity at panorama direction ``w``,
   solve ``min sum_{i<j} sum_w w_ij (s_i v_i + t_i - s_j v_j - t_j)^2`` over
   the overlaps, with ``mean(s) = 1``, ``mean(t) = 0`` and a weak pull of
   every tile towards ``s = 1, t = 0`` (so a tile without overlap is left as
   it is); iteratively reweighted with Huber weights (``c = 1.345 sigma``,
   ``sigma = 1.4826 MAD``, at least 1e-3 of the disparity spread) against outliers (P. J. Huber, "Robust estimation
   of a location parameter", Ann. Math. Statist. 35, 1964).
3. **Blending.** ``D(w) = sum_k a_k (s_k v_k + t_k) / sum_k a_k`` with the
   window ``a_k = ((1 - x^2)(1 - y^2))^2`` of the tile's NDC ``(x, y)``: zero
   at every tile border, so there is no step where a tile ends, and the u =
   0/1 seam and the poles are inside tiles like any other direction.
4. **Metric.** Disparity is inverse distance up to an affine map,
   ``1/r = a D + b``. The floor prior fixes ``a, b``: below
   ``floor_below_deg`` under the horizon the panorama is taken to be floor,
   whose inverse distance is ``sin(-lat) / h`` for a camera ``h`` above it;
   ``a, b`` are fitted there (Huber IRLS again), then ``r = 1 / max(a D + b,
   1 / far_m)``, clamped to ``[0.05 m, far_m]``.

The merge runs at ``work_width_px`` (the panorama's width if smaller) and is
resampled to the panorama (bilinear, u wrapping).
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import conventions
from depthlight_usd.models import runtime

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
PATCH_PX = 14
LAYOUT_FOV_DEG = {"cube": 110.0, "dense": 90.0}
MIN_DISTANCE_M = 0.05


def tile_rotations(layout: str) -> list:
    """Camera-to-world rotations (3x3, columns right/up/back) of a tile layout.

    ``R = Ry(yaw) @ Ry(180) @ Rx(pitch)``: yaw 0 looks along +Z (u = 0.5),
    positive pitch looks up.
    """
    if layout == "cube":
        views = [(yaw, 0.0) for yaw in (0.0, 90.0, 180.0, 270.0)] + [(0.0, 90.0), (0.0, -90.0)]
    elif layout == "dense":
        views = ([(45.0 * i, 0.0) for i in range(8)] + [(90.0 * i + 45.0, 50.0) for i in range(4)]
                 + [(90.0 * i, -50.0) for i in range(4)] + [(0.0, 90.0), (0.0, -90.0)])
    else:
        raise ValueError(f"unknown tile layout {layout!r}")
    rotations = []
    for yaw, pitch in views:
        y = np.radians(yaw)
        ry = np.array([[np.cos(y), 0.0, np.sin(y)], [0.0, 1.0, 0.0], [-np.sin(y), 0.0, np.cos(y)]])
        rotations.append(ry @ conventions.camera_rotation(pitch))
    return rotations


def tile_directions(rotation: np.ndarray, fov_deg: float, size_px: int) -> np.ndarray:
    """``(S, S, 3)`` unit world directions through the tile's pixel centres."""
    tan = np.tan(np.radians(fov_deg) / 2)
    ndc = ((np.arange(size_px) + 0.5) / size_px * 2 - 1) * tan
    x, y = np.meshgrid(ndc, -ndc)
    cam = np.stack([x, y, -np.ones_like(x)], axis=-1)
    world = cam @ rotation.T
    return world / np.linalg.norm(world, axis=-1, keepdims=True)


def project_to_tile(dirs: np.ndarray, rotation: np.ndarray, fov_deg: float):
    """Tile NDC ``(x, y)`` of world directions ``(N, 3)``, and which land inside."""
    cam = dirs @ rotation
    forward = -cam[:, 2]
    tan = np.tan(np.radians(fov_deg) / 2)
    safe = np.where(forward > 1e-6, forward, 1.0)
    x, y = cam[:, 0] / safe / tan, cam[:, 1] / safe / tan
    inside = (forward > 1e-6) & (np.abs(x) < 1) & (np.abs(y) < 1)
    return x, y, inside


def align_tiles(values: np.ndarray, weights: np.ndarray, iterations: int = 6, max_pairs_px: int = 4000,
                prior: float = 1e-3) -> tuple:
    """Scales and shifts ``(K,)`` that bring each tile's disparity onto its
    neighbours' (step 2 of the module docstring).

    values, weights : ``(K, N)`` every tile's disparity and window at ``N``
    panorama directions (weight 0 where the tile does not see the direction).
    """
    k_tiles = values.shape[0]
    rng = np.random.default_rng(0)
    rows_i, rows_j, cols = [], [], []
    for i in range(k_tiles):
        for j in range(i + 1, k_tiles):
            both = np.flatnonzero((weights[i] > 1e-3) & (weights[j] > 1e-3))
            if both.size < 8:
                continue
            if both.size > max_pairs_px:
                both = rng.choice(both, max_pairs_px, replace=False)
            rows_i.append(np.full(both.size, i))
            rows_j.append(np.full(both.size, j))
            cols.append(both)
    scales, shifts = np.ones(k_tiles), np.zeros(k_tiles)
    if not cols:
        return scales, shifts
    ti, tj, px = (np.concatenate(a) for a in (rows_i, rows_j, cols))
    vi, vj = values[ti, px], values[tj, px]
    base_w = np.sqrt(weights[ti, px] * weights[tj, px])
    n = ti.size
    a = np.zeros((n + 2 + 2 * k_tiles, 2 * k_tiles))
    rhs = np.zeros(n + 2 + 2 * k_tiles)
    rows = np.arange(n)
    a[rows, ti], a[rows, tj] = vi, -vj
    a[rows, k_tiles + ti], a[rows, k_tiles + tj] = 1.0, -1.0
    spread = max(float(np.std(np.concatenate([vi, vj]))), 1e-12)
    gauge = 10.0 * np.sqrt(n) * spread
    a[n, :k_tiles], rhs[n] = gauge / k_tiles, gauge      # mean(s) = 1
    a[n + 1, k_tiles:] = gauge / spread / k_tiles          # mean(t) = 0
    pull = prior * np.sqrt(n / k_tiles)  # rows in disparity units: s rows times the spread, t rows as they are
    for k in range(k_tiles):
        a[n + 2 + k, k], rhs[n + 2 + k] = pull * spread, pull * spread  # s_k -> 1
        a[n + 2 + k_tiles + k, k_tiles + k] = pull                      # t_k -> 0
    robust = np.ones(n)
    for _ in range(iterations):
        w = np.concatenate([base_w * robust, np.ones(2 + 2 * k_tiles)])
        solution, *_ = np.linalg.lstsq(a * w[:, None], rhs * w, rcond=None)
        residual = a[:n] @ solution
        # noise floor 1e-3 of the disparity spread: exact data must not make every row an outlier
        sigma = max(1.4826 * float(np.median(np.abs(residual))), 1e-3 * spread)
        robust = np.minimum(1.0, 1.345 * sigma / np.maximum(np.abs(residual), 1e-12))
    return solution[:k_tiles], solution[k_tiles:]


def fit_floor(disparity: np.ndarray, lat: np.ndarray, camera_height_m: float, floor_below_deg: float,
              iterations: int = 6) -> tuple:
    """``a, b`` of ``1/r = a D + b`` from the floor prior (step 4); ``None`` when
    no pixel lies below ``floor_below_deg``."""
    floor = lat < -np.radians(floor_below_deg)
    if floor.sum() < 4:
        return None
    d = disparity[floor]
    target = np.sin(-lat[floor]) / camera_height_m
    design = np.stack([d, np.ones_like(d)], axis=1)
    robust = np.ones(d.size)
    for _ in range(iterations):
        coef, *_ = np.linalg.lstsq(design * robust[:, None], target * robust, rcond=None)
        residual = design @ coef - target
        sigma = max(1.4826 * float(np.median(np.abs(residual))), 1e-3 * float(np.ptp(target)) + 1e-12)
        robust = np.minimum(1.0, 1.345 * sigma / np.maximum(np.abs(residual), 1e-12))
    return float(coef[0]), float(coef[1])


def model_input_size(model: runtime.Model, name_size: tuple, input_size_px: int) -> int:
    """Square input size: the model's own when fixed, else ``input_size_px``
    rounded to the nearest multiple of 14 (at least 14)."""
    h, w = name_size
    if h is not None and w is not None:
        if h != w:
            raise model.fail(f"model input is fixed at {h}x{w}, tiles are square",
                             "export the model with a square (or dynamic) input size")
        return int(h)
    return max(PATCH_PX, int(round(input_size_px / PATCH_PX)) * PATCH_PX)


def predict_disparity(model: runtime.Model, tile_srgb: np.ndarray) -> np.ndarray:
    """The model's disparity ``(S, S)`` for a square sRGB tile ``(S, S, 3)``."""
    from depthlight_usd.core import image_io

    name, size = model.image_input(0, 3)
    side = tile_srgb.shape[0]
    model_px = model_input_size(model, size, side)
    x = tile_srgb if model_px == side else image_io.resize_area(tile_srgb, model_px, model_px)
    x = (x - IMAGENET_MEAN) / IMAGENET_STD
    out = runtime.hwc(model.run({name: runtime.nchw(x)})[0], 1, model, f"output {model.outputs[0].name!r}")
    out = out[:, :, 0]
    return out if out.shape == (side, side) else image_io.resize_area(out, side, side)


def panorama_distance(pano_ldr_acescg: np.ndarray, camera_height_m: float, model: runtime.Model, *,
                      tiles: str = "cube", tile_fov_deg: float | None = None, input_size_px: int = 518,
                      floor_below_deg: float = 35.0, far_m: float = 100.0, work_width_px: int = 1024) -> np.ndarray:
    """Metric distance ``(H, W)`` of every panorama pixel (module docstring)."""
    from depthlight_usd.core.colour import acescg_to_rec709, srgb_encode
    from depthlight_usd.core.sampling import sample_bilinear, sample_panorama

    if tiles not in LAYOUT_FOV_DEG:
        raise model.fail(f"unknown tile layout {tiles!r}", f"use one of {', '.join(LAYOUT_FOV_DEG)}")
    fov = float(tile_fov_deg or LAYOUT_FOV_DEG[tiles])
    if not 30.0 <= fov <= 150.0:
        raise model.fail(f"tile_fov_deg {fov} is outside 30..150", "give a tile field of view in degrees")
    height, width = pano_ldr_acescg.shape[:2]
    name, size = model.image_input(0, 3)
    side = model_input_size(model, size, input_size_px)
    srgb = srgb_encode(np.clip(acescg_to_rec709(pano_ldr_acescg), 0.0, 1.0)).astype(np.float32)
    work_w = min(int(work_width_px), width)
    work_h = max(1, work_w // 2)
    u, v = conventions.pixel_centres_uv(work_w, work_h)
    dirs = conventions.uv_to_direction(u, v).reshape(-1, 3)
    rotations = tile_rotations(tiles)
    values = np.zeros((len(rotations), dirs.shape[0]), np.float64)
    weights = np.zeros_like(values)
    for k, rotation in enumerate(rotations):
        tile_dirs = tile_directions(rotation, fov, side)
        tu, tv = conventions.direction_to_uv(tile_dirs)
        tile = np.clip(sample_panorama(srgb, tu, tv), 0.0, 1.0)
        disparity = predict_disparity(model, tile)
        x, y, inside = project_to_tile(dirs, rotation, fov)
        col = (x[inside] + 1) / 2 * side - 0.5
        row = (1 - y[inside]) / 2 * side - 0.5
        values[k, inside] = sample_bilinear(disparity[:, :, None], col, row)[:, 0]
        weights[k, inside] = ((1 - x[inside] ** 2) * (1 - y[inside] ** 2)) ** 2
    scales, shifts = align_tiles(values, weights)
    aligned = scales[:, None] * values + shifts[:, None]
    total = weights.sum(axis=0)
    blended = (weights * aligned).sum(axis=0) / np.maximum(total, 1e-12)
    lat = np.pi * (0.5 - v.reshape(-1))
    fit = fit_floor(blended, lat, camera_height_m, floor_below_deg)
    if fit is None or fit[0] <= 0:
        raise model.fail("the model's output does not grow towards the floor below the camera",
                         "use a model that outputs disparity (inverse depth), e.g. Depth Anything V2")
    a, b = fit
    inverse = np.maximum(a * blended + b, 1.0 / far_m)
    distance = np.clip(1.0 / inverse, MIN_DISTANCE_M, far_m).reshape(work_h, work_w).astype(np.float32)
    if (work_w, work_h) != (width, height):
        fu, fv = conventions.pixel_centres_uv(width, height)
        distance = sample_panorama(distance[:, :, None], fu, fv)[:, :, 0]
    return distance.astype(np.float32)
