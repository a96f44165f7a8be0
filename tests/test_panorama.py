"""Panorama stage: exact projection where seen, continuous fills."""

import numpy as np
import pytest

from depthlight_usd.core import conventions, sampling
from depthlight_usd.stages import panorama
from tests.conftest import synthetic_photo

PANO_W = 256


@pytest.fixture(scope="module")
def photo():
    return synthetic_photo(120, 80)


@pytest.mark.parametrize("method", ["classical", "mirror"])
def test_seen_pixels_stay_the_photo(photo, method):
    seen_pano, mask = panorama.project_photo(photo, 90.0, 10.0, PANO_W)
    fill = panorama.METHODS.get(method).function
    pano = fill(photo, seen_pano, mask, 90.0, 10.0, PANO_W)
    seen = mask > 0
    assert seen.sum() > 100
    np.testing.assert_array_equal(pano[seen], seen_pano[seen])
    assert np.isfinite(pano).all()
    assert (pano[~seen] > 0).all()  # the fill covers the whole unseen sphere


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
    np.testing.assert_allclose(back, front, atol=1e-5)


def test_harmonic_extension_is_exact_for_constants():
    known = np.zeros((16, 32), bool)
    known[6:9, 10:14] = True
    values = np.where(known[..., None], 0.7, 0.0)
    out = panorama.harmonic_extend(values, known)
    np.testing.assert_allclose(out, 0.7, atol=1e-6)


def test_panorama_resolution_follows_preset(photo):
    seen_pano, mask = panorama.project_photo(photo, 90.0, 0.0, 128)
    assert seen_pano.shape == (64, 128, 3) and mask.shape == (64, 128)
    # the seen solid angle of a 90x60 degree frustum, exactly: 4 asin(sin(a/2) sin(b/2))
    tx, ty = conventions.tan_half_fov(90.0, photo.shape[1], photo.shape[0])
    a, b = 2 * np.arctan(tx), 2 * np.arctan(ty)
    expected = 4 * np.arcsin(np.sin(a / 2) * np.sin(b / 2))
    measured = (mask * conventions.pixel_solid_angle_sr(128, 64)).sum()
    assert measured == pytest.approx(expected, rel=0.05)  # pixel-quantised edge at 128 px
