"""Stage ``depth``: distance (metres, along each ray from the camera) of every
panorama pixel. Writes ``textures/depth.exr`` (one channel ``Z``, float).

Method ``room-prior`` (default)
    The room is a floor at y = 0 (the camera at height h above it), a
    ceiling at ``ceiling_height_m`` (a given one must be above the camera; the
    estimate's 2.7 m fallback is dropped when the camera is at or above it)
    and vertical walls whose horizontal distance ``r(phi)`` depends on the
    azimuth. A ray of latitude ``lat`` and azimuth ``phi`` hits::

        floor    t = h / sin(-lat)                    (lat < 0)
        ceiling  t = (c - h) / sin(lat)               (lat > 0)
        wall     t = r(phi) / cos(lat)

    and its depth is the nearest hit, clamped to ``far_m``.
    ``r(phi)`` comes from the floor/wall boundary seen in the photo: in each
    seen column below the horizon the strongest vertical luminance edge
    (after a blur of ``EDGE_SIGMA_PX``, located to a fraction of a row by a
    parabola through its gradient peak) is the boundary candidate, kept when it stands
    out (``edge_contrast`` times the column's median gradient); it gives the
    floor point at horizontal distance ``h / tan(-lat_b)``. Edges within
    ``LIGHT_MARGIN_PX`` rows of a clipped pixel are not candidates: a window
    or lamp reaching below the horizon has the strongest edge of its column
    (its lower rim), which is no floor line; taken as one it put a 4 m wall
    at 22-24 m (eval rooms 1 and 7), and the lights with it. An axis-aligned
    box (walls at +-X, +-Z) is fitted to those points (each assigned to the
    wall its azimuth hits first, each wall set to the median of its points,
    three rounds); walls with no points keep ``wall_distance_m``. Where the
    boundary was seen beyond the box, ``r(phi)`` follows the (median-filtered)
    detections, blended into the box by their confidence (a nearer line is
    taken for furniture in front of the wall); elsewhere it is the box. With
    nothing seen (a black photo) the room is the default box.
    The ceiling height, unless given (``ceiling_height_m``, ``--ceiling-height``),
    comes from the wall/ceiling line the same way, above the horizon, over
    the columns whose wall distance ``r`` was measured: ``c = h + r tan(lat_c)``,
    the median over at least ``MIN_CEILING_COLUMNS`` columns, else
    ``DEFAULT_CEILING_M`` (2.7 m). On eval rooms 1-10 a wrong ceiling (the
    old fixed 2.7 m against 2.5-3.0 m) moved the light fit's energy by up to 30 %.
    Outdoors (no ceiling given and a clear sky at the photo's top,
    :func:`sky_mask`) there is no ceiling: the sky texels get ``sky_m``
    and the walls end where the sky begins; the floor lines skip the
    shadows' edges (:func:`shadow_edges`) and the photo's border rows.
Method ``file``
    A user depth EXR (metres along the ray, lat-long, channel Z or the
    first one), resized to the panorama. NaN, Inf or non-positive values are
    refused.
Method ``onnx``
    A monocular depth network (Depth Anything V2 contract) run on
    overlapping perspective tiles, aligned, blended and made metric with the
    floor prior: :mod:`depthlight_usd.models.depth`. Options ``model``
    (``--depth-model``), ``tiles`` (``cube`` / ``dense``), ``tile_fov_deg``,
    ``input_size_px`` (518), ``floor_below_deg`` (35), ``far_m`` (100),
    ``work_width_px`` (1024).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from depthlight_usd.core import image_io, layout
from depthlight_usd.core.colour import acescg_to_rec709, luminance_rec709, srgb_encode
from depthlight_usd.core.registry import Registry
from depthlight_usd.core.sampling import label_wrapped, sphere_mean_radiance
from depthlight_usd.errors import InputFileError, InvalidParameterError
from depthlight_usd.framework.stage import StageSpec, model_inputs
from depthlight_usd.lightfit.clusters import clipped_mask

METHODS = Registry("depth", default="room-prior")
MIN_WALL_M = 0.3
#: rows around a clipped pixel where no floor/wall boundary is looked for: the blur (sigma 1.5 px) spreads
#: a light's rim over about 3 rows either side
LIGHT_MARGIN_PX = 4
#: blur of the luminance before the edge search (pixels): enough to quiet plaster texture; wider blurs pull the
#: floor line down into the floor's own shading ramp (the floor at a wall's foot is darker, as the window above
#: lights it at grazing angles): sigma 1.5 put the far walls of eval rooms 1-10 at 0.90x their distance, 0.7 at 0.93x
EDGE_SIGMA_PX = 0.7
#: columns of wall/ceiling line needed to estimate the ceiling height (else ``DEFAULT_CEILING_M``)
MIN_CEILING_COLUMNS = 16
#: the highest ceiling above the camera the estimate may give (metres): a hall, not a sky
MAX_CEILING_ABOVE_M = 10.0
DEFAULT_CEILING_M = 2.7
#: the room prior's farthest distance (metres): what lies beyond (an open ceiling, the floor at the horizon)
#: is put there
FAR_M = 100.0
#: the distance (metres) of a clear sky the photo shows (:func:`sky_mask`): the file method's farthest, the
#: far field for objects up to 8 m from the camera (``D_far = r / sin 0.5 deg``, emission/analysis.py), so
#: the hybrid emitter makes it a dome and its sun a distant light the mesh does not shadow (at ``FAR_M`` the
#: sky stayed a closed mesh 100 m away that hid the sun from the objects: their shadows 165 degrees off)
SKY_M = 1000.0
#: latitudes (degrees) searched for the floor/wall and the wall/ceiling lines
FLOOR_SEARCH_LAT_DEG = (-75.0, -3.0)
CEILING_SEARCH_LAT_DEG = (3.0, 75.0)
#: a clear sky (linear Rec.709): blue at least this many times red (1.5-3 for a clear sky high above the
#: horizon, the photo's top; the sunlit courtyard's 2.3) and at least green; a room under a cool white
#: balance reads 1.1-1.25
SKY_BLUE_OVER_RED = 1.4
#: ... and at least this share of the luminance of the sky at the photo's top: a surface the sky alone lights
#: (a shadow, a wall facing away from the sun) is bluish too, but dimmer (its albedo times its view of the
#: sky: the courtyard's shadowed walls 0.25-0.4 of its sky)
SKY_MIN_LUMINANCE = 0.5
#: the photo shows the sky when at least this share of its top row (each seen column's highest texel) is sky
#: (blue, or the glow of a low sun next to it) and at least ``SKY_BLUE_SHARE`` blue. Measured on 16 crops
#: (8 headings, pitch 0 and 15 degrees, 75 degrees wide) of each ``../shared/data/hdri`` panorama: the
#: indoor ones' top rows at most 0.36 sky (the vestibule's windows), the outdoor ones' 0.71-1.0 where
#: any of it was blue; eval rooms 1-10 and the two XML scenes 0
SKY_TOP_SHARE = 0.6
SKY_BLUE_SHARE = 0.05
#: a seen texel whose channels each differ from every 4-neighbour's by less than this (relative) is smooth: a
#: sky's glow changes by under 1 % a texel at the pipeline's 2048 px, an 8-bit photo's steps are 1-4 %
SKY_SMOOTH_REL = 0.08
#: the sky reaches at most this far below the horizon (degrees): a level ground at the camera's height h
#: meets every lower ray within h / tan(2 deg) = 29 h, so bluer texels below are ground or a wall
SKY_BELOW_HORIZON_DEG = 2.0
#: a shadow's edge on sunlit ground: the dark side is at most 1 / this as bright as the lit side ...
SHADOW_CONTRAST = 1.5
#: ... and bluer (blue over red) by at least this factor: lit by the sky alone, not by the sun and the sky
SHADOW_BLUE_SHIFT = 1.2
#: rows either side of a row edge where its two sides' colours are read (the blur spreads an edge over ~2)
SHADOW_SIDE_PX = 2


def _strongest_edges(lum: np.ndarray, valid: np.ndarray, edge_contrast: float):
    """Per column: the sub-row position (in row-edge coordinates: rows span
    ``[j, j + 1)``) of the strongest vertical luminance edge among ``valid``
    row pairs, and its confidence in [0, 1] (0 where none stands out).

    The edge between rows ``j`` and ``j + 1`` lies at ``y = j + 1``; the peak
    of ``g_j = |l_{j+1} - l_j|`` is refined by the parabola through
    ``g_{j-1}, g_j, g_{j+1}``: ``y = j + 1 + (g_{j-1} - g_{j+1}) / (2 (g_{j-1} - 2 g_j + g_{j+1}))``
    (e.g. Szeliski, *Computer Vision*, 2nd ed., sec. 7.2.1).
    """
    width = lum.shape[1]
    grad = np.abs(np.diff(lum, axis=0))
    g = np.where(valid, grad, 0.0)
    best = g.argmax(axis=0)
    cols = np.arange(width)
    peak = g[best, cols]
    counts = valid.sum(axis=0)
    masked = np.where(valid, grad, np.nan)
    with np.errstate(all="ignore"):
        median = np.nanmedian(np.where(counts[None, :] > 0, masked, 0.0), axis=0)
    contrast = peak / np.maximum(median, 1e-4)
    ok = (counts >= 8) & (peak > 0.01) & (contrast >= edge_contrast)
    confidence = np.where(ok, np.clip((contrast - edge_contrast) / edge_contrast, 0.0, 1.0) * 0.5 + 0.5, 0.0)
    below = g[np.maximum(best - 1, 0), cols]
    above = g[np.minimum(best + 1, g.shape[0] - 1), cols]
    curvature = below - 2.0 * peak + above
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.where(curvature < -1e-9, 0.5 * (below - above) / curvature, 0.0)
    return best + 1.0 + np.clip(offset, -0.5, 0.5), confidence


def _edge_inputs(pano_ldr: np.ndarray, mask: np.ndarray, outdoor: bool = False):
    """Luminance (display-encoded, lightly blurred), the row pairs both seen
    and away from clipped lights (and, ``outdoor``, away from the photo's
    border and not at a shadow's edge: :func:`shadow_edges`), and each row
    edge's latitude (degrees)."""
    height = mask.shape[0]
    lum = srgb_encode(acescg_to_rec709(pano_ldr)).mean(axis=-1)
    lum = ndimage.gaussian_filter(lum, sigma=EDGE_SIGMA_PX, mode=("nearest", "wrap"))
    seen = mask > 0
    if outdoor:
        # the photo's border rows are blurred with the panorama's fill: without the shadows' edges, the step
        # there outshone the shaded walls' feet (the sunlit courtyard's back wall at 3.4 m, true 9 m). Indoors
        # the floor lines outshine it; this margin there moved the walls of 12 eval worlds either way (room 2's
        # seen depth error 5.4 -> 3.4 %, the modern hall's 23 -> 31 %), so rooms keep their border rows
        seen = ndimage.binary_erosion(seen, structure=np.ones((3, 1), bool), border_value=1)
    near_light = ndimage.binary_dilation(clipped_mask(pano_ldr), iterations=LIGHT_MARGIN_PX)
    valid = seen[:-1] & seen[1:] & ~(near_light[:-1] | near_light[1:])
    if outdoor:  # the whole blurred edge: the rows next to the test's also stand out
        valid &= ~ndimage.binary_dilation(shadow_edges(pano_ldr), structure=np.ones((3, 1), bool))
    lat_edge_deg = 90.0 - 180.0 * np.arange(1, height) / height
    return lum, valid, lat_edge_deg


def sky_mask(pano_ldr: np.ndarray, mask: np.ndarray):
    """The clear sky of an outdoor photo, ``(H, W)`` bool, or None when the
    photo's top shows none (a room: its ceiling, a wall).

    A texel is blue sky when, in linear Rec.709, ``B >= SKY_BLUE_OVER_RED R``,
    ``B >= G`` and its luminance is at least ``SKY_MIN_LUMINANCE`` of the
    median luminance ``Y_top`` of the blue texels of the photo's top row
    (each seen column's highest texel). A seen texel that bright and smooth
    (each channel within ``SKY_SMOOTH_REL`` of its 4 neighbours') is sky of
    any colour: the warm glow around a low sun, which a skyline's step
    separates from the land. No sky lies more than ``SKY_BELOW_HORIZON_DEG``
    below the horizon (the panorama is level: the camera stage took out
    its tilt). The photo shows the sky when at least
    ``SKY_BLUE_SHARE`` of its top row is blue sky and ``SKY_TOP_SHARE`` sky;
    the sky is then every 8-connected region of sky texels (seen, or blue
    where the panorama stage filled) that holds one of the top row's, with
    what it encloses where the photo saw it (the sun's disc, a cloud). Blue sky light is what makes
    a clear day's shadows blue (Rayleigh scattering); an overcast sky casts
    no sun shadow, and the box's ceiling lights a room alike.
    Reference: Lalonde, Efros and Narasimhan, "Detecting ground shadows in
    outdoor consumer photographs", ECCV 2010, and "Estimating the natural
    illumination conditions from a single outdoor image", IJCV 98 (2012),
    use the sky's colour and its place at the top of the photo the same way.
    """
    rec709 = np.maximum(acescg_to_rec709(np.asarray(pano_ldr, np.float64)[..., :3]), 0.0)
    red, green, blue = rec709[..., 0], rec709[..., 1], rec709[..., 2]
    luminance = luminance_rec709(rec709)
    blueish = (blue >= SKY_BLUE_OVER_RED * red) & (blue >= green) & (luminance > 0)
    seen = mask > 0
    columns = np.flatnonzero(seen.any(axis=0))
    if columns.size == 0:
        return None
    top_rows = seen[:, columns].argmax(axis=0)
    top_blue = blueish[top_rows, columns]
    if top_blue.mean() < SKY_BLUE_SHARE:
        return None
    reference = float(np.median(luminance[top_rows[top_blue], columns[top_blue]]))
    bright = luminance >= SKY_MIN_LUMINANCE * reference
    sky_texel = bright & (blueish | _smooth(rec709, seen & bright & ~blueish))
    top_sky = sky_texel[top_rows, columns]
    if top_sky.mean() < SKY_TOP_SHARE:
        return None
    height = sky_texel.shape[0]
    above = 90.0 - 180.0 * (np.arange(height) + 0.5) / height > -SKY_BELOW_HORIZON_DEG
    labels, _count = label_wrapped(sky_texel & above[:, None])
    keep = np.unique(labels[top_rows[top_sky], columns[top_sky]])
    keep = keep[keep > 0]
    if not keep.size:
        return None
    sky = np.isin(labels, keep)
    # what the sky encloses where the photo saw it (the sun's disc, a cloud); in the fill a hole is most often
    # the fill's copy of a seen light (a mirrored sun), a hypothesis the light fit must be free to take out,
    # which the far field, kept as estimated, is not (a seen sun's copies stayed in the sky 4x its texels)
    return sky | (ndimage.binary_fill_holes(sky) & seen)


def _smooth(rec709: np.ndarray, where: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: the texels of ``where`` whose every channel is within ``SKY_SMOOTH_REL``
    (relative) of each 4-neighbour's (columns wrapping round the panorama, rows clamped at the poles:
    there the row itself); tested only where asked (the seen, bright texels: a few percent of the sphere)."""
    height, width = where.shape
    rows, cols = np.nonzero(where)
    centre = rec709[rows, cols]
    ok = np.ones(len(rows), bool)
    for d_row, d_col in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        other = rec709[np.clip(rows + d_row, 0, height - 1), (cols + d_col) % width]
        step = np.abs(centre - other) / np.maximum(np.maximum(centre, other), 1e-6)
        ok &= step.max(axis=-1) < SKY_SMOOTH_REL
    out = np.zeros_like(where)
    out[rows[ok], cols[ok]] = True
    return out


def shadow_edges(pano_ldr: np.ndarray) -> np.ndarray:
    """``(H - 1, W)`` bool: the row edges (between rows ``j`` and ``j + 1``)
    that are a shadow's edge on sunlit ground: the colours ``SHADOW_SIDE_PX``
    rows either side differ in luminance by at least ``SHADOW_CONTRAST`` and
    the darker side is bluer (blue over red) by at least ``SHADOW_BLUE_SHIFT``.
    Sunlit ground is lit by the sun and the sky, its shadow by the sky
    alone, so across the shadow's edge the colour shifts toward the sky's
    blue while the material stays; across a wall's foot in the shade both
    sides share the sky's light and only the albedos differ (the
    illumination ratio cue of Lalonde et al., ECCV 2010, see
    :func:`sky_mask`). On the sunlit courtyard the floor lines were the
    walls' shadows without this test: the box's walls at 1.53 m and 6.95 m
    against 3 m and 9 m."""
    rec709 = np.maximum(acescg_to_rec709(np.asarray(pano_ldr, np.float64)[..., :3]), 0.0)
    rec709 = ndimage.gaussian_filter(rec709, sigma=(EDGE_SIGMA_PX, EDGE_SIGMA_PX, 0), mode=("nearest", "wrap", "nearest"))
    k = SHADOW_SIDE_PX
    height = rec709.shape[0]
    padded = np.concatenate([np.repeat(rec709[:1], k, axis=0), rec709, np.repeat(rec709[-1:], k, axis=0)])
    # the edge between rows j and j + 1 (j = 0 .. H - 2): rows j - k + 1 above and j + k below it
    above, below = padded[1:height], padded[2 * k: 2 * k + height - 1]
    upper_brighter = (luminance_rec709(above) >= luminance_rec709(below))[..., None]
    bright, dark = np.where(upper_brighter, above, below), np.where(upper_brighter, below, above)
    lum_bright, lum_dark = luminance_rec709(bright), luminance_rec709(dark)
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = (dark[..., 2] / np.maximum(dark[..., 0], 1e-9)) / (bright[..., 2] / np.maximum(bright[..., 0], 1e-9))
    return (lum_bright >= SHADOW_CONTRAST * np.maximum(lum_dark, 1e-9)) & (shift >= SHADOW_BLUE_SHIFT)


def _detect_boundary(edges, edge_contrast, search_lat_deg):
    """Per column: latitude (radians) of the boundary line within
    ``search_lat_deg`` (the floor/wall or the wall/ceiling line) and a
    confidence in [0, 1] (0 where nothing reliable was seen), from
    :func:`_edge_inputs`'s ``edges``."""
    lum, valid, lat_edge_deg = edges
    height = lum.shape[0]
    band = (lat_edge_deg > search_lat_deg[0]) & (lat_edge_deg < search_lat_deg[1])
    position, confidence = _strongest_edges(lum, valid & band[:, None], edge_contrast)
    return np.pi * (0.5 - position / height), confidence


