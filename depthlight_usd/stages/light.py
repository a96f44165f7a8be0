"""Stage ``light``: the HDR estimate's light intensities fitted so that the
reconstructed room re-renders the photo.

Reads ``textures/pano_hdr_estimate.exr`` (the hdr stage's guess), the LDR
panorama, its seen mask and the depth; writes ``textures/pano_hdr.exr`` (the
emission texture every later stage uses) and ``preview/light_fit.png``
(the seen part of the panorama: photo | the room re-rendered with the fitted
lights | their difference). The fit goes in the EXR header as
``depthlight:lightFit`` (JSON: every basis with its scale, standard error
and whether the data or the prior set it; albedos; residuals; seconds).

Why: a clipped window's radiance is unknown to the photo, but the floor and
walls it lights are seen unclipped, and how bright they are is set by it.

Methods (``--light-method``):

``fit`` (default)
    At ``work_width_px`` (128: 8192 texels), with the room of
    :mod:`depthlight_usd.lightfit.transport` and the bases of
    :mod:`depthlight_usd.lightfit.clusters`, solve
    :mod:`depthlight_usd.lightfit.solve` on up to ``max_receivers`` seen,
    unclipped receivers (from a finer grid where a narrow lens leaves fewer
    than the minimum on the fit's); then every texel of the full-resolution estimate
    gets its basis' scale (the seen unclipped background keeps scale 1: it
    is observed) and the missing-light regions their fitted radiance.
    Plates that cannot constrain anything (all clipped, all black, fewer
    than ``MIN_RECEIVERS_AT_128`` usable receivers at 128 px, scaled by area)
    keep the estimate, with a note. Where the depth has sky the photo did
    not see, a sun there is tried (:mod:`depthlight_usd.lightfit.sun`,
    :func:`_sun_hypothesis`; option ``find_sun``) and, kept, added to the
    panorama as a disc (:func:`sun_disc`).
``none``
    The estimate unchanged (today's result, for comparison).

The transport is numpy over the depth panorama, not a Mitsuba render: the
unknowns enter linearly, so one deterministic transport matrix serves every
basis at once (one render per cluster would cost K renders and add noise to
the least squares); ``tests/test_light.py`` checks it against a Mitsuba
render of the emissive mesh.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np

from depthlight_usd.core import conventions, image_io, layout
from depthlight_usd.core.colour import acescg_to_display_srgb
from depthlight_usd.core.registry import Registry
from depthlight_usd.core.sampling import sphere_mean_radiance
from depthlight_usd.errors import InvalidParameterError
from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.lightfit import clusters, solve
from depthlight_usd.lightfit import sun as sunfit
from depthlight_usd.lightfit.transport import RoomGeometry, latlong_block_mean, latlong_block_mean_where

METHODS = Registry("light", default="fit")
#: fewer usable receivers than this (at 128 px; scaled by the work resolution's area) and the fit is skipped
MIN_RECEIVERS_AT_128 = 40
#: the unseen room's albedo (from the seen regions' fit) is kept in this range, and the share of light its
#: second bounce returns below MAX_BOUNCE_RATIO: a fit whose seen albedos run to their bound would
#: otherwise let the unseen room amplify its own light without end
UNSEEN_ALBEDO = (0.05, 0.7)
#: texels at least this far are the far field: kept as estimated (see :func:`fit_lights`)
FAR_FIELD_M = sunfit.FAR_FIELD_M
#: the angular diameter of the sun the fit adds (the real sun's), at least 1.5 texels of the panorama
SUN_DIAMETER_DEG = 0.53
#: prior sigma of the sun's scale (units of U: the irradiance of a sphere of the estimate's mean radiance):
#: the data set it or the sun is not kept
SUN_PRIOR_SIGMA = 1.0e3
#: the sun's fit (surfaces not split by colour) must re-render the photo within this factor of the
#: colour-split fit's residual: sunlit and shadowed parts of one floor, not two materials
SUN_SPLIT_TOLERANCE = 1.1
#: a sun lights level ground at least this many times as much as the sky does (a clear sky's sun does
#: 2-10x; a fainter one casts no shadow worth a distant light, and a sunless courtyard's fit found one
#: at 0.3x, correcting the transport's own error in the sky's occlusion by the walls)
SUN_OVER_SKY = 1.0
#: the sun record's reason where no direction can hold a sun
NO_SKY = "no sky the photo did not see"
#: an upward surface (ground, a table top: normal y above this) too bright for the estimate's light is
#: kept for the sun search (a sun the estimate lacks may light it); a sky or a lamp is not upward
SUNLIT_NORMAL_Y = 0.8
#: a receiver whose log depth differs from a neighbour's by more than this is at a depth edge
EDGE_LOG_JUMP = 0.15
#: a receiver whose radiance needs an albedo above this under the estimate's light emits: not a receiver
MAX_IMPLIED_ALBEDO = 1.0
#: missing light is let in when the seen lights alone leave the seen surfaces this much too dark (median)
MISSING_TRIGGER = 0.1
MAX_BOUNCE_RATIO = 0.6
#: the unseen room's surfaces, each with the albedo the seen surfaces of its kind were fitted
SURFACE_CLASSES = ("floor", "wall", "ceiling")
#: prior of each basis kind: (mean, sigma) of its scale. Seen lights: today's
#: estimate within a factor of 2 (log-normal, sigma ln 2: ``LOG_PRIOR_KINDS``; the
#: gain law is wrong by factors, 0.01-5x per cluster on the hdr suite's panoramas;
#: sigma chosen by leave-one-panorama-out there, ``depthlight eval --suite hdr
#: --tune-light-prior``, docs/stages.md); copies a copying fill made: none, tightly (a hypothesis the
#: data must show: at sigma 0.5 the fit moved a window's light behind the camera,
#: 1.4-2.2x the true energy in eval rooms 1, 7 and modern-hall; at 0.15 they held
#: 1.0-1.2x); unseen lights a learned fill predicted: as predicted; missing
#: light: none unless the data ask for it
PRIORS = {"seen": (1.0, float(np.log(2.0))), "copy": (0.0, 0.15), "unseen": (1.0, 1.0), "missing": (0.0, 0.2)}
#: kinds whose prior is on the log of the scale (:class:`~depthlight_usd.lightfit.solve.Basis`)
LOG_PRIOR_KINDS = ("seen",)
#: how far the fit is trusted, from how well the fitted room re-renders the photo (median relative
#: residual of the receivers), in units of the fit's expected data error ``solve.DATA_SIGMA`` (10 %):
#: fully at or below the first, not at all at or above the second, linearly between (:func:`fit_trust`)
TRUST_RESIDUAL_SIGMAS = (1.0, 2.0)
#: kinds whose scale the trust blends toward the estimate's 1: the estimate's own lights (a copy or a
#: missing light is a hypothesis at prior 0 either way; distrusting the fit does not bring a copy back)
TRUSTED_KINDS = ("seen", "unseen")


class LightFit:
    """What :func:`fit_lights` returns: the refined panorama, the record of
    the fit, and the panel arrays (observed / re-rendered, seen crop)."""

    def __init__(self, radiance_acescg, record, notes, panel=None):
        self.radiance_acescg = radiance_acescg
        self.record = record
        self.notes = notes
        self.panel = panel


def _receivers(geometry, ldr_fit, seen_fit, light_fit_mask, max_receivers, ground_slopes=False):
    """Flat indices of usable receivers: seen, unclipped, not a light or next
    to one, not black, not at a depth edge (log depth jumping by
    ``EDGE_LOG_JUMP`` to a neighbour); a deterministic subsample.
    ``ground_slopes``: an upward surface whose log depth changes fast down
    the rows but evenly (second difference below ``EDGE_LOG_JUMP``: ground
    seen at a grazing angle, 10-20 degrees below the horizon at 128 px) is
    no edge (the sun search: most of an outdoor plate's ground lies there)."""
    from scipy import ndimage

    clipped = clusters.clipped_mask(ldr_fit)
    near_light = ndimage.binary_dilation(light_fit_mask | clipped, iterations=1)
    depth = geometry.depth_m
    log_depth = np.log(np.maximum(depth, 1e-6))
    edges = []
    for axis in (0, 1):
        jump = np.abs(np.diff(log_depth, axis=axis)) > EDGE_LOG_JUMP
        pad = [(0, 0), (0, 0)]
        pad[axis] = (0, 1)
        edge = np.pad(jump, pad)
        pad[axis] = (1, 0)
        edges.append(edge | np.pad(jump, pad))
    edge = edges[0] | edges[1]
    if ground_slopes:
        second = np.zeros_like(log_depth)
        second[1:-1] = np.abs(log_depth[2:] - 2.0 * log_depth[1:-1] + log_depth[:-2])
        up = geometry.normals[..., 1] > SUNLIT_NORMAL_Y
        edge &= ~(up & (second < EDGE_LOG_JUMP) & ~edges[1])
    luminance = ldr_fit.mean(axis=-1)
    ok = seen_fit & ~near_light & ~edge & (luminance > 2e-3)
    index = np.flatnonzero(ok)
    if len(index) > max_receivers:
        index = index[np.linspace(0, len(index) - 1, max_receivers).round().astype(int)]
    return index


#: the widest fit grid: the unseen room's transport is (blocks x texels) float32, 2 GB at 256 x 128
MAX_WORK_WIDTH_PX = 256


def _fit_factor(width, height, work_width_px):
    """Block size of the fit grid: the smallest ``f >= width / work_width_px``
    dividing the panorama into an even number of block rows, so the grid is
    never wider than asked (the transport's cost grows with the square of
    its texels: 256 texels wide takes 16x the 128's); a panorama no such
    ``f`` divides is fitted at the nearest wider grid that tiles it."""
    def tiles(f):
        return width % f == 0 and height % f == 0 and (height // f) % 2 == 0

    first = max(1, -(-width // work_width_px))
    for f in range(first, max(first, width // 16) + 1):
        if tiles(f):
            return f
    return next((f for f in range(first - 1, 0, -1) if tiles(f)), 1)


def _finer_factors(factor, width, height):
    """The block sizes below ``factor`` that divide the panorama, largest first."""
    return [f for f in range(factor - 1, 0, -1) if width % f == 0 and height % f == 0]


def _upsample(small_map, small_weight, width, height):
    """Normalised upsampling of a masked fit-resolution map to ``width x
    height``: ``resize(map * w) / resize(w)`` (no dark rim where the mask ends)."""
    num = image_io.upsample_bilinear(np.asarray(small_map * small_weight[..., None], np.float32), width, height)
    den = image_io.upsample_bilinear(np.asarray(small_weight, np.float32), width, height)
    return np.where(den[..., None] > 1e-3, num / np.maximum(den[..., None], 1e-3), 0.0)


class _UnseenRoom:
    """The room's surfaces the photo did not see (outside the lights), lit by
    the same light as the seen ones: their radiance is the radiosity
    ``B_u = rho_u / pi * E_u`` of whatever lights them (two bounces among
    themselves, then the geometric series of the second), not the fill's
    guess. Solved on one texel per ``2 x 2`` block of the fit grid."""

    def __init__(self, geometry, unseen_fit):
        height, width = geometry.shape
        self.shape = geometry.shape
        blocks = unseen_fit.reshape(height // 2, 2, width // 2, 2).transpose(0, 2, 1, 3).reshape(-1, 4)
        has = blocks.any(axis=1)
        first = np.argmax(blocks, axis=1)
        brow, bcol = np.divmod(np.arange(len(blocks)), width // 2)
        rows, cols = brow * 2 + first // 2, bcol * 2 + first % 2
        self.representative = (rows * width + cols)[has]
        self.block_members = np.flatnonzero(unseen_fit)
        member_rows, member_cols = np.divmod(self.block_members, width)
        block_index = np.full(len(blocks), -1)
        block_index[np.flatnonzero(has)] = np.arange(has.sum())
        self.member_to_rep = block_index[(member_rows // 2) * (width // 2) + member_cols // 2]
        self.transport = None
        pts = geometry.points_m.reshape(-1, 3)[self.representative]
        nrm = geometry.normals.reshape(-1, 3)[self.representative]
        #: each representative's surface class (index into SURFACE_CLASSES): its albedo is its class's
        self.surface_class = surface_class(pts, nrm)
        if len(self.representative):
            self.transport = geometry.transport(pts, nrm)

    def scatter(self, values_rep):
        out = np.zeros((self.shape[0] * self.shape[1], 3))
        out[self.block_members] = values_rep[self.member_to_rep]
        return out

    def response(self, source, albedo_by_class):
        """Radiance ``(T, 3)`` the unseen surfaces send back when ``source``
        (``(T, 3)`` radiance at the fit grid) lights them; ``albedo_by_class``
        ``(len(SURFACE_CLASSES), 3)``."""
        if self.transport is None:
            return np.zeros_like(source)
        albedo = np.asarray(albedo_by_class)[self.surface_class]
        first = self.scatter(albedo / np.pi * (self.transport @ source.astype(np.float32)))
        second = self.scatter(albedo / np.pi * (self.transport @ first.astype(np.float32)))
        ratio = np.clip(second.sum() / max(first.sum(), 1e-30), 0.0, MAX_BOUNCE_RATIO)
        return first + second / (1.0 - ratio)


def surface_class(points_m, normals):
    """Index into ``SURFACE_CLASSES`` of each point: floor (facing up, within
    0.15 m of the floor), ceiling (facing down), wall (the rest, raised tops too)."""
    ny = np.asarray(normals)[:, 1]
    cls = np.full(len(ny), SURFACE_CLASSES.index("wall"))
    cls[(ny > 0.8) & (np.asarray(points_m)[:, 1] < 0.15)] = SURFACE_CLASSES.index("floor")
    cls[ny < -0.8] = SURFACE_CLASSES.index("ceiling")
    return cls


def _albedo_by_class(albedo, region, region_names):
    """``(len(SURFACE_CLASSES), 3)``: each class's receiver-weighted mean of
    the fitted albedos of the seen regions of that class (``floor*``,
    ``ceiling*``, ``wall-*``), the mean of all where the photo saw none of it,
    kept in ``UNSEEN_ALBEDO``. A ceiling (0.6-0.8) and a floor (0.15-0.35)
    differ by 2-4x: one albedo for the whole unseen room made the ceiling
    behind the camera half as bright as it is (eval room 7, true panorama)."""
    counts = np.bincount(region, minlength=len(region_names)).astype(np.float64)
    weighted = albedo * counts[:, None]
    overall = weighted.sum(axis=0) / max(counts.sum(), 1.0)
    prefix = {"floor": ("floor",), "ceiling": ("ceiling",), "wall": ("wall-",)}
    out = np.empty((len(SURFACE_CLASSES), 3))
    for i, name in enumerate(SURFACE_CLASSES):
        members = [j for j, n in enumerate(region_names) if n.startswith(prefix[name])]
        total = counts[members].sum()
        out[i] = weighted[members].sum(axis=0) / total if total > 0 else overall
    return np.clip(out, *UNSEEN_ALBEDO)


def fit_trust(residual_rel: float) -> float:
    """Weight ``w`` in [0, 1] of the fitted scales against the estimate's:
    ``s = 1 + w (s_fit - 1)`` for the estimate's own lights (``TRUSTED_KINDS``).

    ``w = clip((hi - r) / (hi - lo), 0, 1)``, ``r`` the fit's median relative
    residual, ``(lo, hi) = TRUST_RESIDUAL_SIGMAS x DATA_SIGMA`` (10 %, 20 %).
    The fit is only as right as the room's geometry: where the geometry
    explains the photo, the fitted room re-renders it to about the texture
    and gloss noise (4-12 % on the eval rooms 1-10 and modern-hall, whose
    energy the fit brings from 1.6-3.9x to 0.9-1.1x the truth); where it does
    not (the box prior of a furnished hall, a cellar, a studio), 20-50 % is
    left (7 of the hdr suite's 10 real panoramas) and the scales that reduce
    it fit the geometry's error: they moved the energy to 0.2-0.8x the truth
    on panoramas the estimate had within 0.8-1.25x. A residual far above the
    noise level is the classical sign of a misspecified model (Huber 1981,
    "Robust Statistics", ch. 1); the levels are the fit's own data sigma.
    """
    lo, hi = (k * solve.DATA_SIGMA for k in TRUST_RESIDUAL_SIGMAS)
    return float(np.clip((hi - residual_rel) / (hi - lo), 0.0, 1.0))


def _fit_with_missing_last(observed, region, n_regions, e0, bases):
    """The fit with the missing-light bases held at 0 first; only when that
    leaves the seen surfaces brighter than the seen lights explain (the
    model's median relative residual below ``-MISSING_TRIGGER``, or half the
    albedos at their upper bound) are they let in. Returns ``(result,
    whether missing light was let in)``."""
    from dataclasses import replace

    held = [replace(b, prior_sigma=1e-6) if b.kind == "missing" else b for b in bases]
    first = solve.fit(observed, region, n_regions, e0, held)
    if not any(b.kind == "missing" for b in bases):
        return first, False
    model = solve.model_radiance(first.albedo, region, e0, np.stack([b.irradiance for b in held]), first.scales)
    signed = float(np.median(((model - observed) / (observed + solve.RADIANCE_FLOOR)).mean(axis=-1)))
    at_bound = float(np.mean(first.albedo >= solve.RHO_MAX - 1e-6))
    if signed > -MISSING_TRIGGER and at_bound < 0.5:
        return first, False
    return solve.fit(observed, region, n_regions, e0, bases), True


def _implied_albedo(transport, hdr_fit, ldr_fit, receivers) -> np.ndarray:
    """``pi B / E`` of each receiver (channel means): the albedo its radiance
    needs under the estimate's whole light ``hdr_fit``."""
    today = transport @ hdr_fit.reshape(-1, 3).astype(np.float32)
    return np.pi * ldr_fit.reshape(-1, 3)[receivers].mean(axis=-1) / np.maximum(today.mean(axis=-1), 1e-12)


def _sun_receivers(geometry, grid, ldr_fit, seen_fit, light_fit_mask, max_receivers, hdr_fit, fitted, bg_full,
                   bases, sources, responses) -> dict:
    """The receivers of the sun search: the fit's (``fitted``: their indices
    and transport rows before the self-luminous ones were dropped), the
    ground a grazing view sees (:func:`_receivers` with ``ground_slopes``),
    and the upward surfaces too bright for the estimate's light (lit by a sun
    it does not hold); with each one's ``e0`` and the bases' irradiance, as
    :func:`_sun_hypothesis` takes them. Transport rows the fit computed are
    reused."""
    all_receivers, all_transport = fitted
    receivers = _receivers(grid, ldr_fit, seen_fit, light_fit_mask, max_receivers, ground_slopes=True)
    known = np.isin(receivers, all_receivers)
    transport = np.empty((len(receivers), all_transport.shape[1]), all_transport.dtype)
    transport[known] = all_transport[np.searchsorted(all_receivers, receivers[known])]
    if (~known).any():
        transport[~known] = geometry.transport(grid.points_m.reshape(-1, 3)[receivers[~known]],
                                               grid.normals.reshape(-1, 3)[receivers[~known]])
    upward = grid.normals.reshape(-1, 3)[receivers][:, 1] > SUNLIT_NORMAL_Y
    keep = (_implied_albedo(transport, hdr_fit, ldr_fit, receivers) <= MAX_IMPLIED_ALBEDO) | upward
    receivers, transport = receivers[keep], transport[keep]
    return {"receivers": receivers, "transport": transport,
            "points": grid.points_m.reshape(-1, 3)[receivers], "normals": grid.normals.reshape(-1, 3)[receivers],
            "observed": ldr_fit.reshape(-1, 3)[receivers],
            "e0": (transport @ bg_full.astype(np.float32)).astype(np.float64),
            "bases": [replace(b, irradiance=(transport @ (src + resp).astype(np.float32)).astype(np.float64))
                      for b, (_n, _k, src, _m, _l), resp in zip(bases, sources, responses)]}


def _sky_irradiance(radiance_acescg) -> float:
    """Irradiance (channel mean) of an upward plane at the camera from the
    panorama's upper hemisphere, unoccluded: ``sum L_t max(d_t . y, 0) Omega_t``."""
    height, width = radiance_acescg.shape[:2]
    up = np.maximum(conventions.panorama_directions(width, height)[..., 1], 0.0)
    omega = np.broadcast_to(conventions.pixel_solid_angle_sr(width, height), (height, width))
    return float((np.asarray(radiance_acescg).mean(axis=-1) * up * omega).sum())


def _sun_hypothesis(occluders, seen_small, ext, scales, power_today, sky_irradiance):
    """The sun the photo does not see (:mod:`depthlight_usd.lightfit.sun`) on
    the receivers ``ext`` (the fit's, and the upward surfaces too bright for
    the estimate's light: ``receivers``, ``transport``, ``points``,
    ``normals``, ``observed``, ``e0``, ``bases`` at the fit's ``scales``):
    searched on the fit grid's sky, then everything refitted with it, the
    albedo regions not split by colour, and compared with the same fit
    without it and with the colour-split fit without it. Returns ``(sun or
    None, record)``; ``sun`` holds the refit (``fit``, ``bases`` with the
    sun's three last, ``region``, ``region_names``, ``receivers``,
    ``transport``, ``e0``), the ``direction``, ``unit_rgb`` (irradiance at
    unit scale) and ``sources_small`` (the sun as one texel of the fit grid,
    per channel as its bases, for the unseen room's response)."""
    points, normals, observed, e0, bases = ext["points"], ext["normals"], ext["observed"], ext["e0"], ext["bases"]
    unit_rgb = np.full(3, np.pi * power_today)
    if len(points) < 16:
        return None, {"kept": False, "why": "too few receivers"}
    bases_e = np.stack([b.irradiance for b in bases]) if bases else np.zeros((0,) + e0.shape)
    e_fit = e0 + np.tensordot(scales, bases_e, axes=(0, 0)) if len(bases) else e0
    region, names = clusters.albedo_regions(points, normals, observed, chroma_split=np.inf)
    found = sunfit.search(occluders, seen_small, points, normals, observed, region, len(names), e_fit, unit_rgb)
    if found is None:
        return None, {"kept": False, "why": NO_SKY}
    # one basis per channel: the sun's colour is fitted too
    sun_bases = [solve.Basis(f"sun-{c}", "sun", 0.0, SUN_PRIOR_SIGMA,
                             found["irradiance"][:, None] * (unit_rgb * (np.arange(3) == i))[None, :])
                 for i, c in enumerate("rgb")]
    fit, _missing = _fit_with_missing_last(observed, region, len(names), e0, bases + sun_bases)
    plain, _missing = _fit_with_missing_last(observed, region, len(names), e0, bases)
    split_region, split_names = clusters.albedo_regions(points, normals, observed)
    split, _missing = _fit_with_missing_last(observed, split_region, len(split_names), e0, bases)
    azimuth, elevation = sunfit.azimuth_elevation_deg(found["direction"])
    scale, stderr = fit.scales[-3:], fit.stderr[-3:]
    mean_scale, mean_stderr = float(scale.mean()), float(np.sqrt(np.mean(stderr ** 2)))
    ground_e = mean_scale * unit_rgb[0] * np.sin(np.radians(elevation))  # what it gives level ground
    # compared with the same regions without a sun, and with the fit's own (colour-split) regions
    gain = 1.0 - fit.residual_rel / max(plain.residual_rel, 1e-12)
    record = {"direction": [round(float(x), 4) for x in found["direction"]], "azimuth_deg": round(azimuth, 2),
              "elevation_deg": round(elevation, 2), "scale_rgb": [round(float(x), 4) for x in scale],
              "stderr_rgb": [round(float(x), 4) for x in stderr],
              "residual_rel_without": round(plain.residual_rel, 4),
              "residual_rel_split_without": round(split.residual_rel, 4), "residual_rel_with": round(fit.residual_rel, 4),
              "residual_spread": round(found["residual_spread"], 3), "candidates": found["candidates"]}
    why = None
    if gain < sunfit.MIN_GAIN:
        why = f"residual {100 * plain.residual_rel:.0f} % -> {100 * fit.residual_rel:.0f} %: no clear gain"
    elif fit.residual_rel > SUN_SPLIT_TOLERANCE * split.residual_rel:
        why = (f"residual {100 * fit.residual_rel:.0f} % against {100 * split.residual_rel:.0f} % with the surfaces "
               "split by colour: a second material explains the photo better than a sun")
    elif mean_scale < sunfit.MIN_SIGNIFICANCE * max(mean_stderr, 1e-12):
        why = f"scale {mean_scale:.3g} +- {mean_stderr:.2g}: the data do not set it"
    elif ground_e < SUN_OVER_SKY * sky_irradiance:
        why = (f"it would light the ground {ground_e:.3g}, the sky {sky_irradiance:.3g}: too faint for a sun "
               "(the fit's own error, as the sky's occlusion)")
    elif fit_trust(fit.residual_rel) <= 0.0:
        why = f"the room re-renders the photo only to {100 * fit.residual_rel:.0f} % even with it"
    record.update(kept=why is None, why=why or "the data set it")
    if why is not None:
        return None, record
    height, width = seen_small.shape
    source = np.zeros((height * width, 3))
    u, v = conventions.direction_to_uv(np.asarray(found["direction"], np.float64)[None])
    row, col = min(int(v[0] * height), height - 1), min(int(u[0] * width), width - 1)
    omega = float(np.broadcast_to(conventions.pixel_solid_angle_sr(width, height), (height, width))[row, col])
    source[row * width + col] = unit_rgb / omega
    sources = [source * (np.arange(3) == i) for i in range(3)]  # one per channel, as the bases
    return {"fit": fit, "bases": bases + sun_bases, "region": region, "region_names": names,
            "receivers": ext["receivers"], "transport": ext["transport"], "e0": e0,
            "direction": found["direction"], "unit_rgb": unit_rgb, "sources_small": sources}, record


def sun_disc(direction, irradiance_rgb, width: int, height: int, diameter_deg: float = SUN_DIAMETER_DEG):
    """``(H, W, 3)`` radiance of a sun disc toward ``direction`` whose
    irradiance on a plane facing it is ``irradiance_rgb``: the texels within
    ``max(diameter / 2, 0.75 texel)`` of the direction, each at
    ``L = E / sum_t Omega_t (d_t . d)``."""
    dirs = conventions.panorama_directions(width, height)
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    cos = dirs @ d
    radius = max(np.radians(diameter_deg) / 2, 0.75 * np.pi / height)
    disc = cos >= np.cos(radius)
    if not disc.any():
        disc.flat[int(np.argmax(cos))] = True
    omega = np.broadcast_to(conventions.pixel_solid_angle_sr(width, height), (height, width))
    weight = float((omega * cos)[disc].sum())
    out = np.zeros((height, width, 3), np.float32)
    out[disc] = np.asarray(irradiance_rgb, np.float64) / max(weight, 1e-30)
    return out


def fit_lights(pano_ldr_acescg, pano_hdr_acescg, seen_mask, depth_m, camera_height_m, *, fill_copies=True,
               work_width_px=128, max_receivers=1500, find_sun=True) -> LightFit:
    """The ``fit`` method (module docstring); arrays at full resolution."""
    start = time.perf_counter()
    height, width = seen_mask.shape
    if not 16 <= int(work_width_px) <= MAX_WORK_WIDTH_PX:
        raise InvalidParameterError(f"light.work_width_px must be 16..{MAX_WORK_WIDTH_PX} (default 128; the unseen "
                                    f"room's transport grows with the square of the grid's texels: 256 took 2 GB and "
                                    f"about a minute, 512 would take 16x that), got {work_width_px}")
    if int(max_receivers) < 16:
        raise InvalidParameterError(f"light.max_receivers must be at least 16, got {max_receivers}")
    factor = _fit_factor(width, height, int(work_width_px))
    seen = seen_mask > 0.5
    # the far field (a sky, a sun, a hall's far end) lights the room's surfaces alike wherever they are:
    # their pattern cannot tell its brightness, so it is kept as estimated and only lights the receivers
    far = np.asarray(depth_m) >= FAR_FIELD_M
    found = [(name if fill_copies or kind == "seen" else name.replace("copy", "unseen"),
              kind if fill_copies or kind == "seen" else "unseen", mask & ~far)
             for name, kind, mask in clusters.light_clusters(pano_ldr_acescg, pano_hdr_acescg, seen)]
    found = [c for c in found if c[2].any()]
    light_any, seen_light = np.zeros_like(seen), np.zeros_like(seen)
    for _name, kind, mask in found:
        light_any |= mask
        if kind == "seen":
            seen_light |= mask
    # the room the photo did not see, copies and predicted lights included: a hypothesis at scale 0 is
    # that room's wall, lit like the rest of it, not a black hole
    unseen_room = ~seen & ~seen_light & ~far

    def small(a):
        return latlong_block_mean(a, factor)

    geometry = RoomGeometry(small(depth_m), camera_height_m)
    min_receivers = max(16, int(MIN_RECEIVERS_AT_128 * (geometry.shape[1] / 128) ** 2))
    # receivers come from the fit grid, or from a finer one where a narrow lens leaves fewer than the
    # minimum there (a 20-degree plate covers 36 texels of the 128 x 64 grid: 4 receivers were left)
    for receiver_factor in [factor] + _finer_factors(factor, width, height):
        def fine(a, f=receiver_factor):
            return latlong_block_mean(a, f)

        grid = geometry if receiver_factor == factor else RoomGeometry(fine(depth_m), camera_height_m)
        ldr_fit, seen_fit = fine(pano_ldr_acescg), fine(seen) > 0.99
        receivers = _receivers(grid, ldr_fit, seen_fit, fine(light_any) > 0, max_receivers)
        if len(receivers) >= min_receivers:
            break
    notes = []
    if geometry.shape[1] != int(work_width_px) and width > int(work_width_px):  # narrower ones: their own width
        notes.append(f"light fit at {geometry.shape[1]}x{geometry.shape[0]}: the widest grid not above "
                     f"light.work_width_px={int(work_width_px)} whose blocks tile the {width}x{height} panorama")
    record = {"method": "fit", "work_px": list(geometry.shape[::-1]), "receiver_px": list(grid.shape[::-1]),
              "receivers": int(len(receivers))}
    if len(receivers) < min_receivers:
        notes.append(f"light fit skipped: only {len(receivers)} usable receivers (all clipped, black or unseen); "
                     "the HDR estimate is kept")
        record.update(skipped=True, seconds=round(time.perf_counter() - start, 3))
        return LightFit(np.asarray(pano_hdr_acescg, np.float32), record, notes)
    transport = geometry.transport(grid.points_m.reshape(-1, 3)[receivers],
                                   grid.normals.reshape(-1, 3)[receivers])           # (R, H*W)
    # a receiver brighter than any diffuse surface could be under the estimate's whole light (albedo > 1:
    # a sky, a lamp shade, a screen) emits rather than reflects: it is no evidence of the light
    hdr_fit = small(pano_hdr_acescg)
    reflecting = _implied_albedo(transport, hdr_fit, ldr_fit, receivers) <= MAX_IMPLIED_ALBEDO
    all_receivers, all_transport = receivers, transport
    receivers, transport = receivers[reflecting], transport[reflecting]
    record["receivers"] = int(len(receivers))
    record["self_luminous_receivers"] = int((~reflecting).sum())
    if len(receivers) < min_receivers:
        notes.append(f"light fit skipped: {len(receivers)} receivers reflect light (the others are brighter than "
                     "the estimate's light could make any surface: sky or lamps); the HDR estimate is kept")
        record.update(skipped=True, seconds=round(time.perf_counter() - start, 3))
        return LightFit(np.asarray(pano_hdr_acescg, np.float32), record, notes)
    points = grid.points_m.reshape(-1, 3)[receivers]
    normals = grid.normals.reshape(-1, 3)[receivers]
    observed = ldr_fit.reshape(-1, 3)[receivers]
    unseen_fit = (small(unseen_room) > 0.5) & ~(small(seen_light) > 0)
    room = _UnseenRoom(geometry, unseen_fit)
    # what the photo recorded is a floor under every seen texel: a clipped light is at least as bright as
    # its clipped pixels, so only the estimate's boost above them is scaled (a copy or an unseen light is
    # a hypothesis as a whole)
    recorded = np.where(far[..., None], pano_hdr_acescg,
                        np.where(seen[..., None], np.minimum(pano_ldr_acescg, pano_hdr_acescg), 0.0))
    boost = np.where(far[..., None], 0.0, np.maximum(pano_hdr_acescg - recorded, 0.0))
    seen_bg = small(recorded).reshape(-1, 3)
    # (name, kind, radiance (T, 3) at the fit grid at unit scale, full-resolution mask, flat level or None:
    # a cluster scales the estimate's radiance (its boost, where seen), a missing light is a flat radiance)
    sources = [(name, kind, latlong_block_mean_where(boost if kind == "seen" else pano_hdr_acescg, mask,
                                                     factor).reshape(-1, 3), mask, None)
               for name, kind, mask in found]
    albedo_unseen = np.full((len(SURFACE_CLASSES), 3), solve.RHO_PRIOR)
    # a missing light's unit: a flat radiance over its region carrying the power of the whole estimate,
    # so its prior says "up to about half the room's light again" whatever its region's size
    power_today = sphere_mean_radiance(hdr_fit)
    for name, mask in clusters.missing_light_masks(seen | far):
        unit = np.repeat(small(mask)[..., None], 3, axis=-1)
        level = power_today / max(sphere_mean_radiance(unit), 1e-12)
        sources.append((f"missing-{name}", "missing", unit.reshape(-1, 3) * level, mask, level))
    region, region_names = clusters.albedo_regions(points, normals, observed)
    for _round in range(2):  # the unseen room's albedo follows the seen one's fit
        bg_full = seen_bg + room.response(seen_bg, albedo_unseen)
        responses = [room.response(src, albedo_unseen) for _n, _k, src, _m, _l in sources]
        bases = [solve.Basis(n, k, *PRIORS[k], (transport @ (src + resp).astype(np.float32)).astype(np.float64),
                             log_prior=k in LOG_PRIOR_KINDS)
                 for (n, k, src, _m, _l), resp in zip(sources, responses)]
        e0 = (transport @ bg_full.astype(np.float32)).astype(np.float64)
        result, missing_used = _fit_with_missing_last(observed, region, len(region_names), e0, bases)
        albedo_unseen = _albedo_by_class(result.albedo, region, region_names)
    sun = None
    upper = (np.arange(height) < height // 2)[:, None]  # rows above the horizon
    if find_sun and not (far & ~seen & upper).any():
        record["sun"] = {"kept": False, "why": NO_SKY}
    elif find_sun:
        ext = _sun_receivers(geometry, grid, ldr_fit, seen_fit, fine(light_any) > 0, max_receivers, hdr_fit,
                             (all_receivers, all_transport), bg_full, bases, sources, responses)
        sun, record["sun"] = _sun_hypothesis(RoomGeometry(depth_m, camera_height_m, lookup_only=True),
                                             small(seen) > 0.5, ext,
                                             result.scales, power_today, _sky_irradiance(hdr_fit))
    if sun is not None:  # the sun explains the colour of shadowed and sunlit ground: their regions are one
        result, bases, region, region_names = sun["fit"], sun["bases"], sun["region"], sun["region_names"]
        receivers, transport, e0 = sun["receivers"], sun["transport"], sun["e0"]
        record["receivers"] = int(len(receivers))
        albedo_unseen = _albedo_by_class(result.albedo, region, region_names)
        bg_full = seen_bg + room.response(seen_bg, albedo_unseen)
        responses = [room.response(src, albedo_unseen) for _n, _k, src, _m, _l in sources]
        responses += [room.response(src, albedo_unseen) for src in sun["sources_small"]]
    trust = fit_trust(result.residual_rel)
    scales = np.array([1.0 + trust * (s - 1.0) if b.kind in TRUSTED_KINDS else s
                       for b, s in zip(bases, result.scales)])
    unseen_small = bg_full - seen_bg + sum(s * r for s, r in zip(scales, responses))
    refined = recorded.copy()
    for scale, (_n, kind, _src, mask, level) in zip(scales, sources):
        if level is not None:
            refined[mask] += scale * level
        else:
            refined[mask] += scale * (boost[mask] if kind == "seen" else pano_hdr_acescg[mask])
    refined = refined + _unseen_full(unseen_small, unseen_fit, pano_hdr_acescg, unseen_room, light_any, factor)
    if sun is not None:
        sun_irradiance = scales[-3:] * sun["unit_rgb"]
        refined = refined + sun_disc(sun["direction"], sun_irradiance, width, height)
        record["sun"].update(irradiance_acescg=[round(float(x), 4) for x in sun_irradiance])
    refined = np.nan_to_num(np.maximum(refined, 0.0), nan=0.0, posinf=0.0).astype(np.float32)
    energy_before, energy_after = sphere_mean_radiance(pano_hdr_acescg), sphere_mean_radiance(refined)
    record.update(
        skipped=False,
        bases=[{"name": b.name, "kind": b.kind, "scale": round(float(s), 4), "scale_fitted": round(float(f), 4),
                "stderr": round(float(e), 4), "set_by": by, "prior": [b.prior_mean, round(b.prior_sigma, 4)],
                "prior_log": b.log_prior}
               for b, s, f, e, by in zip(bases, scales, result.scales, result.stderr, result.set_by)],
        trust=round(trust, 3),
        albedo={name: [round(float(x), 3) for x in result.albedo[i]] for i, name in enumerate(region_names)},
        albedo_unseen={name: [round(float(x), 3) for x in albedo_unseen[i]] for i, name in enumerate(SURFACE_CLASSES)},
        missing_light_let_in=missing_used,
        residual_rel_median=round(result.residual_rel, 4), residual_rel_median_before=round(result.residual_rel_before, 4),
        energy_ratio=round(energy_after / max(energy_before, 1e-30), 4), iterations=result.iterations,
        data_sigma=round(result.data_sigma, 4), estimator=result.estimator,
        residual_rel_median_huber=round(result.residual_rel_huber, 4),
        status=result.status, seconds=round(time.perf_counter() - start, 3))
    data_set = [f"{b['name']} x{b['scale']:.2f}" for b in record["bases"] if b["set_by"] == "data"]
    at_bound = float(np.mean(result.albedo >= solve.RHO_MAX - 1e-6))
    missing_power = float(sum(s for b, s in zip(bases, scales) if b.kind == "missing"))
    if at_bound >= 0.5:
        notes.append(f"the seen surfaces are brighter than the seen lights explain (albedo at its {solve.RHO_MAX} bound "
                     f"on {100 * at_bound:.0f} % of regions): light the photo does not see; "
                     f"{100 * missing_power:.0f} % of the estimate's power was added where it does not look")
    notes.append(f"light fit: {len(receivers)} receivers, residual {100 * result.residual_rel_before:.0f} % -> "
                 f"{100 * result.residual_rel:.0f} %, trusted {100 * trust:.0f} %, energy x{record['energy_ratio']:.2f}; "
                 f"set by the data: {', '.join(data_set) or 'none'}")
    if trust < 1.0:
        notes.append(f"the fitted room re-renders the photo only to {100 * result.residual_rel:.0f} %: its geometry does "
                     f"not explain the photo well, so the estimate's own light intensities are kept "
                     f"{100 * (1 - trust):.0f} % (a depth file or model helps)")
    panel = _panel_arrays(grid, region, result, e0, bases, receivers, ldr_fit, seen_fit)
    return LightFit(refined, record, notes, panel)


def _unseen_full(unseen_small, unseen_fit, pano_hdr_acescg, unseen_full_mask, light_mask, factor):
    """The unseen surfaces' radiance at full resolution: the fit's smooth
    radiosity, with the fill's texture (its ratio to its own local mean)
    outside the lights (a light's texels are wall under it: no texture)."""
    height, width = unseen_full_mask.shape
    shape = unseen_fit.shape
    smooth = _upsample(unseen_small.reshape(*shape, 3), unseen_fit.astype(np.float64), width, height)
    textured = unseen_full_mask & ~light_mask
    fill = np.where(textured[..., None], pano_hdr_acescg, 0.0)
    fill_small = latlong_block_mean(fill, factor)
    fill_mean = _upsample(fill_small, latlong_block_mean(textured, factor), width, height)
    texture = np.clip(np.where(fill_mean > 1e-6, fill / np.maximum(fill_mean, 1e-6), 1.0), 0.25, 4.0)
    texture = np.where(textured[..., None], texture, 1.0)
    return np.where(unseen_full_mask[..., None], smooth * texture, 0.0)


def _panel_arrays(geometry, region, result, e0, bases, receivers, ldr_fit, seen_fit):
    """Observed and re-rendered radiance on the receivers, scattered into the
    fit-resolution panorama and cropped to the seen part."""
    bases_e = np.stack([b.irradiance for b in bases]) if bases else np.zeros((0,) + e0.shape)
    model = solve.model_radiance(result.albedo, region, e0, bases_e, result.scales)
    shape = geometry.shape
    photo = np.where(seen_fit[..., None], ldr_fit, 0.0)
    rerender = np.zeros(shape + (3,))
    rerender.reshape(-1, 3)[receivers] = model
    rows, cols = np.nonzero(seen_fit)
    if len(rows) == 0:
        return None
    crop = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
    used = np.zeros(shape, bool)
    used.reshape(-1)[receivers] = True
    return {"photo": photo[crop], "rerender": rerender[crop], "used": used[crop]}


def write_panel(path, panel) -> None:
    """photo | re-rendered | difference (PNG), receivers only in the last two."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    photo, rerender, used = panel["photo"], panel["rerender"], panel["used"]
    diff = np.where(used, (rerender.mean(-1) - photo.mean(-1)) / np.maximum(photo.mean(-1), 1e-3), np.nan)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), dpi=80)
    axes[0].imshow(np.clip(acescg_to_display_srgb(photo), 0, 1), interpolation="nearest")
    axes[0].set_title("photo (seen part of the panorama)")
    axes[1].imshow(np.clip(acescg_to_display_srgb(np.where(used[..., None], rerender, photo * 0.25)), 0, 1),
                   interpolation="nearest")
    axes[1].set_title("room re-rendered with the fitted lights (receivers)")
    im = axes[2].imshow(diff, cmap="coolwarm", vmin=-0.5, vmax=0.5, interpolation="nearest")
    axes[2].set_title("relative difference (re-rendered - photo) / photo")
    fig.colorbar(im, ax=axes[2], fraction=0.03)
    for ax in axes:
        ax.set_axis_off()
    fig.tight_layout()
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(np.float32) / 255.0
    plt.close(fig)
    image_io.write_png(path, rgb)


@METHODS.register("fit", "fit light scales and albedos so the room re-renders the photo (default)")
def method_fit(pano_ldr_acescg, pano_hdr_acescg, seen_mask, depth_m, camera_height_m, fill_copies, *,
               work_width_px: int = 128, max_receivers: int = 1500, find_sun: bool = True):
    return fit_lights(pano_ldr_acescg, pano_hdr_acescg, seen_mask, depth_m, camera_height_m, fill_copies=fill_copies,
                      work_width_px=work_width_px, max_receivers=max_receivers, find_sun=find_sun)


@METHODS.register("none", "keep the HDR estimate as it is (the unfitted light, for comparison)")
def method_none(pano_ldr_acescg, pano_hdr_acescg, seen_mask, depth_m, camera_height_m, fill_copies):
    return LightFit(np.asarray(pano_hdr_acescg, np.float32), {"method": "none"}, [])


def default_method(params) -> str:
    """``fit`` for an estimated HDR; ``none`` where the HDR is measured (a
    360 HDR input, or the hdr method ``file``: an on-set HDRI), whose
    intensities are the truth the fit would only blur."""
    measured = params.input_kind == "pano-hdr" or params.method("hdr") == "file"
    return "none" if measured else "fit"


def fill_copies_lights(params) -> bool:
    """Whether the panorama fill only copies the photo (``mirror``, ``classical``):
    then a light in the unseen part is a copy of a seen one, a hypothesis."""
    return params.input_kind == "photo" and (params.method("panorama") or "classical") in ("classical", "mirror")


def _inputs(params, shot_dir):
    return [layout.PANO_HDR_ESTIMATE, layout.PANO_LDR, layout.PANO_MASK, layout.DEPTH]


def _method_options(params, preset) -> dict:
    """The method's options; ``fit`` works at the preset's resolution unless told otherwise."""
    options = params.stage_options("light")
    if SPEC.method_of(params) == "fit":
        options.setdefault("work_width_px", preset.light_fit_width_px)
    return options


def _parameters(params, preset):
    return {"camera_height_m": params.camera_height_m, "options": _method_options(params, preset),
            "fill_copies": fill_copies_lights(params)}


def _compute(ctx):
    params = ctx.params
    ldr = ctx.read_texture(layout.PANO_LDR, 3)
    mask = ctx.read_texture(layout.PANO_MASK, 1)[:, :, 0]
    estimate = ctx.read_texture(layout.PANO_HDR_ESTIMATE, 3)
    depth = ctx.read_texture(layout.DEPTH, 1)[:, :, 0]
    method = METHODS.get(SPEC.method_of(params))
    result = method.function(ldr, estimate, mask, depth, params.camera_height_m, fill_copies_lights(params),
                             **_method_options(params, ctx.preset))
    ctx.write_exr(layout.PANO_HDR, result.radiance_acescg, force_float=True,
                  attributes={"depthlight:lightFit": json.dumps(result.record, sort_keys=True)})
    if result.panel is not None:
        ctx.path(layout.LIGHT_PANEL).parent.mkdir(parents=True, exist_ok=True)
        write_panel(ctx.path(layout.LIGHT_PANEL), result.panel)
    elif ctx.path(layout.LIGHT_PANEL).exists():
        ctx.path(layout.LIGHT_PANEL).unlink()
    return result.notes


SPEC = StageSpec(
    name="light",
    version=3,
    outputs=(layout.PANO_HDR,),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    methods=METHODS,
    method_of=lambda params: params.method("light") or default_method(params),
    description="light intensities fitted so the reconstructed room re-renders the photo",
)
