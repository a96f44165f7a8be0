"""Probe spheres and panorama crops of the real-panorama suite."""

from __future__ import annotations

import numpy as np
import pytest

from depthlight_usd.eval.probes import crop_shift_px, panorama_crop, probe_spheres
from depthlight_usd.stages.panorama import project_photo


def test_probe_spheres_under_a_constant_environment_read_the_constant():
    images, mask = probe_spheres(np.full((16, 32, 3), 0.7, np.float32), size_px=32, spp=32)
    assert mask.sum() > 500
    # white diffuse, reflectance-1 mirror: exactly L; the rough conductor loses the energy of
    # multiple scattering between microfacets that single-scattering models drop (~2 % at alpha 0.25)
    assert np.allclose(images["diffuse"][mask].mean(axis=0), 0.7, rtol=0.02)
    assert np.allclose(images["mirror"][mask].mean(axis=0), 0.7, rtol=0.01)
    assert np.allclose(images["matte_silver"][mask].mean(axis=0), 0.7, rtol=0.05)
    # off the sphere the environment is hidden: the four corner pixels are black
    for image in images.values():
        assert (image[[0, 0, -1, -1], [0, -1, 0, -1]] == 0).all()


def test_probe_mirror_sees_the_light_where_the_panorama_has_it():
    """A lamp above (+Y): the mirror sphere's top is bright, its bottom dark."""
    pano = np.full((32, 64, 3), 0.05, np.float32)
    pano[:4] = 20.0  # the top rows: near +Y
    images, mask = probe_spheres(pano, size_px=32, spp=16)
    mirror = images["mirror"][..., 1]
    assert mirror[:8][mask[:8]].mean() > 10 * mirror[-8:][mask[-8:]].mean()


@pytest.mark.parametrize("heading_deg, fov_deg", [(0.0, 60.0), (97.0, 75.0), (-140.0, 90.0)])
def test_a_crop_reprojected_matches_the_panorama_where_seen(heading_deg, fov_deg):
    rng = np.random.default_rng(5)
    width = 256
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(width // 2) + 0.5) / (width // 2)
    smooth = 0.5 + 0.2 * np.sin(4 * np.pi * u)[None, :] * np.cos(3 * np.pi * v)[:, None]
    pano = np.stack([smooth, smooth ** 2, 1 - smooth], axis=-1).astype(np.float32)
    pano += rng.normal(0, 1e-3, pano.shape).astype(np.float32)
    crop = panorama_crop(pano, fov_deg, heading_deg, 320, 240)
    seen, mask = project_photo(crop, fov_deg, 0.0, width)
    # the crop looked along the heading: undo the roll to compare with the panorama
    shift = crop_shift_px(width, heading_deg)
    back = np.roll(seen, -shift, axis=1)
    covered = np.roll(mask, -shift, axis=1) > 0
    assert covered.mean() > 0.03
    # two bilinear resamplings of a smooth image: a few thousandths
    assert np.abs(back[covered] - pano[covered]).max() < 0.02
    assert np.abs(back[covered] - pano[covered]).mean() < 0.003


def test_probe_mirror_faces_the_camera():
    """The mirror's centre reflects what is behind the photo's camera (-Z, u = 0 / 1),
    not what is in front of it (+Z, u = 0.5)."""
    pano = np.full((32, 64, 3), 0.05, np.float32)
    pano[12:20, :4] = 20.0
    pano[12:20, -4:] = 20.0  # behind the camera
    images, _ = probe_spheres(pano, size_px=32, spp=16)
    assert images["mirror"][14:18, 14:18, 1].mean() > 5.0
