"""Depth stage: the room prior's geometry and the file method."""

import numpy as np
import pytest

from depthlight_usd.core import conventions, image_io
from depthlight_usd.errors import InputFileError, InvalidParameterError
from depthlight_usd.stages import depth


def test_layout_depth_is_exact_for_floor_ceiling_and_walls():
    h, c, r = 1.5, 3.0, 4.0
    height = 64
    d = depth.layout_depth(np.full(128, r), height, h, c, far_m=100.0)
    dirs = conventions.panorama_directions(128, height)
    pts = conventions.camera_position_m(h) + dirs * d[..., None]
    lat = np.arcsin(dirs[..., 1])
    on_floor = np.abs(pts[..., 1]) < 1e-4
    on_ceiling = np.abs(pts[..., 1] - c) < 1e-4
    on_wall = np.abs(np.hypot(pts[..., 0], pts[..., 2]) - r) < 1e-4
    assert (on_floor | on_ceiling | on_wall).all()
    np.testing.assert_allclose(d[on_floor], h / np.sin(-lat[on_floor]), rtol=1e-5)


def test_black_photo_gives_the_default_box():
    mask = np.zeros((32, 64), np.float32)
    mask[12:24, 24:40] = 1
    d = depth.room_prior(np.zeros((32, 64, 3), np.float32), mask, 1.2, wall_distance_m=3.0)
    dirs = conventions.panorama_directions(64, 32)
    pts = conventions.camera_position_m(1.2) + dirs * d[..., None]
    horizontal = np.maximum(np.abs(pts[..., 0]), np.abs(pts[..., 2]))
    walls = (pts[..., 1] > 0.01) & (pts[..., 1] < 2.69)
    np.testing.assert_allclose(horizontal[walls], 3.0, atol=1e-4)


WIDTH, HEIGHT, CAMERA_M = 256, 128, 1.2


def _room_photo(wall_m: float, wall_radiance: float, ceiling_m: float = 2.7, ceiling_radiance: float | None = None,
                square: bool = False):
    """A synthetic panorama of a round room (or a ``square`` one: walls ``wall_m`` away, ceiling
    ``ceiling_m``): ``(true depth, LDR with a 0.05 floor under walls of
    wall_radiance and a ceiling of ceiling_radiance (default the walls'),
    directions, seen mask of a 90 degree view toward +Z)``."""
    dirs = conventions.panorama_directions(WIDTH, HEIGHT)
    lon = np.pi * (1.0 - 2.0 * (np.arange(WIDTH) + 0.5) / WIDTH)
    walls = depth.box_wall_distance(lon, np.full(4, wall_m)) if square else np.full(WIDTH, wall_m)
    true = depth.layout_depth(walls, HEIGHT, CAMERA_M, ceiling_m, 100.0)
    pts = conventions.camera_position_m(CAMERA_M) + dirs * true[..., None]
    ldr = np.where((pts[..., 1] < 1e-3)[..., None], 0.05, wall_radiance).astype(np.float32) * np.ones(3, np.float32)
    if ceiling_radiance is not None:
        ldr[pts[..., 1] > ceiling_m - 1e-3] = ceiling_radiance
    mask = np.zeros((HEIGHT, WIDTH), np.float32)
    mask[:, 96:160] = 1
    return true, ldr, dirs, mask


def test_floor_boundary_is_found_from_the_photo():
    # a bright wall above the line where the floor meets a wall 2.5 m away
    true, ldr, _dirs, mask = _room_photo(2.5, 0.6)
    est = depth.room_prior(ldr, mask, CAMERA_M)
    seen = mask > 0
    rel = np.abs(est[seen] - true[seen]) / true[seen]
    assert np.median(rel) < 0.05


def test_a_window_reaching_below_the_horizon_is_no_floor_line():
    # the wall 3 m away carries a clipped window from 5 deg below to 25 deg above the horizon; its lower rim
    # is the strongest edge of its columns, 5 deg down (a floor point 13.7 m away if taken for the floor line)
    true, ldr, dirs, mask = _room_photo(3.0, 0.15)
    lat = np.degrees(np.arcsin(dirs[..., 1]))
    lon = np.degrees(np.arctan2(dirs[..., 0], dirs[..., 2]))
    window = (lat > -5) & (lat < 25) & (np.abs(lon) < 12)
    ldr[window] = 1.0  # clipped
    est = depth.room_prior(ldr, mask, CAMERA_M)
    # the window's texels keep the wall's distance within 10 % (the boundary rows are quantised to 1.4 deg;
    # before the fix they were 4.5x too far)
    rel = np.abs(est[window] - true[window]) / true[window]
    assert np.median(rel) < 0.1, np.median(rel)


