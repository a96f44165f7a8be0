"""Colour: sRGB decoding and the Rec.709 <-> ACEScg matrices.

Working space is ACEScg (AP1 primaries, ACES white, linear; OCIO name
``lin_ap1_scene``). Photos are decoded from sRGB to linear Rec.709, then
converted to ACEScg. Mitsuba's ``*_rgb`` variants assume linear Rec.709, so the
render delegate converts into Rec.709 and back.

The matrices come from colour-science with the Bradford chromatic adaptation
(D65 -> ACES white), the transform the ACES OCIO configs (and OpenImageIO's
built-in config) use; ``tests/test_colour.py`` checks them against OIIO.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

ACESCG_INTEROP_ID = "lin_ap1_scene"
#: CIE xy of AP1 red, green, blue and the ACES white point, EXR ``chromaticities`` order.
AP1_CHROMATICITIES = (0.713, 0.293, 0.165, 0.830, 0.128, 0.044, 0.32168, 0.33767)
HALF_MAX = 65504.0


@lru_cache(maxsize=None)
def _matrices():
    import colour

    rec709 = colour.RGB_COLOURSPACES["ITU-R BT.709"]
    acescg = colour.RGB_COLOURSPACES["ACEScg"]
    to_ap1 = colour.matrix_RGB_to_RGB(rec709, acescg, "Bradford")
    return np.asarray(to_ap1, dtype=np.float64), np.linalg.inv(to_ap1)


def rec709_to_acescg_matrix() -> np.ndarray:
    """3x3 matrix M with ``rgb_acescg = M @ rgb_rec709`` (linear)."""
    return _matrices()[0].copy()


def acescg_to_rec709_matrix() -> np.ndarray:
    """3x3 inverse of :func:`rec709_to_acescg_matrix`."""
    return _matrices()[1].copy()


def _apply(matrix, rgb):
    rgb = np.asarray(rgb)
    return np.einsum("ij,...j->...i", matrix, rgb).astype(rgb.dtype if rgb.dtype.kind == "f" else np.float64)


def rec709_to_acescg(rgb_rec709):
    """Linear Rec.709 -> linear ACEScg, ``(..., 3)`` arrays."""
    return _apply(_matrices()[0], rgb_rec709)


def acescg_to_rec709(rgb_acescg):
    """Linear ACEScg -> linear Rec.709, ``(..., 3)`` arrays."""
    return _apply(_matrices()[1], rgb_acescg)


def srgb_decode(encoded):
    """sRGB transfer function, encoded [0, 1] -> linear (IEC 61966-2-1:1999).

    ``L = E / 12.92`` for ``E <= 0.04045``, else ``((E + 0.055) / 1.055) ** 2.4``.
    """
    e = np.clip(np.asarray(encoded, dtype=np.float32), 0.0, 1.0)
    return np.where(e <= 0.04045, e / 12.92, ((e + 0.055) / 1.055) ** 2.4).astype(np.float32)


def srgb_encode(linear):
    """Inverse of :func:`srgb_decode`, clipped to [0, 1]:
    ``E = 12.92 L`` for ``L <= 0.0031308``, else ``1.055 L ** (1/2.4) - 0.055``."""
    x = np.clip(np.nan_to_num(np.asarray(linear, dtype=np.float32)), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055).astype(np.float32)


def luminance_rec709(rgb_rec709):
    """Relative luminance ``Y = 0.2126 R + 0.7152 G + 0.0722 B`` of linear Rec.709 (ITU-R BT.709)."""
    return np.asarray(rgb_rec709, dtype=np.float64)[..., :3] @ np.array([0.2126, 0.7152, 0.0722])


def luminance_acescg(rgb_acescg):
    """Luminance Y of ACEScg values (the AP1 row of the RGB->XYZ matrix)."""
    weights = np.array([0.2722287168, 0.6740817658, 0.0536895174])
    return np.asarray(rgb_acescg) @ weights


def acescg_to_display_srgb(rgb_acescg, exposure_ev: float = 0.0):
    """ACEScg scene values -> sRGB-encoded display values in [0, 1] (a plain
    exposure + clip, used for previews; comp uses OIIO's OCIO display)."""
    return srgb_encode(acescg_to_rec709(np.asarray(rgb_acescg) * (2.0**exposure_ev)))
