"""Error metrics of the evaluation, each against hand-computable cases.

All take linear images ``(..., 3)`` and an optional boolean ``mask`` over
the leading axes (pixels counted); NaN is never produced for an empty mask
(``nan`` is returned and reported as missing).

``rmse``
    ``sqrt(mean((x - y)^2))`` over masked pixels and channels.
``si_rmse`` (scale-invariant)
    ``min_a rmse(a x, y)``; the least-squares scale is closed form,
    ``a* = sum(x y) / sum(x^2)`` (one scale for all channels), as in the
    lighting-estimation protocol of StyleLight (Wang et al. 2022) and
    DiffusionLight (Phongthawee et al. 2024), which compare spheres lit by an
    estimated and a true panorama up to exposure.
``angular_error_deg``
    Mean over pixels of the angle between the RGB vectors,
    ``acos(x . y / (|x| |y|))`` in degrees: 0 for identical colours, 90 for
    orthogonal ones (pure red against pure green), blind to intensity.
``shadow_direction_error_deg``
    The angle, seen from the object's contact point in the image, between
    the directions to the centroids of the true and the estimated shadow
    (weights ``max(0, 1 - shadow)``): whether the shadow falls the right way;
    ``nan`` (no direction) when the true centroid is within ``min_offset_px``
    of the contact point (a shadow centred under the object, overhead light).
"""

from __future__ import annotations

import numpy as np


def _pixels(image, mask):
    arr = np.asarray(image, dtype=np.float64)
    if mask is None:
        return arr.reshape(-1, arr.shape[-1])
    return arr[np.asarray(mask, dtype=bool)]


def rmse(estimate, truth, mask=None) -> float:
    x, y = _pixels(estimate, mask), _pixels(truth, mask)
    return float(np.sqrt(np.mean((x - y) ** 2))) if x.size else float("nan")


def best_scale(estimate, truth, mask=None) -> float:
    """``a* = sum(x y) / sum(x^2)``: the scale of ``estimate`` closest to ``truth`` in least squares."""
    x, y = _pixels(estimate, mask), _pixels(truth, mask)
    denominator = float(np.sum(x * x))
    return float(np.sum(x * y)) / denominator if denominator > 0 else 1.0


def si_rmse(estimate, truth, mask=None) -> float:
    x = _pixels(estimate, mask)
    if not x.size:
        return float("nan")
    return rmse(best_scale(estimate, truth, mask) * x, _pixels(truth, mask))


def angular_error_deg(estimate, truth, mask=None, eps: float = 1e-12) -> float:
    x, y = _pixels(estimate, mask), _pixels(truth, mask)
    if not x.size:
        return float("nan")
    cos = np.sum(x * y, axis=1) / np.maximum(np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1), eps)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())


def shadow_centroid_px(shadow, min_weight: float = 1e-6):
    """``(x, y)`` pixel centroid of ``max(0, 1 - shadow)`` (luminance-like mean of
    the channels), or None when there is no shadow."""
    arr = np.asarray(shadow, dtype=np.float64)
    weight = np.clip(1.0 - (arr.mean(axis=-1) if arr.ndim == 3 else arr), 0.0, None)
    total = float(weight.sum())
    if total < min_weight:
        return None
    ys, xs = np.indices(weight.shape)
    return float((xs * weight).sum() / total), float((ys * weight).sum() / total)


def shadow_direction_error_deg(estimate_shadow, true_shadow, contact_px, min_offset_px: float = 0.0) -> float:
    """Angle between the image directions from ``contact_px`` to the true and the
    estimated shadow centroids; ``nan`` when either has no shadow or the true
    centroid is nearer the contact than ``min_offset_px`` (no direction to miss)."""
    est, true = shadow_centroid_px(estimate_shadow), shadow_centroid_px(true_shadow)
    if est is None or true is None:
        return float("nan")
    a = np.subtract(est, contact_px)
    b = np.subtract(true, contact_px)
    norms = np.linalg.norm(a) * np.linalg.norm(b)
    if norms <= 0 or np.linalg.norm(b) < min_offset_px:
        return float("nan")
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / norms, -1.0, 1.0))))
