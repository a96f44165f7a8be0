"""Panorama stage: exact projection where seen, continuous fills."""

import numpy as np
import pytest
from helpers import synthetic_photo

from depthlight_usd.core import conventions, sampling
from depthlight_usd.stages import panorama

PANO_W = 256


@pytest.fixture(scope="module")
def photo():
    return synthetic_photo(120, 80)


def _ramp_photo(width, height):
    """A photo linear in its pixel coordinates (R along columns, G down rows, B along both):
    bilinear sampling reproduces it exactly, so where each panorama pixel lands is readable
    from its value, and the expected value is known in closed form (:func:`_ramp_at`)."""
    col, row = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return _ramp_at(col, row, width, height).astype(np.float32)


def _ramp_at(col, row, width, height):
    # sampling clamps at the border (sample_bilinear's mode="nearest"): so does the expectation
    col, row = np.clip(col, 0, width - 1), np.clip(row, 0, height - 1)
    return np.stack([col / (width - 1), row / (height - 1), 0.25 + 0.5 * (col + row) / (width + height - 2)], -1)


def _pinhole_by_hand(pano_w, fov_deg, tilt_deg, width, height):
    """Where each panorama pixel centre lands in the photo, from docs/conventions.md alone:
    lon = pi (1 - 2u), lat = pi (0.5 - v); the camera looks along (0, sin t, cos t), its
    image-right is world -X, its up (0, cos t, -sin t); pinhole x = right / (forward tan(hfov/2))."""
    pano_h = pano_w // 2
    j, i = np.meshgrid(np.arange(pano_h), np.arange(pano_w), indexing="ij")
    lon, lat = np.pi * (1 - 2 * (i + 0.5) / pano_w), np.pi * (0.5 - (j + 0.5) / pano_h)
    d = np.stack([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)], -1)
    t = np.radians(tilt_deg)
    forward, up, right = d @ [0, np.sin(t), np.cos(t)], d @ [0, np.cos(t), -np.sin(t)], d @ [-1.0, 0, 0]
    tan_x = np.tan(np.radians(fov_deg) / 2)
    tan_y = tan_x * height / width
    ahead = np.where(forward > 0, forward, 1.0)
    x, y = right / (ahead * tan_x), up / (ahead * tan_y)
    seen = (forward > 0) & (np.abs(x) <= 1) & (np.abs(y) <= 1)
    on_edge = (forward > 0) & ((np.abs(np.abs(x) - 1) < 1e-9) | (np.abs(np.abs(y) - 1) < 1e-9))
    col, row = (x + 1) / 2 * width - 0.5, (1 - y) / 2 * height - 0.5
    return col, row, seen, on_edge


@pytest.mark.parametrize("method", ["classical", "mirror"])
def test_seen_pixels_are_the_pinhole_projection_after_the_fill(photo, method):
    width, height, fov, tilt = 120, 80, 90.0, 10.0
    ramp = _ramp_photo(width, height)
    # at PANO_W = 256 and 90 degrees the prefilter target (ceil(1.5 * 256 / pi) = 123 px) is wider
    # than the photo: no prefilter, so the projection is the bare bilinear lookup
    assert panorama.prefilter_photo(ramp, fov, PANO_W) is ramp
    seen_pano, mask = panorama.project_photo(ramp, fov, tilt, PANO_W)
    pano = panorama.METHODS.get(method).function(ramp, seen_pano, mask, fov, tilt, PANO_W)
    col, row, seen, on_edge = _pinhole_by_hand(PANO_W, fov, tilt, width, height)
    assert seen.sum() > 2000  # ~ the 90 x 64 degree frustum at 256 px
    # the mask is the frustum (pixels exactly on its edge may go either way)
    np.testing.assert_array_equal((mask > 0)[~on_edge], seen[~on_edge])
    # the filled panorama, where seen, holds the photo at the hand-computed pinhole position:
    # float32 rounding of values <= 1 only (measured 6e-8); a 1/100-pixel error would be 8e-5
    np.testing.assert_allclose(pano[seen], _ramp_at(col, row, width, height)[seen], atol=1e-6)
    # and the fill covers the whole unseen sphere (the room-like photo has no black pixel)
    seen_room, mask_room = panorama.project_photo(photo, fov, tilt, PANO_W)
    filled = panorama.METHODS.get(method).function(photo, seen_room, mask_room, fov, tilt, PANO_W)
    assert np.isfinite(filled).all()
    assert (filled[mask_room <= 0] > 0).all()


