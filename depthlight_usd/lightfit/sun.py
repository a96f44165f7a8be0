"""A sun the photo does not see, found from the light and shadow it leaves
on the surfaces the photo does see.

A sunlit plate shows sunlit and shadowed ground of one material: the sunlit
part is brighter by the sun's irradiance, and where the line between them
falls is set by the sun's direction and the geometry that casts the shadow.
A sun above the frame is no cluster of the HDR estimate (nothing clipped
shows it), so the fit adds it as a hypothesis: a distant light of direction
``d`` (toward the sun) and irradiance ``s_c U`` on a plane facing it (a
scale per channel: the sun's colour is the data's too), which gives
receiver ``i`` (point ``p_i``, normal ``n_i``)

    S_i(d) = U max(n_i . d, 0) V(p_i, d)

``V`` is 1 when the ray from ``p_i`` toward ``d`` stays inside the room of
the depth panorama (:class:`~depthlight_usd.lightfit.transport.RoomGeometry`:
a point ``q`` is inside when ``|q - c| <= D(dir(q - c))``) for
``FAR_FIELD_M``, tested at ``VISIBILITY_STEPS`` points spaced geometrically
from ``VISIBILITY_START_M`` (a wall a metre away must not fall between two
samples); the sun can only stand where the depth is sky (at least
``FAR_FIELD_M`` from the camera), above the horizon and outside what the
photo saw (there it would be clipped and a cluster of its own).

Search (:func:`search`): every candidate direction of a grid
(``AZIMUTH_STEP_DEG`` x ``ELEVATION_STEP_DEG``) and every scale of a
log-spaced grid, with the albedos re-solved in closed form for each
(:func:`~depthlight_usd.lightfit.solve.best_albedo`, vectorised: the
per-region sums are quadratic in ``s``), scored by the mean relative residual
of the receivers, each capped at ``SCORE_CAP``; then the best direction
refined on a grid ``REFINE_STEP_DEG`` fine around it. The caller
(:func:`depthlight_usd.stages.light._sun_hypothesis`) refits everything
with the sun as three more bases (one per channel) and keeps it only when
the residual falls by ``MIN_GAIN`` (relative), the data set the scale (at
least ``MIN_SIGNIFICANCE`` standard errors from 0) and the rest of its
tests hold (docs/stages.md, "A sun the photo does not see").

With one long wall's shadow on the ground, the shadow's edge fixes only
``cot(el) sin(az)`` (its offset from the wall, across it): the direction
along a one-parameter family is then the grid's choice, and the record
says how flat the residual is along it (``residual_spread``). The ground's
irradiance ``s U sin(el)`` is what the plate measures; ``s`` follows from
the elevation found.

Reference: Lalonde, Efros and Narasimhan, "Estimating the natural
illumination conditions from a single outdoor image", IJCV 98 (2012), take
the shadows cast on the ground and the shading of surfaces as cues to the
sun's direction; here they enter one least-squares fit with the room's
other lights.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import conventions
from depthlight_usd.lightfit import solve

#: the sky: texels at least this far from the camera (the light fit's far field)
FAR_FIELD_M = 50.0
AZIMUTH_STEP_DEG, ELEVATION_STEP_DEG = 8.0, 5.0
ELEVATION_RANGE_DEG = (3.0, 87.0)
REFINE_STEP_DEG, REFINE_SPAN_DEG = 2.0, 8.0
VISIBILITY_STEPS, VISIBILITY_START_M = 40, 0.02
#: a segment sample counts as inside up to this fraction beyond the depth (its bilinear discretisation)
INSIDE_TOLERANCE = 0.005
#: scales tried, in units of U
SCALES = np.concatenate([[0.0], np.geomspace(0.05, 500.0, 48)])
#: the search's score: the mean of each receiver's relative residual, capped at this (a truncated L1
#: loss: a glossy or textured outlier counts at most this). A median ignored the shadow: the sunlit and
#: shadowed ground were a third of the courtyard's receivers, the back wall the rest
SCORE_CAP = 1.0
#: receivers scored per candidate in the coarse search (a deterministic subsample)
SEARCH_RECEIVERS = 200
#: the sun is kept when the refit's median residual is at most (1 - MIN_GAIN) of the fit without it
MIN_GAIN = 0.2
MIN_SIGNIFICANCE = 3.0


def candidate_directions(geometry, seen_small: np.ndarray, step_az_deg: float = AZIMUTH_STEP_DEG,
                         step_el_deg: float = ELEVATION_STEP_DEG, centre=None, span_deg: float | None = None):
    """``(C, 3)`` unit directions toward a possible sun: a grid over the upper
    hemisphere (or ``span_deg`` around ``centre``), kept where the depth
    panorama is sky (at least ``FAR_FIELD_M``) and the photo did not look
    (``seen_small``, the fit grid's seen mask); ``geometry``: the depth at
    full resolution (:func:`search`)."""
    if centre is None:
        az = np.arange(0.0, 360.0, step_az_deg)
        el = np.arange(ELEVATION_RANGE_DEG[0], ELEVATION_RANGE_DEG[1] + 1e-9, step_el_deg)
    else:
        c_az, c_el = azimuth_elevation_deg(centre)
        offsets = np.arange(-span_deg, span_deg + 1e-9, step_az_deg)
        az = c_az + offsets / max(np.cos(np.radians(c_el)), 0.2)
        el = np.clip(c_el + np.arange(-span_deg, span_deg + 1e-9, step_el_deg), *ELEVATION_RANGE_DEG)
    az_r, el_r = np.meshgrid(np.radians(az), np.radians(np.unique(el)))
    dirs = np.stack([np.sin(az_r) * np.cos(el_r), np.sin(el_r), np.cos(az_r) * np.cos(el_r)], axis=-1).reshape(-1, 3)
    height, width = seen_small.shape
    u, v = conventions.direction_to_uv(dirs)
    col = np.clip((u * width).astype(int), 0, width - 1)
    row = np.clip((v * height).astype(int), 0, height - 1)
    sky = geometry.depth_along(dirs) >= FAR_FIELD_M
    return dirs[sky & ~seen_small[row, col]]


def azimuth_elevation_deg(direction) -> tuple:
    """``(azimuth from +Z toward +X, elevation)`` of a direction, degrees."""
    d = np.asarray(direction, np.float64)
    return (float(np.degrees(np.arctan2(d[0], d[2])) % 360.0),
            float(np.degrees(np.arcsin(np.clip(d[1] / np.linalg.norm(d), -1.0, 1.0)))))


def irradiance(geometry, points_m: np.ndarray, normals: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """``(C, R)``: ``max(n_i . d, 0) V(p_i, d)`` for each direction and receiver (module docstring)."""
    steps = np.geomspace(VISIBILITY_START_M, FAR_FIELD_M, VISIBILITY_STEPS).astype(np.float32)
    start = (np.asarray(points_m) - geometry.camera_m).astype(np.float32)
    out = np.zeros((len(directions), len(points_m)), np.float32)
    for c, d in enumerate(np.asarray(directions, np.float32)):
        cos = np.maximum(normals @ d, 0.0)
        lit = np.flatnonzero(cos > 0)
        if not len(lit):
            continue
        rel = start[lit, None, :] + steps[None, :, None] * d[None, None, :]
        out[c, lit] = cos[lit] * geometry.inside(rel, INSIDE_TOLERANCE).all(axis=-1)
    return out


def _scores(observed, region, n_regions, e_fit, sun_e, unit_rgb, scales=SCALES) -> tuple:
    """``(score (C,), scale index (C, 3))``: for each candidate (``sun_e (C,
    R)``) and channel, the scale of ``scales`` whose mean capped relative
    residual (``SCORE_CAP``) over the receivers is least, the albedos re-solved per region for each
    (``rho = pi sum(B E w) / sum(E^2 w)``, ``E = E_fit + s S``, ``w = 1/(B +
    floor)^2``, clipped to the albedo bounds; the channels are independent:
    each has its albedos and its sun scale, so the sun takes its own colour);
    the score is the mean over the channels of those means."""
    weight = 1.0 / (observed + solve.RADIANCE_FLOOR) ** 2                        # (R, 3)
    onehot = np.zeros((len(region), n_regions))
    onehot[np.arange(len(region)), region] = 1.0
    sun_rgb = sun_e[..., None] * np.asarray(unit_rgb)[None, None, :]              # (C, R, 3)
    a = onehot.T @ (observed * e_fit * weight)                                  # (N, 3)
    p = onehot.T @ (e_fit ** 2 * weight)
    b = np.einsum("rn,crk->cnk", onehot, observed * weight * sun_rgb)            # (C, N, 3)
    q = np.einsum("rn,crk->cnk", onehot, e_fit * weight * sun_rgb)
    u = np.einsum("rn,crk->cnk", onehot, weight * sun_rgb ** 2)
    losses = np.empty((len(sun_e), len(scales), 3))
    for j, s in enumerate(scales):
        rho = np.clip(np.pi * (a[None] + s * b) / np.maximum(p[None] + 2 * s * q + s * s * u, 1e-300),
                      solve.RHO_MIN, solve.RHO_MAX)
        model = rho[:, region] / np.pi * (e_fit[None] + s * sun_rgb)            # (C, R, 3)
        rel = np.abs(model - observed[None]) / (observed[None] + solve.RADIANCE_FLOOR)
        losses[:, j] = np.minimum(rel, SCORE_CAP).mean(axis=1)
    best = losses.argmin(axis=1)                                                # (C, 3)
    return np.take_along_axis(losses, best[:, None, :], axis=1)[:, 0].mean(axis=-1), best


def search(geometry, seen_small, points_m, normals, observed, region, n_regions, e_fit, unit_rgb) -> dict | None:
    """The best sun hypothesis (module docstring), the occluders
    ``geometry`` a :class:`~depthlight_usd.lightfit.transport.RoomGeometry`
    of the depth at its own resolution: a depth averaged over the fit
    grid's blocks mixes a wall's top with the sky behind it (4.7 m and
    1000 m make 500 m), which lowered the courtyard's 1.2 m wall by a texel
    (0.2 m at 128 px) and the sun found with it by 5-9 degrees. ``{"direction", "irradiance"
    (R,): S_i / U, "residual_spread", "candidates"}`` or None where no
    direction can hold a sun. ``e_fit (R, 3)``: the receivers' irradiance
    from every other light at its fitted scale."""
    coarse = candidate_directions(geometry, seen_small)
    if not len(coarse):
        return None
    pick = np.arange(len(points_m))
    if len(pick) > SEARCH_RECEIVERS:
        pick = pick[np.linspace(0, len(pick) - 1, SEARCH_RECEIVERS).round().astype(int)]
    sub = (observed[pick], region[pick], n_regions, e_fit[pick])
    best_per_dir, _ = _scores(*sub, irradiance(geometry, points_m[pick], normals[pick], coarse), unit_rgb)
    c = int(np.argmin(best_per_dir))
    fine = candidate_directions(geometry, seen_small, REFINE_STEP_DEG, REFINE_STEP_DEG, centre=coarse[c],
                                span_deg=REFINE_SPAN_DEG)
    fine = np.concatenate([coarse[c:c + 1], fine])
    sun_e = irradiance(geometry, points_m, normals, fine)
    fine_scores, _ = _scores(observed, region, n_regions, e_fit, sun_e, unit_rgb)
    f = int(np.argmin(fine_scores))
    lit = best_per_dir[np.isfinite(best_per_dir)]
    return {"direction": fine[f] / np.linalg.norm(fine[f]), "irradiance": sun_e[f],
            # how many coarse directions score within 10 % of the best: a ridge (module docstring) or a peak
            "residual_spread": float(np.mean(lit <= 1.1 * best_per_dir[c])), "candidates": int(len(coarse))}