def test_the_ceiling_height_comes_from_the_wall_ceiling_line():
    # a 3.3 m ceiling (brighter than the walls) over walls 3 m away: the old fixed 2.7 m put it 0.6 m low
    true, ldr, dirs, mask = _room_photo(3.0, 0.3, ceiling_m=3.3, ceiling_radiance=0.6)
    est = depth.room_prior(ldr, mask, CAMERA_M)
    # the zenith ray meets the ceiling: c = h + depth there. The line is found to a fraction of a row
    # (1.4 deg at 128 rows: 3 % of c - h at the line's 34 deg elevation)
    assert CAMERA_M + float(np.median(est[0])) == pytest.approx(3.3, rel=0.03)
    given = depth.room_prior(ldr, mask, CAMERA_M, ceiling_height_m=2.7)
    assert CAMERA_M + float(np.median(given[0])) == pytest.approx(2.7, rel=1e-4)


def test_a_given_ceiling_at_or_below_the_camera_is_refused():
    # a ceiling under the camera is a typo (metres above the floor, not above the camera); it once
    # made an open room whose note read "ceiling 101.20 m above the floor"
    true, ldr, dirs, mask = _room_photo(3.0, 0.3)
    for bad in (0.5, CAMERA_M):
        with pytest.raises(InvalidParameterError, match="not above the camera"):
            depth.room_prior(ldr, mask, CAMERA_M, ceiling_height_m=bad)


def test_a_photo_without_a_ceiling_line_keeps_the_default_ceiling():
    true, ldr, dirs, mask = _room_photo(3.0, 0.3)  # the ceiling as bright as the walls: no line to see
    est = depth.room_prior(ldr, mask, CAMERA_M)
    assert CAMERA_M + float(np.median(est[0])) == pytest.approx(depth.DEFAULT_CEILING_M, rel=1e-4)


def test_the_floor_line_is_located_to_a_fraction_of_a_row():
    # walls 2-5 m away, the photo area-sampled (8 sub-rows a row), so the line falls anywhere inside a row:
    # whole rows leave up to 4.0 % distance error at 128 rows; the parabola through the gradient peak 1.9 %
    mask = np.zeros((HEIGHT, WIDTH), np.float32)
    mask[:, 96:160] = 1
    dirs = conventions.panorama_directions(WIDTH, HEIGHT)
    walls = (mask > 0) & (np.abs(dirs[..., 1]) < 0.05)
    fine_dirs = conventions.panorama_directions(WIDTH, HEIGHT * 8)
    errors = []
    for wall_m in np.linspace(2.0, 5.0, 13):
        fine_depth = depth.layout_depth(np.full(WIDTH, wall_m), HEIGHT * 8, CAMERA_M, 2.7, 100.0)
        on_floor = (fine_dirs * fine_depth[..., None])[..., 1] + CAMERA_M < 1e-3
        fine = np.where(on_floor[..., None], 0.05, 0.5).astype(np.float32) * np.ones(3, np.float32)
        est = depth.room_prior(image_io.resize_area(fine, WIDTH, HEIGHT), mask, CAMERA_M)
        true = depth.layout_depth(np.full(WIDTH, wall_m), HEIGHT, CAMERA_M, 2.7, 100.0)
        errors.append(abs(float(np.median(est[walls] / true[walls])) - 1.0))
    assert max(errors) < 0.025, np.round(errors, 4)