@pytest.mark.parametrize("method", ["classical", "mirror"])
@pytest.mark.parametrize("pano_w, fov, tilt", [(2048, 60.0, 15.0), (1024, 90.0, -20.0)])
def test_fill_then_camera_view_gives_the_photo_back(method, pano_w, fov, tilt):
    # photo -> panorama -> fill -> the same camera's view of the panorama: the photo again
    width, height = 120, 80
    ramp = _ramp_photo(width, height)
    seen_pano, mask = panorama.project_photo(ramp, fov, tilt, pano_w)
    pano = panorama.METHODS.get(method).function(ramp, seen_pano, mask, fov, tilt, pano_w)
    view = sampling.sample_panorama_for_camera(pano, fov, tilt, width, height)
    inner = (slice(1, -1), slice(1, -1))  # the outermost photo pixels sample across the frame edge into the fill
    # the second (pano -> view) bilinear lookup is exact only to second order in the pano pixel size:
    # measured <= 1.1e-5; a projection off by 1/40 photo pixel would be off by 2e-4
    np.testing.assert_allclose(view[inner], ramp[inner], atol=1e-4)


def test_projection_then_camera_view_gives_the_photo_back(photo):
    # a photo projected into a (fine) panorama and viewed again by the same camera is the photo
    seen_pano, mask = panorama.project_photo(photo, 60.0, 0.0, 2048)
    view = sampling.sample_panorama_for_camera(seen_pano, 60.0, 0.0, photo.shape[1], photo.shape[0])
    interior = (slice(4, -4), slice(4, -4))
    # two bilinear resamplings of a noisy image: ~1 % of the value range on average
    assert np.abs(view[interior] - photo[interior]).mean() < 0.01


def test_classical_fill_is_continuous_across_seam_and_poles(photo):
    seen_pano, mask = panorama.project_photo(photo, 90.0, 0.0, PANO_W)
    pano = panorama.fill_classical(photo, seen_pano, mask, 90.0, 0.0, PANO_W)
    seam_step = np.abs(pano[:, 0] - pano[:, -1]).max()
    typical_step = np.abs(np.diff(pano, axis=1)).max(axis=2).mean()
    assert seam_step < 0.05  # as smooth as neighbouring columns of a smooth fill
    assert seam_step <= 10 * typical_step + 1e-3
    for row in (0, -1):
        # the polar row is (nearly) one value: the pole is single-valued
        assert np.ptp(pano[row], axis=0).max() < 0.02


def test_mirror_reflects_the_front_behind(photo):
    # Khan et al.: the direction straight behind shows the centre of the photo
    mirror = panorama.mirror_fill(photo, 90.0, 0.0, PANO_W)
    back = panorama.sample_panorama(mirror, np.array([0.0]), np.array([0.5]))[0]
    front = panorama.sample_panorama(mirror, np.array([0.5]), np.array([0.5]))[0]
    np.testing.assert_allclose(back, front, atol=1e-5)  # float32 bilinear lookups of values <= 1


def test_harmonic_extension_is_exact_for_constants():
    known = np.zeros((16, 32), bool)
    known[6:9, 10:14] = True
    values = np.where(known[..., None], 0.7, 0.0)
    out = panorama.harmonic_extend(values, known)
    np.testing.assert_allclose(out, 0.7, atol=1e-6)  # a direct sparse solve in float64: rounding only


def test_panorama_resolution_follows_preset(photo):
    seen_pano, mask = panorama.project_photo(photo, 90.0, 0.0, 128)
    assert seen_pano.shape == (64, 128, 3) and mask.shape == (64, 128)
    # the seen solid angle of a 90x60 degree frustum, exactly: 4 asin(sin(a/2) sin(b/2))
    tx, ty = conventions.tan_half_fov(90.0, photo.shape[1], photo.shape[0])
    a, b = 2 * np.arctan(tx), 2 * np.arctan(ty)
    expected = 4 * np.arcsin(np.sin(a / 2) * np.sin(b / 2))
    measured = (mask * conventions.pixel_solid_angle_sr(128, 64)).sum()
    assert measured == pytest.approx(expected, rel=0.05)  # pixel-quantised edge at 128 px
