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


def _room_photo(wall_m: float, wall_radiance: float):
    """A synthetic panorama of a round room (walls ``wall_m`` away, ceiling
    2.7 m): ``(true depth, LDR with a 0.05 floor under walls of
    wall_radiance, directions, seen mask of a 90 degree view toward +Z)``."""
    dirs = conventions.panorama_directions(WIDTH, HEIGHT)
    true = depth.layout_depth(np.full(WIDTH, wall_m), HEIGHT, CAMERA_M, 2.7, 100.0)
    pts = conventions.camera_position_m(CAMERA_M) + dirs * true[..., None]
    ldr = np.where((pts[..., 1] < 1e-3)[..., None], 0.05, wall_radiance).astype(np.float32) * np.ones(3, np.float32)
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
