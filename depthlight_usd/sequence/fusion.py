"""Many tracked frames into one panorama: the seen part grows with every
view, and where views disagree (a passer-by, flicker, a rolling-shutter
wobble, exposure drift) the per-texel median wins.

For a panorama texel with world direction ``d`` and the views ``k`` that see
it (``seen_k(d)``), the fused value is

    L(d) = median_k { I_k(pi_k(R_k^T d)) : seen_k(d) }

with ``R_k`` view k's camera-to-world rotation and ``pi_k`` its pinhole
projection (the panorama stage's F_proj with the tracked pose); the fused
seen mask is ``OR_k seen_k``. The median is the L1 estimate of a location,
robust to up to half the views being outliers (Huber and Ronchetti 2009,
"Robust Statistics", 2nd ed., doi:10.1002/9780470434697, section 3.2).
Views are taken as seen from the panorama's centre (the reference camera):
a camera that translates by ``t`` sees a surface at distance ``r`` off by
about ``|t| / r`` radians, so the fusion suits pans, tilts and small moves
(docs/sequences.md).

The texels are fused in bands of rows, so memory is ``views x band`` texels
whatever the panorama's size.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: rows of the panorama fused at once (memory: views x rows x width x 3 floats)
BAND_ROWS = 32


def frames_used(frames, step: int, reference: int) -> list:
    """Every ``step``-th frame of ``frames``, counted from ``reference``
    (which is always used), in frame order."""
    frames = sorted(int(f) for f in frames)
    return [f for f in frames if (f - reference) % max(1, int(step)) == 0]


def robust_median(values: np.ndarray, seen: np.ndarray) -> tuple:
    """Per-texel median over views of the values seen.

    Parameters
    ----------
    values : ``(K, ..., C)`` array
        Each view's samples.
    seen : ``(K, ...)`` bool array
        Where each view saw.

    Returns
    -------
    fused : ``(..., C)`` float32, 0 where no view saw
    mask : ``(...)`` float32, 1 where any view saw
    """
    any_seen = seen.any(axis=0)
    masked = np.where(seen[..., None], values, np.nan)
    fused = np.zeros(values.shape[1:], np.float32)
    if any_seen.any():
        fused[any_seen] = np.nanmedian(masked[:, any_seen], axis=0)
    return fused, any_seen.astype(np.float32)


def fuse_views(n_views: int, height_px: int, width_px: int, sample: Callable) -> tuple:
    """The fused panorama (module docstring).

    Parameters
    ----------
    n_views : int
    height_px, width_px : int
        The panorama's size.
    sample : callable(view, row0, row1) -> (values (rows, W, 3), seen (rows, W) bool)
        View ``view``'s projection into panorama rows ``row0 .. row1 - 1``.

    Returns
    -------
    pano : ``(H, W, 3)`` float32, 0 where unseen
    mask : ``(H, W)`` float32
    """
    pano = np.zeros((height_px, width_px, 3), np.float32)
    mask = np.zeros((height_px, width_px), np.float32)
    for row0 in range(0, height_px, BAND_ROWS):
        row1 = min(height_px, row0 + BAND_ROWS)
        parts = [sample(view, row0, row1) for view in range(n_views)]
        values = np.stack([p[0] for p in parts])
        seen = np.stack([p[1] for p in parts])
        pano[row0:row1], mask[row0:row1] = robust_median(values, seen)
    return pano, mask