def estimate_ceiling_m(lat_ceiling: np.ndarray, confidence: np.ndarray, wall_m: np.ndarray,
                       camera_height_m: float):
    """Ceiling height from the wall/ceiling line over walls of known distance:
    ``c = h + r tan(lat_c)`` per column, the median over columns whose wall
    distance was measured. ``None`` with fewer than ``MIN_CEILING_COLUMNS``."""
    good = (confidence > 0) & np.isfinite(wall_m)
    if good.sum() < MIN_CEILING_COLUMNS:
        return None
    heights = camera_height_m + wall_m[good] * np.tan(lat_ceiling[good])
    return float(np.clip(np.median(heights), camera_height_m + MIN_WALL_M, camera_height_m + MAX_CEILING_ABOVE_M))


def fit_box(points_xz: np.ndarray, default_m: float, rounds: int = 3) -> np.ndarray:
    """Distances (+X, -X, +Z, -Z) of an axis-aligned box of walls around the
    camera fitted to floor points on the walls' feet."""
    dist = np.full(4, float(default_m))
    if len(points_xz) == 0:
        return dist
    axis = np.array([0, 0, 1, 1])
    sign = np.array([1.0, -1.0, 1.0, -1.0])
    for _ in range(rounds):
        comp = points_xz[:, axis] * sign  # distance of each point along each wall's normal
        with np.errstate(divide="ignore", invalid="ignore"):
            norm = np.linalg.norm(points_xz, axis=1, keepdims=True)
            direction = comp / np.maximum(norm, 1e-9)
            t = np.where(direction > 1e-6, dist / direction, np.inf)
        face = t.argmin(axis=1)
        for f in range(4):
            sel = comp[face == f, f]
            if sel.size >= 5:
                dist[f] = max(MIN_WALL_M, float(np.median(sel)))
    return dist


