"""What the light fit scales: light clusters of the HDR estimate, the unseen
background the fill invented, hypotheses of light the photo cannot see, and
the albedo regions of the seen surfaces.

Light clusters
    Connected regions (wrapping at u = 0/1) of texels the photo clipped
    (sRGB-encoded maximum >= ``CLIP_LEVEL``) or the HDR estimate lifted above
    the photo's white (radiance > 1, what a learned LDR->HDR model does).
    A cluster mostly inside the seen mask is ``seen``: evidence. One mostly
    outside it exists only because the fill copied a seen light there (the
    mirror and classical fills do): a ``copy``, a hypothesis. At most
    ``MAX_CLUSTERS`` by power (radiance x solid angle); the rest of each kind
    merge into one.
Missing light (documented prior of where unseen light comes from)
    ``ceiling``: the unseen sky of the room above 45 deg elevation (ceiling
    fixtures, skylights); ``wall-<heading>``: the unseen band from -10 to 45
    deg elevation (windows and lamps at wall height) in four 90-degree
    sectors around the camera (front, left, back, right; +X is left). Each
    is a uniform radiance over its unseen texels, with prior scale 0.
Albedo regions
    Receivers grouped by surface: floor (normal up, below 0.15 m), raised
    tops (normal up, by 0.1 m height level: tables), ceiling (normal down),
    walls by the heading of their normal (four sectors), and the rest; each
    group split in two by colour (k-means on chromaticity) when its
    chromaticities spread by more than ``CHROMA_SPLIT``. Groups of fewer than
    ``MIN_REGION`` receivers join the rest.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from depthlight_usd.core import conventions
from depthlight_usd.core.colour import acescg_to_rec709_matrix, srgb_decode
from depthlight_usd.core.sampling import label_wrapped

CLIP_LEVEL = 0.98
MAX_CLUSTERS = 12
#: a light's rim: this many texels around it, where the photo is above EDGE_LEVEL (linear)
EDGE_PX, EDGE_LEVEL = 2, 0.5
CHROMA_SPLIT = 0.04
MIN_REGION = 8
SECTORS = ("front", "left", "back", "right")


def clipped_mask(pano_ldr_acescg: np.ndarray) -> np.ndarray:
    """Texels the photo clipped: sRGB-encoded maximum at or above ``CLIP_LEVEL``
    (compared in linear Rec.709, the transfer function being monotonic)."""
    to_rec709 = acescg_to_rec709_matrix().astype(np.float32)
    rec709 = np.asarray(pano_ldr_acescg, np.float32) @ to_rec709.T
    return rec709.max(axis=-1) >= float(srgb_decode(CLIP_LEVEL))


def light_clusters(pano_ldr_acescg: np.ndarray, pano_hdr_acescg: np.ndarray, seen: np.ndarray) -> list:
    """``[(name, kind, mask (H, W) bool)]``, brightest first (module docstring)."""
    bright = clipped_mask(pano_ldr_acescg) | (pano_hdr_acescg.max(axis=-1) > 1.0)
    # a light's rim: texels next to it that are bright too are mostly the light, blurred by the photo's
    # resampling (their radiance is far above what the LDR shows)
    bright |= ndimage.binary_dilation(bright, iterations=EDGE_PX) & (pano_ldr_acescg.max(axis=-1) > EDGE_LEVEL)
    labels, count = label_wrapped(bright)
    if count == 0:
        return []
    height, width = bright.shape
    solid = np.broadcast_to(conventions.pixel_solid_angle_sr(width, height), bright.shape)
    luminance = pano_hdr_acescg.mean(axis=-1)
    index = np.arange(1, count + 1)
    power = ndimage.sum_labels(luminance * solid, labels, index)
    seen_share = ndimage.mean(seen.astype(np.float64), labels, index)
    order = np.argsort(-power)
    clusters, rest = [], {"seen": np.zeros_like(bright), "copy": np.zeros_like(bright)}
    for rank, j in enumerate(order):
        kind = "seen" if seen_share[j] > 0.5 else "copy"
        mask = labels == index[j]
        if rank < MAX_CLUSTERS:
            clusters.append((f"{kind}-{len(clusters) + 1}", kind, mask))
        else:
            rest[kind] |= mask
    for kind, mask in rest.items():
        if mask.any():
            clusters.append((f"other-{kind}", kind, mask))
    return clusters


def missing_light_masks(seen: np.ndarray) -> list:
    """``[(name, mask (H, W) bool)]`` of the unseen prior regions (module docstring)."""
    height, width = seen.shape
    u, v = conventions.pixel_centres_uv(width, height)
    lat_deg = np.degrees(np.pi * (0.5 - v))
    lon_deg = np.degrees(np.pi * (1.0 - 2.0 * u))  # 0 = +Z (front), 90 = +X (left)
    unseen = ~seen
    out = [("ceiling", unseen & (lat_deg >= 45.0))]
    band = unseen & (lat_deg >= -10.0) & (lat_deg < 45.0)
    sector = np.round(np.mod(lon_deg, 360.0) / 90.0).astype(int) % 4
    for s, name in enumerate(SECTORS):
        out.append((f"wall-{name}", band & (sector == s)))
    return [(name, mask) for name, mask in out if mask.sum() >= 4]


def albedo_regions(points_m: np.ndarray, normals: np.ndarray, observed: np.ndarray,
                   chroma_split: float = CHROMA_SPLIT) -> tuple:
    """``(region (R,) int, names)`` for receivers (module docstring);
    ``chroma_split=np.inf`` keeps each surface group whole (the sun search:
    sunlit and shadowed ground differ in colour, not in material)."""
    from scipy.cluster.vq import kmeans2

    ny = normals[:, 1]
    # a wall is named by where it stands: opposite its normal, which faces the camera
    heading = np.mod(np.round(np.degrees(np.arctan2(-normals[:, 0], -normals[:, 2])) / 90.0), 4).astype(int)
    keys = np.empty(len(ny), dtype=object)
    up = ny > 0.8
    keys[up & (points_m[:, 1] < 0.15)] = "floor"
    raised = up & (points_m[:, 1] >= 0.15)
    for i in np.nonzero(raised)[0]:
        keys[i] = f"top-{points_m[i, 1]:.1f}m"
    keys[ny < -0.8] = "ceiling"
    wall = np.abs(ny) < 0.5
    for i in np.nonzero(wall)[0]:
        keys[i] = f"wall-{SECTORS[heading[i]]}"
    keys[[k is None for k in keys]] = "other"
    chroma = observed / np.maximum(observed.sum(axis=1, keepdims=True), 1e-9)
    final = keys.astype(str).copy()
    for key in np.unique(final):
        members = np.nonzero(final == key)[0]
        if len(members) >= 2 * MIN_REGION and chroma[members].std(axis=0).max() > chroma_split:
            _, assign = kmeans2(chroma[members, :2], 2, seed=1, minit="++")
            for part in (0, 1):
                final[members[assign == part]] = f"{key}/{part}"
    names, counts = np.unique(final, return_counts=True)
    small = set(names[counts < MIN_REGION])
    final = np.where(np.isin(final, list(small)), "other", final)
    names = sorted(set(final))
    return np.array([names.index(k) for k in final], np.int64), names
