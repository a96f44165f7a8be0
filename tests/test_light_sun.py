"""The light fit's sun hypothesis (``depthlight_usd.lightfit.sun``) on the
sunlit courtyard rendered by Mitsuba: the sun above the frame is found from
the sunlit and shadowed ground, and a courtyard without a sun gets none."""

from __future__ import annotations

import numpy as np
import pytest

from depthlight_usd.core import conventions
from depthlight_usd.core.colour import rec709_to_acescg, srgb_decode
from depthlight_usd.render.variant import choose_variant
from depthlight_usd.stages import light

pytestmark = pytest.mark.skipif(choose_variant(log=lambda *_: None) != "llvm_ad_rgb",
                                reason="the courtyard renders need llvm_ad_rgb")

#: the plate's field of view, as the eval's courtyard: 80 degrees wide, 4:3, level
HALF_FOV_DEG = (40.0, 31.0)


def _plate_mask(width: int, height: int) -> np.ndarray:
    u, v = conventions.pixel_centres_uv(width, height)
    lon = np.degrees(np.pi * (1.0 - 2.0 * u))
    lat = np.degrees(np.pi * (0.5 - v))
    return ((np.abs(lon) < HALF_FOV_DEG[0]) & (np.abs(lat) < HALF_FOV_DEG[1])).astype(np.float32)


def _courtyard(with_sun: bool, width: int = 256, spp: int = 32):
    """``(ldr, estimate, seen, depth, camera height, exposure)``: the courtyard's panorama at the camera,
    exposed like the phone's plate; the estimate is the panorama without the sun (the HDR stage knows
    the sky it can see, not a sun above the frame)."""
    from depthlight_usd.eval import scenes

    c = scenes.COURTYARD
    frame = scenes.Frame.level(c["camera_height_m"])
    shapes = scenes.courtyard_shapes(c)
    no_sun = {k: v for k, v in shapes.items() if k != "sun"}
    hdr709, depth = scenes.render_panorama(shapes if with_sun else no_sun, frame, width, spp, seed=3)
    sky709, _ = scenes.render_panorama(no_sun, frame, width, spp, seed=4)
    seen = _plate_mask(width, width // 2)
    exposure = scenes.phone_exposure(hdr709[seen > 0])
    ldr = rec709_to_acescg(srgb_decode(scenes.phone_ldr(hdr709, exposure))).astype(np.float32)
    estimate = rec709_to_acescg(exposure * sky709).astype(np.float32)
    return ldr, estimate, seen, depth, c["camera_height_m"], exposure


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def _fitted_sun(ldr, estimate, seen, depth, height_m, exposure, max_error_deg: float):
    """The light fit's sun on the courtyard, checked kept and within ``max_error_deg`` of the true
    direction: ``(fit, sun record, true direction, true irradiance, found irradiance)`` (ACEScg means)."""
    from depthlight_usd.eval import scenes

    toward, omega, radiance = scenes.courtyard_sun()
    fit = light.fit_lights(ldr, estimate, seen, depth, height_m, fill_copies=False)
    sun = fit.record["sun"]
    print(sun, fit.notes)
    assert sun["kept"], sun
    assert _angle_deg(sun["direction"], toward) < max_error_deg
    true_e = float(np.mean(rec709_to_acescg(exposure * omega * radiance)))
    return fit, sun, toward, true_e, float(np.mean(sun["irradiance_acescg"]))


def test_a_sun_above_the_frame_is_found_from_the_shadows():
    ldr, estimate, seen, depth, height_m, exposure = _courtyard(with_sun=True)
    # the wall's and the back wall's shadows on the ground fix the direction (measured: 3-4 degrees off at
    # 128 px, whose texels are 2.8 degrees)
    fit, sun, toward, true_e, found_e = _fitted_sun(ldr, estimate, seen, depth, height_m, exposure, 8.0)
    # the ground measures E sin(el): within 20 % (the sky's own light on the shadowed ground, the fit's
    # albedos and the elevation's error share it); the sun itself within the 2x
    elevation = np.radians(sun["elevation_deg"])
    assert found_e * np.sin(elevation) == pytest.approx(true_e * toward[1], rel=0.2)
    assert 0.5 < found_e / true_e < 2.0
    # the refined panorama holds it as a small disc, where the emitter's sun analysis finds it
    from depthlight_usd.emission.analysis import find_sun

    found = find_sun(fit.radiance_acescg, depth)
    assert found is not None and _angle_deg(found["direction"], sun["direction"]) < 1.5
    assert float(np.mean(found["irradiance_acescg"])) == pytest.approx(found_e, rel=0.05)


def test_the_sun_is_found_on_the_room_prior_depth_of_the_plate():
    """Everything from the photo: the default ``room-prior`` depth sees the clear sky at the plate's top,
    opens the room above the walls (:func:`depthlight_usd.stages.depth.sky_mask`) and takes the walls'
    feet, not their shadows' edges, for the floor lines, so the sun search has sky to search and walls
    where the shadows say."""
    from depthlight_usd.stages import depth as depth_stage

    ldr, estimate, seen, _true_depth, height_m, exposure = _courtyard(with_sun=True, width=512, spp=64)
    depth = depth_stage.room_prior(ldr, seen, height_m)
    assert depth.max() == pytest.approx(depth_stage.SKY_M)  # open above
    # the bounds: the direction within 10 degrees (measured 4.5 here; at 256 px, 32 spp the ground's
    # noise hid the walls' feet and it was 25 off, so 512 px at 64 spp) and the energy within 2x
    _fit, _sun, _toward, true_e, found_e = _fitted_sun(ldr, estimate, seen, depth, height_m, exposure, 10.0)
    assert 0.5 < found_e / true_e < 2.0


def test_a_courtyard_without_a_sun_gets_none():
    ldr, estimate, seen, depth, height_m, _exposure = _courtyard(with_sun=False)
    fit = light.fit_lights(ldr, estimate, seen, depth, height_m, fill_copies=False)
    assert "sun" in fit.record and not fit.record["sun"]["kept"], fit.record["sun"]
    assert fit.record["sun"]["why"]


def test_the_sun_disc_carries_the_irradiance_asked():
    """``sun_disc``: the irradiance on a plane facing the disc, ``sum L Omega (d . d_s)``, is the one asked
    (an exact identity of its construction, to float rounding), at any panorama size."""
    direction = np.array([0.3, 0.6, -0.5])
    direction /= np.linalg.norm(direction)
    for width in (128, 512, 2048):
        disc = light.sun_disc(direction, [3.0, 2.0, 1.0], width, width // 2)
        dirs = conventions.panorama_directions(width, width // 2)
        omega = np.broadcast_to(conventions.pixel_solid_angle_sr(width, width // 2), (width // 2, width))
        e = (disc * (omega * np.maximum(dirs @ direction, 0.0))[..., None]).sum(axis=(0, 1))
        assert e == pytest.approx([3.0, 2.0, 1.0], rel=1e-4)
        assert (disc.max(axis=-1) > 0).sum() <= 12  # a few texels: a sun, not a sky