def box_wall_distance(lon: np.ndarray, box_m: np.ndarray) -> np.ndarray:
    """Horizontal distance from the camera to the box walls along azimuth lon
    (direction (sin lon, cos lon) in XZ)."""
    x, z = np.sin(lon), np.cos(lon)
    with np.errstate(divide="ignore"):
        tx = np.where(x > 1e-9, box_m[0] / np.maximum(x, 1e-9), np.where(x < -1e-9, box_m[1] / np.maximum(-x, 1e-9), np.inf))
        tz = np.where(z > 1e-9, box_m[2] / np.maximum(z, 1e-9), np.where(z < -1e-9, box_m[3] / np.maximum(-z, 1e-9), np.inf))
    return np.minimum(tx, tz)


def layout_depth(wall_m_per_column: np.ndarray, height_px: int, camera_height_m: float,
                 ceiling_height_m: float | None, far_m: float) -> np.ndarray:
    """Depth of a floor / ceiling / walls room for each panorama pixel."""
    width_px = wall_m_per_column.shape[0]
    lat = np.pi * (0.5 - (np.arange(height_px) + 0.5) / height_px)
    sin_lat, cos_lat = np.sin(lat)[:, None], np.cos(lat)[:, None]
    t = np.broadcast_to(wall_m_per_column[None, :] / np.maximum(cos_lat, 1e-9), (height_px, width_px)).copy()
    down = sin_lat < 0
    t = np.where(down, np.minimum(t, camera_height_m / np.where(down, -sin_lat, 1.0)), t)
    if ceiling_height_m is not None and ceiling_height_m > camera_height_m:
        up = sin_lat > 0
        t = np.where(up, np.minimum(t, (ceiling_height_m - camera_height_m) / np.where(up, sin_lat, 1.0)), t)
    return np.clip(t, 1e-4, far_m).astype(np.float32)


