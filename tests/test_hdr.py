"""HDR stage: inverse tone mapping keeps unsaturated pixels linear and
boosts clipped light sources by size."""

import numpy as np
import pytest

from depthlight_usd.core.colour import rec709_to_acescg, srgb_decode
from depthlight_usd.stages import hdr


def _pano(height=64, width=128):
    enc = np.full((height, width, 3), 0.4, np.float32)
    enc[10:30, 20:50] = 1.0   # big window (600 px)
    enc[40:42, 90:92] = 1.0   # small lamp (4 px)
    return rec709_to_acescg(srgb_decode(enc))


def test_unsaturated_pixels_keep_their_linear_value():
    ldr = _pano()
    out = hdr.inverse_tone_map(ldr)
    np.testing.assert_array_equal(out[50:, :], ldr[50:, :])
    np.testing.assert_array_equal(out[:, 60:80], ldr[:, 60:80])


def _band_sr(width, height, row0, row1, cols):
    """Solid angle of rows row0..row1-1 over ``cols`` columns of a lat-long map, by hand:
    ``dlon * (sin lat_top - sin lat_bottom)`` with ``lat = pi (0.5 - row / H)``."""
    lat_top, lat_bottom = np.pi * (0.5 - row0 / height), np.pi * (0.5 - row1 / height)
    return cols * (2 * np.pi / width) * (np.sin(lat_top) - np.sin(lat_bottom))


def test_small_lights_get_more_gain_than_big_ones():
    ldr = _pano()
    out = hdr.inverse_tone_map(ldr, light_gain=20.0)
    window_gain = out[20, 35, 1] / ldr[20, 35, 1]
    lamp_gain = out[40:42, 90:92, 1] / ldr[40:42, 90:92, 1]
    assert window_gain > 1.5
    assert (lamp_gain > window_gain).all()
    # the documented law g = light_gain * (0.01 sr / Omega) ** 0.5 at full ramp: the window's core
    # pixel (20, 35) is 10 px from the border, past 0.5 * sqrt(600 / pi) = 6.9 px; every lamp pixel is
    # 1 px from the border, and the ramp length is at least 1 px. Float32 output: 1e-5 relative.
    assert window_gain == pytest.approx(20.0 * (0.01 / _band_sr(128, 64, 10, 30, 30)) ** 0.5, rel=1e-5)
    np.testing.assert_allclose(lamp_gain, 20.0 * (0.01 / _band_sr(128, 64, 40, 42, 2)) ** 0.5, rtol=1e-5)


@pytest.mark.parametrize("col", [64, 0])  # mid-image and on the u = 0 seam (the wrapped distance transform)
def test_one_pixel_wide_light_is_boosted_and_its_neighbours_are_not(col):
    enc = np.full((64, 128, 3), 0.4, np.float32)
    # the 8 neighbours of both lights are bright but below the clip level (sRGB 0.98): 0.97
    enc[np.ix_([30, 31, 32], np.arange(col - 1, col + 2) % 128)] = 0.97
    enc[19:29, col + 31:col + 34] = 0.97
    rows = slice(20, 28)
    enc[31, col] = 1.0             # a one-texel lamp just above the horizon
    enc[rows, col + 32] = 1.0      # a one-pixel-wide, 8-pixel-tall strip light
    ldr = rec709_to_acescg(srgb_decode(enc))
    out = hdr.inverse_tone_map(ldr, light_gain=20.0)
    clip_level = ldr[31, col]  # sRGB 1.0 -> ACEScg (1, 1, 1)
    np.testing.assert_allclose(clip_level, 1.0, atol=1e-6)  # float32 matrix rounding
    # one texel at row 31 of 64: Omega = (2 pi / 128) sin(pi / 64) = 2.409e-3 sr, so
    # g = 20 sqrt(0.01 / Omega) = 40.75 (by hand; the ramp is complete 1 px from the border)
    texel_sr = (2 * np.pi / 128) * np.sin(np.pi / 64)
    assert texel_sr == pytest.approx(_band_sr(128, 64, 31, 32, 1), rel=1e-12)
    expected_gain = 20.0 * np.sqrt(0.01 / texel_sr)
    assert expected_gain == pytest.approx(40.75, abs=0.01)  # the number above, rounded
    # float32 output: 1e-5 relative
    np.testing.assert_allclose(out[31, col], expected_gain * clip_level, rtol=1e-5)
    # the strip is one light of 8 texels, all at full gain (1 px from its border, ramp >= 1 px)
    strip_gain = 20.0 * np.sqrt(0.01 / _band_sr(128, 64, 20, 28, 1))
    np.testing.assert_allclose(out[rows, col + 32], strip_gain * ldr[rows, col + 32], rtol=1e-5)
    # everything else, the 0.97 neighbours included, keeps its linear value exactly
    lights = np.zeros((64, 128), bool)
    lights[31, col] = True
    lights[rows, col + 32] = True
    np.testing.assert_array_equal(out[~lights], ldr[~lights])


def test_region_across_the_seam_is_one_light():
    enc = np.full((32, 64, 3), 0.3, np.float32)
    enc[10:14, :3] = 1.0
    enc[10:14, -3:] = 1.0
    labels, count = hdr.label_wrapped(enc[..., 0] >= 0.98)
    assert count == 1


@pytest.mark.parametrize("value", [0.0, 1.0])
def test_black_and_white_panoramas_stay_finite(value):
    ldr = rec709_to_acescg(srgb_decode(np.full((32, 64, 3), value, np.float32)))
    out = hdr.inverse_tone_map(ldr)
    # black: nothing is clipped; white: one light of 4 pi sr, g = 20 sqrt(0.01 / 4 pi) = 0.56,
    # clipped to the documented minimum gain 1. Either way the radiance is the LDR value, exactly.
    np.testing.assert_array_equal(out, ldr)


def test_bad_option_is_refused():
    from depthlight_usd.errors import InvalidParameterError

    with pytest.raises(InvalidParameterError, match="light_gain"):
        hdr.inverse_tone_map(_pano(), light_gain=-1.0)