def test_furniture_in_front_of_a_wall_does_not_pull_the_wall_in():
    # a 0.75 m high block 1.8 m away in front of the 3 m wall of a square room, over a sixth of the view:
    # its foot is the strongest edge of its columns, a floor line 1.8 m away; the wall above stays where it is
    true, ldr, dirs, mask = _room_photo(3.0, 0.6, square=True)
    without = depth.room_prior(ldr, mask, CAMERA_M)
    lon = np.degrees(np.arctan2(dirs[..., 0], dirs[..., 2]))
    lat = np.arcsin(dirs[..., 1])
    block = (np.abs(lon) < 8) & (lat < np.arctan2(0.75 - CAMERA_M, 1.8)) & (lat > np.arctan2(-CAMERA_M, 1.8))
    ldr[block] = 0.25
    ldr[(np.abs(lon) < 8) & (lat <= np.arctan2(-CAMERA_M, 1.8))] = 0.05
    est = depth.room_prior(ldr, mask, CAMERA_M)
    above = (np.abs(lon) < 8) & (lat > np.radians(5)) & (lat < np.radians(20))
    # within 5 % of the truth, as without the block (following every detected line put it 40 % closer)
    assert np.median(without[above] / true[above]) == pytest.approx(1.0, abs=0.05)
    assert np.median(est[above] / true[above]) == pytest.approx(1.0, abs=0.05)


def _sunlit_yard(wall_m: float = 6.0, wall_top_m: float = 2.5, shadow_from_m: float = 4.0):
    """A level yard under a clear sky: walls ``wall_m`` away all round (a square), ``wall_top_m``
    high, the sky above them; the ground sunlit except the walls' shadows, strips from
    ``shadow_from_m`` to the walls' feet, lit by the sky alone (darker and bluer), and the walls'
    faces in the shade too (another material: a step at their feet). ``(true depth, LDR ACEScg,
    directions, seen mask of a 90 degree view toward +Z, true sky)``."""
    from depthlight_usd.core.colour import rec709_to_acescg

    dirs = conventions.panorama_directions(WIDTH, HEIGHT)
    lon = np.pi * (1.0 - 2.0 * (np.arange(WIDTH) + 0.5) / WIDTH)
    walls = depth.box_wall_distance(lon, np.full(4, wall_m))
    true = depth.layout_depth(walls, HEIGHT, CAMERA_M, None, 100.0)
    pts = conventions.camera_position_m(CAMERA_M) + dirs * true[..., None]
    sky = pts[..., 1] > wall_top_m
    true = np.where(sky, 100.0, true).astype(np.float32)
    ground = pts[..., 1] < 1e-3
    shadowed = ground & (np.maximum(np.abs(pts[..., 0]), np.abs(pts[..., 2])) > shadow_from_m)
    rec709 = np.empty((HEIGHT, WIDTH, 3))
    rec709[...] = (0.20, 0.22, 0.28)  # the shaded walls
    rec709[ground] = (0.60, 0.55, 0.50)  # sunlit ground
    rec709[shadowed] = (0.12, 0.15, 0.22)  # the same ground in the shade: the sky's light alone
    rec709[sky] = (0.35, 0.50, 0.80)
    mask = np.zeros((HEIGHT, WIDTH), np.float32)
    mask[:, 96:160] = 1
    return true, rec709_to_acescg(rec709).astype(np.float32), dirs, mask, sky


def test_a_clear_sky_at_the_top_of_the_photo_opens_the_room_above(monkeypatch):
    true, ldr, dirs, mask, sky = _sunlit_yard()
    found = depth.sky_mask(ldr, mask)
    assert found is not None
    assert found[sky].mean() > 0.99 and not found[~sky].any()
    est = depth.room_prior(ldr, mask, CAMERA_M)
    np.testing.assert_allclose(est[sky], depth.SKY_M)  # no ceiling: the walls end at the sky, far away
    seen_walls = (mask > 0) & ~sky & (dirs[..., 1] > -0.2) & (true < 50)
    # the walls' feet, not their shadows' edges (the strongest edges of the sunlit ground), are the floor
    # lines: the walls within 5 % of 6 m; taking the shadows' edges put them at 4 m (checked below)
    assert np.median(est[seen_walls] / true[seen_walls]) == pytest.approx(1.0, abs=0.05)
    monkeypatch.setattr(depth, "SHADOW_BLUE_SHIFT", np.inf)
    fooled = depth.room_prior(ldr, mask, CAMERA_M)
    assert np.median(fooled[seen_walls] / true[seen_walls]) < 0.8