@METHODS.register("room-prior", "floor + ceiling + walls fitted to the floor/wall and wall/ceiling lines, scaled by camera height; open above a clear sky")
def room_prior(pano_ldr, mask, camera_height_m, *, ceiling_height_m: float | None = None, wall_distance_m: float = 3.0,
               far_m: float = FAR_M, sky_m: float = SKY_M, edge_contrast: float = 3.0, max_wall_m: float = 30.0,
               depth_file=None):
    """See the module docstring. Returns ``(H, W)`` metres."""
    if not (np.isfinite(edge_contrast) and 1.0 <= edge_contrast <= 100.0):
        raise InvalidParameterError(f"depth option edge_contrast must be 1..100 (times a column's median gradient; "
                                    f"default 3), got {edge_contrast}")
    if not (np.isfinite(max_wall_m) and 0 < max_wall_m <= 1000.0):
        raise InvalidParameterError(f"depth option max_wall_m must be a positive number of metres up to 1000, got "
                                    f"{max_wall_m}")
    for name, value in (("ceiling_height_m", ceiling_height_m), ("wall_distance_m", wall_distance_m), ("far_m", far_m),
                        ("sky_m", sky_m)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise InvalidParameterError(f"depth option {name} must be a positive number of metres, got {value}")
    height, width = mask.shape
    h = float(camera_height_m)
    if ceiling_height_m is not None and ceiling_height_m <= h:
        raise InvalidParameterError(f"--ceiling-height {ceiling_height_m:g} m is not above the camera ({h:g} m above the "
                                    "floor): give the ceiling's height above the floor, higher than --camera-height")
    sky = sky_mask(pano_ldr, mask) if ceiling_height_m is None else None  # a given ceiling: a room
    edges = _edge_inputs(pano_ldr, mask, outdoor=sky is not None)  # one blur and light mask for both lines
    lat_b, conf = _detect_boundary(edges, edge_contrast, FLOOR_SEARCH_LAT_DEG)
    lon = np.pi * (1.0 - 2.0 * (np.arange(width) + 0.5) / width)
    r_det = np.clip(h / np.tan(np.maximum(-lat_b, 1e-3)), MIN_WALL_M, max_wall_m)
    good = conf > 0
    pts = np.stack([r_det * np.sin(lon), r_det * np.cos(lon)], axis=1)[good]
    box = fit_box(pts, max(wall_distance_m, MIN_WALL_M))
    r_box = box_wall_distance(lon, box)
    if good.any():
        window = max(3, width // 64) | 1
        padded = np.concatenate([r_det[-window:], r_det, r_det[:window]])
        r_med = ndimage.median_filter(padded, size=window)[window:-window]
        weight = ndimage.gaussian_filter1d(conf, sigma=max(1.0, width / 128), mode="wrap")
        # only where the line lies beyond the box: a nearer line is most often furniture standing in front of
        # the wall (a table's foot), which as a wall would misplace the wall above it; a farther one is a wall
        # the box does not have (a doorway, an alcove, a hall going on). Following both moved the fitted
        # light of eval rooms 7 and 10 by -24 % / +33 %; farther only: 1.01x and 0.92x the true energy
        beyond = np.maximum(np.where(good, r_med, r_box) - r_box, 0.0)
        r = r_box + np.clip(weight, 0.0, 1.0) * beyond
    else:
        r = r_box
    r = np.clip(r, MIN_WALL_M, far_m)
    if sky is not None:  # open above: the walls stand as high as the sky's lower edge
        return np.where(sky, np.float32(sky_m), layout_depth(r, height, h, None, far_m))
    if ceiling_height_m is None:
        lat_c, conf_c = _detect_boundary(edges, edge_contrast, CEILING_SEARCH_LAT_DEG)
        ceiling_height_m = estimate_ceiling_m(lat_c, np.where(good, conf_c, 0.0), r, h) or DEFAULT_CEILING_M
    ceiling = ceiling_height_m if ceiling_height_m > h else None
    return layout_depth(r, height, h, ceiling, far_m)


@METHODS.register("file", "a depth EXR you supply (metres along each ray, lat-long)")
def depth_from_file(pano_ldr, mask, camera_height_m, *, depth_file=None, far_m: float = 1000.0):
    if not depth_file:
        raise InvalidParameterError("depth method 'file' needs --depth-file PATH (a lat-long depth EXR in metres)")
    pixels = image_io.read_image(depth_file, what="depth file")
    image_io.require_finite(pixels, depth_file, what="depth file")
    depth = pixels[:, :, 0]
    if (depth <= 0).any():
        raise InputFileError(f"depth file {depth_file} has {int((depth <= 0).sum())} pixels <= 0; depth must be positive metres")
    height, width = mask.shape
    if depth.shape != (height, width):
        depth = image_io.resize_area(depth[:, :, None], width, height)[:, :, 0]
    return np.clip(depth, 1e-4, far_m).astype(np.float32)


@METHODS.register("onnx", "monocular depth network (Depth Anything V2 ONNX) on aligned perspective tiles")
def depth_onnx(pano_ldr, mask, camera_height_m, *, depth_file=None, model=None, tiles: str = "cube",
               tile_fov_deg: float | None = None, input_size_px: int = 518, floor_below_deg: float = 35.0,
               far_m: float = 100.0, work_width_px: int = 1024):
    from depthlight_usd.models import depth, runtime

    network = runtime.load_model(model, "depth", "onnx")
    return depth.panorama_distance(pano_ldr, camera_height_m, network, tiles=tiles, tile_fov_deg=tile_fov_deg,
                                   input_size_px=int(input_size_px), floor_below_deg=float(floor_below_deg),
                                   far_m=float(far_m), work_width_px=int(work_width_px))


def _inputs(params, shot_dir):
    files = [layout.PANO_LDR, layout.PANO_MASK]
    if params.depth_file and params.method("depth") == "file":
        files.append(params.depth_file)
    return files + model_inputs(params, "depth")


def _parameters(params, preset):
    return {"camera_height_m": params.camera_height_m, "options": params.stage_options("depth")}


def _compute(ctx):
    params = ctx.params
    ldr = ctx.read_texture(layout.PANO_LDR, 3)
    mask = ctx.read_texture(layout.PANO_MASK, 1)[:, :, 0]
    method = METHODS.get(params.method("depth"))
    depth = method.function(ldr, mask, params.camera_height_m, depth_file=params.depth_file,
                            **params.stage_options("depth"))
    ctx.write_exr(layout.DEPTH, depth, channels=["Z"], force_float=True)
    lines = [f"depth {float(depth.min()):.2f} .. {float(depth.max()):.2f} m"]
    if (params.method("depth") or METHODS.default) == "room-prior":  # the zenith ray meets the ceiling: c = h + depth
        zenith_m = float(np.median(depth[0]))
        options = params.stage_options("depth")
        far_m = float(options.get("far_m", FAR_M))
        sky_m = float(options.get("sky_m", SKY_M))
        if sky_m != far_m and abs(zenith_m - sky_m) <= 1e-6 * sky_m:
            share = sphere_mean_radiance((np.abs(depth - sky_m) <= 1e-6 * sky_m).astype(np.float64))
            lines.append(f"a clear sky at the photo's top: open above, the sky ({100 * share:.0f} % of the sphere) "
                         f"{sky_m:g} m away")
        else:
            lines.append(f"no ceiling below the far distance ({far_m:g} m): open above" if zenith_m >= far_m * (1 - 1e-6)
                         else f"ceiling {params.camera_height_m + zenith_m:.2f} m above the floor")
    return lines


SPEC = StageSpec(
    name="depth",
    version=1,
    outputs=(layout.DEPTH,),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    methods=METHODS,
    method_of=lambda params: params.method("depth"),
    description="per-pixel distance of the panorama from the camera, in metres",
)
