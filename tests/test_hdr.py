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


def test_small_lights_get_more_gain_than_big_ones():
    ldr = _pano()
    out = hdr.inverse_tone_map(ldr, light_gain=20.0)
    window_gain = out[20, 35, 1] / ldr[20, 35, 1]
    lamp_gain = out[40:42, 90:92, 1].max() / ldr[40, 90, 1]
    assert window_gain > 1.5
    assert lamp_gain > window_gain
    # the formula: gain of the window core = light_gain * (0.01 sr / Omega) ** 0.5
    from depthlight_usd.core import conventions

    omega = conventions.pixel_solid_angle_sr(128, 64)[10:30, 0].sum() * 30
    assert window_gain == pytest.approx(20.0 * (0.01 / omega) ** 0.5, rel=0.05)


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
    assert np.isfinite(out).all()
    assert (out >= ldr - 1e-7).all()


def test_bad_option_is_refused():
    from depthlight_usd.errors import InvalidParameterError

    with pytest.raises(InvalidParameterError, match="light_gain"):
        hdr.inverse_tone_map(_pano(), light_gain=-1.0)