def test_the_sky_holds_the_seen_sun_but_not_the_fills_copy_of_it():
    # a white sun disc in the photo's sky and the fill's mirrored copy of it behind the camera: the seen one is
    # sky (far, a distant light's texels), the copy stays out of it (a hypothesis the light fit can take out;
    # the far field would keep it as estimated: a second sun)
    from depthlight_usd.core.colour import rec709_to_acescg

    _true, ldr, dirs, mask, _sky = _sunlit_yard()
    lon = np.degrees(np.arctan2(dirs[..., 0], dirs[..., 2]))
    lat = np.degrees(np.arcsin(dirs[..., 1]))
    seen_sun = (np.hypot(lon - 10.0, lat - 40.0) < 4.0)
    copy = (np.hypot(np.abs(lon) - 170.0, lat - 40.0) < 4.0)
    ldr[seen_sun | copy] = rec709_to_acescg(np.array([1.0, 1.0, 1.0]))
    found = depth.sky_mask(ldr, mask)
    assert found[seen_sun].all() and not found[copy].any()


def test_a_blue_photo_keeps_its_floor():
    # a hostile input: every texel a sky's blue. The sky ends 2 degrees below the horizon (a level ground
    # meets every lower ray), so the floor stays where the camera height puts it
    from depthlight_usd.core.colour import rec709_to_acescg

    ldr = np.broadcast_to(rec709_to_acescg(np.array([0.35, 0.5, 0.8])), (HEIGHT, WIDTH, 3)).astype(np.float32)
    mask = np.zeros((HEIGHT, WIDTH), np.float32)
    mask[:, 96:160] = 1
    est = depth.room_prior(ldr, mask, CAMERA_M)
    dirs = conventions.panorama_directions(WIDTH, HEIGHT)
    assert (est[dirs[..., 1] < -np.sin(np.radians(2.0))] < depth.FAR_M).all()
    steep = dirs[..., 1] < -0.5  # the floor inside the default 3 m box
    np.testing.assert_allclose(est[steep], CAMERA_M / -dirs[steep][:, 1], rtol=1e-4)
    assert (est[dirs[..., 1] > 0.1] == depth.SKY_M).all()


def test_a_room_shows_no_sky():
    # walls and a ceiling of any grey, and a bluish-white ceiling bright as a sky: no blue sky at the top
    for ceiling in (None, 0.9):
        _true, ldr, _dirs, mask = _room_photo(3.0, 0.4, ceiling_radiance=ceiling)
        assert depth.sky_mask(ldr, mask) is None
    from depthlight_usd.core.colour import acescg_to_rec709, rec709_to_acescg

    _true, ldr, _dirs, mask = _room_photo(3.0, 0.4)
    cool = acescg_to_rec709(ldr) * np.array([0.8, 0.9, 1.0])  # a cool white balance: blue over red 1.25
    assert depth.sky_mask(rec709_to_acescg(cool).astype(np.float32), mask) is None
    # and the test can fail: the same room with a sky's colour at the top of the photo
    cool[:16] = (0.35, 0.5, 0.8)
    assert depth.sky_mask(rec709_to_acescg(cool).astype(np.float32), mask) is not None


def test_file_method_reads_resizes_and_refuses_bad_values(tmp_path):
    mask = np.zeros((32, 64), np.float32)
    good = tmp_path / "d.exr"
    image_io.write_exr(good, np.full((64, 128), 2.0, np.float32), channels=["Z"], force_float=True)
    d = depth.depth_from_file(None, mask, 1.0, depth_file=str(good))
    assert d.shape == (32, 64)
    np.testing.assert_allclose(d, 2.0, rtol=1e-5)
    bad = tmp_path / "n.exr"
    arr = np.full((8, 16), 2.0, np.float32)
    arr[2, 3] = np.nan
    image_io.write_exr(bad, arr, force_float=True)
    with pytest.raises(InputFileError, match="NaN"):
        depth.depth_from_file(None, mask, 1.0, depth_file=str(bad))
    neg = tmp_path / "neg.exr"
    image_io.write_exr(neg, np.full((8, 16), -1.0, np.float32), force_float=True)
    with pytest.raises(InputFileError, match="<= 0"):
        depth.depth_from_file(None, mask, 1.0, depth_file=str(neg))
    with pytest.raises(InvalidParameterError, match="--depth-file"):
        depth.depth_from_file(None, mask, 1.0)
